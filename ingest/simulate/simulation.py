"""A planned run and its generation, ``CHUNK_SAMPLES`` at a time, in log order.

Each joint's tracking error obeys ``M ë + D ė + K e = u`` under the impedance controller, with
u the unmodelled torques: friction, the controller's inertia error and the contact torque.
Franka's external-torque estimate is the contact torque plus what its model gets wrong
(residual friction, link-mass and inertia errors, an optional mis-set payload), filtered, with
low-frequency sensor noise, and held between refreshes when ``held``. Filter states carry
across chunks, so memory does not grow with the duration; transport adds stamp jitter,
receive delays and drops.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
from scipy import signal

from . import panda
from .contacts import ContactEvent, contact_torque
from .motion import Segment, trajectory
from .profiles import RobotProfile, robot_key

__all__ = ["ARRAYS", "CHUNK_SAMPLES", "SimulatedRun", "Simulation"]

EXT_FILTER_HZ = 30.0  # bandwidth of Franka's tau_ext_hat_filtered
HOLD_REFRESH_HZ = 100.0  # mean refresh rate of the estimate when samples are held
CHUNK_SAMPLES = 1 << 14
PAYLOAD_AT = np.array([0.0, 0.0, 0.157])  # 5 cm past the flange, link 7 frame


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
class _Carried:
    """What generation carries from chunk to chunk: the filters' states and the held
    estimate, so that a run generated chunk by chunk is one continuous signal."""

    inertia: np.ndarray  # the joints' inertia at home, the error dynamics' mass
    errors: list[tuple[Filter, Filter]]  # per joint, e's and ė's filter
    error_state: list[list[np.ndarray]]
    ext: Filter  # the estimate's first-order filter
    ext_state: np.ndarray
    pole: float  # the estimate noise's AR(1) pole at this rate
    noise_gain: np.ndarray
    noise_state: np.ndarray
    offset: np.ndarray  # the estimate's own offset (the robot's calibration)
    refresh: float  # the chance that a held estimate refreshes at a sample
    held: np.ndarray | None = None  # the last estimate held

    @classmethod
    def start(cls, sim: Simulation) -> _Carried:
        p, dt = sim.profile, 1.0 / sim.rate_hz
        inertia = panda.joint_inertia(np.array(p.home))
        errors = _error_filters(p, inertia, dt)
        error_state = [[np.zeros(max(len(a), len(b)) - 1) for b, a in f] for f in errors]
        ext_b, ext_a = signal.butter(1, EXT_FILTER_HZ, fs=sim.rate_hz)
        pole = np.exp(-2 * np.pi * p.ext_noise_hz * dt)
        noise_gain = np.array(p.ext_noise) * np.sqrt(1 - pole**2)
        start_rng = np.random.default_rng([*sim.key, 1])
        noise_state = (pole * start_rng.normal(0.0, p.ext_noise))[None]  # start stationary
        refresh = 1 - np.exp(-HOLD_REFRESH_HZ * dt)
        return cls(
            inertia, errors, error_state, (ext_b, ext_a), np.zeros((1, 7)), pole, noise_gain,
            noise_state, np.array(p.tau_ext_offset), refresh,
        )  # fmt: skip

    def tracking_error(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """e and ė under the unmodelled torques ``u`` (``M ë + D ė + K e = u``)."""
        e, de = np.empty_like(u), np.empty_like(u)
        for j, ((be, ae), (bd, ad)) in enumerate(self.errors):
            state = self.error_state[j]
            e[:, j], state[0] = signal.lfilter(be, ae, u[:, j], zi=state[0])
            de[:, j], state[1] = signal.lfilter(bd, ad, u[:, j], zi=state[1])
        return e, de

    def estimate(self, torque: np.ndarray, rng: np.random.Generator, held: bool) -> np.ndarray:
        """Franka's external-torque estimate of ``torque`` (contact plus model error): filtered,
        with low-frequency noise and the offset, held between refreshes if ``held``."""
        m = len(torque)
        tau_ext: np.ndarray  # scipy's lfilter is untyped
        tau_ext, self.ext_state = signal.lfilter(*self.ext, torque, axis=0, zi=self.ext_state)
        noise, self.noise_state = signal.lfilter(
            [1.0], [1.0, -self.pole], rng.normal(size=(m, 7)) * self.noise_gain, axis=0,
            zi=self.noise_state,
        )  # fmt: skip
        tau_ext += noise + self.offset
        if held:
            tau_ext, self.held = _hold(tau_ext, rng.uniform(size=m) < self.refresh, self.held)
        return tau_ext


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
        return self.seed, robot_key(self.profile.name)

    @property
    def samples(self) -> int:
        return round(self.duration_s * self.rate_hz)

    def chunks(self, size: int = CHUNK_SAMPLES) -> Iterator[SimulatedRun]:
        """The run's messages in log order, about ``size`` at a time (no events or truth)."""
        n, dt = self.samples, 1.0 / self.rate_hz
        state = _Carried.start(self)
        carry: dict[str, np.ndarray] | None = None
        for c, lo in enumerate(range(0, n, size)):
            rng = np.random.default_rng([*self.key, 2, c])
            hi = min(lo + size, n)
            part = self._chunk(rng, state, lo, hi)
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

    def _chunk(
        self, rng: np.random.Generator, state: _Carried, lo: int, hi: int
    ) -> dict[str, np.ndarray]:
        """Samples ``lo``..``hi`` as recorded (dropped ones left out), in sample order.

        The draws from ``rng`` come in one fixed order, so a seed gives the same run."""
        p, m = self.profile, hi - lo
        inertia = state.inertia
        t = np.arange(lo, hi) * (1.0 / self.rate_hz)
        q_d, dq_d, ddq_d = trajectory(self.segments, t)
        tau_contact = contact_torque(self.events, t, q_d, dq_d, ddq_d)

        friction = np.array(p.coulomb) * np.tanh(dq_d / 0.02) + np.array(p.viscous) * dq_d
        u = p.inertia_error * inertia * ddq_d + friction - tau_contact
        stiffness = np.array(p.stiffness)
        u += rng.normal(0.0, 0.1, (m, 7)) * stiffness / stiffness.max()  # unmodelled
        e, de = state.tracking_error(u)
        q = q_d - e + rng.normal(0.0, p.encoder_noise, (m, 7))
        dq = dq_d - de + rng.normal(0.0, 50 * p.encoder_noise, (m, 7))

        cols = panda.frame_columns(q)
        gravity = panda.gravity_torque(cols, payload_kg=p.payload_kg, payload_at=PAYLOAD_AT)
        tau_J_d = gravity + (1 - p.inertia_error) * inertia * ddq_d + stiffness * e
        tau_J_d += np.array(p.damping) * de
        tau_J = tau_J_d - friction + np.array(p.tau_J_offset)
        tau_J = panda.quantize_torque(tau_J + rng.normal(0.0, p.tau_noise, (m, 7)))

        # What the estimate's model gets wrong, then its filter, its noise and its hold.
        model_error = (
            p.friction_error * friction + p.mass_error * gravity + p.inertia_error * inertia * ddq_d
        )
        if self.payload_error_kg:  # the load is mis-set: its weight shows as external
            model_error += panda.gravity_torque(cols, 0.0, self.payload_error_kg, PAYLOAD_AT)
        tau_ext = state.estimate(tau_contact + model_error, rng, self.held)
        stamp, log_ns, keep = self._transport(rng, t, lo, hi)
        part = {
            "stamp_ns": stamp, "log_ns": log_ns, "index": np.arange(lo, hi),
            "q": q, "q_d": q_d, "dq": dq, "dq_d": dq_d, "ddq_d": ddq_d,
            "tau_J": tau_J, "tau_J_d": tau_J_d, "tau_ext": tau_ext,
            "O_T_EE": panda.flange_pose(cols), "time_s": t,
        }  # fmt: skip
        return {k: v[keep] for k, v in part.items()}

    def _transport(
        self, rng: np.random.Generator, t: np.ndarray, lo: int, hi: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(header stamps, receive times, which samples are recorded): stamp jitter, receive
        delay with rare spikes (reorders), and drops."""
        m = hi - lo
        jitter = np.clip(rng.normal(0, 20e3, m), -60e3, 60e3)
        stamp = self.t0_ns + (t * 1e9).astype(np.int64) + jitter.astype(np.int64)
        delay = 200e3 + np.minimum(rng.exponential(100e3, m), 1e6)
        delay += (rng.uniform(size=m) < 5e-4) * rng.uniform(1e6, 3e6, m)
        keep = rng.uniform(size=m) >= 1e-3
        for a, b in self.drops:
            keep[max(a - lo, 0) : max(min(b - lo, m), 0)] = False
        return stamp, stamp + delay.astype(np.int64), keep

    def collect(self) -> SimulatedRun:
        """The whole run in memory (short runs, tests)."""
        parts = list(self.chunks())
        run = _run(
            self.rate_hz, {k: np.concatenate([getattr(p, k) for p in parts]) for k in ARRAYS}
        )
        run.events, run.truth = self.events, self.truth
        return run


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
