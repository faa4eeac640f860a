"""The streaming detector: samples in, a decision every 5 ms, contact events out.

It lives in the application layer because it composes two domain packages that may not import
each other: ingest's one path from samples to windows (``ingest.stream.SampleStream``, here at
stride 1) and a registered model (its artifact loaded as predictions load it, so whatever the
artifact carries — input transform, calibration — applies, and the decision policy recorded
with the version). ``cut`` and ``decide`` are separate so that a server can run the windows of
many streams through the model in one forward pass.

Times are the log's clock. A window is decided at its newest sample ``t``; an event's
``start_ns`` is the ``t`` of the first window that predicted its class, ``first_detected_ns``
the ``t`` at which the policy reported it, ``end_ns`` (exclusive) the ``t`` of the first window
reported otherwise. Samples wait at most ``reorder_ns`` of the log's clock for stragglers, so a
decision about ``t`` is known once a sample stamped ``t + reorder_ns`` has arrived.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dataset.schema import N_CHANNELS, WindowSpec
from ingest.resample import WindowBatch
from ingest.stream import SampleStream
from trainer.decision import Decider, Policy, from_tags
from trainer.events import NON_CONTACT, Stream

from .training import registry_for
from .workspace import Workspace

REORDER_NS = 10_000_000  # transport reorders Panda states by a few ms; wait 10 ms for them


@dataclass
class Model:
    """A registered version, loaded to run: artifact, classes, window layout and policy."""

    name: str
    version: int
    module: Any  # the TorchScript deployable: (n, samples, channels) → probabilities
    classes: tuple[str, ...]
    spec: WindowSpec  # the model's window, at stride 1
    policy: Policy
    tags: dict[str, str] = field(default_factory=dict)  # the version's, as registered

    def warm(self) -> None:
        """A few forward passes first: TorchScript optimises a graph on its first calls."""
        for _ in range(3):
            self.probabilities(np.zeros((1, self.spec.samples * N_CHANNELS), np.float32))

    def probabilities(self, features: np.ndarray) -> np.ndarray:
        import torch

        x = np.require(features, np.float32, ["C", "W"]).reshape(-1, self.spec.samples, N_CHANNELS)
        with torch.inference_mode():
            return np.asarray(self.module(torch.from_numpy(x)).numpy())


def load_model(ws: Workspace, ref: str, policy: Policy | None = None) -> Model:
    """``NAME@V`` or ``NAME@champion``, with its recorded policy unless ``policy`` is given."""
    from trainer.export import load
    from trainer.model_ref import ModelRef

    registry = registry_for(ws.settings)
    parsed = ModelRef.parse(ref)
    version, mv = registry.version(parsed)
    module, meta = load(registry.artifact(parsed.name, version))
    spec = dataclasses.replace(WindowSpec(**meta["window"]), stride=1)
    tags = dict(mv.tags or {})
    chosen = policy or from_tags(tags)
    return Model(parsed.name, version, module, tuple(meta["classes"]), spec, chosen, tags)


@dataclass
class Event:
    label: str
    start_ns: int
    first_detected_ns: int
    end_ns: int | None = None  # None while it lasts
    probability: float = 0.0  # mean probability of its class over its windows
    _sum: float = field(default=0.0, repr=False)
    _windows: int = field(default=0, repr=False)

    def as_dict(self) -> dict[str, Any]:
        return {
            "label": self.label,
            "start_ns": self.start_ns,
            "first_detected_ns": self.first_detected_ns,
            "end_ns": self.end_ns,
            "probability": round(self.probability, 6),
        }


@dataclass
class Step:
    """What one push decided: each window's newest-sample time, predicted and reported class
    (indices), the reported class's probability, and the events it opened and closed."""

    t_ns: np.ndarray
    predicted: np.ndarray
    reported: np.ndarray
    probability: np.ndarray
    opened: list[Event]
    closed: list[Event]


