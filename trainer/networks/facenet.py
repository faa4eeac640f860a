"""FaceNet (paper II.E): a multi-layer perceptron, dropout 0.1 on the hidden layers."""

import torch
from torch import nn

from .base import EMBEDDING_DIM, N_CHANNELS, WINDOW_SAMPLES


class FaceNet(nn.Module):
    """Flatten → Dense(128) → Dense(128) → Dense(64)."""

    def __init__(self, dropout: float = 0.1) -> None:
        super().__init__()
        self.layers = nn.Sequential(
            nn.Flatten(),
            nn.Linear(WINDOW_SAMPLES * N_CHANNELS, 128),
            nn.ReLU(),
            nn.Dropout(dropout),
            nn.Linear(128, 128),
            nn.ReLU(),
            nn.Dropout(dropout),
            nn.Linear(128, EMBEDDING_DIM),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        embedding: torch.Tensor = self.layers(x)  # a Module's call is Any to mypy
        return embedding
