"""What a registry run holds besides its parameters: the dataset version as a run input, the
pyfunc's signature, and the metrics flattened into MLflow's numbers."""

from __future__ import annotations

from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any

from dataset.manifest import Manifest

from .records import Metrics

if TYPE_CHECKING:
    from mlflow.data.meta_dataset import MetaDataset
    from mlflow.entities.model_registry import ModelVersion
    from mlflow.models import ModelSignature

__all__ = ["flat_metrics", "log_dataset", "logged_model_id", "signature"]


def logged_model_id(mv: ModelVersion) -> str | None:
    """MLflow's logged model behind a version: its source is ``models:/<model id>`` (the SQL
    registry keeps no model_id on the version itself)."""
    source = str(mv.source)
    return source.removeprefix("models:/") if source.startswith("models:/m-") else None


def signature(window: dict[str, int], classes: list[str]) -> ModelSignature:
    """(n, 784) float32 windows in; a probability column per class and ``predicted`` out."""
    import numpy as np
    from mlflow.models import ModelSignature
    from mlflow.types import ColSpec, Schema, TensorSpec

    from dataset.schema import N_CHANNELS

    features = window["samples"] * N_CHANNELS
    outputs: list[ColSpec | TensorSpec] = [ColSpec("float", name) for name in classes]
    return ModelSignature(
        inputs=Schema([TensorSpec(np.dtype(np.float32), (-1, features))]),
        outputs=Schema([*outputs, ColSpec("string", "predicted")]),
    )


def log_dataset(
    mlflow: ModuleType, manifest: Manifest, dataset_path: Path | str, context: str
) -> MetaDataset:
    """Log the dataset version as a run input (window schema, Delta version, digest); return it."""
    import numpy as np
    from mlflow.data.delta_dataset_source import DeltaDatasetSource
    from mlflow.data.meta_dataset import MetaDataset
    from mlflow.types import ColSpec, Schema, TensorSpec

    from dataset.schema import WindowSpec
    from dataset.versions import dataset_schema

    class Source(DeltaDatasetSource):
        # MLflow drops a Delta version that is 0 (falsy): dataset version 1 is Delta version 0.
        def to_dict(self) -> dict[Any, Any]:
            return super().to_dict() | {"delta_table_version": self.delta_table_version}

    columns: list[ColSpec | TensorSpec] = []
    for field in dataset_schema(WindowSpec(**manifest["window"])):
        if field.type.num_fields:  # features: a fixed-size list of float32
            columns.append(TensorSpec(np.dtype(np.float32), (-1, field.type.list_size), field.name))
        else:
            columns.append(TensorSpec(np.dtype(field.type.to_pandas_dtype()), (-1,), field.name))
    delta_version = manifest["version"] - 1  # as dataset.versions.read_version reads it
    # MLflow's MetaDataset leaves Dataset's abstract ``profile`` unimplemented; Dataset is no
    # ABC at run time, so it instantiates: only the stub says abstract.
    dataset = MetaDataset(  # type: ignore[abstract]
        Source(path=str(dataset_path), delta_table_version=delta_version),
        name=f"{manifest['name']}@{manifest['version']}",
        digest=manifest["digest"][:36],
        schema=Schema(columns),
    )
    tags = {"delta_version": str(delta_version), "digest": manifest["digest"]}
    mlflow.log_input(dataset, context=context, tags=tags)
    return dataset


def flat_metrics(metrics: Metrics) -> dict[str, float]:
    flat = {"accuracy": metrics["accuracy"], "contact_accuracy": metrics["contact_accuracy"]}
    for cls, row in metrics["per_class"].items():
        flat[f"{cls}.precision"] = float(row["precision"])
        flat[f"{cls}.recall"] = float(row["recall"])
        flat[f"{cls}.detection_failures"] = float(row["detection_failures"])
        flat[f"{cls}.false_alarms"] = float(row["false_alarms"])
    return flat
