"""Conv1DNet (paper II.E): 1-D convolutions over time, the 28 channels as input features."""

import torch
from torch import nn

from .base import EMBEDDING_DIM, N_CHANNELS, WINDOW_SAMPLES


class Conv1DNet(nn.Module):
    """Conv1D(256, 3) → MaxPool(2) → Conv1D(128, 4) → MaxPool(2) → Dense(256) → Dense(64)."""

    def __init__(self) -> None:
        super().__init__()
        self.features = nn.Sequential(
            nn.Conv1d(N_CHANNELS, 256, kernel_size=3),
            nn.ReLU(),
            nn.MaxPool1d(2),
            nn.Conv1d(256, 128, kernel_size=4),
            nn.ReLU(),
            nn.MaxPool1d(2),
        )
        length = ((WINDOW_SAMPLES - 2) // 2 - 3) // 2  # 28 → 26 → 13 → 10 → 5
        self.head = nn.Sequential(
            nn.Flatten(), nn.Linear(128 * length, 256), nn.ReLU(), nn.Linear(256, EMBEDDING_DIM)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # (batch, time, channel) → (batch, channel, time): convolve along time.
        embedding: torch.Tensor = self.head(self.features(x.transpose(1, 2)))
        return embedding
