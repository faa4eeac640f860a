"""Randomised robots: each log its own arm, within the stated ranges, reproduced by its seed."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ingest.simulate import (
    PROFILES,
    RANGES,
    RobotProfile,
    panda,
    plan_run,
    random_profile,
    random_task,
)
from ingest.simulate.simulation import PAYLOAD_AT

SEEDS = range(150)


def files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def campaign(cli, out: Path, seed: int) -> dict:
    cli.json(
        "simulate-campaign", str(out), "--robot", "random", "--runs", "3",
        "--duration", "5", "--seed", str(seed), "--formats", "rosbag1,mcap",
    )  # fmt: skip
    return json.loads((out / "manifest.json").read_text())


def test_a_seed_reproduces_a_random_campaign_byte_for_byte(tmp_path: Path, cli):
    first = campaign(cli, tmp_path / "a", 5)
    campaign(cli, tmp_path / "b", 5)
    other = campaign(cli, tmp_path / "c", 6)
    assert files(tmp_path / "a") == files(tmp_path / "b")  # logs, truth files and manifest
    profiles = [log["profile"] for log in first["logs"]]
    assert len({json.dumps(p) for p in profiles}) == 3  # every log its own arm
    for log, again in zip(first["logs"], other["logs"], strict=True):
        assert log["profile"] != again["profile"]
        assert (tmp_path / "a" / log["path"]).read_bytes() != (
            tmp_path / "c" / again["path"]
        ).read_bytes()
    # The manifest states the arm in full: simulating its seed again gives that arm.
    for log in first["logs"]:
        drawn = plan_run(5.0, seed=log["seed"], robot="random", task=log["task"]).profile
        stated = {k: tuple(v) if isinstance(v, list) else v for k, v in log["profile"].items()}
        assert drawn == RobotProfile(**stated)
        assert log["robot"] == "random" and log["task"] == random_task(log["seed"])


def test_a_fixed_robots_campaign_records_no_drawn_arm(tmp_path: Path, cli):
    manifest = campaign_of(cli, tmp_path / "s", "source")
    assert all("profile" not in log and "task" not in log for log in manifest["logs"])


def campaign_of(cli, out: Path, robot: str) -> dict:
    cli.json("simulate-campaign", str(out), "--robot", robot, "--runs", "1", "--duration", "5")
    return json.loads((out / "manifest.json").read_text())


def test_every_property_is_drawn_within_its_range_and_spans_it():
    drawn = [random_profile(seed) for seed in SEEDS]
    source = PROFILES["source"]

    def spans(values, low, high, margin):
        values = np.asarray(values)
        assert values.min() >= low and values.max() <= high, (values.min(), values.max())
        assert values.min() < low + margin * (high - low) and values.max() > high - margin * (
            high - low
        )

    spans([p.payload_kg for p in drawn], *RANGES.payload_kg, 0.1)
    spans([p.mass_error for p in drawn], *RANGES.mass_error, 0.1)
    spans([p.friction_error for p in drawn], *RANGES.friction_error, 0.1)
    spans([p.ext_noise_hz for p in drawn], *RANGES.ext_noise_hz, 0.1)
    spans([p.tau_noise for p in drawn], *RANGES.tau_noise, 0.1)
    coulomb = np.array([p.coulomb for p in drawn]) / np.array(source.coulomb)
    spans(coulomb, *RANGES.coulomb_factor, 0.1)
    stiffness = np.array([p.stiffness for p in drawn]) / np.array(source.stiffness)
    low, high = RANGES.stiffness_factor
    spread = RANGES.per_joint_spread
    spans(stiffness, low * (1 - spread), high * (1 + spread), 0.15)
    offsets = np.array([p.tau_J_offset for p in drawn])
    assert np.abs(offsets[:, :4]).max() <= RANGES.tau_J_offset[0]
    assert np.abs(offsets[:, 4:]).max() <= RANGES.tau_J_offset[1]
    assert offsets.std(axis=0).min() > 0  # every joint's offset varies
    # Damping scales with the square root of stiffness: the damping ratio stays put.
    ratio = np.array([p.damping for p in drawn]) / np.sqrt(np.array([p.stiffness for p in drawn]))
    reference = np.array(source.damping) / np.sqrt(source.stiffness)
    assert np.all(np.abs(ratio / reference - 1) < 0.25)
    tasks = [random_task(seed) for seed in SEEDS]
    assert 0.15 < tasks.count("hold") / len(tasks) < 0.45


def test_home_poses_span_the_gravity_loads_of_a_working_arm():
    """Joint 2's gravity load at the drawn home poses: the fixed profiles hold one pose
    (about -3 Nm at the ready pose); an arm reaching over a table sees tens of Nm."""
    drawn = [random_profile(seed) for seed in SEEDS]
    homes = np.array([p.home for p in drawn])
    cols = panda.frame_columns(homes)
    load = np.array(
        [
            panda.gravity_torque(
                cols[..., i : i + 1], payload_kg=p.payload_kg, payload_at=PAYLOAD_AT
            )
            for i, p in enumerate(drawn)
        ]
    )[:, 0, 1]
    assert load.min() < -40 and np.percentile(load, 90) > -15
    assert np.all(homes >= panda.Q_MIN) and np.all(homes <= panda.Q_MAX)
    flange = cols[3, 7].T  # (n, 3)
    assert flange[:, 2].min() >= RANGES.flange_height_m[0]
    assert np.ptp(homes[:, 0]) > 2.0  # across the workspace, not one spot


@pytest.mark.parametrize("seed", [s for s in range(40) if random_task(s) == "hold"][:2])
def test_a_held_run_keeps_its_pose_still(seed):
    run = plan_run(6.0, seed=seed, robot="random", task="hold").collect()
    home = np.array(random_profile(seed).home)
    assert np.array_equal(run.q_d, np.broadcast_to(home, run.q_d.shape))
    assert not run.dq_d.any()
    assert run.events and all(ev.kind == "intentional" for ev in run.events)


def test_the_same_seed_on_a_random_robot_is_another_run_than_on_the_source():
    source = plan_run(10.0, seed=3, robot="source")
    drawn = plan_run(10.0, seed=3, robot="random")
    assert drawn.profile != source.profile
    assert [e.start_s for e in drawn.events] != [e.start_s for e in source.events]
    assert PROFILES["source"].home == tuple(panda.Q_READY)  # the fixed arms are as they were
