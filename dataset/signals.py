"""A run's channels between two times, rebuilt from its windows and downsampled for plots.

Windows overlap (stride < length), so each grid sample appears in several; the first copy
is kept. Downsampling keeps each bucket's minimum and maximum per channel (in time order), so
a 30 ms impact stays visible however far the view is zoomed out.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pyarrow as pa

from .errors import DatasetError
from .schema import CHANNELS, N_CHANNELS, WindowSpec
from .windows import WindowsTable


def run_signals(
    windows: WindowsTable, run_id: str, start_ns: int, end_ns: int, max_points: int
) -> dict[str, Any]:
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
    return {
        "run_id": run_id,
        "start_ns": start_ns,
        "end_ns": end_ns,
        "period_ns": spec.period_ns,
        "downsampled": downsampled,
        "t_ns": t.tolist(),
        "channels": {
            name: x[:, i].astype(float).round(6).tolist() for i, name in enumerate(CHANNELS)
        },
    }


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
