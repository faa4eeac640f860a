"""The small dense classifier that turns a 64-d embedding into class scores."""

import torch
from torch import nn

from .base import EMBEDDING_DIM


class Classifier(nn.Module):
    def __init__(self, n_classes: int, hidden: int = 32) -> None:
        super().__init__()
        self.layers = nn.Sequential(
            nn.Linear(EMBEDDING_DIM, hidden), nn.ReLU(), nn.Linear(hidden, n_classes)
        )

    def forward(self, embedding: torch.Tensor) -> torch.Tensor:
        scores: torch.Tensor = self.layers(embedding)  # a Module's call is Any to mypy
        return scores
