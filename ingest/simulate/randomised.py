"""Randomised robots: each run's own Panda, drawn from its seed within what real Pandas show.

A model trained on one simulated arm learns that arm's levels: its payload, its friction, its
sensor offsets, the gravity load of its few poses. Drawing a new arm for every run (domain
randomisation) leaves only what a contact adds. Every range below is a physical or datasheet
bound, or the spread between two arms of one type; none is fitted to a recording (see the
README's *Randomised robots* for each one's reason).

The draw is keyed by the run's seed alone, so ``--robot random --seed S`` is always the same
arm, and the manifest of a campaign records it in full.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import panda
from .profiles import PROFILES, RANDOM, RobotProfile, robot_key

__all__ = ["RANGES", "RandomRanges", "random_profile", "random_task"]

PROFILE_STREAM = 3  # the run's own streams are 0-2 (plan, start state, chunks)
DIGITS = 5  # drawn values are rounded, so the manifest states the arm exactly


@dataclass(frozen=True)
class RandomRanges:
    """The bounds each property of a random robot is drawn within (uniform unless said)."""

    payload_kg: tuple[float, float] = (0.0, 1.5)
    # Factors on the source arm's values, log-uniform, one per joint.
    coulomb_factor: tuple[float, float] = (0.5, 2.0)
    viscous_factor: tuple[float, float] = (0.5, 2.0)
    friction_error: tuple[float, float] = (0.3, 0.7)
    # libfranka's default joint impedance (the source arm) times one factor per arm, log-uniform,
    # and ±10 % per joint; damping follows as sqrt(stiffness), which keeps the damping ratio.
    stiffness_factor: tuple[float, float] = (0.3, 1.0)
    per_joint_spread: float = 0.1
    mass_error: tuple[float, float] = (-0.08, 0.08)
    inertia_error: tuple[float, float] = (0.0, 0.1)
    # Sensor offsets, uniform in ±these per joint (Nm): joints 1-4, then 5-7.
    tau_J_offset: tuple[float, float] = (0.5, 0.1)
    tau_ext_offset: tuple[float, float] = (0.4, 0.08)
    tau_noise: tuple[float, float] = (0.04, 0.12)
    ext_noise_factor: tuple[float, float] = (0.6, 1.6)  # on the source's levels, log-uniform
    ext_noise_hz: tuple[float, float] = (1.5, 5.0)
    encoder_noise: tuple[float, float] = (1e-5, 5e-5)  # rad, log-uniform
    # Task poses: the flange ahead of the base in the arm's own plane, above a table.
    reach_m: tuple[float, float] = (0.15, 0.8)
    flange_height_m: tuple[float, float] = (0.05, 0.9)
    link_clearance_m: float = 0.05
    pose_step_rad: float = 0.3  # std of the pick and place poses around the home pose
    dwell_s: tuple[float, float] = (0.1, 0.8)
    hold_share: float = 0.3  # runs that hold their home pose, as the real recordings do


RANGES = RandomRanges()


def _in_workspace(q: np.ndarray, ranges: RandomRanges) -> bool:
    origins = panda.frame_columns(q[None])[3, :, :, 0]  # (8, 3): link frames and the flange
    flange = origins[7]
    ahead = flange[0] * np.cos(q[0]) + flange[1] * np.sin(q[0])
    return bool(
        ranges.reach_m[0] <= ahead <= ranges.reach_m[1]
        and ranges.flange_height_m[0] <= flange[2] <= ranges.flange_height_m[1]
        and origins[1:, 2].min() >= ranges.link_clearance_m
        and np.all(q >= panda.Q_MIN + 0.1)
        and np.all(q <= panda.Q_MAX - 0.1)
    )


def _pose(rng: np.random.Generator, ranges: RandomRanges, near: np.ndarray | None) -> np.ndarray:
    """A joint pose in the workspace: anywhere within the joint limits, or near ``near``."""
    for _ in range(10_000):
        if near is None:
            q = rng.uniform(panda.Q_MIN + 0.2, panda.Q_MAX - 0.2)
            q[0] = rng.uniform(-1.5, 1.5)  # the task lies in front of the robot, give or take
        else:
            q = near + np.clip(rng.normal(0.0, ranges.pose_step_rad, 7), -0.6, 0.6)
        if _in_workspace(q, ranges):
            return np.asarray(q, np.float64)
    raise RuntimeError("no pose in the workspace after 10,000 draws: the ranges are too tight")


def _log_uniform(rng: np.random.Generator, bounds: tuple[float, float], n: int) -> np.ndarray:
    values: np.ndarray = np.exp(rng.uniform(np.log(bounds[0]), np.log(bounds[1]), n))
    return values


def _rounded(values: np.ndarray) -> tuple[float, ...]:
    return tuple(round(float(v), DIGITS) for v in values)


def _per_joint(rng: np.random.Generator, bound: tuple[float, float]) -> np.ndarray:
    limit = np.array([bound[0]] * 4 + [bound[1]] * 3)
    return rng.uniform(-limit, limit)


def random_profile(seed: int, ranges: RandomRanges = RANGES) -> RobotProfile:
    """The random robot of ``seed``: the same seed, the same arm."""
    rng = np.random.default_rng([seed, robot_key(RANDOM), PROFILE_STREAM])
    base = PROFILES["source"]
    stiffness_scale = _log_uniform(rng, ranges.stiffness_factor, 1)[0]
    spread = rng.uniform(1 - ranges.per_joint_spread, 1 + ranges.per_joint_spread, (2, 7))
    stiffness = np.array(base.stiffness) * stiffness_scale * spread[0]
    damping = np.array(base.damping) * np.sqrt(stiffness_scale) * spread[1]
    noise_scale = _log_uniform(rng, ranges.ext_noise_factor, 1)[0]
    home = _pose(rng, ranges, None)
    pick, place = _pose(rng, ranges, home), _pose(rng, ranges, home)
    dwell = np.sort(rng.uniform(*ranges.dwell_s, 2))
    return RobotProfile(
        RANDOM,
        tau_J_offset=_rounded(_per_joint(rng, ranges.tau_J_offset)),
        tau_ext_offset=_rounded(_per_joint(rng, ranges.tau_ext_offset)),
        tau_noise=round(float(rng.uniform(*ranges.tau_noise)), DIGITS),
        ext_noise=_rounded(np.array(base.ext_noise) * noise_scale * rng.uniform(0.85, 1.15, 7)),
        ext_noise_hz=round(float(rng.uniform(*ranges.ext_noise_hz)), DIGITS),
        encoder_noise=float(f"{_log_uniform(rng, ranges.encoder_noise, 1)[0]:.3g}"),
        stiffness=_rounded(stiffness),
        damping=_rounded(damping),
        coulomb=_rounded(np.array(base.coulomb) * _log_uniform(rng, ranges.coulomb_factor, 7)),
        viscous=_rounded(np.array(base.viscous) * _log_uniform(rng, ranges.viscous_factor, 7)),
        friction_error=round(float(rng.uniform(*ranges.friction_error)), DIGITS),
        mass_error=round(float(rng.uniform(*ranges.mass_error)), DIGITS),
        inertia_error=round(float(rng.uniform(*ranges.inertia_error)), DIGITS),
        payload_kg=round(float(rng.uniform(*ranges.payload_kg)), DIGITS),
        pick=_rounded(pick - home),
        place=_rounded(place - home),
        dwell_s=(round(float(dwell[0]), DIGITS), round(float(dwell[1]), DIGITS)),
        home=_rounded(home),
    )


def random_task(seed: int, ranges: RandomRanges = RANGES) -> str:
    """Whether the random robot of ``seed`` holds its home pose or picks and places."""
    rng = np.random.default_rng([seed, robot_key(RANDOM), PROFILE_STREAM + 1])
    return "hold" if rng.uniform() < ranges.hold_share else "pick_place"
