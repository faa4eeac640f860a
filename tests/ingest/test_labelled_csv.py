"""The authors' CSV recordings through ingest's own resampler and windowing.

The expectation is computed here from the CSV text alone (numpy's CSV parser and
``np.interp`` onto the windows' sample times), never with the reader under test.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from dataset.schema import N_JOINTS, WINDOW_SAMPLES, WindowSpec
from ingest import plan_log
from ingest.errors import ReaderNotOpenError
from ingest.readers import LabelledCsvReader, open_log
from tests.conftest import REAL_FILES as FILES
from tests.conftest import real_sample as sample

# The window's channel groups and the CSV columns that hold them (e = q_d - q, de = dq_d - dq).
COLUMNS = ("tau_J", "tau_ext", "e", "de")


def expected_rows(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(times ns, structured rows) of the CSV, of repeated stamps the first row."""
    rows = np.genfromtxt(path, delimiter=",", names=True)
    t = np.rint(rows["time"] * 1e9).astype(np.int64)
    keep = np.concatenate([[True], np.diff(t) != 0])
    assert np.all(np.diff(t[keep]) > 0)  # the sample's clock only repeats, never goes back
    return t[keep], rows[keep]


def windows_of(path: Path, contact_label: str | None) -> tuple[pa.Table, list[dict]]:
    plan = plan_log(path, contact_label=contact_label)
    try:
        plan.resolve()
        (job,) = plan.runs
        table = pa.Table.from_batches(list(job.batches()))
        return table, job.info.labels
    finally:
        plan.close()


@pytest.mark.parametrize("name", FILES)
def test_channels_are_the_csv_columns_resampled_onto_the_grid(name):
    path = sample(name)
    t, rows = expected_rows(path)
    table, _ = windows_of(path, FILES[name])
    period = WindowSpec().period_ns
    starts = table.column("t_start_ns").to_numpy()
    assert starts[0] == -(-t[0] // period) * period  # the first grid point at or after the start
    assert np.all(starts % period == 0)
    features = np.stack(table.column("features").to_numpy(zero_copy_only=False))
    assert len(features) >= 19  # about 1.5 s at a 14-sample stride
    grid = starts[:, None] + np.arange(WINDOW_SAMPLES) * period  # (windows, 28)
    got = features.reshape(len(starts), WINDOW_SAMPLES, len(COLUMNS), N_JOINTS)
    for g, prefix in enumerate(COLUMNS):
        for j in range(N_JOINTS):
            want = np.interp(grid, t, rows[f"{prefix}{j}"])
            scale = max(float(np.abs(rows[f"{prefix}{j}"]).max()), 1e-9)
            np.testing.assert_allclose(
                got[:, :, g, j], want, rtol=1e-5, atol=1e-6 * scale, err_msg=f"{prefix}{j}"
            )


@pytest.mark.parametrize("name", FILES)
def test_the_label_column_becomes_intervals_covering_the_run(name):
    path = sample(name)
    t, rows = expected_rows(path)
    _, labels = windows_of(path, FILES[name])
    starts = np.array([i["start_ns"] for i in labels])
    ends = np.array([i["end_ns"] for i in labels])
    assert starts[0] == t[0] and np.array_equal(starts[1:], ends[:-1])  # contiguous
    assert t[-1] < ends[-1] <= t[-1] + 6_000_000  # the last row's period, about 5 ms
    names = [i["label"] for i in labels]
    assert all(a != b for a, b in itertools.pairwise(names))  # one interval per stretch
    covering = np.searchsorted(starts, t, side="right") - 1
    want = np.where(rows["label"] == 1, FILES[name], "non_contact")
    assert [names[k] for k in covering] == want.tolist()


def test_a_log_of_no_contact_needs_no_contact_label(tmp_path):
    lines = sample("link6_b2_4.csv").read_text().splitlines()
    header = lines[0].split(",")
    quiet = [",".join([*r.split(",")[:-1], "0"]) for r in lines[1:]]
    path = tmp_path / "quiet.csv"
    path.write_text("\n".join([",".join(header), *quiet]) + "\n")
    _, labels = windows_of(path, None)
    assert [i["label"] for i in labels] == ["non_contact"]


def test_the_csv_is_recognised_by_its_header_not_its_name(tmp_path):
    renamed = tmp_path / "recording.bag"
    renamed.write_bytes(sample("link5_c2_5.csv").read_bytes())
    reader = open_log(renamed)
    assert isinstance(reader, LabelledCsvReader)
    with pytest.raises(ReaderNotOpenError, match="reader is not open"):
        reader.topics()
    with reader:
        (topic,) = reader.topics()
        assert topic.count == 311
