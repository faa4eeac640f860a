"""Triplet loss with semi-hard mining over the batch (pytorch-metric-learning)."""

import torch
from pytorch_metric_learning import losses, miners

from .base import Objective


class TripletObjective(Objective):
    """max(d(a, p) − d(a, n) + margin, 0) over the batch's semi-hard triplets."""

    def __init__(self, margin: float = 0.2) -> None:
        super().__init__()
        self.miner = miners.TripletMarginMiner(margin=margin, type_of_triplets="semihard")
        self.loss = losses.TripletMarginLoss(margin=margin)

    def compute(self, embeddings: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        return self.loss(embeddings, labels, self.miner(embeddings, labels))
