"""Replaying a log through the streaming detector, as ``contactlab detect LOG`` does.

Samples go in one message at a time, in the log's order, optionally paced by the log's clock
(``realtime``); each push that completes a window is one timed step. Where the run has labels
(a truth/label file, or the label store's intervals for the run this log ingests as), the
summary adds the protocol's event figures for it (``trainer.events``): the same functions the
protocol scores its test runs with, over the detector's own decisions.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from dataset.errors import BadInputError
from dataset.schema import LABELS
from dataset.window_labels import LabelInterval
from ingest import NoPandaTopicError, plan_log, run_id_for

from .detect import Detector, Event
from .workspace import Workspace

if TYPE_CHECKING:
    from trainer.records import EventSummary

Samples = Iterable[tuple[np.ndarray, np.ndarray]]  # (stamps (n,), channels (n, 28))


@dataclass
class LogSamples:
    """A log's Panda state samples, one message at a time; its run id once read through."""

    path: Path
    topic: str | None = None
    run_id: str | None = None
    messages: int = 0

    def __iter__(self) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        plan = plan_log(self.path, topic=self.topic)
        try:
            if len(plan.runs) > 1:
                names = ", ".join(r.topic.name for r in plan.runs)
                raise NoPandaTopicError(f"{self.path.name}: several Panda topics ({names}): "
                                        "choose one with --topic")  # fmt: skip
            job = plan.runs[0]
            for t, x in job.sample_batches(job.decoder(), None):
                for i in range(len(t)):
                    self.messages += 1
                    yield t[i : i + 1], x[i : i + 1]
            self.run_id = run_id_for(plan.digest.result(), job.topic.name)
        finally:
            plan.close()


@dataclass
class Replay:
    """What a replay measured: step times, events, and how far behind the clock it ran."""

    steps: int = 0
    step_s: list[float] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)
    wall_s: float = 0.0
    log_s: float = 0.0
    lag_s: list[float] = field(default_factory=list)  # realtime: behind the log's clock


def replay(
    detector: Detector,
    samples: Samples,
    *,
    realtime: bool = False,
    on_event: Callable[[Event], None] | None = None,
) -> Replay:
    out = Replay()
    first: int | None = None
    detector.model.warm()
    started, last = 0.0, 0
    for t, x in samples:
        stamp = int(t[-1])
        if first is None:  # the clock starts at the first sample, once the log is open
            first, started = stamp, time.perf_counter()
        last = max(last, stamp)
        due = started + (stamp - first) / 1e9
        if realtime and (wait := due - time.perf_counter()) > 0:
            time.sleep(wait)
        begun = time.perf_counter()
        step = detector.push(t, x)
        if len(step.t_ns):
            out.step_s.append(time.perf_counter() - begun)
        if realtime:
            out.lag_s.append(max(0.0, time.perf_counter() - due))
        _closed(out, step.closed, on_event)
    _closed(out, detector.finish().closed, on_event)
    out.steps = detector.windows
    out.wall_s = time.perf_counter() - started
    out.log_s = 0.0 if first is None else (last - first) / 1e9
    return out


def _closed(out: Replay, events: list[Event], on_event: Callable[[Event], None] | None) -> None:
    for event in events:
        out.events.append(event)
        if on_event:
            on_event(event)


def summary(result: Replay, classes: tuple[str, ...]) -> dict[str, Any]:
    """``{"steps","step_latency_ms":{"p50","p99"},"events":{label:n}}`` (and pacing)."""
    p50, p99 = np.percentile(result.step_s, [50, 99]) * 1e3 if result.step_s else (None, None)
    counts = {c: 0 for c in classes[1:]}
    for event in result.events:
        counts[event.label] += 1
    out: dict[str, Any] = {
        "steps": result.steps,
        "step_latency_ms": {"p50": _ms(p50), "p99": _ms(p99)},
        "events": counts,
        "log_s": round(result.log_s, 3),
        "wall_s": round(result.wall_s, 3),
    }
    if result.lag_s:
        out["lag_ms"] = {"p99": _ms(np.percentile(result.lag_s, 99) * 1e3),
                         "max": _ms(max(result.lag_s) * 1e3)}  # fmt: skip
    return out


def _ms(value: float | None) -> float | None:
    return None if value is None else round(float(value), 4)


def scores(detector: Detector, run_id: str, intervals: Iterable[LabelInterval]) -> EventSummary:
    """The protocol's event figures (failures, false alarms, delay per class) of the replay."""
    from trainer.events import EventCounts, class_intervals, label_classes, score_stream
    from trainer.events import summary as event_summary

    model = detector.model
    spans = class_intervals(intervals, label_classes(model.classes))
    counts = EventCounts()
    for stream, reported in detector.streams(run_id):
        counts.add(score_stream(stream, reported, spans, model.spec.period_ns))
    return event_summary(counts, model.classes)


def file_labels(rows: list[dict[str, object]], run_id: str, name: str) -> list[LabelInterval]:
    """Intervals of a truth/label file (``label_files.read_labels``), checked."""
    out = []
    for i, row in enumerate(rows):
        try:
            start, end, label = int(str(row["start_ns"])), int(str(row["end_ns"])), row["label"]
        except (KeyError, TypeError, ValueError) as err:
            raise BadInputError(f"{name}: interval {i} is not start_ns, end_ns, label") from err
        if label not in LABELS or not start < end:
            raise BadInputError(f"{name}: interval {i} ({label!r}, {start}..{end}) is invalid")
        out.append(LabelInterval(run_id, start, end, str(label)))
    return out


def stored_labels(ws: Workspace, run_id: str) -> list[LabelInterval]:
    """The label store's intervals for a run (none if the log was never ingested)."""
    from labeling import current_labels

    with ws.reader() as session:
        return list(current_labels(session, run_id))
