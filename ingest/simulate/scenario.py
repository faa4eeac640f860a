"""A simulated Panda run with human contacts, calibrated to real recordings: the entry points.

``plan_run`` plans everything that spans the run (the trajectory waypoints in ``motion``, the
contacts and the truth in ``contacts``, dropout bursts) from the seed and the robot's profile
(``profiles``); the ``Simulation`` it returns generates the samples chunk by chunk
(``simulation``), so memory does not grow with the duration. ``simulate_run`` collects a short
run in memory.

The arm follows minimum-jerk joint trajectories between pick and place poses, or holds a pose
(``task="hold"``, the protocol of the public labelled Panda recordings), under a joint
impedance controller with gravity compensation. With ``held=True`` the external-torque
estimate is refreshed at ~100 Hz on average and repeats its previous value in between, as
recorded logs show.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TypedDict, Unpack

import numpy as np

from .contacts import ground_truth, place_contacts, schedule_contacts
from .motion import plan_segments
from .profiles import PROFILES, RANDOM, ROBOTS, robot_key
from .randomised import random_profile
from .simulation import SimulatedRun, Simulation

__all__ = ["TASKS", "RunOptions", "plan_run", "simulate_run"]

TASKS = ("pick_place", "hold")


def plan_run(
    duration_s: float,
    *,
    seed: int = 0,
    robot: str = "source",
    rate_hz: float = 1000.0,
    start_ns: int | None = None,
    pauses: Sequence[tuple[float, float]] = (),
    task: str = "pick_place",
    held: bool = False,
    payload_error_kg: float = 0.0,
    quiet_s: float = 0.0,
) -> Simulation:
    """Plan ``duration_s`` seconds; ``pauses`` are (start, length) s of recording gaps.

    ``robot``: one of ``PROFILES``, or ``"random"`` for an arm drawn from ``seed``.
    ``quiet_s``: the arm first holds its ready pose untouched for that long (the contact-free
    stretch ``contactlab calibrate`` fits a new robot from), then the task begins.
    """
    if robot not in ROBOTS:
        raise ValueError(f"unknown robot profile {robot!r}; choose from {', '.join(ROBOTS)}")
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; choose from {', '.join(TASKS)}")
    if duration_s <= 0 or rate_hz <= 0:
        raise ValueError("duration and rate must be positive")
    if not 0 <= quiet_s < duration_s:
        raise ValueError("the quiet lead-in must be non-negative and shorter than the run")
    profile = random_profile(seed) if robot == RANDOM else PROFILES[robot]
    # The robot is part of the key: the same seed on two robots gives two independent runs.
    key = (seed, robot_key(robot))
    rng = np.random.default_rng([*key, 0])
    segments = plan_segments(duration_s - quiet_s, profile, rng, task)
    events = schedule_contacts(duration_s - quiet_s, rng, task)
    place_contacts(events, segments, rng)
    if quiet_s:  # the whole plan starts later; before it, the ready pose (trajectory holds it)
        segments = [(t0 + quiet_s, T, a, b) for t0, T, a, b in segments]
        for event in events:
            event.start_s += quiet_s
    drops = []
    for burst in rng.uniform(0, duration_s, int(duration_s // 60)):
        drops.append((int(burst * rate_hz), int(burst * rate_hz) + int(rng.integers(2, 10))))
    for pause_start, pause_len in pauses:
        drops.append((int(pause_start * rate_hz), int((pause_start + pause_len) * rate_hz)))
    day = 86_400 * 10**9  # ROS times are uint32 seconds: keep the start well inside them
    t0_ns = start_ns if start_ns is not None else 1_700_000_000_000_000_000 + seed % 10_000 * day
    return Simulation(
        duration_s,
        seed,
        profile,
        rate_hz,
        t0_ns,
        task,
        held,
        payload_error_kg,
        segments,
        events,
        drops,
        ground_truth(events, t0_ns, duration_s),
    )


class RunOptions(TypedDict, total=False):
    """``plan_run``'s keyword options, shared by ``simulate_run``."""

    seed: int
    robot: str
    rate_hz: float
    start_ns: int | None
    pauses: Sequence[tuple[float, float]]
    task: str
    held: bool
    payload_error_kg: float
    quiet_s: float


def simulate_run(duration_s: float, **options: Unpack[RunOptions]) -> SimulatedRun:
    """Simulate ``duration_s`` seconds in memory (for long runs, ``plan_run(...).chunks()``)."""
    return plan_run(duration_s, **options).collect()
