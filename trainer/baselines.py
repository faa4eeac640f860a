"""The two baselines every table carries, fitted on the training folds only.

* ``ThresholdDetector``: contact vs none. A window's score is its largest |Δτ_ext| over
  samples and joints, Δτ_ext being τ_ext less the joint's median on the training non-contact
  windows and divided by that joint's spread there (the joints' noise differs a hundredfold);
  the threshold is the one that maximises contact-vs-none accuracy on the training windows.
  It names no contact class.
* ``TreeBaseline``: scikit-learn's HistGradientBoostingClassifier on simple per-window
  features — per channel the mean, standard deviation, minimum, maximum, last minus first
  sample and largest step — with balanced class weights, as the networks' batches are.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dataset.schema import N_JOINTS

from . import vocabulary
from .data import Windows

TAU_EXT = slice(N_JOINTS, 2 * N_JOINTS)  # channels 8-14
BATCH = 8192


class ThresholdDetector:
    contact_only = True  # predicts 0 (none) or 1 (some contact)

    def fit(self, data: Windows, seed: int = 0) -> ThresholdDetector:
        quiet = data.x[data.y == 0][:, :, TAU_EXT].reshape(-1, N_JOINTS)
        self.offset = np.median(quiet, axis=0)
        self.scale = np.maximum(quiet.std(axis=0), 1e-6)
        scores, contact = self.scores(data.x), data.y != 0
        order = np.argsort(scores)
        s, c = scores[order], contact[order]
        # Threshold between s[i-1] and s[i]: windows i.. are called contact.
        right = np.cumsum(~c) + (c.sum() - np.cumsum(c))  # cut after each window
        right = np.r_[c.sum(), right]  # cut below everything
        # A cut between equal scores cannot be made with ">": only where the score rises.
        possible = np.r_[True, s[1:] > s[:-1], True]
        best = int(np.argmax(np.where(possible, right, -1)))
        self.threshold = -np.inf if best == 0 else float(s[best - 1])
        return self

    def scores(self, x: np.ndarray) -> np.ndarray:
        out = np.empty(len(x), dtype=np.float64)
        for i in range(0, len(x), BATCH):
            tau = np.asarray(x[i : i + BATCH, :, TAU_EXT], dtype=np.float64)
            out[i : i + BATCH] = (np.abs(tau - self.offset) / self.scale).max(axis=(1, 2))
        return out

    def predict(self, x: np.ndarray) -> np.ndarray:
        return (self.scores(x) > self.threshold).astype(np.int64)


def window_features(x: np.ndarray) -> np.ndarray:
    """(n, 6 × channels) simple features of windows (n, samples, channels), in batches."""
    parts = []
    for i in range(0, len(x), BATCH):
        w = np.asarray(x[i : i + BATCH], dtype=np.float32)
        step = np.abs(np.diff(w, axis=1)).max(axis=1)
        parts.append(
            np.concatenate(
                [w.mean(1), w.std(1), w.min(1), w.max(1), w[:, -1] - w[:, 0], step], axis=1
            )
        )
    return np.concatenate(parts) if parts else np.empty((0, 6 * x.shape[2]), np.float32)


class TreeBaseline:
    contact_only = False

    def fit(self, data: Windows, seed: int = 0) -> TreeBaseline:
        from sklearn.ensemble import HistGradientBoostingClassifier

        self.model = HistGradientBoostingClassifier(
            max_iter=100, class_weight="balanced", random_state=seed
        )
        with _one_thread():
            self.model.fit(window_features(data.x), data.y)
        return self

    def predict(self, x: np.ndarray) -> np.ndarray:
        with _one_thread():
            predicted: np.ndarray = self.model.predict(window_features(x)).astype(np.int64)
        return predicted


def _one_thread() -> Any:
    """OpenMP on one thread: on a shared CPU its spinning threads cost more than they give
    (the trees are the same on any thread count)."""
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1, user_api="openmp")


BASELINES: dict[str, type[ThresholdDetector] | type[TreeBaseline]] = dict(
    zip(vocabulary.BASELINES, (ThresholdDetector, TreeBaseline), strict=True)
)
