"""Training data from a dataset version: windows, class targets, normalisation, splits."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from dataset.schema import LABEL_TO_CLASS_3, N_CHANNELS, TARGET_CLASSES, WINDOW_SAMPLES
from dataset.storage import TableStore
from dataset.versions import ORDER, version_batches

from .errors import TrainerError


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
    if target not in TARGET_CLASSES:
        raise TrainerError(f"unknown target {target!r}; choose {', '.join(TARGET_CLASSES)}")
    return TARGET_CLASSES[target]


def load_windows(
    tables_dir: TableStore, name: str, version: int, split: str | None, target: str
) -> Windows:
    """A split's windows, streamed batch by batch into one array: the features are held once.

    Rows come in the version's stable order (run, segment, start time); a version stored out
    of that order is put in it here, at the cost of one copy of the features.
    """
    classes = classes_for(target)
    # First the small key columns (how many rows, in what order), then the features, batch
    # by batch straight into their place: both passes scan the same files in the same order.
    keys: dict[str, list[np.ndarray]] = {key: [] for key in (*ORDER, "label")}
    for batch in version_batches(tables_dir, name, version, split=split, columns=list(keys)):
        for key in keys:
            keys[key].append(batch.column(key).to_numpy(zero_copy_only=False))
    columns = {k: np.concatenate(v) if v else np.empty(0, object) for k, v in keys.items()}
    n = len(columns["label"])
    x = np.empty((n, WINDOW_SAMPLES, N_CHANNELS), dtype=np.float32)
    offset = 0
    for batch in version_batches(tables_dir, name, version, split=split, columns=["features"]):
        values = batch.column("features").flatten().to_numpy(zero_copy_only=False)
        x[offset : offset + batch.num_rows] = values.reshape(-1, WINDOW_SAMPLES, N_CHANNELS)
        offset += batch.num_rows
    if offset != n:
        raise TrainerError(f"{name}@{version} changed while it was read ({offset} vs {n} rows)")
    order = stable_order(columns["run_id"], columns["segment"], columns["t_start_ns"])
    if order is not None:
        x = x[order]
        columns = {k: v[order] for k, v in columns.items()}
    labels = columns["label"].tolist()
    names = [LABEL_TO_CLASS_3[label] for label in labels] if target == "3class" else labels
    y = np.array([classes.index(c) for c in names], dtype=np.int64)
    pa.default_memory_pool().release_unused()  # Arrow's pool keeps freed memory unless told
    return Windows(x, y, columns["run_id"].astype(object))


def stable_order(
    run_ids: np.ndarray, segments: np.ndarray, starts: np.ndarray
) -> np.ndarray | None:
    """The permutation that sorts rows by (run, segment, start); None if they already are."""
    order = np.lexsort((starts, segments, run_ids.astype(str)))
    return None if np.array_equal(order, np.arange(len(order))) else order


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
        standardised: np.ndarray = np.subtract(x, self.mean, out=out, dtype=np.float32)
        standardised /= self.std
        return standardised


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
