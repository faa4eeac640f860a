"""contactlab ingest: idempotent, atomic, and every bad input refused with exit 2."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Bag1Writer
from rosbags.typesys import Stores, get_typestore

from ingest.shapes import bundled_typestore
from ingest.simulate import simulate_run, write_log
from ingest.simulate.messages import FRANKA_STATE


def state(cli, data_dir: Path) -> tuple:
    """What must not change: table version, the run list, the table's data files."""
    from deltalake import DeltaTable

    table = data_dir / "tables" / "windows"
    version = DeltaTable(str(table)).version() if (table / "_delta_log").exists() else None
    files = sorted(p.name for p in table.rglob("*.parquet")) if table.exists() else []
    runs = [r["run_id"] for r in cli.json("runs")]
    return version, runs, files


def test_second_ingest_of_the_same_log_changes_nothing(log_file, cli, data_dir):
    (first,) = cli.json("ingest", str(log_file))
    before = state(cli, data_dir)
    (second,) = cli.json("ingest", str(log_file))
    assert second["run_id"] == first["run_id"]
    assert (first["created"], second["created"]) == (True, False)
    assert state(cli, data_dir) == before


def test_runs_lists_what_was_ingested(log_file, cli):
    (ingested,) = cli.json("ingest", str(log_file), "--robot", "panda-a")
    (listed,) = cli.json("runs")
    for key in ("run_id", "source", "topic", "samples", "windows", "t_start_ns", "t_end_ns"):
        assert listed[key] == ingested[key]
    assert listed["robot"] == "panda-a"
    assert listed["quality"]["segments"] == 1
    assert 990 < listed["quality"]["source_rate_hz"] < 1010


def bag_with(tmp_path: Path, name: str, topic: str, msgtype: str, messages: list[bytes]) -> Path:
    path = tmp_path / name
    store = get_typestore(Stores.ROS1_NOETIC) if "std_msgs" in msgtype else bundled_typestore(1)
    with Bag1Writer(path) as writer:
        conn = writer.add_connection(topic, msgtype, typestore=store)
        for i, raw in enumerate(messages):
            writer.write(conn, 1_000_000_000 + i * 1_000_000, raw)
    return path


def make_bad_inputs(tmp_path: Path, log_file: Path) -> dict[str, tuple[Path, str]]:
    bad: dict[str, tuple[Path, str]] = {}
    truncated = tmp_path / "truncated.bag"
    truncated.write_bytes(log_file.read_bytes()[: log_file.stat().st_size // 2])
    bad["truncated bag"] = (truncated, "not a readable ROS1 bag")
    garbage = tmp_path / "garbage.bag"
    garbage.write_bytes(np.random.default_rng(0).bytes(4096))
    bad["garbage"] = (garbage, "not a ROS1 bag, rosbag2 folder or MCAP file")
    empty_file = tmp_path / "empty.mcap"
    empty_file.write_bytes(b"")
    bad["empty file"] = (empty_file, "file is empty")
    store = get_typestore(Stores.ROS1_NOETIC)
    chatter = bytes(
        store.serialize_ros1(store.types["std_msgs/msg/String"](data="hi"), "std_msgs/msg/String")
    )
    bad["no panda topic"] = (
        bag_with(tmp_path, "chatter.bag", "/chatter", "std_msgs/msg/String", [chatter]),
        "no Panda state topic",
    )
    bad["empty log"] = (
        bag_with(tmp_path, "nostate.bag", FRANKA_STATE.topic, FRANKA_STATE.msgtype, []),
        "is empty",
    )
    run = simulate_run(2.0, seed=9)
    tau = run.tau_J.copy()
    tau[700, 2] = np.inf
    write_log(dataclasses.replace(run, tau_J=tau), tmp_path / "inf.bag", "rosbag1")
    bad["infinite value"] = (tmp_path / "inf.bag", "non-finite value")
    stamps = run.stamp_ns.copy()
    stamps[1000:] -= 2_000_000_000  # the clock resets by two seconds
    write_log(dataclasses.replace(run, stamp_ns=stamps), tmp_path / "back.bag", "rosbag1")
    bad["clock backwards"] = (tmp_path / "back.bag", "clock jumps backwards")
    folder = tmp_path / "not-a-bag"
    folder.mkdir()
    (folder / "notes.txt").write_text("hello")
    bad["folder not rosbag2"] = (folder, "folder is not a rosbag2")
    mcap = tmp_path / "whole.mcap"
    write_log(run, mcap, "mcap")
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(mcap.read_bytes()[: mcap.stat().st_size - 300])
    bad["truncated mcap"] = (cut, "not a readable MCAP file")
    write_log(simulate_run(0.1, seed=1), tmp_path / "short.bag", "rosbag1")
    bad["too short"] = (tmp_path / "short.bag", "too short")
    return bad


def test_each_bad_input_exits_2_with_a_reason_and_changes_nothing(
    tmp_path, log_file, cli, data_dir
):
    cli.json("ingest", str(log_file))
    before = state(cli, data_dir)
    for case, (path, reason) in make_bad_inputs(tmp_path, log_file).items():
        result = cli("ingest", str(path), "--json")
        assert result.exit_code == 2, (case, result.stderr)
        assert reason in result.stderr, (case, result.stderr)
        assert len(result.stderr.strip().splitlines()) == 1, case
        assert result.stdout == "", case
        assert state(cli, data_dir) == before, case


def test_unknown_topic_and_unknown_run_exit_2(log_file, tmp_path, cli):
    result = cli("ingest", str(log_file), "--topic", "/nope")
    assert result.exit_code == 2 and "no topic /nope" in result.stderr
    result = cli("windows", "0123456789abcdef", "--out", str(tmp_path / "x.parquet"))
    assert result.exit_code == 2 and "no run 0123456789abcdef" in result.stderr
    assert not (tmp_path / "x.parquet").exists()


def test_failure_mid_ingest_leaves_the_table_at_its_previous_version(
    tmp_path, log_file, cli, data_dir, monkeypatch
):
    cli.json("ingest", str(log_file))
    before = state(cli, data_dir)
    other = tmp_path / "other.bag"
    write_log(simulate_run(30.0, seed=11), other, "rosbag1")

    from ingest import resample

    real_push, calls = resample.Windower.push, []

    def failing_push(self, t, x):
        calls.append(1)
        if len(calls) == 2:  # after the first batch of windows was already handed to Delta
            raise RuntimeError("injected failure")
        return real_push(self, t, x)

    monkeypatch.setattr(resample.Windower, "push", failing_push)
    result = cli("ingest", str(other))
    assert result.exit_code == 1 and "injected failure" in result.stderr
    assert state(cli, data_dir) == before

    monkeypatch.setattr(resample.Windower, "push", real_push)
    (run,) = cli.json("ingest", str(other))
    assert run["created"] and run["windows"] > 0


def test_failed_run_record_removes_the_committed_windows(
    tmp_path, log_file, cli, workspace, monkeypatch
):
    from api.services import ingest as service

    def broken_add_run(session, run):
        raise RuntimeError("database went away")

    monkeypatch.setattr(service, "add_run", broken_add_run)
    with pytest.raises(RuntimeError, match="database went away"):
        service.ingest_path(workspace, log_file)
    from ingest import log_digest, run_id_for

    run_id = run_id_for(log_digest(log_file), "/franka_state_controller/franka_states")
    assert workspace.windows.version() is not None  # the windows were committed, then removed
    assert workspace.windows.run_window_count(run_id) == 0
