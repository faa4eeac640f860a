"""Each objective against a slow, obvious reference, and on toy problems with known answers."""

from __future__ import annotations

import math

import pytest
import torch

from trainer.objectives import (
    CrossEntropyObjective,
    MagnetObjective,
    PairwiseObjective,
    TripletObjective,
)


def blobs(separation: float, n: int = 30, dim: int = 8, classes: int = 3, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    labels = torch.arange(classes).repeat_interleave(n)
    centres = torch.eye(classes, dim) * separation
    return centres[labels] + 0.1 * torch.randn(len(labels), dim, generator=g), labels


def train_linear(objective, x, y, steps=60, out_dim=8):
    torch.manual_seed(0)
    net = torch.nn.Linear(x.shape[1], out_dim)
    opt = torch.optim.Adam([*net.parameters(), *objective.parameters()], lr=0.05)
    losses = []
    for _ in range(steps):
        loss = objective(net(x), y)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    return losses


def mixed(seed=1):
    """Overlapping classes in 8-d, which a linear map can pull apart (class in dims 0-2)."""
    x, y = blobs(1.0, seed=seed)
    noise = torch.randn(len(y), 8, generator=torch.Generator().manual_seed(seed)) * 2.0
    noise[:, :3] = 0
    return x + noise, y


@pytest.mark.parametrize(
    "make",
    [
        TripletObjective,
        lambda: PairwiseObjective(dim=8),
        lambda: MagnetObjective(3, clusters=2),
        CrossEntropyObjective,
    ],
)
def test_loss_decreases_on_separable_toy_data(make):
    objective = make()
    x, y = mixed()
    if isinstance(objective, CrossEntropyObjective):
        losses = train_linear(objective, x, y, out_dim=3)
    else:
        if isinstance(objective, MagnetObjective):
            objective.refresh(x[:, :8], y)
        losses = train_linear(objective, x, y)
    assert losses[-1] < 0.5 * losses[0]


def test_triplet_is_zero_when_classes_are_far_apart_and_positive_when_mixed():
    x, y = blobs(10.0)
    assert TripletObjective(margin=0.2)(x, y).item() == 0.0  # no semi-hard triplet remains
    x, y = blobs(0.05)
    assert TripletObjective(margin=0.2)(x, y).item() > 0.0


def test_pairwise_matches_a_loop_over_pairs():
    x, y = blobs(1.0, n=5)
    objective = PairwiseObjective(dim=8)
    pos = neg = 0.0
    n_pos = n_neg = 0
    for i in range(len(y)):
        for j in range(i + 1, len(y)):
            logit = objective.head(torch.abs(x[i] - x[j])).item()
            p = 1 / (1 + math.exp(-logit))
            if y[i] == y[j]:
                pos += -math.log(p)
                n_pos += 1
            else:
                neg += -math.log(1 - p)
                n_neg += 1
    expected = pos / (2 * n_pos) + neg / (2 * n_neg)
    assert objective(x, y).item() == pytest.approx(expected, rel=1e-5)


def magnet_by_hand(x, y, centres, owners, alpha):
    """The paper's formula, one example at a time."""
    d_own = []
    for r, c in zip(x, y, strict=True):
        d_own.append(
            min(float(((r - m) ** 2).sum()) for m, o in zip(centres, owners, strict=True) if o == c)
        )
    variance = sum(d_own) / (len(x) - 1)
    total = 0.0
    for r, c, d in zip(x, y, d_own, strict=True):
        num = math.exp(-d / (2 * variance) - alpha)
        den = sum(
            math.exp(-float(((r - m) ** 2).sum()) / (2 * variance))
            for m, o in zip(centres, owners, strict=True)
            if o != c
        )
        total += max(0.0, -math.log(num / den))
    return total / len(x)


def test_magnet_matches_the_formula_by_hand():
    x, y = blobs(0.8, n=6)
    objective = MagnetObjective(3, clusters=2, alpha=1.0)
    objective.refresh(x, y)
    expected = magnet_by_hand(x, y, objective.centres, objective.centre_class.tolist(), 1.0)
    assert objective(x, y).item() == pytest.approx(expected, rel=1e-5)


def test_magnet_is_zero_for_tight_far_clusters_and_positive_for_overlapping_ones():
    tight = MagnetObjective(3, clusters=1, alpha=1.0)
    x, y = blobs(20.0)
    tight.refresh(x, y)
    assert tight(x, y).item() == 0.0  # other classes are hundreds of σ away: hinge is flat
    loose = MagnetObjective(3, clusters=1, alpha=1.0)
    x, y = blobs(0.01)
    loose.refresh(x, y)
    assert loose(x, y).item() > 1.0  # centres coincide: −log(e^{−α}/2) ≈ α + log 2 per example


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match="labels for"):
        TripletObjective()(torch.zeros(4, 8), torch.zeros(3))
    with pytest.raises(ValueError, match=r"\(batch, dim\)"):
        TripletObjective()(torch.zeros(4), torch.zeros(4))