class Detector:
    """One stream through one model. ``keep_trace`` keeps every window's decision (for
    scoring a replayed log against its labels); a server keeps none."""

    def __init__(self, model: Model, *, reorder_ns: int = REORDER_NS, keep_trace: bool = False):
        self.model = model
        self.samples = SampleStream(model.spec, reorder_ns)
        self.windows = 0
        self.open: Event | None = None
        self._decider = Decider(model.policy)
        self._segment = -1
        self._last_t: int | None = None
        self._predicted_since: tuple[int, int] = (NON_CONTACT, 0)  # class, since t
        self._trace: list[list[np.ndarray]] | None = [] if keep_trace else None

    def cut(self, t: np.ndarray, x: np.ndarray) -> WindowBatch:
        """The windows these samples (ns stamps, (n, 28) channels) complete."""
        return self.samples.push(np.asarray(t, np.int64), np.asarray(x, np.float64))

    def decide(self, batch: WindowBatch, probs: np.ndarray) -> Step:
        n = len(batch.t_start_ns)
        t_ns = batch.t_start_ns + (self.model.spec.samples - 1) * self.model.spec.period_ns
        predicted = probs.argmax(axis=1) if n else np.empty(0, np.int64)
        reported = np.empty(n, np.int64)
        opened: list[Event] = []
        closed: list[Event] = []
        for i in range(n):
            t, c = int(t_ns[i]), int(predicted[i])
            if batch.segment[i] != self._segment:  # windows never span a segment's gap
                self._close(closed, self._end_of_segment())
                self._decider = Decider(self.model.policy)
                self._segment = int(batch.segment[i])
                self._predicted_since = (NON_CONTACT, t)
            if c != self._predicted_since[0]:
                self._predicted_since = (c, t)
            r = reported[i] = self._decider.step(c)
            if self.open is not None and self.model.classes.index(self.open.label) != r:
                self._close(closed, t)
            if self.open is None and r != NON_CONTACT:
                since = self._predicted_since[1] if self._predicted_since[0] == r else t
                self.open = Event(self.model.classes[r], since, t)
                opened.append(self.open)
            if self.open is not None:
                self.open._sum += float(probs[i, r])
                self.open._windows += 1
                self.open.probability = self.open._sum / self.open._windows
            self._last_t = t
        self.windows += n
        probability = probs[np.arange(n), reported] if n else np.empty(0)
        if self._trace is not None and n:
            self._trace.append([batch.segment, t_ns, reported])
        return Step(t_ns, predicted, reported, probability, opened, closed)

    def push(self, t: np.ndarray, x: np.ndarray) -> Step:
        batch = self.cut(t, x)
        probs = self.model.probabilities(batch.features) if len(batch.t_start_ns) else _none(self)
        return self.decide(batch, probs)

    def finish(self) -> Step:
        """The windows of the samples still held back, and the last event closed."""
        batch = self.flush()
        probs = self.model.probabilities(batch.features) if len(batch.t_start_ns) else _none(self)
        step = self.decide(batch, probs)
        step.closed += self.end()
        return step

    def flush(self) -> WindowBatch:
        """The windows of the samples still held back (``decide`` them, then ``end``)."""
        return self.samples.finish()

    def end(self) -> list[Event]:
        """The event still open, closed where the stream ends."""
        closed: list[Event] = []
        self._close(closed, self._end_of_segment())
        return closed

    def streams(self, run_id: str = "") -> list[tuple[Stream, np.ndarray]]:
        """Each segment's windows as the protocol scores them, with the reported classes."""
        if not self._trace:
            return []
        segment, t_ns, reported = (np.concatenate(a) for a in zip(*self._trace, strict=True))
        span = (self.model.spec.samples - 1) * self.model.spec.period_ns
        empty = np.empty((0, self.model.spec.samples, N_CHANNELS), np.float32)
        out = []
        for s in np.unique(segment):
            mine = segment == s
            out.append((Stream(run_id, t_ns[mine], t_ns[mine] - span, empty), reported[mine]))
        return out

    def _end_of_segment(self) -> int:
        return 0 if self._last_t is None else self._last_t + self.model.spec.period_ns

    def _close(self, closed: list[Event], end_ns: int) -> None:
        if self.open is not None:
            self.open.end_ns = end_ns
            closed.append(self.open)
            self.open = None


def _none(detector: Detector) -> np.ndarray:
    return np.empty((0, len(detector.model.classes)), np.float32)
