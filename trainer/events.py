"""Event-level scores (the paper's Table III), with the detector run causally at stride 1.

A window's class is known once its newest sample has arrived, so a detector scored at stride 1
answers at every sample: its output at time t is the class of the window ending at t. Over a
run's labelled intervals that gives, per contact class, the events it never recognised (no
window touching the event has the event's class), the delay from the labelled onset to the
first window that has it, and the false alarms on windows lying wholly in non-contact time.
Windows at stride 1 are cut from the run's own samples on its grid, segment by segment (the
windows table at its default stride covers every sample of a segment but a short tail).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from dataset.schema import LABEL_TO_CLASS_3, N_CHANNELS, WindowSpec
from dataset.window_labels import LabelInterval

from .records import ClassEvents, EventSummary, Percentiles

NON_CONTACT = 0  # class 0 of every target is non_contact


@dataclass(frozen=True)
class Stream:
    """One segment of a run as stride-1 windows: ``x[i]`` holds samples ``start[i]..t[i]``."""

    run_id: str
    t_ns: np.ndarray  # (n,) newest sample of each window
    start_ns: np.ndarray  # (n,) oldest sample
    x: np.ndarray  # (n, samples, channels): a view over the segment's samples, not a copy


def streams(
    run_id: str, starts_ns: np.ndarray, segments: np.ndarray, features: np.ndarray,
    spec: WindowSpec,
) -> list[Stream]:  # fmt: skip
    """Stride-1 windows of a run, from its stored windows (any stride ≤ the window length)."""
    out = []
    values = features.reshape(len(starts_ns), spec.samples, N_CHANNELS)
    offsets = np.arange(spec.samples, dtype=np.int64) * spec.period_ns
    for segment in np.unique(segments):
        sel = segments == segment
        times = (starts_ns[sel, None] + offsets[None, :]).reshape(-1)
        times, first = np.unique(times, return_index=True)
        samples = values[sel].reshape(-1, N_CHANNELS)[first]
        if len(times) < spec.samples:
            continue
        # Only stretches without holes: a missing grid sample would join windows across it.
        holes = np.flatnonzero(np.diff(times) != spec.period_ns)
        for lo, hi in zip(np.r_[0, holes + 1], np.r_[holes + 1, len(times)], strict=True):
            if hi - lo < spec.samples:
                continue
            view = np.lib.stride_tricks.sliding_window_view(samples[lo:hi], spec.samples, 0)
            out.append(
                Stream(
                    run_id,
                    times[lo + spec.samples - 1 : hi],
                    times[lo : hi - spec.samples + 1],
                    view.transpose(0, 2, 1),
                )
            )
    return out


@dataclass
class EventCounts:
    """Counts summed over runs (and models); ``delays_ms`` per contact class."""

    events: dict[int, int] = field(default_factory=dict)
    failures: dict[int, int] = field(default_factory=dict)
    delays_ms: dict[int, list[float]] = field(default_factory=dict)
    quiet_windows: int = 0  # stride-1 windows wholly in non-contact time
    alarm_windows: int = 0
    alarm_episodes: int = 0  # runs of consecutive alarm windows
    quiet_minutes: float = 0.0

    def add(self, other: EventCounts) -> None:
        for c, n in other.events.items():
            self.events[c] = self.events.get(c, 0) + n
            self.failures[c] = self.failures.get(c, 0) + other.failures.get(c, 0)
            self.delays_ms.setdefault(c, []).extend(other.delays_ms.get(c, []))
        self.quiet_windows += other.quiet_windows
        self.alarm_windows += other.alarm_windows
        self.alarm_episodes += other.alarm_episodes
        self.quiet_minutes += other.quiet_minutes


def score_stream(
    stream: Stream,
    predicted: np.ndarray,
    intervals: Iterable[tuple[int, int, int]],
    period_ns: int,
    *,
    contact_only: bool = False,
) -> EventCounts:
    """Score one stream's stride-1 predictions against its run's intervals (start, end, class).

    ``contact_only``: the detector names no class (the threshold), so any contact is right.
    """
    counts = EventCounts()
    quiet = np.zeros(len(predicted), dtype=bool)
    first, last = stream.start_ns[0], stream.t_ns[-1]
    for start, end, cls in intervals:
        inside = (stream.t_ns >= start) & (stream.start_ns < end)  # a sample in [start, end)
        if cls == NON_CONTACT:
            quiet |= (stream.start_ns >= start) & (stream.t_ns < end)
            continue
        if not (first <= start <= last):  # onset outside this stream: scored where it lies
            continue
        right = predicted != NON_CONTACT if contact_only else predicted == cls
        hits = np.flatnonzero(inside & right)
        counts.events[cls] = counts.events.get(cls, 0) + 1
        counts.failures[cls] = counts.failures.get(cls, 0) + (len(hits) == 0)
        counts.delays_ms.setdefault(cls, [])
        if len(hits):
            counts.delays_ms[cls].append((stream.t_ns[hits[0]] - start) / 1e6)
    alarms = quiet & (predicted != NON_CONTACT)
    counts.quiet_windows = int(quiet.sum())
    counts.alarm_windows = int(alarms.sum())
    # An episode starts at an alarm whose predecessor was no alarm (or not quiet time).
    counts.alarm_episodes = int(np.sum(alarms & ~np.r_[False, alarms[:-1]]))
    counts.quiet_minutes = counts.quiet_windows * period_ns / 60e9
    return counts


def label_classes(classes: tuple[str, ...]) -> dict[str, int]:
    """Each of the five labels' class index under ``classes`` (five labels or three classes)."""
    return {
        label: classes.index(label if label in classes else LABEL_TO_CLASS_3[label])
        for label in LABEL_TO_CLASS_3
    }


def class_intervals(
    labels: Iterable[LabelInterval], label_to_class: dict[str, int]
) -> list[tuple[int, int, int]]:
    """(start, end, class) for each label interval, in time order."""
    return sorted((i.start_ns, i.end_ns, label_to_class[i.label]) for i in labels)


def summary(counts: EventCounts, classes: tuple[str, ...]) -> EventSummary:
    """Failures k/N per contact class, false alarms, and delay p50/p95 (ms) per class and all."""
    per_class: dict[str, ClassEvents] = {}
    every: list[float] = []
    for c in sorted(counts.events):
        delays = counts.delays_ms.get(c, [])
        every += delays
        per_class[classes[c]] = {
            "events": counts.events[c],
            "failures": counts.failures.get(c, 0),
            "delay_ms": _percentiles(delays),
        }
    return {
        "classes": per_class,
        "delay_ms": _percentiles(every),
        "quiet_windows": counts.quiet_windows,
        "alarm_windows": counts.alarm_windows,
        "alarm_episodes": counts.alarm_episodes,
        "quiet_minutes": counts.quiet_minutes,
        "alarms_per_minute": counts.alarm_episodes / counts.quiet_minutes
        if counts.quiet_minutes
        else 0.0,
    }


def _percentiles(values: list[float]) -> Percentiles:
    if not values:
        return {"p50": None, "p95": None}
    p50, p95 = np.percentile(values, [50, 95])
    return {"p50": float(p50), "p95": float(p95)}
