"""Confidence intervals by bootstrap over test runs, and paired differences between cells.

Windows of one run are strongly correlated (they overlap, and share a robot state), so the
unit of resampling is the run, not the window. A cell's score is pooled accuracy over every
test window, averaged over its replicates (the seeds: with leave-runs-out folds each seed's
fold models together score every run once). One bootstrap draw resamples runs and replicates
with replacement; the interval is the 2.5th and 97.5th percentile of the draws. A paired
difference draws the *same* runs and replicates for both cells, so what the two share (a
hard run, a lucky fold) cancels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .records import Estimate

DRAWS = 2000


@dataclass(frozen=True)
class ConfidenceInterval:
    """A mean and its 95 % interval."""

    mean: float
    low: float
    high: float

    def as_dict(self) -> Estimate:
        return {"mean": self.mean, "low": self.low, "high": self.high}


def _score(hits: np.ndarray, counts: np.ndarray, reps: np.ndarray, runs: np.ndarray) -> float:
    chosen = hits[np.ix_(reps, runs)]
    return float(np.mean(chosen.sum(axis=1) / counts[runs].sum()))


def _draws(replicates: int, runs: int, draws: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return (
        rng.integers(0, replicates, size=(draws, replicates)),
        rng.integers(0, runs, size=(draws, runs)),
    )


def bootstrap(
    hits: np.ndarray, counts: np.ndarray, draws: int = DRAWS, seed: int = 0
) -> ConfidenceInterval:
    """Mean and 95 % interval of pooled accuracy: ``hits`` (replicates, runs), ``counts``
    (runs,)."""
    return paired(hits, None, counts, draws, seed)


def paired(
    hits_a: np.ndarray,
    hits_b: np.ndarray | None,
    counts: np.ndarray,
    draws: int = DRAWS,
    seed: int = 0,
) -> ConfidenceInterval:
    """Score of a minus score of b (or of a alone) on the same resampled runs and replicates."""
    n_reps, n_runs = hits_a.shape
    if hits_b is not None and hits_b.shape != hits_a.shape:
        raise ValueError(f"paired cells differ in shape: {hits_a.shape} vs {hits_b.shape}")
    every_rep, every_run = np.arange(n_reps), np.arange(n_runs)

    def stat(reps: np.ndarray, runs: np.ndarray) -> float:
        value = _score(hits_a, counts, reps, runs)
        return value - _score(hits_b, counts, reps, runs) if hits_b is not None else value

    rep_draws, run_draws = _draws(n_reps, n_runs, draws, seed)
    values = np.array([stat(r, u) for r, u in zip(rep_draws, run_draws, strict=True)])
    low, high = np.percentile(values, [2.5, 97.5])
    return ConfidenceInterval(stat(every_rep, every_run), float(low), float(high))
