"""Every log format round-trips: ingested windows equal an independent decode of the same log."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from dataset.schema import CHANNELS, WindowSpec
from tests.conftest import LOG_VARIANTS, write_variant

from .oracle import expected_windows, read_samples


@pytest.mark.parametrize("variant", sorted(LOG_VARIANTS))
def test_windows_match_independent_decode(variant, tmp_path: Path, short_run, cli) -> None:
    path = write_variant(short_run, tmp_path, variant)
    (run,) = cli.json("ingest", str(path))
    out = tmp_path / "windows.parquet"
    cli.json("windows", run["run_id"], "--out", str(out))
    table = pq.read_table(out)

    starts, features = expected_windows(*read_samples(path), WindowSpec())
    assert table.column("t_start_ns").to_numpy().tolist() == starts.tolist()
    got = np.stack(table.column("features").to_numpy(zero_copy_only=False))
    np.testing.assert_allclose(got, features, rtol=1e-6, atol=1e-6)
    assert run["windows"] == len(starts)
    assert run["quality"]["bulk_decoded_fraction"] == 1.0


def test_export_carries_schema_metadata(log_file: Path, tmp_path: Path, cli) -> None:
    (run,) = cli.json("ingest", str(log_file))
    out = tmp_path / "w.parquet"
    cli.json("windows", run["run_id"], "--out", str(out))
    schema = pq.read_schema(out)
    assert schema.field("features").type.list_size == 28 * 28
    assert json.loads(schema.metadata[b"contactlab.channels"]) == list(CHANNELS)
    assert json.loads(schema.metadata[b"contactlab.window"]) == {
        "rate_hz": 200,
        "samples": 28,
        "stride": 14,
    }
    spacing = (
        pq.read_table(out).column("t_end_ns").to_numpy()
        - pq.read_table(out).column("t_start_ns").to_numpy()
    )
    assert set(spacing.tolist()) == {28 * 5_000_000}


def test_custom_stride_gives_matching_windows(log_file: Path, tmp_path: Path, cli) -> None:
    (run,) = cli.json("ingest", str(log_file), "--stride", "5")
    out = tmp_path / "w.parquet"
    cli.json("windows", run["run_id"], "--out", str(out))
    starts, _ = expected_windows(*read_samples(log_file), WindowSpec(stride=5))
    assert pq.read_table(out).column("t_start_ns").to_numpy().tolist() == starts.tolist()
