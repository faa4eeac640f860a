"""A simulated Panda pick-and-place run with human contacts, sampled like a real log.

The arm follows minimum-jerk joint trajectories between pick and place poses (joint speeds
under 0.7 rad/s) under a joint impedance controller with gravity compensation. Each joint's
tracking error obeys ``M ë + D ė + K e = u`` with u the unmodelled torques: friction, the
controller's inertia error and the contact torque ``-Jᵀ F``. From that follow e, ė, the
measured torque τ_J (quantised, noisy) and Franka's filtered external-torque estimate.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy import signal

from dataset.schema import LABELS

from . import panda

MAX_JOINT_SPEED = 0.6  # rad/s, under the paper's 0.7 rad/s
STIFFNESS = np.array([600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0])
DAMPING = np.array([50.0, 50.0, 50.0, 50.0, 30.0, 25.0, 15.0])
COULOMB = np.array([0.8, 0.8, 0.6, 0.6, 0.3, 0.25, 0.2])  # Nm
VISCOUS = np.array([0.6, 0.6, 0.5, 0.5, 0.2, 0.15, 0.1])  # Nm s/rad
EXT_FILTER_HZ = 30.0  # bandwidth of Franka's tau_ext_hat_filtered
REACTION_S = 0.12  # an impact's label also covers the arm's visible reaction
# Contact points in the link's own frame: the forearm (link 5) and the wrist (link 6).
CONTACT_POINTS = {5: np.array([0.0, 0.06, -0.14]), 6: np.array([0.07, -0.03, 0.0])}


@dataclass(frozen=True)
class RobotProfile:
    """What differs between two Pandas of the same type: calibration, noise, task."""

    name: str
    tau_J_offset: tuple[float, ...]
    tau_ext_offset: tuple[float, ...]
    tau_noise: float  # Nm, std
    tau_ext_noise: float
    encoder_noise: float  # rad
    mass_scale: float
    inertia_error: float  # the controller's relative inertia error
    pick: tuple[float, ...]  # joint offsets from the ready pose
    place: tuple[float, ...]


PROFILES = {
    "source": RobotProfile(
        "source",
        tau_J_offset=(0.12, -0.35, 0.08, 0.21, -0.03, 0.05, 0.01),
        tau_ext_offset=(0.10, -0.20, 0.05, 0.15, 0.02, -0.03, 0.01),
        tau_noise=0.06,
        tau_ext_noise=0.05,
        encoder_noise=2e-5,
        mass_scale=1.0,
        inertia_error=0.05,
        pick=(0.55, 0.35, 0.0, 0.25, 0.0, -0.1, 0.3),
        place=(-0.6, 0.25, 0.1, 0.4, 0.05, -0.2, -0.4),
    ),
    "target": RobotProfile(
        "target",
        tau_J_offset=(-0.25, 0.41, -0.15, -0.08, 0.06, -0.04, 0.02),
        tau_ext_offset=(-0.18, 0.32, -0.10, -0.12, 0.04, 0.05, -0.02),
        tau_noise=0.09,
        tau_ext_noise=0.08,
        encoder_noise=3e-5,
        mass_scale=1.04,
        inertia_error=0.08,
        pick=(0.35, 0.45, -0.15, 0.1, -0.1, 0.05, 0.5),
        place=(-0.45, 0.15, 0.2, 0.5, 0.1, -0.25, -0.2),
    ),
}


@dataclass
class ContactEvent:
    label: str
    link: int
    start_s: float
    duration_s: float
    peak_n: float
    direction: np.ndarray

    @property
    def label_end_s(self) -> float:
        reaction = REACTION_S if self.label.startswith("incidental") else 0.0
        return self.start_s + self.duration_s + reaction


@dataclass
class SimulatedRun:
    rate_hz: float
    stamp_ns: np.ndarray  # header stamps of the messages kept, in log order
    log_ns: np.ndarray  # receive times, non-decreasing
    index: np.ndarray  # sample index of each message on the nominal grid
    q: np.ndarray
    q_d: np.ndarray
    dq: np.ndarray
    dq_d: np.ndarray
    ddq_d: np.ndarray
    tau_J: np.ndarray
    tau_J_d: np.ndarray
    tau_ext: np.ndarray
    O_T_EE: np.ndarray  # (n, 16) column-major flange pose
    time_s: np.ndarray  # robot time since start
    events: list[ContactEvent] = field(default_factory=list)
    truth: list[dict[str, object]] = field(default_factory=list)


def _min_jerk(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    ds = 30 * tau**2 - 60 * tau**3 + 30 * tau**4
    dds = 60 * tau - 180 * tau**2 + 120 * tau**3
    return s, ds, dds


def desired_trajectory(
    t: np.ndarray, profile: RobotProfile, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """q_d, dq_d, ddq_d for a repeated pick-and-place cycle covering times ``t`` (seconds)."""
    ready = panda.Q_READY
    pick, place = ready + np.array(profile.pick), ready + np.array(profile.place)
    lift = np.array([0.0, -0.15, 0.0, -0.2, 0.0, 0.25, 0.0])
    waypoints: list[np.ndarray] = [ready]
    segments: list[tuple[float, float, np.ndarray, np.ndarray]] = []  # (t0, T, from, to)
    clock = 0.0
    while clock <= t[-1]:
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
            start = waypoints[-1]
            # Minimum-jerk peak speed is 1.875 Δq / T.
            T = max(1.875 * float(np.max(np.abs(goal - start))) / MAX_JOINT_SPEED, 0.4)
            segments.append((clock, T, start, goal))
            clock += T + rng.uniform(0.2, 0.6)  # dwell: grasp or release
            waypoints.append(goal)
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


def schedule_contacts(duration_s: float, rng: np.random.Generator) -> list[ContactEvent]:
    """Non-overlapping contacts: sustained guiding (0.5-3 s) and short impacts (30-200 ms)."""
    events = []
    clock = rng.uniform(1.0, 2.0)
    while True:
        # Impacts give few windows each, so they come more often than guiding contacts.
        intentional = rng.uniform() < 0.4
        link = int(rng.choice([5, 6]))
        if intentional:
            duration = rng.uniform(0.5, 3.0)
            peak = rng.uniform(8.0, 25.0)
        else:
            duration = rng.uniform(0.03, 0.2)
            peak = rng.uniform(35.0, 90.0)
        if clock + duration + REACTION_S + 0.5 > duration_s:
            break
        direction = rng.normal(size=3)
        direction[2] *= 0.4  # people push and bump mostly sideways
        direction /= np.linalg.norm(direction)
        kind = "intentional" if intentional else "incidental"
        events.append(ContactEvent(f"{kind}_link{link}", link, clock, duration, peak, direction))
        clock += duration + REACTION_S + rng.uniform(1.0, 4.0)
    return events


def _force_envelope(event: ContactEvent, t: np.ndarray) -> np.ndarray:
    """Force magnitude over ``t`` (s): a smooth push or a half-sine impact."""
    x = (t - event.start_s) / event.duration_s
    inside = (x >= 0) & (x < 1)
    if event.label.startswith("incidental"):
        return np.where(inside, event.peak_n * np.sin(np.pi * np.clip(x, 0, 1)), 0.0)
    ramp = min(0.25, 0.3 / event.duration_s)  # ramp in and out over ~0.3 s
    rise = np.clip(x / ramp, 0, 1)
    fall = np.clip((1 - x) / ramp, 0, 1)
    smooth = 0.5 - 0.5 * np.cos(np.pi * np.minimum(rise, fall))
    tremor = 1 + 0.12 * np.sin(2 * np.pi * 1.7 * (t - event.start_s))
    return np.where(inside, event.peak_n * smooth * tremor, 0.0)


def _error_dynamics(u: np.ndarray, inertia: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-joint e and ė of ``M ë + D ė + K e = u``, discretised exactly (zero-order hold)."""
    e = np.empty_like(u)
    de = np.empty_like(u)
    for j in range(7):
        den = [inertia[j], DAMPING[j], STIFFNESS[j]]
        for out, num in ((e, [1.0]), (de, [1.0, 0.0])):
            b, a, _ = signal.cont2discrete((num, den), dt, method="zoh")
            out[:, j] = signal.lfilter(np.ravel(b), np.ravel(a), u[:, j])
    return e, de


