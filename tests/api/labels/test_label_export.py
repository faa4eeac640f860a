"""Label export, CLI and HTTP, in the shape ``label import`` reads: round trips are exact."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import pytest

from tests.conftest import Cli


def ingested(cli: Cli, log: Path) -> str:
    (row,) = cli.json("ingest", str(log))
    return row["run_id"]


def intervals(short_run) -> list[dict]:
    """The simulator's truth, as import takes it, sorted by start (what export gives)."""
    rows = [{k: t[k] for k in ("start_ns", "end_ns", "label")} for t in short_run.truth]
    return sorted(rows, key=lambda r: r["start_ns"])


def test_cli_round_trips_json_and_csv(cli: Cli, log_file: Path, short_run, tmp_path: Path):
    run_id = ingested(cli, log_file)
    truth = intervals(short_run)
    assert len(truth) >= 2
    source = tmp_path / "truth.json"
    source.write_text(json.dumps(list(reversed(truth))))  # any order in
    (added,) = cli.json("label", "import", run_id, str(source))
    assert added["added"] == len(truth)

    exported = cli("label", "export", run_id)
    assert exported.exit_code == 0
    assert json.loads(exported.stdout) == truth
    as_csv = cli("label", "export", run_id, "--format", "csv").stdout
    rows = list(csv.DictReader(io.StringIO(as_csv)))
    assert as_csv.splitlines()[0] == "start_ns,end_ns,label"
    assert [{k: (v if k == "label" else int(v)) for k, v in r.items()} for r in rows] == truth

    # Into another data dir from the CSV file: its exports are byte for byte the same.
    other = Cli(tmp_path / "other")
    other_run = ingested(other, log_file)
    assert other_run == run_id  # run ids come from the log's bytes
    csv_file = tmp_path / "labels.csv"
    (wrote,) = cli.json("label", "export", run_id, "--format", "csv", "--out", str(csv_file))
    assert wrote["labels"] == len(truth) and csv_file.read_text() == as_csv
    (added,) = other.json("label", "import", other_run, str(csv_file))
    assert added["added"] == len(truth)
    assert other("label", "export", other_run, "--format", "csv").stdout == as_csv
    assert other("label", "export", other_run).stdout == exported.stdout
    # Importing the export again adds nothing (each interval exists exactly).
    (again,) = other.json("label", "import", other_run, str(csv_file))
    assert again["added"] == 0

    (as_json,) = cli.json("label", "export", run_id)
    assert as_json == {"run_id": run_id, "labels": truth}


def test_bad_label_files_exit_2_with_a_reason(cli: Cli, log_file: Path, tmp_path: Path):
    run_id = ingested(cli, log_file)
    wrong_header = tmp_path / "bad.csv"
    wrong_header.write_text("start,end,label\n1,2,non_contact\n")
    result = cli("label", "import", run_id, str(wrong_header))
    assert result.exit_code == 2
    assert "bad.csv: a CSV label file has the header start_ns,end_ns,label" in result.stderr
    not_int = tmp_path / "x.csv"
    not_int.write_text("start_ns,end_ns,label\n1.5,2,non_contact\n")
    result = cli("label", "import", run_id, str(not_int))
    assert result.exit_code == 2 and "interval 0: needs integer start_ns" in result.stderr
    assert json.loads(cli("label", "export", run_id).stdout) == []
    unknown = cli("label", "export", "0123456789abcdef")
    assert unknown.exit_code == 2 and "no run 0123456789abcdef" in unknown.stderr


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_http_export_is_the_cli_export(api, cli: Cli, log_file: Path, short_run, tmp_path: Path):
    run_id = ingested(cli, log_file)
    source = tmp_path / "truth.json"
    source.write_text(json.dumps(intervals(short_run)))
    cli.json("label", "import", run_id, str(source))

    plain = api("GET", f"/runs/{run_id}/labels", role="viewer").json()
    assert {"label_id", "annotator", "start_ns"} <= plain[0].keys()  # today's shape, unchanged
    as_json = api("GET", f"/runs/{run_id}/labels", role="viewer", params={"format": "json"})
    assert as_json.status_code == 200 and as_json.headers["content-type"] == "application/json"
    assert as_json.text == cli("label", "export", run_id).stdout
    as_csv = api("GET", f"/runs/{run_id}/labels", role="viewer", params={"format": "csv"})
    assert as_csv.headers["content-type"].startswith("text/csv")
    assert f'filename="{run_id}-labels.csv"' in as_csv.headers["content-disposition"]
    assert as_csv.text == cli("label", "export", run_id, "--format", "csv").stdout

    # The HTTP download, imported over the command line elsewhere: the same labels.
    downloaded = tmp_path / "download.csv"
    downloaded.write_text(as_csv.text)
    other = Cli(tmp_path / "other")
    ingested(other, log_file)
    other.json("label", "import", run_id, str(downloaded))
    assert other("label", "export", run_id).stdout == as_json.text
    bad = api("GET", f"/runs/{run_id}/labels", role="viewer", params={"format": "xml"})
    assert bad.status_code == 422
