"""The human contacts of a run: their schedule, force envelopes, placement and torque.

Contacts overlap in amplitude and differ in time course: intentional (a hand pushing or
guiding, 0.3-3 s, rising over 50-300 ms, 3-30 N) and incidental (a bump, 20-250 ms, rising in
under 30 ms, 5-90 N), at points spread over the link's surface. After an incidental contact
the arm makes a reflex: a 4 mrad retreat along the force over ``REACTION_S``, which is part of
the collision's signature and therefore of its label (see ``ContactEvent.label_end_s``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dataset.schema import LABELS

from . import panda
from .motion import Segment, trajectory

__all__ = [
    "CONTACT_SHAPES",
    "REACTION_S",
    "ContactEvent",
    "ContactShape",
    "contact_torque",
    "ground_truth",
    "place_contacts",
    "schedule_contacts",
]

REACTION_S = 0.12  # an incidental contact's reflex: its label covers it
REFLEX_RAD = 0.004  # the reflex's retreat (joint-space norm)
# Contact patches in the link's own frame: centre and the link's long axis (forearm, wrist).
LINK_PATCH = {
    5: (np.array([0.0, 0.06, -0.14]), np.array([0.0, 0.0, 1.0])),
    6: (np.array([0.07, -0.03, 0.0]), np.array([1.0, 0.0, 0.0])),
}
LINK_RADIUS = 0.06  # m
PATCH_HALF_LENGTH = 0.06  # m along the axis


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
        force: np.ndarray = self.peak_n * (0.5 - 0.5 * np.cos(np.pi * level))
        if self.kind == "intentional":  # a hand is not a fixture: slow tremor
            force *= 1 + 0.1 * np.sin(2 * np.pi * 1.7 * x)
        return force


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


def place_contacts(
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


def contact_torque(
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
