"""Samples to windows, the one path ingest and the streaming detector share.

``SampleStream`` chains ``Timeline`` (order, validate) and ``Windower`` (resample, cut), and
holds samples back only until the source period is known, since the period sets the gap that
ends a segment. Ingest uses it at the table's stride over a whole log; the detector at stride 1,
a sample at a time, with a reorder horizon of a few milliseconds instead of a whole window, so
that a sample waits no longer than transport can reorder it. ``window_channels`` turns the six joint
vectors of a Panda state message into the 28 window channels, ``message_channels`` the fields
of one message, as a client sends them.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from dataset.schema import N_CHANNELS, N_JOINTS, WindowSpec

from .errors import InvalidLogError
from .resample import Quality, Timeline, WindowBatch, Windower, _concat
from .shapes import SHAPES, shape_for

# A gap longer than this many grid periods (or source periods, whichever is longer) ends a segment.
GAP_PERIODS = 3
# ... and so does any gap longer than this, whatever the source rate: interpolating across
# more than a contact's duration invents a signal (a log sampled hourly has no "gaps" otherwise).
MAX_GAP_NS = 50_000_000


def gap_ns(spec: WindowSpec, nominal_ns: float) -> int:
    """The silence that ends a segment, for a source sampled every ``nominal_ns``."""
    return min(int(GAP_PERIODS * max(spec.period_ns, nominal_ns)), MAX_GAP_NS)


class SampleStream:
    """Sorted, validated, resampled windows from samples pushed in arrival order.

    ``reorder_ns`` is how far behind the newest sample another may still arrive (and how far
    back the clock may jump before the stream is refused): a window, for ingest.
    """

    def __init__(self, spec: WindowSpec, reorder_ns: int | None = None) -> None:
        self.spec = spec
        self.timeline = Timeline(spec.duration_ns if reorder_ns is None else reorder_ns)
        self.windower: Windower | None = None
        self._pending: list[tuple[np.ndarray, np.ndarray]] = []
        self.first_ns: int | None = None  # the oldest and newest samples passed on, sorted
        self.last_ns: int | None = None

    @property
    def quality(self) -> Quality:
        return self.timeline.quality

    @property
    def segments(self) -> int:
        return 0 if self.windower is None else self.windower.segments

    @property
    def grid_samples(self) -> int:
        return 0 if self.windower is None else self.windower.grid_samples

    def push(self, t: np.ndarray, x: np.ndarray) -> WindowBatch:
        """Windows completed by these samples (times in ns, (n, 28) channels)."""
        return self._window(*self.timeline.push(t, x), final=False)

    def finish(self) -> WindowBatch:
        """Windows completed by the samples still held; the stream's counts are final."""
        batch = self._window(*self.timeline.finish(), final=True)
        self.quality.segments = self.segments
        return batch

    def _window(self, t: np.ndarray, x: np.ndarray, final: bool) -> WindowBatch:
        if len(t):
            self.first_ns = int(t[0]) if self.first_ns is None else self.first_ns
            self.last_ns = int(t[-1])
        if self.windower is None:
            self._pending.append((t, x))
            nominal = self.timeline.nominal_period_ns
            if nominal is None and not final:
                return _concat([], self.spec)
            self.windower = Windower(self.spec, gap_ns(self.spec, nominal or self.spec.period_ns))
            held, self._pending = self._pending, []
            return _concat([self.windower.push(*p) for p in held], self.spec)
        return self.windower.push(t, x)


def window_channels(vectors: np.ndarray) -> np.ndarray:
    """(n, 6, 7) tau_J, tau_ext, q, q_d, dq, dq_d → (n, 28) tau_J, tau_ext, e, e_dot."""
    x = np.empty((len(vectors), N_CHANNELS))
    x[:, 0:N_JOINTS] = vectors[:, 0]
    x[:, 7:14] = vectors[:, 1]
    x[:, 14:21] = vectors[:, 3] - vectors[:, 2]  # e = q_d - q
    x[:, 21:28] = vectors[:, 5] - vectors[:, 4]  # e_dot = dq_d - dq
    return x


def message_channels(msgtype: str, message: Mapping[str, Any]) -> np.ndarray:
    """The 28 channels of one Panda state message given as its fields (nested mappings, as
    JSON gives them: ``{"tau_J": [...], ...}`` or ``{"measured_joint_state": {...}}``)."""
    shape = shape_for(msgtype)
    if shape is None:
        known = ", ".join(SHAPES)
        raise InvalidLogError(f"not a Panda state message type: {msgtype!r}; known: {known}")
    vectors = np.empty((1, len(shape.fields), N_JOINTS))
    for i, path in enumerate(shape.fields.values()):
        value: Any = message
        for part in path.split("."):
            if not isinstance(value, Mapping) or part not in value:
                raise InvalidLogError(f"{msgtype} message without field {path}")
            value = value[part]
        try:
            vectors[0, i] = np.asarray(value, np.float64)
        except (TypeError, ValueError) as err:
            raise InvalidLogError(f"{msgtype} field {path} is not {N_JOINTS} numbers") from err
    row: np.ndarray = window_channels(vectors)[0]
    return row
