"""The authors' CSV recordings as input: ``contactlab ingest FILE.csv`` and ``POST /runs``.

A recording becomes a run with its label column imported as labels; every bad file is refused
(exit 2, HTTP 422) with its reason, and nothing is stored.
"""

from __future__ import annotations

from base64 import b64encode
from pathlib import Path

import httpx
import numpy as np
import pytest

from tests.api.cli.test_ingest_cli import state
from tests.api.http.test_service import upload
from tests.conftest import REAL_FILES, real_sample

LINK5 = "link5_c2_5.csv"


def rewrite(path: Path, out: Path, line: int, column: str, value: str) -> Path:
    """``path`` with one cell (file line ``line``, 1 = header) replaced by ``value``."""
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    cells = lines[line - 1].split(",")
    cells[header.index(column)] = value
    lines[line - 1] = ",".join(cells)
    out.write_text("\n".join(lines) + "\n")
    return out


def bad_csvs(tmp_path: Path) -> dict[str, tuple[Path, list[str], str]]:
    """case → (file, extra ingest arguments, the reason the refusal must give)."""
    source = real_sample(LINK5)
    link5 = ["--contact-label", REAL_FILES[LINK5]]
    other = tmp_path / "other.csv"
    other.write_text("time,force\n0.0,1.5\n0.005,1.6\n")
    unlabelled = tmp_path / "no-label.csv"
    lines = source.read_text().splitlines()
    unlabelled.write_text("\n".join(line.rsplit(",", 1)[0] for line in lines) + "\n")
    times = tmp_path / "back.csv"
    rows = [line.split(",") for line in lines]
    for cells in rows[200:]:  # the clock resets by a second from row 200 on
        cells[1] = repr(float(cells[1]) - 1.0)
    times.write_text("\n".join(",".join(c) for c in rows) + "\n")
    return {
        "another layout": (other, link5, "a CSV of another layout"),
        "no label column": (unlabelled, link5, "1 missing: label"),
        "not a number": (
            rewrite(source, tmp_path / "nan.csv", 5, "tau_J3", "abc"),
            link5,
            "line 5, column tau_J3: 'abc' is not a number",
        ),
        "empty cell": (
            rewrite(source, tmp_path / "empty.csv", 9, "q_d2", ""),
            link5,
            "line 9, column q_d2: '' is not a number",
        ),
        "label 2": (
            rewrite(source, tmp_path / "label2.csv", 7, "label", "2"),
            link5,
            "line 7: label '2' is neither 0 (no contact) nor 1 (contact)",
        ),
        "1s without --contact-label": (source, [], "rows are labelled 1 (contact)"),
        "NaN torque": (
            rewrite(source, tmp_path / "nan-tau.csv", 40, "tau_J2", "nan"),
            link5,
            "non-finite value (nan) in tau_J joint 3",
        ),
        "clock backwards": (times, link5, "clock jumps backwards by 99"),
    }


def test_each_bad_csv_exits_2_with_its_reason_and_stores_nothing(tmp_path, log_file, cli, data_dir):
    cli.json("ingest", str(log_file))
    before = state(cli, data_dir)
    for case, (path, extra, reason) in bad_csvs(tmp_path).items():
        result = cli("ingest", str(path), *extra, "--json")
        assert result.exit_code == 2, (case, result.stderr)
        assert reason in result.stderr, (case, result.stderr)
        assert len(result.stderr.strip().splitlines()) == 1, case
        assert result.stdout == "", case
        assert state(cli, data_dir) == before, case
        assert cli.json("label", "export", cli.json("runs")[0]["run_id"])[0]["labels"] == []


def test_an_unknown_contact_label_is_a_usage_error(cli):
    result = cli("ingest", str(real_sample(LINK5)), "--contact-label", "non_contact")
    assert result.exit_code == 2 and "'non_contact' is not one of" in result.stderr


def test_both_recordings_ingest_with_their_labels_and_make_a_dataset(cli):
    runs = {}
    for name, label in REAL_FILES.items():
        (row,) = cli.json("ingest", str(real_sample(name)), "--contact-label", label)
        assert (row["format"], row["topic"], row["created"]) == ("csv", "csv", True)
        assert row["quality"]["duplicates"] == (1 if name == LINK5 else 0)  # its repeated stamp
        assert 195 < row["quality"]["source_rate_hz"] < 205
        runs[name] = row
    rows = np.genfromtxt(real_sample(LINK5), delimiter=",", names=True)
    (exported,) = cli.json("label", "export", runs[LINK5]["run_id"])
    labels = exported["labels"]
    assert (
        runs[LINK5]["labels_added"] == len(labels) == 1 + np.count_nonzero(np.diff(rows["label"]))
    )
    assert labels[0]["start_ns"] == round(rows["time"][0] * 1e9)
    assert {i["label"] for i in labels} == {"non_contact", "incidental_link5"}
    (again,) = cli.json("ingest", str(real_sample(LINK5)), "--contact-label", REAL_FILES[LINK5])
    assert (again["created"], again["labels_added"]) == (False, 0)
    (manifest,) = cli.json("dataset", "build", "real-sample")
    windows = sum(r["windows"] for r in runs.values())
    assert manifest["windows"] + manifest["excluded_ambiguous"] == windows
    assert manifest["counts"]["non_contact"] > 0
    assert manifest["counts"]["incidental_link5"] > 0 and manifest["counts"]["incidental_link6"] > 0


