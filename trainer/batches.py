"""How training and scoring walk the data: class-balanced training batches drawn from the
recipe's generator, and scoring in bounded batches, so memory follows the batch, not the data."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from .data import Normalizer, Windows

EVAL_BATCH = 1024  # windows per forward pass when scoring: bounds memory, not the result


@dataclass(frozen=True, eq=False)  # it holds tensors: == between two would be ambiguous
class Tensors:
    """The fit and validation windows, standardised, with their classes, on the device."""

    x_fit: torch.Tensor
    y_fit: torch.Tensor
    x_val: torch.Tensor
    y_val: torch.Tensor

    @classmethod
    def of(cls, fit: Windows, val: Windows, norm: Normalizer, dev: torch.device) -> Tensors:
        """Standardises ``fit`` and ``val`` in place (they are the caller's copies)."""
        x_fit = torch.from_numpy(norm.apply(fit.x, out=fit.x)).to(dev)
        y_fit = torch.from_numpy(fit.y).to(dev)
        x_val = torch.from_numpy(norm.apply(val.x, out=val.x)).to(dev)
        y_val = torch.from_numpy(val.y).to(dev)
        return cls(x_fit, y_fit, x_val, y_val)


def balanced_batches(
    y: np.ndarray, batch_size: int, rng: np.random.Generator
) -> list[torch.Tensor]:
    """About one pass over ``y`` in batches holding m windows of every class present (as
    pytorch-metric-learning's MPerClassSampler, but drawn from ``rng``, not numpy's global
    state, so a concurrent caller cannot change the order)."""
    present = np.unique(y)
    m = max(2, batch_size // len(present))
    pools = {c: rng.permutation(np.flatnonzero(y == c)) for c in present}
    cursor = dict.fromkeys(present, 0)
    batches = []
    for _ in range(max(1, len(y) // (m * len(present)))):
        batch = []
        for c in present:
            pool = pools[c]
            take = np.take(pool, range(cursor[c], cursor[c] + m), mode="wrap")
            cursor[c] += m
            if cursor[c] >= len(pool):  # a class used up: reshuffle it
                pools[c], cursor[c] = rng.permutation(pool), 0
            batch.append(take)
        batches.append(torch.from_numpy(rng.permutation(np.concatenate(batch))))
    return batches


def embed(network: nn.Module, x: torch.Tensor, batch: int | None = None) -> torch.Tensor:
    """``network(x)`` in eval mode, ``batch`` windows at a time, without gradients."""
    batch = batch or EVAL_BATCH
    network.eval()
    with torch.no_grad():
        return torch.cat([network(x[i : i + batch]) for i in range(0, len(x), batch)])
