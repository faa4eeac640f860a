"""Conv2DNet (paper II.E): the 28 × 28 window as a one-channel image."""

import torch
from torch import nn

from .base import EMBEDDING_DIM, WINDOW_SAMPLES


class Conv2DNet(nn.Module):
    """Conv2D(64, 4) → MaxPool(2) → Conv2D(128, 4) → MaxPool(2) → Dense 400 → 128 → 64."""

    def __init__(self) -> None:
        super().__init__()
        self.features = nn.Sequential(
            nn.Conv2d(1, 64, kernel_size=4),
            nn.ReLU(),
            nn.MaxPool2d(2),
            nn.Conv2d(64, 128, kernel_size=4),
            nn.ReLU(),
            nn.MaxPool2d(2),
        )
        side = ((WINDOW_SAMPLES - 3) // 2 - 3) // 2  # 28 → 25 → 12 → 9 → 4
        self.head = nn.Sequential(
            nn.Flatten(),
            nn.Linear(128 * side * side, 400),
            nn.ReLU(),
            nn.Linear(400, 128),
            nn.ReLU(),
            nn.Linear(128, EMBEDDING_DIM),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        embedding: torch.Tensor = self.head(self.features(x.unsqueeze(1)))
        return embedding