def simulate_run(
    duration_s: float,
    *,
    seed: int = 0,
    robot: str = "source",
    rate_hz: float = 1000.0,
    start_ns: int | None = None,
    pauses: Sequence[tuple[float, float]] = (),
) -> SimulatedRun:
    """Simulate ``duration_s`` seconds; ``pauses`` are (start, length) s of recording gaps."""
    if robot not in PROFILES:
        raise ValueError(f"unknown robot profile {robot!r}; choose from {', '.join(PROFILES)}")
    if duration_s <= 0 or rate_hz <= 0:
        raise ValueError("duration and rate must be positive")
    profile = PROFILES[robot]
    rng = np.random.default_rng(seed)
    dt = 1.0 / rate_hz
    n = round(duration_s * rate_hz)
    t = np.arange(n) * dt
    q_d, dq_d, ddq_d = desired_trajectory(t, profile, rng)
    inertia = panda.joint_inertia(panda.Q_READY)

    events = schedule_contacts(duration_s, rng)
    force = np.zeros((n, 3))
    link_of = np.zeros(n, np.int8)
    for ev in events:
        envelope = _force_envelope(ev, t)
        active = envelope > 0
        force[active] = envelope[active, None] * ev.direction
        link_of[active] = ev.link
    # Contact torque τ_c = Jᵀ F, evaluated along the desired path (errors are millimetres).
    tau_contact = np.zeros((n, 7))
    for link in (5, 6):
        rows = np.flatnonzero(link_of == link)
        if len(rows):
            J = panda.point_jacobian(
                panda.forward_kinematics(q_d[rows]), link, CONTACT_POINTS[link]
            )
            tau_contact[rows] = np.einsum("nij,ni->nj", J, force[rows])

    friction = COULOMB * np.tanh(dq_d / 0.02) + VISCOUS * dq_d
    u = profile.inertia_error * inertia * ddq_d + friction - tau_contact
    u += rng.normal(0.0, 0.02, (n, 7)) * STIFFNESS / STIFFNESS.max()  # unmodelled disturbance
    e, de = _error_dynamics(u, inertia, dt)
    q = q_d - e + rng.normal(0.0, profile.encoder_noise, (n, 7))
    dq = dq_d - de + rng.normal(0.0, 50 * profile.encoder_noise, (n, 7))

    frames = panda.forward_kinematics(q)
    gravity = panda.gravity_torque(frames, profile.mass_scale)
    tau_J_d = gravity + (1 - profile.inertia_error) * inertia * ddq_d + STIFFNESS * e + DAMPING * de
    tau_J = tau_J_d - friction + np.array(profile.tau_J_offset)
    tau_J = panda.quantize_torque(tau_J + rng.normal(0.0, profile.tau_noise, (n, 7)))
    b, a = signal.butter(1, EXT_FILTER_HZ, fs=rate_hz)
    tau_ext = signal.lfilter(b, a, tau_contact, axis=0) + np.array(profile.tau_ext_offset)
    tau_ext += rng.normal(0.0, profile.tau_ext_noise, (n, 7))
    O_T_EE = frames[:, 7].transpose(0, 2, 1).reshape(n, 16)  # column-major, like libfranka

    # Transport: stamp jitter, receive delay with rare spikes (reorders), dropped messages.
    t0_ns = start_ns if start_ns is not None else 1_700_000_000_000_000_000 + seed * 86_400 * 10**9
    stamp = t0_ns + (t * 1e9).astype(np.int64) + rng.normal(0, 20e3, n).astype(np.int64)
    delay = (
        200e3 + rng.exponential(100e3, n) + (rng.uniform(size=n) < 5e-4) * rng.uniform(1e6, 3e6, n)
    )
    keep = rng.uniform(size=n) >= 1e-3
    for burst in rng.uniform(0, duration_s, int(duration_s // 60)):
        keep[int(burst * rate_hz) : int(burst * rate_hz) + int(rng.integers(2, 10))] = False
    for pause_start, pause_len in pauses:
        keep[int(pause_start * rate_hz) : int((pause_start + pause_len) * rate_hz)] = False
    log = stamp + delay.astype(np.int64)
    index = np.flatnonzero(keep)
    index = index[np.argsort(log[index], kind="stable")]

    run = SimulatedRun(
        rate_hz=rate_hz,
        stamp_ns=stamp[index],
        log_ns=log[index],
        index=index,
        q=q[index],
        q_d=q_d[index],
        dq=dq[index],
        dq_d=dq_d[index],
        ddq_d=ddq_d[index],
        tau_J=tau_J[index],
        tau_J_d=tau_J_d[index],
        tau_ext=tau_ext[index],
        O_T_EE=O_T_EE[index],
        time_s=t[index],
        events=events,
    )
    run.truth = ground_truth(events, t0_ns, duration_s)
    return run


def ground_truth(
    events: list[ContactEvent], t0_ns: int, duration_s: float
) -> list[dict[str, object]]:
    """Label intervals covering the whole run: contacts and the non-contact stretches between."""
    assert set(e.label for e in events) <= set(LABELS)
    truth: list[dict[str, object]] = []
    cursor = t0_ns
    end_ns = t0_ns + int(duration_s * 1e9)
    for ev in events:
        start = t0_ns + round(ev.start_s * 1e9)
        stop = t0_ns + round(ev.label_end_s * 1e9)
        if start > cursor:
            truth.append({"start_ns": cursor, "end_ns": start, "label": "non_contact"})
        truth.append({"start_ns": start, "end_ns": stop, "label": ev.label})
        cursor = stop
    if end_ns > cursor:
        truth.append({"start_ns": cursor, "end_ns": end_ns, "label": "non_contact"})
    return truth