def test_post_runs_takes_a_csv_with_its_contact_label(api, data_dir):
    path = real_sample(LINK5)
    refused = upload(api, path)
    assert refused.status_code == 422 and "--contact-label" in refused.json()["detail"]
    unknown = upload(api, path, contact_label="elbow")
    assert unknown.status_code == 422 and "'elbow' is not one of" in unknown.json()["detail"]
    assert not [p for p in (data_dir / "logs").iterdir() if not p.name.startswith(".")]
    response = upload(api, path, contact_label=REAL_FILES[LINK5])
    assert response.status_code == 202, response.text
    job = api.wait(response.json()["job_id"])
    assert job["state"] == "succeeded", job
    (run_id,) = job["result"]["run_ids"]
    run = api("GET", f"/runs/{run_id}", role="viewer").json()
    assert run["format"] == "csv" and run["labelled_fraction"] == 1.0
    labels = api("GET", f"/runs/{run_id}/labels", params={"format": "json"}, role="viewer")
    rows = np.genfromtxt(path, delimiter=",", names=True)
    contact = [i for i in labels.json() if i["label"] == REAL_FILES[LINK5]]
    stretches = np.count_nonzero(np.diff(np.concatenate([[0], rows["label"]])) == 1)
    assert len(contact) == stretches
    (stored,) = [p for p in (data_dir / "logs").iterdir() if not p.name.startswith(".")]
    assert stored.suffix == ".csv" and stored.read_bytes() == path.read_bytes()


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_a_contact_label_outside_the_vocabulary_is_422_whatever_the_log(api, log_file, data_dir):
    """As the CLI's --contact-label choice: refused for a bag too, where it would mean nothing,
    and for a tus upload before its first byte."""
    vocabulary = "intentional_link5, intentional_link6, incidental_link5, incidental_link6"
    for bad in ("elbow", "non_contact"):
        response = upload(api, log_file, contact_label=bad)
        assert response.status_code == 422, response.text
        assert response.json()["detail"] == f"contact_label {bad!r} is not one of {vocabulary}"
        label = b64encode(bad.encode()).decode()
        metadata = f"filename {b64encode(b'a.csv').decode()},contact_label {label}"
        headers = {"Tus-Resumable": "1.0.0", "Upload-Length": "10", "Upload-Metadata": metadata}
        created = api("POST", "/uploads", role="labeler", headers=headers)
        assert created.status_code == 422, created.text
        assert created.json()["detail"] == f"contact_label {bad!r} is not one of {vocabulary}"
    assert list((data_dir / "logs").iterdir()) == []  # no log, staging or tus folder
    assert api("GET", "/jobs", role="viewer").json() == []
    assert upload(api, log_file, contact_label="intentional_link6").status_code == 202


@pytest.mark.parametrize("case", ["another layout", "not a number", "label 2"])
def test_post_runs_refuses_a_bad_csv_with_its_reason(case, api, tmp_path, data_dir):
    path, extra, reason = bad_csvs(tmp_path)[case]
    response = upload(api, path, contact_label=extra[1])
    assert response.status_code == 422 and reason in response.json()["detail"], response.text
    assert not [p for p in (data_dir / "logs").iterdir() if not p.name.startswith(".")]
    assert api("GET", "/runs", role="viewer").json() == []
    assert api("GET", "/jobs", role="viewer").json() == []


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_a_resumable_upload_carries_the_contact_label(live_server):
    from tests.api.uploads.test_resumable_uploads import create, finished, patch

    base, tokens = live_server
    body = real_sample(LINK5).read_bytes()
    url = create(base, tokens, len(body), filename=LINK5, contact_label=REAL_FILES[LINK5])
    assert patch(url, tokens, 0, body).status_code == 204
    job = finished(base, url, tokens)
    assert job["state"] == "succeeded", job
    (run,) = job["result"]["runs"]
    labels = httpx.get(
        f"{base}/api/v1/runs/{run['run_id']}/labels",
        headers={"Authorization": f"Bearer {tokens['viewer']}"},
    ).json()
    assert {i["label"] for i in labels} == {"non_contact", REAL_FILES[LINK5]}
