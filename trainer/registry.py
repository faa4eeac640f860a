"""The model registry: MLflow runs, registered versions, and the ``champion`` alias.

Each training is an MLflow run with its parameters, metrics, plots, the dataset version as a
logged input (name, Delta version, content digest), a model signature, and a registered model
version (``contact-3class`` or ``contact-5class``). The deployable TorchScript file is stored
with the run under ``deploy/model.pt``.

Champion rule (``trainer.gate``): a new version takes the ``champion`` alias if there is none
yet, or if, on the new version's test windows, it is significantly better than the champion by
an exact McNemar test (α = 0.05) and raises no more non-contact false alarms. The comparison
(accuracies, discordant counts, p-value, false alarms, decision) is stored on the version as
the ``comparison`` tag (JSON) and shown with it.
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

from .errors import TrainerError, UnknownModelError

CHAMPION = "champion"
COMPARISON = "comparison"  # model-version tag: the champion gate's verdict, as JSON
EXPERIMENT = "contactlab"


def model_name(target: str) -> str:
    return f"contact-{target}"


@dataclass
class ModelRef:
    name: str
    version: int | None = None  # None: the champion
    alias: str | None = None

    @classmethod
    def parse(cls, text: str) -> ModelRef:
        name, _, rest = text.partition("@")
        if not name:
            raise TrainerError(
                f"bad model reference {text!r}; use NAME, NAME@VERSION or NAME@champion"
            )
        if rest in ("", CHAMPION):
            return cls(name, None, CHAMPION)
        if not rest.isdigit():
            raise TrainerError(f"bad model version {rest!r} in {text!r}")
        return cls(name, int(rest))


class Registry:
    def __init__(self, tracking_uri: str, artifact_root: Path) -> None:
        import logging

        import mlflow
        from mlflow.tracking import MlflowClient

        logging.getLogger("mlflow").setLevel(logging.WARNING)  # keep the CLI's stderr readable
        os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
        self.mlflow = mlflow
        self.uri = tracking_uri
        self.cache_dir = artifact_root.parent / "model-cache"
        self._use()
        self.client = MlflowClient(tracking_uri=tracking_uri, registry_uri=tracking_uri)
        experiment = self.client.get_experiment_by_name(EXPERIMENT)
        if experiment is None:
            artifact_root.mkdir(parents=True, exist_ok=True)
            self.experiment_id = self.client.create_experiment(
                EXPERIMENT, artifact_location=artifact_root.resolve().as_uri()
            )
        else:
            self.experiment_id = experiment.experiment_id

    def _use(self) -> None:
        """Point MLflow's module-level functions (start_run, artifacts) at this registry."""
        self.mlflow.set_tracking_uri(self.uri)
        self.mlflow.set_registry_uri(self.uri)

    def log(
        self,
        *,
        params: dict,
        metrics: dict,
        manifest: dict,
        dataset_path: Path,
        artifact: Path,
        plots: list[Path],
        history: dict,
        target: str,
        comparison: dict | None = None,
    ) -> tuple[str, int, str]:
        """Log one trained model; returns (registered name, version, run id).

        ``comparison`` (the champion gate's verdict) is written with the version, in the same
        call that creates it, so no version is ever seen without it.
        """
        import numpy as np
        import torch
        from mlflow.data.delta_dataset_source import DeltaDatasetSource
        from mlflow.data.meta_dataset import MetaDataset
        from mlflow.models import infer_signature

        self._use()
        mlflow = self.mlflow
        name = model_name(target)
        with mlflow.start_run(experiment_id=self.experiment_id) as run:
            mlflow.log_params(params)
            mlflow.log_metrics(_flat_metrics(metrics))
            for step, (train_loss, val_loss) in enumerate(
                zip(history.get("train_loss", []), history.get("val_loss", []), strict=False)
            ):
                mlflow.log_metrics({"train_loss": train_loss, "val_loss": val_loss}, step=step)
            mlflow.log_dict(metrics, "metrics.json")
            mlflow.log_dict(manifest, "dataset_manifest.json")
            source = DeltaDatasetSource(
                path=str(dataset_path), delta_table_version=manifest["version"] - 1
            )
            mlflow.log_input(
                MetaDataset(
                    source,
                    name=f"{manifest['name']}@{manifest['version']}",
                    digest=manifest["digest"][:36],
                ),
                context="training",
            )
            for plot in plots:
                mlflow.log_artifact(str(plot), "plots")
            mlflow.log_artifact(str(artifact), "deploy")
            scripted = torch.jit.load(str(artifact))
            example = np.zeros((1, 28, 28), dtype=np.float32)
            signature = infer_signature(
                example, scripted(torch.from_numpy(example)).detach().numpy()
            )
            torch_pin = f"torch=={torch.__version__.split('+')[0]}"  # no "+cpu" local label
            info = mlflow.pytorch.log_model(
                scripted,
                name="model",
                signature=signature,
                serialization_format="pickle",
                pip_requirements=[torch_pin],
            )
            version = self.client.create_model_version(
                name=self._ensure_model(name),
                source=info.model_uri,
                run_id=run.info.run_id,
                tags={
                    "dataset": manifest["name"],
                    "dataset_version": str(manifest["version"]),
                    "dataset_digest": manifest["digest"],
                    "accuracy": str(metrics["accuracy"]),
                }
                | ({COMPARISON: json.dumps(comparison)} if comparison else {}),
            )
        return name, int(version.version), run.info.run_id

    def _ensure_model(self, name: str) -> str:
        from mlflow.exceptions import MlflowException

        try:
            self.client.get_registered_model(name)
        except MlflowException:
            self.client.create_registered_model(name, description="contactlab contact classifier")
        return name

    def version(self, ref: ModelRef) -> tuple[int, object]:
        """(version number, MLflow ModelVersion) for a reference; TrainerError if unknown."""
        from mlflow.exceptions import MlflowException

        try:
            if ref.version is None:
                mv = self.client.get_model_version_by_alias(ref.name, CHAMPION)
            else:
                mv = self.client.get_model_version(ref.name, str(ref.version))
        except MlflowException as err:
            raise UnknownModelError(f"no model {ref.name}@{ref.alias or ref.version}") from err
        return int(mv.version), mv

    def champion(self, name: str) -> int | None:
        try:
            return self.version(ModelRef(name, None, CHAMPION))[0]
        except TrainerError:
            return None

    def promote(self, name: str, version: int, reason: str) -> None:
        self.client.set_registered_model_alias(name, CHAMPION, str(version))
        self.client.set_model_version_tag(name, str(version), "promoted", reason)

    def artifact(self, name: str, version: int) -> Path:
        """The version's TorchScript file as a local path (downloaded once, then cached)."""
        return self._cached(name, version, "deploy/model.pt")

    def plot(self, name: str, version: int, plot: str) -> Path:
        return self._cached(name, version, f"plots/{plot}")

    def artifact_uri(self, name: str, version: int) -> str:
        """Where the version's run keeps its artifacts (plots/, deploy/), for people to open."""
        _, mv = self.version(ModelRef(name, version))
        return str(self.client.get_run(mv.run_id).info.artifact_uri)

    def _cached(self, name: str, version: int, artifact_path: str) -> Path:
        cached = self.cache_dir / name / str(version) / artifact_path
        if cached.exists():
            return cached
        _, mv = self.version(ModelRef(name, version))
        self._use()
        cached.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=cached.parent) as tmp:
            local = self.mlflow.artifacts.download_artifacts(
                run_id=mv.run_id, artifact_path=artifact_path, dst_path=tmp
            )
            Path(local).replace(cached)  # atomic: readers never see half a file
        return cached

    def versions(self, name: str) -> list[dict]:
        from mlflow.exceptions import MlflowException

        try:
            rows = self.client.search_model_versions(f"name = '{name}'")
        except MlflowException:
            return []
        champion = self.champion(name)
        self._use()
        out = []
        for mv in sorted(rows, key=lambda m: int(m.version)):
            metrics = json.loads(self.mlflow.artifacts.load_text(f"runs:/{mv.run_id}/metrics.json"))
            out.append(
                {
                    "name": name,
                    "version": int(mv.version),
                    "run_id": mv.run_id,
                    "champion": int(mv.version) == champion,
                    "tags": dict(mv.tags),
                    "metrics": metrics,
                    "comparison": json.loads(mv.tags[COMPARISON])
                    if COMPARISON in mv.tags
                    else None,
                }
            )
        return out


def _flat_metrics(metrics: dict) -> dict[str, float]:
    flat = {"accuracy": metrics["accuracy"], "contact_accuracy": metrics["contact_accuracy"]}
    for cls, row in metrics["per_class"].items():
        for key in ("precision", "recall", "detection_failures", "false_alarms"):
            flat[f"{cls}.{key}"] = float(row[key])
    return flat
