"""The baseline: the same network trained with plain cross-entropy through the classifier."""

import torch
import torch.nn.functional as F

from .base import Objective


class CrossEntropyObjective(Objective):
    """Scores come from the classifier trained jointly with the embedding network."""

    joint_classifier = True

    def compute(self, logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        return F.cross_entropy(logits, labels)
