"""From decoded samples in log order to fixed windows on a uniform grid, streaming.

``Timeline`` sorts and validates the raw sample stream batch by batch: transport reorders
and repeats stamps a little, which is normal; a clock running backwards by more than a window,
or non-finite values, make the log invalid. ``Windower`` resamples the sorted stream onto the
run's grid (multiples of the period, 5 ms at 200 Hz), ends a segment at every gap, and cuts
windows that never cross a segment boundary. Both hold only a window's worth of samples.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dataset.schema import CHANNEL_GROUPS, N_CHANNELS, N_JOINTS, WindowSpec

from .errors import InvalidLogError

# A source interval longer than this many nominal periods counts dropped messages.
DROPOUT_FACTOR = 1.5
# Intervals used to estimate the source's nominal period before the stats start.
PERIOD_PROBE = 64


@dataclass
class Quality:
    """How well the source log was recorded; stored with the run."""

    messages: int = 0
    duplicates: int = 0
    reordered: int = 0
    source_rate_hz: float = 0.0
    jitter_us: float = 0.0
    dropouts: int = 0
    segments: int = 0
    # Accumulators behind rate and jitter (regular intervals only).
    _n: int = field(default=0, repr=False)
    _sum: float = field(default=0.0, repr=False)
    _sumsq: float = field(default=0.0, repr=False)

    def as_dict(self) -> dict[str, float | int]:
        return {k: v for k, v in self.__dict__.items() if not k.startswith("_")}


class Timeline:
    """Validates and orders samples; emits each only once nothing earlier can still arrive."""

    def __init__(self, window_ns: int) -> None:
        self.window_ns = window_ns
        self.quality = Quality()
        self._pending_t = np.empty(0, np.int64)
        self._pending_x = np.empty((0, N_CHANNELS))
        self._max_seen: int | None = None
        self._last_t: int | None = None
        self._nominal: float | None = None
        self._probe: list[np.ndarray] = []

    @property
    def nominal_period_ns(self) -> float | None:
        """The source's median sample interval, once enough samples have been seen."""
        return self._nominal

    def push(self, t: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if len(t) == 0:
            return self._pending_t[:0], self._pending_x[:0]
        _check_finite(t, x)
        prior = np.maximum.accumulate(np.concatenate([[self._max_seen or t[0]], t[:-1]]))
        back = prior - t
        worst = int(np.argmax(back))
        if back[worst] > self.window_ns:
            raise InvalidLogError(
                f"clock jumps backwards by {back[worst] / 1e6:.1f} ms at t={t[worst]} ns "
                f"(more than a {self.window_ns / 1e6:.0f} ms window): a reset or replayed log"
            )
        self.quality.reordered += int(np.count_nonzero(back > 0))
        self.quality.messages += len(t)
        self._max_seen = int(max(prior[-1], t[-1]))
        all_t = np.concatenate([self._pending_t, t])
        all_x = np.concatenate([self._pending_x, x])
        order = np.argsort(all_t, kind="stable")
        all_t, all_x = all_t[order], all_x[order]
        # Later samples are at most a window older than the newest one seen.
        cut = int(np.searchsorted(all_t, self._max_seen - self.window_ns, side="left"))
        self._pending_t, self._pending_x = all_t[cut:], all_x[cut:]
        return self._emit(all_t[:cut], all_x[:cut])

    def finish(self) -> tuple[np.ndarray, np.ndarray]:
        t, x = self._emit(self._pending_t, self._pending_x)
        self._pending_t, self._pending_x = t[:0], x[:0]
        self._flush_probe()
        return t, x

    def _emit(self, t: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        previous = self._last_t
        keep = np.ones(len(t), bool)
        if len(t):
            keep[1:] = t[1:] != t[:-1]
            if previous is not None:
                keep[0] = t[0] != previous
        self.quality.duplicates += int(len(t) - np.count_nonzero(keep))
        t, x = t[keep], x[keep]
        if len(t):
            edges = np.concatenate([[previous], t]) if previous is not None else t
            self._record_intervals(np.diff(edges))
            self._last_t = int(t[-1])
        return t, x

    def _record_intervals(self, dt: np.ndarray) -> None:
        if self._nominal is None:
            self._probe.append(dt)
            if sum(len(p) for p in self._probe) >= PERIOD_PROBE:
                self._flush_probe()
            return
        q = self.quality
        regular = dt[dt <= DROPOUT_FACTOR * self._nominal]
        q._n += len(regular)
        q._sum += float(regular.sum())
        q._sumsq += float(np.square(regular.astype(np.float64)).sum())
        late = dt[dt > DROPOUT_FACTOR * self._nominal]
        q.dropouts += int(np.maximum(np.rint(late / self._nominal) - 1, 0).sum())
        if q._n:
            mean = q._sum / q._n
            q.source_rate_hz = 1e9 / mean
            q.jitter_us = float(np.sqrt(max(q._sumsq / q._n - mean * mean, 0.0))) / 1e3

    def _flush_probe(self) -> None:
        if self._nominal is not None or not self._probe:
            return
        probe = np.concatenate(self._probe)
        self._probe = []
        if len(probe):
            self._nominal = float(np.median(probe))
            self._record_intervals(probe)


def _check_finite(t: np.ndarray, x: np.ndarray) -> None:
    bad = ~np.isfinite(x)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        group = CHANNEL_GROUPS[col // N_JOINTS]
        raise InvalidLogError(
            f"non-finite value ({x[row, col]}) in {group} joint {col % N_JOINTS + 1} "
            f"at t={t[row]} ns"
        )


@dataclass
class WindowBatch:
    t_start_ns: np.ndarray  # (k,) int64
    segment: np.ndarray  # (k,) int32
    features: np.ndarray  # (k, samples * channels) float32, row-major (time, channel)


class Windower:
    """Resamples sorted samples onto the grid and cuts windows, one segment at a time."""

    def __init__(self, spec: WindowSpec, gap_ns: int) -> None:
        self.spec = spec
        self.gap_ns = gap_ns
        self.grid_samples = 0
        self.segments = 0
        self._carry: tuple[np.ndarray, np.ndarray] | None = None
        self._next_grid = 0
        self._buffer_t = np.empty(0, np.int64)
        self._buffer_x = np.empty((0, N_CHANNELS))
        self._skip = 0  # grid samples to drop before the next window start (stride > length)

    def push(self, t: np.ndarray, x: np.ndarray) -> WindowBatch:
        out: list[WindowBatch] = []
        if len(t) == 0:
            return _concat(out, self.spec)
        if self._carry is not None:
            t = np.concatenate([self._carry[0], t])
            x = np.concatenate([self._carry[1], x])
            starts_new = False
        else:
            starts_new = True
        breaks = np.flatnonzero(np.diff(t) > self.gap_ns) + 1
        bounds = [0, *breaks.tolist(), len(t)]
        for i in range(len(bounds) - 1):
            piece_t, piece_x = t[bounds[i] : bounds[i + 1]], x[bounds[i] : bounds[i + 1]]
            if starts_new or i > 0:
                self._start_segment(int(piece_t[0]))
            self._resample(piece_t, piece_x)
            out.append(self._cut())
        self._carry = (t[-1:], x[-1:])
        return _concat(out, self.spec)

    def _start_segment(self, first_t: int) -> None:
        period = self.spec.period_ns
        self.segments += 1
        self._next_grid = -(-first_t // period) * period  # first grid point at or after it
        self._buffer_t = self._buffer_t[:0]
        self._buffer_x = self._buffer_x[:0]
        self._skip = 0

    def _resample(self, t: np.ndarray, x: np.ndarray) -> None:
        period = self.spec.period_ns
        if self._next_grid > t[-1]:
            return
        grid = np.arange(self._next_grid, int(t[-1]) + 1, period, dtype=np.int64)
        if len(t) == 1:
            values = np.repeat(x, len(grid), axis=0)
        else:
            idx = np.clip(np.searchsorted(t, grid, side="right") - 1, 0, len(t) - 2)
            w = ((grid - t[idx]) / (t[idx + 1] - t[idx]))[:, None]
            values = x[idx] + w * (x[idx + 1] - x[idx])
        self._next_grid = int(grid[-1]) + period
        self.grid_samples += len(grid)
        self._buffer_t = np.concatenate([self._buffer_t, grid])
        self._buffer_x = np.concatenate([self._buffer_x, values])

    def _cut(self) -> WindowBatch:
        spec = self.spec
        skip = min(self._skip, len(self._buffer_t))
        self._skip -= skip
        bt, bx = self._buffer_t[skip:], self._buffer_x[skip:]
        n_windows = 0 if len(bt) < spec.samples else (len(bt) - spec.samples) // spec.stride + 1
        if n_windows == 0:
            self._buffer_t, self._buffer_x = bt, bx
            return _concat([], spec)
        starts = np.arange(n_windows) * spec.stride
        views = np.lib.stride_tricks.sliding_window_view(bx, spec.samples, axis=0)
        # sliding_window_view puts the window axis last: (m, channels, samples).
        features = views[starts].transpose(0, 2, 1).reshape(n_windows, -1).astype(np.float32)
        batch = WindowBatch(bt[starts], np.full(n_windows, self.segments - 1, np.int32), features)
        next_start = int(starts[-1]) + spec.stride
        self._skip = max(0, next_start - len(bt))
        self._buffer_t, self._buffer_x = bt[next_start:], bx[next_start:]
        return batch


def _concat(batches: list[WindowBatch], spec: WindowSpec) -> WindowBatch:
    if not batches:
        width = spec.samples * N_CHANNELS
        return WindowBatch(
            np.empty(0, np.int64), np.empty(0, np.int32), np.empty((0, width), np.float32)
        )
    return WindowBatch(
        np.concatenate([b.t_start_ns for b in batches]),
        np.concatenate([b.segment for b in batches]),
        np.concatenate([b.features for b in batches]),
    )
