"""The semi-hard triplet loss as TensorFlow defines it (``tfa.losses.TripletSemiHardLoss``).

The paper's Keras code used that loss. For every anchor–positive pair (a, p) of the batch it
picks one negative: the closest negative farther from a than p ("semi-hard"), or, if there is
none, the farthest negative from a. The loss is the mean over all positive pairs (a ≠ p) of
``max(d(a, p) − d(a, n) + margin, 0)`` on the raw, unnormalised embeddings. TF's default
distance is the plain Euclidean one (``distance_metric="L2"``, the paper's "Euclidean
distances"); ``squared=True`` gives its ``"squared-L2"``.

pytorch-metric-learning has no exact equivalent (its semi-hard miner drops pairs without a
semi-hard negative and its loss averages over mined triplets only), so it is written here. The
(batch, batch, batch) mask is cubic in the batch, never in the dataset.
"""

import torch

from .base import Objective


def pairwise_distances(embeddings: torch.Tensor, squared: bool = False) -> torch.Tensor:
    """Euclidean (or squared) distances, with a zero — and a zero gradient — on the diagonal."""
    d2 = (embeddings[:, None, :] - embeddings[None, :, :]).pow(2).sum(-1)
    if squared:
        return d2
    positive = d2 > 0
    # sqrt has an infinite slope at 0: take it only where the distance is positive.
    return torch.where(positive, d2.clamp(min=1e-16).sqrt(), torch.zeros_like(d2))


class TripletObjective(Objective):
    def __init__(self, margin: float = 1.0, squared: bool = False) -> None:
        super().__init__()
        self.margin = margin
        self.squared = squared

    def compute(self, embeddings: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        d = pairwise_distances(embeddings, self.squared)
        same = labels[:, None] == labels[None, :]
        negative = ~same
        # farther[a, p, n]: n is a negative of a, farther from a than p is.
        farther = negative[:, None, :] & (d[:, None, :] > d[:, :, None])
        big = torch.finfo(d.dtype).max
        closest_farther = d[:, None, :].masked_fill(~farther, big).amin(dim=-1)
        farthest = d.masked_fill(negative.logical_not(), -big).amax(dim=-1)
        # An anchor without negatives gets TF's fallback, the row minimum (its own 0).
        farthest = torch.where(negative.any(dim=-1), farthest, d.amin(dim=-1))
        d_an = torch.where(farther.any(dim=-1), closest_farther, farthest[:, None])
        positives = same & ~torch.eye(len(labels), dtype=torch.bool, device=labels.device)
        if not positives.any():
            return d.sum() * 0.0  # no pair shares a class: nothing to pull together
        return torch.relu(d - d_an + self.margin)[positives].mean()
