"""Training data from a dataset version: windows, class targets, normalisation, splits."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from dataset.schema import CLASSES_3, LABEL_TO_CLASS_3, LABELS, N_CHANNELS, WINDOW_SAMPLES
from dataset.storage import TableStore
from dataset.versions import read_version

from .errors import TrainerError

TARGETS = {"3class": CLASSES_3, "5class": LABELS}


@dataclass
class Windows:
    x: np.ndarray  # (n, 28, 28) float32, (time, channel)
    y: np.ndarray  # (n,) int64 class index under the target
    run_ids: np.ndarray  # (n,) str

    def __len__(self) -> int:
        return len(self.y)

    def subset(self, mask: np.ndarray) -> Windows:
        return Windows(self.x[mask], self.y[mask], self.run_ids[mask])


def classes_for(target: str) -> tuple[str, ...]:
    if target not in TARGETS:
        raise TrainerError(f"unknown target {target!r}; choose {', '.join(TARGETS)}")
    return TARGETS[target]


def load_windows(
    tables_dir: TableStore, name: str, version: int, split: str | None, target: str
) -> Windows:
    classes = classes_for(target)
    table = read_version(tables_dir, name, version, split=split)
    n = table.num_rows
    # Chunk by chunk into one numpy array: no combined copy of the column, and none of the
    # table's Arrow memory outlives it (Arrow's pool keeps freed memory unless told).
    x = np.empty((n, WINDOW_SAMPLES, N_CHANNELS), dtype=np.float32)
    offset = 0
    for chunk in table.column("features").chunks:
        values = chunk.flatten().to_numpy().reshape(len(chunk), WINDOW_SAMPLES, N_CHANNELS)
        x[offset : offset + len(chunk)] = values
        offset += len(chunk)
    labels = table.column("label").to_pylist()
    names = [LABEL_TO_CLASS_3[label] for label in labels] if target == "3class" else labels
    y = np.array([classes.index(c) for c in names], dtype=np.int64)
    run_ids = np.array(table.column("run_id").to_pylist(), dtype=object)
    del table
    pa.default_memory_pool().release_unused()
    return Windows(x, y, run_ids)


@dataclass
class Normalizer:
    """Per-channel standardisation fitted on the training split; saved with the model."""

    mean: np.ndarray  # (28,)
    std: np.ndarray  # (28,)

    @classmethod
    def fit(cls, x: np.ndarray) -> Normalizer:
        mean = x.mean(axis=(0, 1))
        std = x.std(axis=(0, 1))
        return cls(mean.astype(np.float32), np.where(std > 1e-8, std, 1.0).astype(np.float32))

    def apply(self, x: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Standardised ``x``, into ``out`` (which may be ``x`` itself) or one new array."""
        out = np.subtract(x, self.mean, out=out, dtype=np.float32)
        out /= self.std
        return out


def carve_validation(train: Windows, fraction: float = 0.2) -> tuple[Windows, Windows]:
    """Hold out whole training runs for model selection, at least two runs left to fit.

    The choice depends only on the set of run ids (the data), never on the training seed, so
    every seed of a recipe is selected on the same windows. Under three runs, windows are held
    out at random instead, drawn from the same run-id digest.
    """
    names = sorted(set(train.run_ids.tolist()))
    digest = hashlib.sha256("\n".join(names).encode()).hexdigest()
    runs = sorted(names, key=lambda r: hashlib.sha256(f"val:{digest}:{r}".encode()).hexdigest())
    if len(runs) >= 3:
        held = set(runs[: min(max(1, round(fraction * len(runs))), len(runs) - 2)])
        mask = np.array([r in held for r in train.run_ids.tolist()], dtype=bool)
    else:
        mask = np.random.default_rng(int(digest[:16], 16)).uniform(size=len(train)) < fraction
    if mask.all() or not mask.any():
        raise TrainerError("too few training windows to hold out a validation set")
    return train.subset(~mask), train.subset(mask)
