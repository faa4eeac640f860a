"""A window's label from plain label intervals, under the manifest's policy.

``majority`` (the default): the label covering at least half of the window, unless a second
one covers a substantial part (then the window is ambiguous: excluded and counted).
``causal``: the label at the window's newest sample, what a real-time detector answers.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from .schema import LABELS, WindowSpec

__all__ = ["SUBSTANTIAL", "LabelInterval", "label_windows"]

# Majority policy: a window is ambiguous when a second label covers at least this much of it.
SUBSTANTIAL = 0.25


@dataclass(frozen=True)
class LabelInterval:
    run_id: str
    start_ns: int
    end_ns: int
    label: str


def label_windows(
    windows: pa.Table, labels: Sequence[LabelInterval], policy: str, spec: WindowSpec
) -> tuple[np.ndarray, int]:
    """Each window's label under ``policy`` ("" where none applies) and the ambiguous count."""
    n = windows.num_rows
    run_ids = windows.column("run_id").to_numpy(zero_copy_only=False)
    starts = windows.column("t_start_ns").to_numpy()
    result = np.full(n, "", dtype=object)
    ambiguous = 0
    by_run: dict[str, list[LabelInterval]] = {}
    for interval in labels:
        by_run.setdefault(interval.run_id, []).append(interval)
    bounds = np.flatnonzero(np.concatenate([[True], run_ids[1:] != run_ids[:-1], [True]]))
    for lo, hi in itertools.pairwise(bounds):
        run_starts = starts[lo:hi]
        intervals = by_run.get(run_ids[lo], [])
        if policy == "causal":
            newest = run_starts + spec.duration_ns - spec.period_ns  # the window's last sample
            for iv in intervals:
                inside = (newest >= iv.start_ns) & (newest < iv.end_ns)
                result[lo:hi][inside] = iv.label
            continue
        coverage = np.zeros((hi - lo, len(LABELS)))
        ends = run_starts + spec.duration_ns
        for iv in intervals:
            overlap = np.minimum(ends, iv.end_ns) - np.maximum(run_starts, iv.start_ns)
            coverage[:, LABELS.index(iv.label)] += np.clip(overlap, 0, None) / spec.duration_ns
        best = coverage.argmax(axis=1)
        top = coverage[np.arange(hi - lo), best]
        second = np.sort(coverage, axis=1)[:, -2]
        majority = top >= 0.5
        unclear = majority & (second >= SUBSTANTIAL)
        ambiguous += int(unclear.sum())
        chosen = majority & ~unclear
        result[lo:hi][chosen] = np.array(LABELS, dtype=object)[best[chosen]]
    return result.astype(str), ambiguous
