"""A simulated Panda run with human contacts, calibrated to real recordings, made in chunks.

The arm follows minimum-jerk joint trajectories between pick and place poses (joint speeds
under 0.7 rad/s), or holds a pose (``task="hold"``, the protocol of the public labelled Panda
recordings), under a joint impedance controller with gravity compensation. Each joint's
tracking error obeys ``M ë + D ė + K e = u`` with u the unmodelled torques: friction, the
controller's inertia error and the contact torque ``-Jᵀ F``.

Franka's external-torque estimate ``tau_ext_hat_filtered`` is the contact torque plus what
its model gets wrong: residual friction (velocity-dependent), link-mass and inertia errors
(configuration- and acceleration-dependent), an optional mis-set payload, and low-frequency
sensor noise (first-order, a few Hz). With ``held=True`` it is refreshed at ~100 Hz on
average and repeats its previous value in between, as recorded logs show.

Contacts overlap in amplitude and differ in time course: intentional (a hand pushing or
guiding, 0.3-3 s, rising over 50-300 ms, 3-30 N) and incidental (a bump, 20-250 ms, rising in
under 30 ms, 5-90 N), at points spread over the link's surface. After an incidental contact
the arm makes a reflex: a 4 mrad retreat along the force over ``REACTION_S``, which is part of
the collision's signature and therefore of its label (see ``ContactEvent.label_end_s``).

Everything that spans the run (trajectory waypoints, contacts, dropout bursts, the truth) is
planned first; the samples are then generated ``CHUNK_SAMPLES`` at a time, carrying filter
states across chunks, so memory does not grow with the duration.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy import signal

from dataset.schema import LABELS

from . import panda

MAX_JOINT_SPEED = 0.58  # rad/s: with the reflex on top, still under the paper's 0.7 rad/s
EXT_FILTER_HZ = 30.0  # bandwidth of Franka's tau_ext_hat_filtered
REACTION_S = 0.12  # an incidental contact's reflex: its label covers it
REFLEX_RAD = 0.004  # the reflex's retreat (joint-space norm)
HOLD_REFRESH_HZ = 100.0  # mean refresh rate of the estimate when samples are held
CHUNK_SAMPLES = 1 << 14
TASKS = ("pick_place", "hold")
# Contact patches in the link's own frame: centre and the link's long axis (forearm, wrist).
LINK_PATCH = {
    5: (np.array([0.0, 0.06, -0.14]), np.array([0.0, 0.0, 1.0])),
    6: (np.array([0.07, -0.03, 0.0]), np.array([1.0, 0.0, 0.0])),
}
LINK_RADIUS = 0.06  # m
PAYLOAD_AT = np.array([0.0, 0.0, 0.157])  # 5 cm past the flange, link 7 frame
PATCH_HALF_LENGTH = 0.06  # m along the axis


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


@dataclass
class ContactEvent:
    label: str
    link: int
    start_s: float
    duration_s: float
    peak_n: float
    direction: np.ndarray  # unit force, base frame
    point: np.ndarray = field(default_factory=lambda: np.zeros(3))  # on the link, its frame
    rise_s: float = 0.0
    fall_s: float = 0.0
    reflex: np.ndarray = field(default_factory=lambda: np.zeros(7))  # joint-space retreat

    @property
    def kind(self) -> str:
        return self.label.split("_")[0]

    @property
    def label_end_s(self) -> float:
        """Label rule: an incidental contact's label also covers the reflex that follows it."""
        reaction = REACTION_S if self.kind == "incidental" else 0.0
        return self.start_s + self.duration_s + reaction

    def envelope(self, t: np.ndarray) -> np.ndarray:
        """Force magnitude (N) over ``t`` (s): raised-cosine rise and fall, flat in between."""
        x = t - self.start_s
        level = np.clip(np.minimum(x / self.rise_s, (self.duration_s - x) / self.fall_s), 0, 1)
        force = self.peak_n * (0.5 - 0.5 * np.cos(np.pi * level))
        if self.kind == "intentional":  # a hand is not a fixture: slow tremor
            force *= 1 + 0.1 * np.sin(2 * np.pi * 1.7 * x)
        return force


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


