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
    for step in range(steps):
        if objective.needs_refresh and step % 10 == 0:  # magnet: clusters of the embeddings
            with torch.no_grad():
                objective.refresh(net(x), y)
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
        losses = train_linear(objective, x, y)
    assert losses[-1] < 0.5 * losses[0]


def test_triplet_is_zero_when_classes_are_far_apart_and_positive_when_mixed():
    x, y = blobs(10.0)
    assert TripletObjective(margin=0.2)(x, y).item() == 0.0  # no semi-hard triplet remains
    x, y = blobs(0.05)
    assert TripletObjective(margin=0.2)(x, y).item() > 0.0


def semihard_by_hand(x, y, margin, squared):
    """TensorFlow's TripletSemiHardLoss, one anchor-positive pair at a time."""

    def d(i, j):
        if i == j:
            return x[i].sum() * 0.0
        d2 = ((x[i] - x[j]) ** 2).sum()
        return d2 if squared else d2.sqrt()

    terms = []
    n = len(y)
    for a in range(n):
        negatives = [k for k in range(n) if y[k] != y[a]]
        for p in range(n):
            if p == a or y[p] != y[a]:
                continue
            farther = [k for k in negatives if d(a, k) > d(a, p)]
            if farther:
                d_an = min((d(a, k) for k in farther), key=lambda v: v.item())
            elif negatives:
                d_an = max((d(a, k) for k in negatives), key=lambda v: v.item())
            else:
                d_an = x[a].sum() * 0.0
            terms.append(torch.clamp(d(a, p) - d_an + margin, min=0.0))
    return torch.stack(terms).mean()


@pytest.mark.parametrize(("margin", "squared"), [(1.0, False), (0.3, False), (1.0, True)])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_triplet_matches_tensorflows_semihard_loss_by_hand(margin, squared, seed):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(9, 4, generator=g, dtype=torch.float64)
    y = torch.tensor([0, 0, 0, 1, 1, 1, 2, 2, 0])
    fast_x = x.clone().requires_grad_(True)
    slow_x = x.clone().requires_grad_(True)
    fast = TripletObjective(margin=margin, squared=squared)(fast_x, y)
    slow = semihard_by_hand(slow_x, y, margin, squared)
    fast.backward()
    slow.backward()
    assert fast.item() == pytest.approx(slow.item(), rel=1e-12)
    torch.testing.assert_close(fast_x.grad, slow_x.grad, rtol=1e-10, atol=1e-12)


def test_triplet_falls_back_to_the_farthest_negative():
    # On a line: class 0 at 0 and 3, class 1 at 1 and 2; margin 0.5.
    # (0, 1) and (1, 0): d_ap = 3, both negatives are nearer (1 and 2): no semi-hard negative,
    # so the farthest (2) is taken: 3 - 2 + 0.5 = 1.5 each (a miner of semi-hard triplets
    # would drop them). (2, 3) and (3, 2): d_ap = 1, semi-hard negative at 2: 1 - 2 + 0.5 < 0.
    x = torch.tensor([[0.0], [3.0], [1.0], [2.0]], requires_grad=True)
    y = torch.tensor([0, 0, 1, 1])
    loss = TripletObjective(margin=0.5)(x, y)
    assert loss.item() == pytest.approx((1.5 + 1.5 + 0 + 0) / 4)
    loss.backward()
    # x0's share: from (0, 1), d/dx0 (|x1 - x0| - |x3 - x0|) = -1 + 1 = 0; from (1, 0),
    # d/dx0 |x0 - x1| = -1; the mean over four pairs gives -1/4.
    assert x.grad[0].item() == pytest.approx(-0.25)


def test_triplet_uses_the_margin_it_is_given():
    x, y = blobs(0.0, n=4)  # every distance 0-ish: the loss is about the margin itself
    assert TripletObjective(margin=1.0)(x * 0, y).item() == pytest.approx(1.0)
    assert TripletObjective(margin=0.25)(x * 0, y).item() == pytest.approx(0.25)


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
