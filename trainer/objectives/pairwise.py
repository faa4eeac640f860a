"""Pairwise (Siamese) loss: sigmoid of a weighted L1 distance, binary cross-entropy.

The two twins are one network (tied weights): every pair of the batch is embedded by it, and
``σ(w · |e_i − e_j| + b)`` is the probability that the pair shares a class.
"""

import torch
import torch.nn.functional as F
from torch import nn

from ..networks import EMBEDDING_DIM
from .base import Objective


class PairwiseObjective(Objective):
    def __init__(self, dim: int = EMBEDDING_DIM) -> None:
        super().__init__()
        self.head = nn.Linear(dim, 1)

    def same_probability_logits(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        logits: torch.Tensor = self.head(torch.abs(a - b))  # a Module's call is Any to mypy
        return logits.squeeze(-1)

    def compute(self, embeddings: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        i, j = torch.triu_indices(len(labels), len(labels), offset=1, device=labels.device)
        same = (labels[i] == labels[j]).float()
        logits = self.same_probability_logits(embeddings[i], embeddings[j])
        # Balance positive and negative pairs: a batch has far more of one than the other.
        n_pos = same.sum().clamp(min=1)
        n_neg = (1 - same).sum().clamp(min=1)
        weight = same / (2 * n_pos) + (1 - same) / (2 * n_neg)
        return F.binary_cross_entropy_with_logits(logits, same, weight=weight, reduction="sum")
