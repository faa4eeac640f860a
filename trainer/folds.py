"""Leave-runs-out folds: every run is tested exactly once, and every cell sees the same folds.

The assignment depends only on the set of run ids (a digest of them orders the runs, which are
then dealt round-robin), never on a seed or on the cell being trained, so two cells — or two
machines — given the same runs and fold count get the same folds.
"""

from __future__ import annotations

import hashlib

from .errors import TrainerError


def assign_folds(run_ids: list[str] | set[str], k: int) -> dict[str, int]:
    """{run id: fold in 0..k-1}; fold sizes differ by at most one run."""
    runs = sorted(set(run_ids))
    if k < 2:
        raise TrainerError(f"--folds must be at least 2, not {k}")
    if len(runs) < k:
        raise TrainerError(f"{k} folds need at least {k} runs; the dataset has {len(runs)}")
    digest = hashlib.sha256("\n".join(runs).encode()).hexdigest()
    order = sorted(runs, key=lambda r: hashlib.sha256(f"fold:{digest}:{r}".encode()).hexdigest())
    return {run: i % k for i, run in enumerate(order)}


def fold_runs(folds: dict[str, int], fold: int) -> tuple[list[str], list[str]]:
    """(training runs, test runs) of one fold."""
    train = sorted(r for r, f in folds.items() if f != fold)
    test = sorted(r for r, f in folds.items() if f == fold)
    return train, test
