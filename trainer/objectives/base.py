"""The base of every objective: checks its inputs, then calls the one hook a subclass fills."""

import torch
from torch import nn


class Objective(nn.Module):
    """``forward(embeddings, labels)`` → scalar loss; subclasses implement ``compute``."""

    # Whether the classifier trains with the embedding (cross-entropy) or after it (DML).
    joint_classifier = False
    # Whether ``refresh`` wants the whole training set's embeddings before each epoch.
    needs_refresh = False

    def forward(self, embeddings: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        if embeddings.dim() != 2:
            raise ValueError(f"embeddings must be (batch, dim), got {tuple(embeddings.shape)}")
        if labels.shape != embeddings.shape[:1]:
            raise ValueError(f"{labels.shape[0]} labels for {embeddings.shape[0]} embeddings")
        return self.compute(embeddings, labels.long())

    def compute(self, embeddings: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def refresh(self, embeddings: torch.Tensor, labels: torch.Tensor) -> None:
        """Called with the whole training set's embeddings once per epoch (magnet's clusters)."""
