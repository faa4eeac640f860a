"""The simulated Pandas: what differs between two arms of the same type.

``PROFILES`` are the two fixed arms of the benchmarks (source and target); ``RANDOM`` names a
robot drawn afresh from each run's seed (``randomised.random_profile``).
"""

from __future__ import annotations

from dataclasses import dataclass

from .panda import Q_READY

__all__ = ["PROFILES", "RANDOM", "ROBOTS", "RobotProfile", "robot_key"]


@dataclass(frozen=True)
class RobotProfile:
    """What differs between two Pandas of the same type: calibration, dynamics, noise, task."""

    name: str
    tau_J_offset: tuple[float, ...]
    tau_ext_offset: tuple[float, ...]
    tau_noise: float  # Nm, std of the joint torque sensors (white)
    ext_noise: tuple[float, ...]  # Nm, std per joint of the estimate's noise
    ext_noise_hz: float  # corner frequency of that noise (first order)
    encoder_noise: float  # rad
    stiffness: tuple[float, ...]  # Nm/rad, the impedance controller
    damping: tuple[float, ...]  # Nm s/rad
    coulomb: tuple[float, ...]  # Nm, true friction
    viscous: tuple[float, ...]  # Nm s/rad
    friction_error: float  # fraction of the friction the estimate's model misses
    mass_error: float  # relative link-mass error of the estimate's model
    inertia_error: float  # the controller's relative inertia error
    payload_kg: float  # carried at the flange, known to the controller
    pick: tuple[float, ...]  # joint offsets from the ready pose
    place: tuple[float, ...]
    dwell_s: tuple[float, float]  # grasp/release pause range
    home: tuple[float, ...] = tuple(float(v) for v in Q_READY)  # held, and the cycle's start


PROFILES = {
    "source": RobotProfile(
        "source",
        tau_J_offset=(0.12, -0.35, 0.08, 0.21, -0.03, 0.05, 0.01),
        tau_ext_offset=(0.10, -0.20, 0.05, 0.15, 0.02, -0.03, 0.01),
        tau_noise=0.06,
        ext_noise=(0.28, 0.32, 0.22, 0.12, 0.03, 0.015, 0.006),
        ext_noise_hz=2.6,
        encoder_noise=2e-5,
        stiffness=(3000.0, 3000.0, 3000.0, 2500.0, 2500.0, 2000.0, 2000.0),
        damping=(120.0, 120.0, 100.0, 100.0, 60.0, 50.0, 35.0),
        coulomb=(2.0, 2.0, 1.6, 1.6, 0.6, 0.5, 0.35),
        viscous=(1.5, 1.5, 1.2, 1.2, 0.4, 0.3, 0.2),
        friction_error=0.5,
        mass_error=0.04,
        inertia_error=0.05,
        payload_kg=0.3,
        pick=(0.55, 0.35, 0.0, 0.25, 0.0, -0.1, 0.3),
        place=(-0.6, 0.25, 0.1, 0.4, 0.05, -0.2, -0.4),
        dwell_s=(0.2, 0.6),
    ),
    "target": RobotProfile(
        "target",
        tau_J_offset=(-0.25, 0.41, -0.15, -0.08, 0.06, -0.04, 0.02),
        tau_ext_offset=(-0.18, 0.32, -0.10, -0.12, 0.04, 0.05, -0.02),
        tau_noise=0.09,
        ext_noise=(0.36, 0.40, 0.30, 0.16, 0.045, 0.02, 0.009),
        ext_noise_hz=3.5,
        encoder_noise=3e-5,
        stiffness=(2000.0, 2000.0, 2000.0, 1800.0, 1500.0, 1200.0, 1000.0),
        damping=(100.0, 100.0, 80.0, 80.0, 50.0, 40.0, 30.0),
        coulomb=(2.6, 2.4, 2.0, 1.8, 0.8, 0.6, 0.45),
        viscous=(2.2, 2.0, 1.6, 1.4, 0.5, 0.4, 0.3),
        friction_error=0.6,
        mass_error=-0.05,
        inertia_error=0.08,
        payload_kg=0.8,
        pick=(0.35, 0.45, -0.15, 0.1, -0.1, 0.05, 0.5),
        place=(-0.45, 0.15, 0.2, 0.5, 0.1, -0.25, -0.2),
        dwell_s=(0.1, 0.4),
    ),
}

RANDOM = "random"
ROBOTS = (*PROFILES, RANDOM)  # what ``--robot`` offers


def robot_key(name: str) -> int:
    """The robot's part of every random stream's key: the same seed on two robots gives two
    independent runs (a random robot is one more robot, its draw keyed by the seed too)."""
    return list(ROBOTS).index(name)
