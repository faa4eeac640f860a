"""The arm's desired motion: minimum-jerk joint segments between pick and place poses.

Peak joint speeds stay under the paper's 0.7 rad/s; ``task="hold"`` holds the profile's home
pose (the ready pose, but for a randomised robot's).
"""

from __future__ import annotations

import numpy as np

from . import panda
from .profiles import RobotProfile

__all__ = ["MAX_JOINT_SPEED", "Segment", "plan_segments", "trajectory"]

MAX_JOINT_SPEED = 0.58  # rad/s: with the reflex on top, still under the paper's 0.7 rad/s

Segment = tuple[float, float, np.ndarray, np.ndarray]  # (t0, T, from, to)


def _min_jerk(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    ds = 30 * tau**2 - 60 * tau**3 + 30 * tau**4
    dds = 60 * tau - 180 * tau**2 + 120 * tau**3
    return s, ds, dds


def plan_segments(
    duration_s: float, profile: RobotProfile, rng: np.random.Generator, task: str
) -> list[Segment]:
    """Minimum-jerk segments of a repeated pick-and-place cycle (one still one for "hold")."""
    ready = np.array(profile.home)
    if task == "hold":
        return [(0.0, 1.0, ready, ready)]
    pick, place = ready + np.array(profile.pick), ready + np.array(profile.place)
    lift = np.array([0.0, -0.15, 0.0, -0.2, 0.0, 0.25, 0.0])
    segments: list[Segment] = []
    here, clock = ready, 0.0
    while clock <= duration_s:
        jitter = rng.normal(0.0, 0.04, (4, 7))
        cycle = [
            pick + lift + jitter[0],
            pick + jitter[1],
            pick + lift + jitter[2],
            place + lift + jitter[3],
            place,
            place + lift,
            ready,
        ]
        for goal in cycle:
            goal = np.clip(goal, panda.Q_MIN + 0.1, panda.Q_MAX - 0.1)
            # Minimum-jerk peak speed is 1.875 Δq / T.
            T = max(1.875 * float(np.max(np.abs(goal - here))) / MAX_JOINT_SPEED, 0.4)
            segments.append((clock, T, here, goal))
            clock += T + rng.uniform(*profile.dwell_s)
            here = goal
    return segments


def trajectory(segments: list[Segment], t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """q_d, dq_d, ddq_d at times ``t`` (seconds)."""
    q_d = np.empty((len(t), 7))
    dq_d = np.zeros((len(t), 7))
    ddq_d = np.zeros((len(t), 7))
    starts = np.array([s[0] for s in segments])
    seg = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(segments) - 1)
    for k in np.unique(seg):
        t0, T, a, b = segments[k]
        rows = seg == k
        tau = np.clip((t[rows] - t0) / T, 0.0, 1.0)
        s, ds, dds = _min_jerk(tau)
        moving = ((t[rows] - t0) < T)[:, None]
        q_d[rows] = a + s[:, None] * (b - a)
        dq_d[rows] = np.where(moving, ds[:, None] * (b - a) / T, 0.0)
        ddq_d[rows] = np.where(moving, dds[:, None] * (b - a) / T**2, 0.0)
    return q_d, dq_d, ddq_d
