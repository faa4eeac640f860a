"""The simulator: physically plausible signals, honest truth, reproducible bytes."""

from __future__ import annotations

import json
from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest

from dataset.schema import LABELS
from ingest.simulate import panda, simulate_run
from ingest.simulate.scenario import MAX_JOINT_SPEED


@pytest.fixture(scope="module")
def run():
    return simulate_run(40.0, seed=4)


def test_forward_kinematics_of_the_ready_pose():
    # At q = 0 the flange sits 0.088 m forward and 0.333+0.316+0.384-0.107 m up (DH chain).
    flange = panda.forward_kinematics(np.zeros(7))[0, 7, :3, 3]
    np.testing.assert_allclose(flange, [0.088, 0.0, 0.333 + 0.316 + 0.384 - 0.107], atol=1e-9)


def test_jacobian_matches_finite_differences():
    q = panda.Q_READY + 0.1
    point = np.array([0.02, 0.05, -0.1])
    J = panda.point_jacobian(panda.forward_kinematics(q), 5, point)[0]

    def position(q):
        frame = panda.forward_kinematics(q)[0, 4]
        return frame[:3, 3] + frame[:3, :3] @ point

    numeric = np.stack(
        [(position(q + h) - position(q - h)) / 2e-6 for h in np.eye(7) * 1e-6], axis=1
    )
    np.testing.assert_allclose(J, numeric, atol=1e-6)
    assert np.all(J[:, 5:] == 0)  # joints past link 5 do not move a point on it


def test_joint_speeds_stay_under_the_papers_limit(run):
    assert np.abs(run.dq_d).max() < 0.7
    assert np.abs(run.dq_d).max() > 0.5 * MAX_JOINT_SPEED  # and the arm does move


def test_contacts_have_the_documented_durations_and_truth_covers_the_run(run):
    kinds = {e.label.split("_")[0] for e in run.events}
    assert kinds == {"intentional", "incidental"}
    for e in run.events:
        low, high = (0.5, 3.0) if e.label.startswith("intentional") else (0.03, 0.2)
        assert low <= e.duration_s <= high
    truth = run.truth
    assert all(t["label"] in LABELS for t in truth)
    assert all(a["end_ns"] == b["start_ns"] for a, b in pairwise(truth))  # no gaps, no overlaps
    assert all(t["start_ns"] < t["end_ns"] for t in truth)


def test_contact_on_link_5_moves_only_joints_1_to_5(run):
    event = next(e for e in run.events if e.label.endswith("link5"))
    inside = (run.time_s > event.start_s) & (run.time_s < event.start_s + event.duration_s)
    before = (run.time_s > event.start_s - 0.4) & (run.time_s < event.start_s - 0.1)
    response = np.abs(run.tau_ext[inside]).max(axis=0) - np.abs(run.tau_ext[before]).max(axis=0)
    assert response[:5].max() > 1.0  # Nm: the push shows on the joints below the contact
    assert np.all(response[5:] < 0.4)  # and not beyond (noise only)
    e = run.q_d - run.q
    assert np.abs(e[inside, :5]).max() > 5 * np.abs(e[before, :5]).max()  # the controller yields


def test_measured_torque_is_quantised_to_13_bits(run):
    steps = run.tau_J / panda.TORQUE_STEP
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)


def test_source_and_target_robots_differ(tmp_path: Path):
    a, b = simulate_run(5.0, seed=1, robot="source"), simulate_run(5.0, seed=1, robot="target")
    quiet = a.time_s < 0.9  # before the first contact
    assert np.abs(a.tau_ext[quiet].mean(0) - b.tau_ext[quiet].mean(0)).max() > 0.1  # calibration
    assert np.abs(a.q_d - b.q_d).max() > 0.1  # another task


@pytest.mark.parametrize("fmt,suffix", [("rosbag1", ".bag"), ("rosbag2", ""), ("mcap", ".mcap")])
def test_same_seed_same_bytes(fmt, suffix, tmp_path: Path, cli):
    def files(path: Path) -> dict[str, bytes]:
        if path.is_dir():
            return {p.name: p.read_bytes() for p in sorted(path.iterdir())}
        return {path.name: path.read_bytes()}

    outs = []
    for name in ("a", "b"):  # same file name in two folders: rosbag2 records its own file names
        (tmp_path / name).mkdir()
        (result,) = cli.json(
            "simulate",
            str(tmp_path / name / f"log{suffix}"),
            "--format",
            fmt,
            "--duration",
            "3",
            "--seed",
            "7",
        )
        outs.append(result)
        assert result["messages"] > 2900
    first, second = (files(Path(o["path"])) for o in outs)
    assert list(first.values()) == list(second.values())
    truth = json.loads(Path(outs[0]["truth"]).read_text())
    assert truth == json.loads(Path(outs[1]["truth"]).read_text())
