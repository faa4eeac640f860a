"""The embedding networks are exactly the paper's II.E: layer by layer, and by parameter count."""

from __future__ import annotations

import torch
from torch import nn

from trainer.networks import Classifier, Conv1DNet, Conv2DNet, FaceNet

# The layer lists of section II.E (the ReLUs between layers and FaceNet's dropout aside), as
# (kind, size, kernel): Conv = filters and kernel, Pool = pool size, Dense = neurons.
PAPER = {
    Conv2DNet: [
        ("Conv2d", 64, 4), ("MaxPool2d", 2, None), ("Conv2d", 128, 4), ("MaxPool2d", 2, None),
        ("Flatten", None, None), ("Linear", 400, None), ("Linear", 128, None), ("Linear", 64, None),
    ],
    Conv1DNet: [
        ("Conv1d", 256, 3), ("MaxPool1d", 2, None), ("Conv1d", 128, 4), ("MaxPool1d", 2, None),
        ("Flatten", None, None), ("Linear", 256, None), ("Linear", 64, None),
    ],
    FaceNet: [("Flatten", None, None), ("Linear", 128, None), ("Linear", 128, None),
              ("Linear", 64, None)],
}  # fmt: skip


def layers(network: nn.Module) -> list[tuple[str, int | None, int | None]]:
    out = []
    for m in network.modules():
        if isinstance(m, nn.Conv1d | nn.Conv2d):
            out.append((type(m).__name__, m.out_channels, m.kernel_size[0]))
        elif isinstance(m, nn.MaxPool1d | nn.MaxPool2d):
            size = m.kernel_size if isinstance(m.kernel_size, int) else m.kernel_size[0]
            out.append((type(m).__name__, size, None))
        elif isinstance(m, nn.Linear):
            out.append(("Linear", m.out_features, None))
        elif isinstance(m, nn.Flatten):
            out.append(("Flatten", None, None))
    return out


def test_layers_are_the_papers() -> None:
    for network, expected in PAPER.items():
        assert layers(network()) == expected, network.__name__
    dropouts = [m.p for m in FaceNet().modules() if isinstance(m, nn.Dropout)]
    assert dropouts == [0.1, 0.1]  # "the dropout for the hidden layers is 0.1"


def test_parameter_counts_worked_out_by_hand() -> None:
    """Input 28 × 28 (time × channel); valid convolutions, floor pooling."""
    conv1d = (28 * 3 * 256 + 256) + (256 * 4 * 128 + 128)  # lengths 28 → 26 → 13 → 10 → 5
    conv1d += (128 * 5 * 256 + 256) + (256 * 64 + 64)
    conv2d = (1 * 16 * 64 + 64) + (64 * 16 * 128 + 128)  # sides 28 → 25 → 12 → 9 → 4
    conv2d += (128 * 4 * 4 * 400 + 400) + (400 * 128 + 128) + (128 * 64 + 64)
    facenet = (784 * 128 + 128) + (128 * 128 + 128) + (128 * 64 + 64)
    for network, count in ((Conv1DNet, conv1d), (Conv2DNet, conv2d), (FaceNet, facenet)):
        model = network()
        assert sum(p.numel() for p in model.parameters()) == count, network.__name__
        assert model(torch.randn(3, 28, 28)).shape == (3, 64)
    assert sum(p.numel() for p in Classifier(3).parameters()) == (64 * 32 + 32) + (32 * 3 + 3)
