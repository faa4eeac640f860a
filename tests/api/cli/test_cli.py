"""Every command's ``--json`` shape (INTERFACE.md) and its exit 2 with a one-line reason."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ingest.simulate import simulate_run, write_log
from tests.conftest import Cli

# What INTERFACE.md promises each command prints with --json (at least these keys).
SHAPES = {
    "simulate": {"path", "truth", "messages", "events"},
    "ingest": {"run_id", "source", "topic", "msgtype", "samples", "windows", "t_start_ns"},
    "runs": {"run_id", "source", "topic", "samples", "windows", "t_start_ns", "t_end_ns"},
    "windows": {"run_id", "path", "windows"},
    "label import": {"run_id", "added"},
    "dataset build": {"name", "version", "windows", "counts", "splits", "excluded_ambiguous"},
    "train": {"model", "version", "metrics", "dataset", "dataset_version"},
    "evaluate": {"model", "version", "dataset", "dataset_version", "metrics"},
    "token create": {"token", "role"},
}
METRICS = {"accuracy", "contact_accuracy", "classes", "confusion_matrix"}


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> tuple[Cli, list[str], Path]:
    """Three short labelled runs and dataset ``d`` v1, made through the command line only."""
    root = tmp_path_factory.mktemp("cli")
    cli = Cli(root / "data")
    run_ids = []
    for seed in (1, 2, 3):
        sim = simulate_run(10.0, seed=seed)
        log = root / f"run{seed}.bag"
        write_log(sim, log, "rosbag1")
        truth = root / f"run{seed}.truth.json"
        truth.write_text(json.dumps(sim.truth))
        (row,) = cli.json("ingest", str(log))
        assert SHAPES["ingest"] <= row.keys()
        (added,) = cli.json("label", "import", row["run_id"], str(truth))
        assert SHAPES["label import"] <= added.keys() and added["added"] == len(sim.truth)
        run_ids.append(row["run_id"])
    (manifest,) = cli.json("dataset", "build", "d")
    assert SHAPES["dataset build"] <= manifest.keys()
    assert manifest["windows"] == sum(manifest["counts"].values()) > 0
    return cli, run_ids, root


def refused(cli: Cli, *args: str) -> str:
    """Run a command that must fail as bad input: exit 2, nothing on stdout, one stderr line."""
    result = cli(*args)
    assert result.exit_code == 2, (result.exit_code, result.stderr)
    assert result.stdout == ""
    (line,) = result.stderr.strip().splitlines()
    assert line.startswith("contactlab: error: ")
    return line.removeprefix("contactlab: error: ")


def test_simulate_runs_and_windows_print_their_shapes(built, tmp_path: Path) -> None:
    cli, run_ids, _ = built
    (sim,) = cli.json("simulate", str(tmp_path / "s.mcap"), "--format", "mcap", "--duration", "2")
    assert SHAPES["simulate"] <= sim.keys() and Path(sim["truth"]).is_file()
    rows = cli.json("runs")
    assert sorted(r["run_id"] for r in rows) == sorted(run_ids)
    assert all(SHAPES["runs"] <= r.keys() for r in rows)
    (export,) = cli.json("windows", run_ids[0], "--out", str(tmp_path / "w.parquet"))
    assert SHAPES["windows"] <= export.keys() and export["windows"] > 0


def test_train_evaluate_and_sweep_print_their_shapes(built) -> None:
    cli, _, _ = built
    (trained,) = cli.json("train", "--dataset", "d@1", "--epochs", "1", "--batch-size", "32")
    assert SHAPES["train"] <= trained.keys() and trained["metrics"].keys() >= METRICS
    assert trained["recipe"]["batch_size"] == 32  # part of the recipe
    (epoch,) = trained["epoch_seconds"]  # one network epoch, timed (the throughput benchmark)
    assert 0 < epoch < trained["train_seconds"]
    assert (trained["dataset"], trained["dataset_version"]) == ("d", 1)
    ref = f"{trained['model']}@{trained['version']}"
    (scored,) = cli.json("evaluate", "--model", ref, "--dataset", "d", "--split", "all")
    assert SHAPES["evaluate"] <= scored.keys() and scored["metrics"].keys() >= METRICS
    assert scored["version"] == trained["version"]
    *models, summary = cli.json(
        "sweep", "--dataset", "d", "--arch", "facenet", "--loss", "ce", "--seeds", "1",
        "--epochs", "1",
    )  # fmt: skip
    assert [m["recipe"]["arch"] for m in models] == ["facenet"]
    assert [(r["arch"], r["loss"], r["seeds"]) for r in summary["table"]] == [("facenet", "ce", 1)]


def test_token_create_prints_its_shape(built) -> None:
    cli, _, _ = built
    (created,) = cli.json("token", "create", "--role", "viewer", "--name", "ci")
    assert SHAPES["token create"] <= created.keys() and created["role"] == "viewer"


@pytest.mark.parametrize(
    ("args", "reason"),
    [
        (("label", "import", "0123456789abcdef", "{truth}"), r"no run 0123456789abcdef"),
        (("label", "import", "{run}", "{not_json}"), r"not_json\.json: not a JSON file"),
        (("label", "import", "{run}", "{not_list}"), r"expected a JSON list of intervals"),
        (("dataset", "build", "Bad Name"), r"bad dataset name 'Bad Name'"),
        (("dataset", "build", "e", "--runs", "nope"), r"no windows for run\(s\) nope"),
        (("dataset", "build", "e", "--policy", "vote"), r"'vote' is not one of"),
        (("train", "--dataset", "missing"), r"no dataset missing$"),
        (("train", "--dataset", "dd"), r"no dataset dd; did you mean 'd'\?"),
        (("label", "import", "{typo}", "{truth}"), r"no run \w+; did you mean '{run}'\?"),
        (("train", "--dataset", "d@x"), r"bad dataset version in 'd@x'"),
        (("train", "--dataset", "d", "--arch", "resnet"), r"'resnet' is not one of"),
        (("evaluate", "--model", "contact-3class@99", "--dataset", "d"), r"no model"),
        (("sweep", "--dataset", "d", "--loss", "hinge"), r"unknown hinge; choose from"),
        (("token", "create", "--role", "root"), r"'root' is not one of"),
        (("token", "revoke", "feedfacefeedface"), r"no token with id 'feedfacefeedface'"),
        (("jobs", "cancel", "nope"), r"no job nope"),
        (("windows", "0123456789abcdef", "--out", "{out}"), r"no run 0123456789abcdef"),
    ],
)
def test_bad_input_exits_2_with_the_reason(built, tmp_path: Path, args, reason) -> None:
    import re

    cli, run_ids, root = built
    (root / "not_json.json").write_text("{nope")
    (root / "not_list.json").write_text('{"start_ns": 1}')
    fill = {
        "{truth}": str(root / "run1.truth.json"),
        "{not_json}": str(root / "not_json.json"),
        "{not_list}": str(root / "not_list.json"),
        "{run}": run_ids[0],
        "{typo}": run_ids[0][:-1] + ("0" if run_ids[0][-1] != "0" else "1"),
        "{out}": str(tmp_path / "w.parquet"),
    }
    reason = reason.replace("{run}", run_ids[0])
    before = [r["windows"] for r in cli.json("runs")]
    message = refused(cli, *(fill.get(a, a) for a in args))
    assert re.search(reason, message), message
    assert [r["windows"] for r in cli.json("runs")] == before  # nothing stored
    assert not (tmp_path / "w.parquet").exists()


def test_dataset_list_and_export_as_parquet_and_hugging_face(built, tmp_path: Path) -> None:
    import datasets
    import pyarrow.parquet as pq

    cli, _, _ = built
    (listed,) = cli.json("dataset", "list")
    assert (listed["name"], listed["versions"]) == ("d", [1])
    assert listed["windows"] == sum(listed["counts"].values())
    (flat,) = cli.json(
        "dataset", "export", "d@1", "--format", "parquet", "--out", str(tmp_path / "p")
    )
    table = pq.read_table(flat["files"][0])
    assert table.num_rows == listed["windows"] and str(table.schema.field("features").type) == (
        "fixed_size_list<element: float>[784]"
    )
    (hf,) = cli.json("dataset", "export", "d", "--format", "hf", "--out", str(tmp_path / "hf"))
    assert hf["version"] == 1
    loaded = datasets.load_from_disk(str(tmp_path / "hf"))
    assert sum(split.num_rows for split in loaded.values()) == listed["windows"]
    assert refused(cli, "dataset", "export", "d@1", "--format", "hf", "--out", str(tmp_path / "p"))
    assert refused(cli, "dataset", "export", "d@7", "--format", "hf", "--out", str(tmp_path / "x"))
    assert not (tmp_path / "x").exists()


def test_models_list_and_a_mistyped_model_name(built) -> None:
    cli, _, _ = built
    (trained,) = cli.json(
        "train", "--dataset", "d", "--arch", "facenet", "--loss", "ce", "--epochs", "1"
    )
    rows = cli.json("models", "list")
    mine = [r for r in rows if r["version"] == trained["version"]]
    assert [(r["model"], r["dataset"], r["dataset_version"]) for r in mine] == [
        (trained["model"], "d", 1)
    ]
    assert mine[0]["accuracy"] == trained["metrics"]["accuracy"]
    assert sum(r["champion"] for r in rows if r["model"] == trained["model"]) == 1
    typo = trained["model"][:-1]
    reason = refused(cli, "evaluate", "--model", f"{typo}@champion", "--dataset", "d")
    assert reason == f"no model {typo}@champion; did you mean '{trained['model']}'?"


@pytest.mark.parametrize(
    ("args", "kind"),
    [
        (("train", "--dataset", "missing"), "UnknownDatasetError"),
        (("train", "--dataset", "d", "--arch", "resnet"), "BadParameter"),
        (("dataset", "export", "d@1", "--out", "x"), "MissingParameter"),
        (("dataset", "build", "Bad Name"), "DatasetError"),
    ],
)
def test_with_json_an_error_is_one_json_object_on_stderr(built, args, kind) -> None:
    cli, _, _ = built
    result = cli(*args, "--json")
    assert result.exit_code == 2 and result.stdout == ""
    (line,) = result.stderr.strip().splitlines()
    error = json.loads(line)
    assert error["kind"] == kind and error["error"] and "\n" not in error["error"]
    plain = cli(*args)
    assert plain.exit_code == 2 and not plain.stderr.lstrip().startswith("{")