ARRAYS = (  # SimulatedRun's arrays
    "stamp_ns",
    "log_ns",
    "index",
    "q",
    "q_d",
    "dq",
    "dq_d",
    "ddq_d",
    "tau_J",
    "tau_J_d",
    "tau_ext",
    "O_T_EE",
    "time_s",
)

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
    ready = panda.Q_READY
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


@dataclass(frozen=True)
class ContactShape:
    """Ranges one contact kind is drawn from (log-uniform duration and peak force)."""

    duration_s: tuple[float, float]
    peak_n: tuple[float, float]
    rise_s: tuple[float, float]


CONTACT_SHAPES = {
    "intentional": ContactShape((0.3, 3.0), (3.0, 30.0), (0.05, 0.3)),
    "incidental": ContactShape((0.02, 0.25), (5.0, 90.0), (0.005, 0.03)),
    # "hold": a person's deliberate touch as in the real recordings (labelled intentional).
    "touch": ContactShape((0.35, 0.75), (6.0, 30.0), (0.05, 0.3)),
}


def _log_uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    return float(np.exp(rng.uniform(np.log(bounds[0]), np.log(bounds[1]))))


def _surface_point(link: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A point on the link's (cylindrical) surface and the inward normal there, link frame."""
    centre, axis = LINK_PATCH[link]
    radial = rng.normal(size=3)
    radial -= radial.dot(axis) * axis
    radial /= np.linalg.norm(radial)
    along = rng.uniform(-PATCH_HALF_LENGTH, PATCH_HALF_LENGTH)
    return centre + along * axis + LINK_RADIUS * radial, -radial


def schedule_contacts(
    duration_s: float, rng: np.random.Generator, task: str = "pick_place"
) -> list[ContactEvent]:
    """Non-overlapping contacts, with the force at a point and direction drawn per contact.

    "hold" schedules the hand touches of the real recordings' protocol (0.35-0.75 s, 6-30 N).
    """
    events = []
    clock = rng.uniform(1.0, 2.0)
    while True:
        intentional = task == "hold" or rng.uniform() < 0.5
        link = int(rng.choice([5, 6]))
        shape = CONTACT_SHAPES[
            "touch" if task == "hold" else "intentional" if intentional else "incidental"
        ]
        duration = _log_uniform(rng, shape.duration_s)
        peak = _log_uniform(rng, shape.peak_n)
        rise = min(rng.uniform(*shape.rise_s), duration / 2)
        # A push lets go as gradually as it came; a bump decays for the rest of its time.
        fall = min(rng.uniform(*shape.rise_s), duration / 2) if intentional else duration - rise
        if clock + duration + REACTION_S + 0.5 > duration_s:
            break
        point, normal = _surface_point(link, rng)
        kind = "intentional" if intentional else "incidental"
        events.append(
            ContactEvent(
                f"{kind}_link{link}",
                link,
                clock,
                duration,
                peak,
                direction=normal,  # in the link frame until plan_run turns it into the base's
                point=point,
                rise_s=rise,
                fall_s=fall,
            )
        )
        clock += duration + REACTION_S + rng.uniform(1.0, 4.0)
    return events


def _place_contacts(
    events: list[ContactEvent], segments: list[Segment], rng: np.random.Generator
) -> None:
    """Base-frame force directions (the inward normal, tilted) and each impact's reflex."""
    for ev in events:
        q_d, _, _ = trajectory(segments, np.array([ev.start_s]))
        frames = panda.forward_kinematics(q_d)
        normal = frames[0, ev.link - 1, :3, :3] @ ev.direction
        tilt = rng.normal(size=3) * 0.35  # pushes and bumps are rarely square to the surface
        direction = normal + tilt - tilt.dot(normal) * normal
        ev.direction = direction / np.linalg.norm(direction)
        if ev.kind == "incidental":  # retreat: move the contact point along the force
            J = panda.point_jacobian(frames, ev.link, ev.point)[0]
            yield_dir = J.T @ ev.direction
            ev.reflex = REFLEX_RAD * yield_dir / np.linalg.norm(yield_dir)


Filter = tuple[np.ndarray, np.ndarray]


def _error_filters(
    profile: RobotProfile, inertia: np.ndarray, dt: float
) -> list[tuple[Filter, Filter]]:
    """Per joint, the (b, a) of e and ė for ``M ë + D ė + K e = u`` (zero-order hold)."""
    filters = []
    for j in range(7):
        den = [inertia[j], profile.damping[j], profile.stiffness[j]]
        pair = []
        for num in ([1.0], [1.0, 0.0]):
            b, a, _ = signal.cont2discrete((num, den), dt, method="zoh")
            pair.append((np.ravel(b), np.ravel(a)))
        filters.append((pair[0], pair[1]))
    return filters


@dataclass
class Simulation:
    """A planned run: ``chunks()`` generates its messages in log order, chunk by chunk."""

    duration_s: float
    seed: int
    profile: RobotProfile
    rate_hz: float
    t0_ns: int
    task: str
    held: bool
    payload_error_kg: float
    segments: list[Segment]
    events: list[ContactEvent]
    drops: list[tuple[int, int]]  # [start, stop) sample ranges not recorded
    truth: list[dict[str, object]]

    @property
    def key(self) -> tuple[int, int]:
        """The random streams' root: the seed and the robot."""
        return self.seed, list(PROFILES).index(self.profile.name)

    @property
    def samples(self) -> int:
        return round(self.duration_s * self.rate_hz)

    def chunks(self, size: int = CHUNK_SAMPLES) -> Iterator[SimulatedRun]:
        """The run's messages in log order, about ``size`` at a time (no events or truth)."""
        p, dt, n = self.profile, 1.0 / self.rate_hz, self.samples
        inertia = panda.joint_inertia(panda.Q_READY)
        err_filters = _error_filters(p, inertia, dt)
        err_state = [[np.zeros(max(len(a), len(b)) - 1) for b, a in f] for f in err_filters]
        ext_b, ext_a = signal.butter(1, EXT_FILTER_HZ, fs=self.rate_hz)
        ext_state = np.zeros((1, 7))
        ar = np.exp(-2 * np.pi * p.ext_noise_hz * dt)  # the noise's AR(1) pole at this rate
        noise_gain = np.array(p.ext_noise) * np.sqrt(1 - ar**2)
        start_rng = np.random.default_rng([*self.key, 1])
        noise_state = (ar * start_rng.normal(0.0, p.ext_noise))[None]  # start stationary
        held_value: np.ndarray | None = None
        refresh = 1 - np.exp(-HOLD_REFRESH_HZ * dt)
        stiffness, damping = np.array(p.stiffness), np.array(p.damping)
        carry: dict[str, np.ndarray] | None = None
        for c, lo in enumerate(range(0, n, size)):
            rng = np.random.default_rng([*self.key, 2, c])
            hi = min(lo + size, n)
            m = hi - lo
            t = np.arange(lo, hi) * dt
            q_d, dq_d, ddq_d = trajectory(self.segments, t)
            tau_contact = _contacts(self.events, t, q_d, dq_d, ddq_d)

            friction = np.array(p.coulomb) * np.tanh(dq_d / 0.02) + np.array(p.viscous) * dq_d
            u = p.inertia_error * inertia * ddq_d + friction - tau_contact
            u += rng.normal(0.0, 0.1, (m, 7)) * stiffness / stiffness.max()  # unmodelled
            e, de = np.empty_like(u), np.empty_like(u)
            for j, ((be, ae), (bd, ad)) in enumerate(err_filters):
                e[:, j], err_state[j][0] = signal.lfilter(be, ae, u[:, j], zi=err_state[j][0])
                de[:, j], err_state[j][1] = signal.lfilter(bd, ad, u[:, j], zi=err_state[j][1])
            q = q_d - e + rng.normal(0.0, p.encoder_noise, (m, 7))
            dq = dq_d - de + rng.normal(0.0, 50 * p.encoder_noise, (m, 7))

            cols = panda.frame_columns(q)
            gravity = panda.gravity_torque(cols, payload_kg=p.payload_kg, payload_at=PAYLOAD_AT)
            tau_J_d = gravity + (1 - p.inertia_error) * inertia * ddq_d + stiffness * e
            tau_J_d += damping * de
            tau_J = tau_J_d - friction + np.array(p.tau_J_offset)
            tau_J = panda.quantize_torque(tau_J + rng.normal(0.0, p.tau_noise, (m, 7)))

            # What the estimate's model gets wrong, then its filter, its noise and its hold.
            model_error = (
                p.friction_error * friction
                + p.mass_error * gravity
                + p.inertia_error * inertia * ddq_d
            )
            if self.payload_error_kg:  # the load is mis-set: its weight shows as external
                model_error += panda.gravity_torque(cols, 0.0, self.payload_error_kg, PAYLOAD_AT)
            tau_ext, ext_state = signal.lfilter(
                ext_b, ext_a, tau_contact + model_error, axis=0, zi=ext_state
            )
            noise, noise_state = signal.lfilter(
                [1.0], [1.0, -ar], rng.normal(size=(m, 7)) * noise_gain, axis=0, zi=noise_state
            )
            tau_ext += noise + np.array(p.tau_ext_offset)
            if self.held:
                tau_ext, held_value = _hold(tau_ext, rng.uniform(size=m) < refresh, held_value)
            O_T_EE = panda.flange_pose(cols)

            # Transport: stamp jitter, receive delay with rare spikes (reorders), drops.
            jitter = np.clip(rng.normal(0, 20e3, m), -60e3, 60e3)
            stamp = self.t0_ns + (t * 1e9).astype(np.int64) + jitter.astype(np.int64)
            delay = 200e3 + np.minimum(rng.exponential(100e3, m), 1e6)
            delay += (rng.uniform(size=m) < 5e-4) * rng.uniform(1e6, 3e6, m)
            keep = rng.uniform(size=m) >= 1e-3
            for a, b in self.drops:
                keep[max(a - lo, 0) : max(min(b - lo, m), 0)] = False
            part = {
                "stamp_ns": stamp,
                "log_ns": stamp + delay.astype(np.int64),
                "index": np.arange(lo, hi),
                "q": q,
                "q_d": q_d,
                "dq": dq,
                "dq_d": dq_d,
                "ddq_d": ddq_d,
                "tau_J": tau_J,
                "tau_J_d": tau_J_d,
                "tau_ext": tau_ext,
                "O_T_EE": O_T_EE,
                "time_s": t,
            }
            part = {k: v[keep] for k, v in part.items()}
            if carry is not None:
                part = {k: np.concatenate([carry[k], part[k]]) for k in ARRAYS}
            order = np.argsort(part["log_ns"], kind="stable")
            part = {k: v[order] for k, v in part.items()}
            # Messages of later chunks arrive after this bound: what is later waits for them.
            bound = self.t0_ns + round(hi * dt * 1e9) + 139_000 if hi < n else None
            cut = len(order) if bound is None else int(np.searchsorted(part["log_ns"], bound))
            carry = {k: v[cut:] for k, v in part.items()}
            if cut:
                yield _run(self.rate_hz, {k: v[:cut] for k, v in part.items()})

    def collect(self) -> SimulatedRun:
        """The whole run in memory (short runs, tests)."""
        parts = list(self.chunks())
        run = _run(
            self.rate_hz, {k: np.concatenate([getattr(p, k) for p in parts]) for k in ARRAYS}
        )
        run.events, run.truth = self.events, self.truth
        return run


def _contacts(
    events: list[ContactEvent], t: np.ndarray, q_d: np.ndarray, dq_d: np.ndarray, ddq_d: np.ndarray
) -> np.ndarray:
    """(n, 7) contact torque Jᵀ F over ``t``; adds each impact's reflex to the desired path.

    The Jacobian is taken along the desired path: tracking errors are millimetres.
    """
    dt = t[1] - t[0] if len(t) > 1 else 0.0
    tau_contact = np.zeros((len(t), 7))
    for ev in events:
        if ev.start_s >= t[-1] + dt or ev.label_end_s < t[0]:
            continue
        rows = np.flatnonzero((t >= ev.start_s) & (t < ev.start_s + ev.duration_s))
        if len(rows):
            J = panda.point_jacobian(panda.forward_kinematics(q_d[rows]), ev.link, ev.point)
            force = ev.envelope(t[rows])[:, None] * ev.direction
            tau_contact[rows] = np.einsum("nij,ni->nj", J, force)
        x = (t - ev.start_s - ev.duration_s) / REACTION_S
        back = np.flatnonzero((x >= 0) & (x < 1))
        if len(back) and ev.kind == "incidental":  # the reflex: out and back, sin²
            w = np.pi / REACTION_S
            q_d[back] += np.sin(np.pi * x[back])[:, None] ** 2 * ev.reflex
            dq_d[back] += (w * np.sin(2 * np.pi * x[back]))[:, None] * ev.reflex
            ddq_d[back] += (2 * w**2 * np.cos(2 * np.pi * x[back]))[:, None] * ev.reflex
    return tau_contact


def _run(rate_hz: float, a: dict[str, np.ndarray]) -> SimulatedRun:
    return SimulatedRun(
        rate_hz, a["stamp_ns"], a["log_ns"], a["index"], a["q"], a["q_d"], a["dq"], a["dq_d"],
        a["ddq_d"], a["tau_J"], a["tau_J_d"], a["tau_ext"], a["O_T_EE"], a["time_s"],
    )  # fmt: skip


def _hold(
    x: np.ndarray, fresh: np.ndarray, previous: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """Rows of ``x`` where ``fresh`` is false repeat the last fresh row (or ``previous``)."""
    if previous is None:
        fresh[0] = True
    last = np.maximum.accumulate(np.where(fresh, np.arange(len(x)), -1))
    out = x[np.maximum(last, 0)]
    if previous is not None:
        out[last < 0] = previous
    return out, out[-1].copy()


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
) -> Simulation:
    """Plan ``duration_s`` seconds; ``pauses`` are (start, length) s of recording gaps."""
    if robot not in PROFILES:
        raise ValueError(f"unknown robot profile {robot!r}; choose from {', '.join(PROFILES)}")
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; choose from {', '.join(TASKS)}")
    if duration_s <= 0 or rate_hz <= 0:
        raise ValueError("duration and rate must be positive")
    profile = PROFILES[robot]
    # The robot is part of the key: the same seed on two robots gives two independent runs.
    key = (seed, list(PROFILES).index(robot))
    rng = np.random.default_rng([*key, 0])
    segments = plan_segments(duration_s, profile, rng, task)
    events = schedule_contacts(duration_s, rng, task)
    _place_contacts(events, segments, rng)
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


def simulate_run(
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
) -> SimulatedRun:
    """Simulate ``duration_s`` seconds in memory (for long runs, ``plan_run(...).chunks()``)."""
    return plan_run(
        duration_s,
        seed=seed,
        robot=robot,
        rate_hz=rate_hz,
        start_ns=start_ns,
        pauses=pauses,
        task=task,
        held=held,
        payload_error_kg=payload_error_kg,
    ).collect()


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
