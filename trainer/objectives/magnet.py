"""Magnet loss (Rippel et al. 2016; paper II.G), written here: no maintained library has it.

Each class is modelled by K cluster centres (K-means over the training set's embeddings,
refreshed every epoch). For an example r with own-class centre μ(r) (its nearest), with σ²
the variance of all examples around their centres:

    ℓ(r) = max(0, ‖r − μ(r)‖² / 2σ² + α + log Σ_{c ≠ C(r)} Σ_k exp(−‖r − μ_k^c‖² / 2σ²))

which is the paper's −log(e^{−‖r−μ(r)‖²/2σ² − α} / Σ_{c≠C(r)} Σ_k e^{−‖r−μ_k^c‖²/2σ²}) under
its hinge, computed in log space. (The paper prints ‖r + μ‖; the distance is meant.)
"""

from __future__ import annotations

import numpy as np
import torch

from .base import Objective


class MagnetObjective(Objective):
    needs_refresh = True

    def __init__(
        self, n_classes: int, clusters: int = 3, alpha: float = 1.0, seed: int = 0
    ) -> None:
        super().__init__()
        self.n_classes = n_classes
        self.clusters = clusters
        self.alpha = alpha
        self.seed = seed
        self.register_buffer("centres", torch.empty(0))
        self.register_buffer("centre_class", torch.empty(0, dtype=torch.long))

    def refresh(self, embeddings: torch.Tensor, labels: torch.Tensor) -> None:
        """K-means per class on ``embeddings`` (the training set, detached)."""
        from sklearn.cluster import KMeans  # here: scikit-learn takes seconds to import

        data = embeddings.detach().cpu().numpy()
        classes = labels.cpu().numpy()
        centres, owners = [], []
        for c in np.unique(classes):
            members = data[classes == c]
            k = min(self.clusters, len(members))
            km = KMeans(n_clusters=k, n_init=3, random_state=self.seed).fit(members)
            centres.append(km.cluster_centers_)
            owners += [int(c)] * k
        device = embeddings.device
        self.centres = torch.tensor(np.concatenate(centres), dtype=embeddings.dtype, device=device)
        self.centre_class = torch.tensor(owners, dtype=torch.long, device=device)

    def compute(self, embeddings: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        if self.centres.numel() == 0:
            self.refresh(embeddings, labels)  # first batch before any epoch ends
        d2 = torch.cdist(embeddings, self.centres).pow(2)  # (batch, clusters)
        own = self.centre_class[None, :] == labels[:, None]
        if not torch.all(own.any(dim=1)):
            raise ValueError("a label in the batch has no clusters; refresh with all classes")
        d_own = d2.masked_fill(~own, float("inf")).min(dim=1).values
        variance = d_own.sum() / max(len(labels) - 1, 1)
        scale = 1.0 / (2 * variance.clamp(min=1e-8))
        others = (-d2 * scale).masked_fill(own, float("-inf"))
        per_example = d_own * scale + self.alpha + torch.logsumexp(others, dim=1)
        return torch.relu(per_example).mean()
