"""A run's channels between two times, downsampled for plots, from its signal pyramid.

``run_signals`` reads the pyramid level (``dataset.pyramid``) whose points in the range fit
``max_points`` best, and min/max-downsamples that level (tsdownsample, in Rust) when it still
holds more: each output pair carries a bucket's minimum and maximum per channel, so a 30 ms
impact stays visible however far the view is zoomed out. It never reads the windows table.

``signals_from_windows`` is the earlier path, kept as the reference the pyramid is tested and
benchmarked against: it rebuilds the samples from the windows (which overlap: each grid
sample appears in several; the first copy is kept) and buckets them.
"""

from __future__ import annotations

from typing import NotRequired, TypedDict

import numpy as np
import pyarrow as pa
from tsdownsample import MinMaxDownsampler

from .errors import DatasetError
from .pyramid import BUCKET_GROWTH, LEVELS, SignalPyramid
from .schema import CHANNELS, N_CHANNELS, WindowSpec
from .windows import WindowsTable


class Signals(TypedDict):
    """A run's channels over a time range, for a plot (``GET /runs/{id}/signals``)."""

    run_id: str
    start_ns: int
    end_ns: int
    period_ns: int
    downsampled: bool
    t_ns: list[int]
    channels: dict[str, list[float]]  # by channel name, one value per time
    level: NotRequired[int]  # the pyramid level read (``run_signals``)
    bucket_samples: NotRequired[int]  # grid samples per point of that level


# A level is read when its points in the range are at most this many times max_points; the
# Rust downsampler then brings them down. Level k+1 has 16 times fewer points than level k,
# so a read stays under 8 × max_points and above max_points / 2.
READ_FACTOR = 8


def run_signals(
    pyramid: SignalPyramid,
    run_id: str,
    start_ns: int,
    end_ns: int,
    max_points: int,
    *,
    span: tuple[int, int] | None = None,
    windows: WindowsTable | None = None,
) -> Signals:
    """``span``: the run's first and last sample time, to size the part of the range the run
    covers. ``windows``: where to build the pyramid from if the run has none yet (a run
    ingested before the pyramid existed); a range with no points is the only sign of that."""
    if start_ns >= end_ns:
        raise DatasetError(f"start_ns {start_ns} must be before end_ns {end_ns}")
    spec = pyramid.spec
    lo, hi = start_ns, end_ns
    if span is not None:
        lo, hi = max(start_ns, span[0]), min(end_ns, span[1] + 1)
    level = choose_level(max(hi - lo, 0) // spec.period_ns, max_points)
    table = pyramid.read(run_id, level, start_ns, end_ns)
    if table.num_rows == 0 and windows and pyramid.build_from_windows(windows, run_id):
        table = pyramid.read(run_id, level, start_ns, end_ns)
    t = table.column("t_ns").to_numpy()
    x = [table.column(name).to_numpy() for name in CHANNELS]
    downsampled = level > 0
    if len(t) > max_points:
        t, x = reduce_min_max(t, x, max_points)
        downsampled = True
    response = _response(run_id, start_ns, end_ns, spec, downsampled, t, x)
    response["level"], response["bucket_samples"] = level, BUCKET_GROWTH**level
    return response


def _response(
    run_id: str,
    start_ns: int,
    end_ns: int,
    spec: WindowSpec,
    downsampled: bool,
    t: np.ndarray,
    columns: list[np.ndarray],
) -> Signals:
    return {
        "run_id": run_id,
        "start_ns": start_ns,
        "end_ns": end_ns,
        "period_ns": spec.period_ns,
        "downsampled": downsampled,
        "t_ns": t.tolist(),
        "channels": {
            name: v.astype(float).round(6).tolist()
            for name, v in zip(CHANNELS, columns, strict=True)
        },
    }


def choose_level(samples: int, max_points: int) -> int:
    """The finest level whose points over ``samples`` samples fit READ_FACTOR × max_points."""
    for level in range(LEVELS + 1):
        points = samples if level == 0 else 2 * samples // BUCKET_GROWTH**level
        if points <= READ_FACTOR * max_points:
            return level
    return LEVELS


def reduce_min_max(
    t: np.ndarray, x: list[np.ndarray], max_points: int
) -> tuple[np.ndarray, list[np.ndarray]]:
    """At most ``max_points`` points: MinMax per channel over equal bins of points (all
    channels share the bins), each pair at the earliest and latest time any channel chose."""
    n_out = max(max_points - max_points % 2, 2)
    chosen = np.stack([MinMaxDownsampler().downsample(v, n_out=n_out) for v in x])
    pairs = chosen.reshape(len(x), -1, 2)
    out_t = np.stack([t[pairs[:, :, 0]].min(axis=0), t[pairs[:, :, 1]].max(axis=0)], axis=1)
    return out_t.reshape(-1), [v[c] for v, c in zip(x, chosen, strict=True)]


def signals_from_windows(
    windows: WindowsTable, run_id: str, start_ns: int, end_ns: int, max_points: int
) -> Signals:
    """The earlier path: the samples rebuilt from the windows, then bucketed."""
    if start_ns >= end_ns:
        raise DatasetError(f"start_ns {start_ns} must be before end_ns {end_ns}")
    spec: WindowSpec = windows.spec
    table = windows.read_range(run_id, start_ns, end_ns)
    t, x = _samples(table, spec)
    keep = (t >= start_ns) & (t < end_ns)
    t, x = t[keep], x[keep]
    downsampled = len(t) > max_points
    if downsampled:
        t, x = min_max(t, x, max_points)
    columns = [x[:, i] for i in range(N_CHANNELS)]
    return _response(run_id, start_ns, end_ns, spec, downsampled, t, columns)


def _samples(table: pa.Table, spec: WindowSpec) -> tuple[np.ndarray, np.ndarray]:
    if table.num_rows == 0:
        return np.empty(0, np.int64), np.empty((0, N_CHANNELS), np.float32)
    starts = table.column("t_start_ns").to_numpy()
    features = table.column("features").combine_chunks().flatten().to_numpy()
    values = features.reshape(len(starts) * spec.samples, N_CHANNELS)
    times = (starts[:, None] + np.arange(spec.samples)[None, :] * spec.period_ns).reshape(-1)
    times, first = np.unique(times, return_index=True)
    return times, values[first]


def min_max(t: np.ndarray, x: np.ndarray, max_points: int) -> tuple[np.ndarray, np.ndarray]:
    """Two points per bucket and channel: its minimum and maximum, in the order they occur."""
    buckets = max(max_points // 2, 1)
    edges = np.linspace(0, len(t), buckets + 1).astype(int)
    out_t = np.empty(2 * buckets, np.int64)
    out_x = np.empty((2 * buckets, x.shape[1]), x.dtype)
    for b in range(buckets):
        lo, hi = edges[b], max(edges[b + 1], edges[b] + 1)
        chunk = x[lo:hi]
        i_min, i_max = chunk.argmin(axis=0), chunk.argmax(axis=0)
        first_is_min = i_min <= i_max
        cols = np.arange(x.shape[1])
        out_x[2 * b] = np.where(first_is_min, chunk[i_min, cols], chunk[i_max, cols])
        out_x[2 * b + 1] = np.where(first_is_min, chunk[i_max, cols], chunk[i_min, cols])
        out_t[2 * b], out_t[2 * b + 1] = t[lo], t[hi - 1]
    return out_t, out_x
