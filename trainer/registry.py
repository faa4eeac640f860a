"""The model registry: MLflow runs, registered versions, and the ``champion`` alias.

Each training is an MLflow run named for what it trained (``conv1d-triplet-3class-source@1-
seed0``) with its parameters, metrics, plots, the dataset version as a logged input (name,
window schema, Delta version, content digest), and a registered model version
(``contact-3class`` or ``contact-5class``). The deployable is stored with the run twice, as
TorchScript (``deploy/model.pt``) and ONNX (``deploy/model.onnx``); the registered model is a
pyfunc (``trainer/pyfunc_model.py``): (n, 784) windows in, a frame with a probability column
per class name and ``predicted`` out, the class names also in the model's metadata.
Each ``evaluate`` is a run of the ``evaluations`` experiment, tagged with the model version and
the dataset version it scored, which is its input.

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
from typing import TYPE_CHECKING, Any

from dataset.errors import did_you_mean

from .decision import POLICY_TAG
from .errors import TrainerError, UnknownModelError
from .registry_errors import reaching, refused

if TYPE_CHECKING:
    from mlflow.entities.model_registry import ModelVersion

CHAMPION = "champion"
COMPARISON = "comparison"  # model-version tag: the champion gate's verdict, as JSON
EXPERIMENT = "contactlab"
EVALUATIONS = "evaluations"  # the experiment of `contactlab evaluate` runs
ARTIFACTS = {"torchscript": "deploy/model.pt", "onnx": "deploy/model.onnx"}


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
    @reaching
    def __init__(self, tracking_uri: str, artifact_root: Path) -> None:
        import logging

        import mlflow
        from mlflow.tracking import MlflowClient

        logging.getLogger("mlflow").setLevel(logging.WARNING)  # keep the CLI's stderr readable
        os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
        # MLflow retries an unreachable server for about four minutes by default: a request
        # would wait that long for its 503. About 6 s here, unless these are set.
        os.environ.setdefault("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "3")
        os.environ.setdefault("MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR", "1")
        self.mlflow = mlflow
        self.uri = tracking_uri
        self.cache_dir = artifact_root.parent / "model-cache"
        self._use()
        self.client = MlflowClient(tracking_uri=tracking_uri, registry_uri=tracking_uri)
        self.artifact_root = artifact_root
        self.experiment_id = self._experiment(EXPERIMENT, artifact_root)

    def _experiment(self, name: str, artifact_root: Path) -> str:
        experiment = self.client.get_experiment_by_name(name)
        if experiment is not None:
            return str(experiment.experiment_id)
        if self.uri.startswith(("http://", "https://")):  # a server: its artifact store, for all
            return str(self.client.create_experiment(name))
        artifact_root.mkdir(parents=True, exist_ok=True)
        return str(
            self.client.create_experiment(name, artifact_location=artifact_root.resolve().as_uri())
        )

    @reaching
    def experiment(self, name: str) -> str:
        """The id of experiment ``name``, made on first use (its artifacts under its name)."""
        self._use()
        return self._experiment(name, self.artifact_root / name)

    def _use(self) -> None:
        """Point MLflow's module-level functions (start_run, artifacts) at this registry."""
        self.mlflow.set_tracking_uri(self.uri)
        self.mlflow.set_registry_uri(self.uri)

    @reaching
    def log(
        self,
        *,
        params: dict[str, Any],
        metrics: dict[str, Any],
        manifest: dict[str, Any],
        dataset_path: str,
        artifact: Path,
        plots: list[Path],
        history: dict[str, list[float]],
        target: str,
        comparison: dict[str, Any] | None = None,
    ) -> tuple[str, int, str]:
        """Log one trained model; returns (registered name, version, run id).

        ``comparison`` (the champion gate's verdict) is written with the version, in the same
        call that creates it, so no version is ever seen without it.
        """
        self._use()
        mlflow = self.mlflow
        name = model_name(target)
        run_name = (
            f"{params['arch']}-{params['loss']}-{target}-"
            f"{manifest['name']}@{manifest['version']}-seed{params['seed']}"
        )
        with mlflow.start_run(experiment_id=self.experiment_id, run_name=run_name) as run:
            mlflow.log_params(params)
            mlflow.log_metrics(_flat_metrics(metrics))
            for step, (train_loss, val_loss) in enumerate(
                zip(history.get("train_loss", []), history.get("val_loss", []), strict=False)
            ):
                mlflow.log_metrics({"train_loss": train_loss, "val_loss": val_loss}, step=step)
            mlflow.log_dict(metrics, "metrics.json")
            mlflow.log_dict(manifest, "dataset_manifest.json")
            _log_dataset(mlflow, manifest, dataset_path, "training")
            for plot in plots:
                mlflow.log_artifact(str(plot), "plots")
            tags = {
                "dataset": manifest["name"],
                "dataset_version": str(manifest["version"]),
                "dataset_digest": manifest["digest"],
                "accuracy": str(metrics["accuracy"]),
            } | ({COMPARISON: json.dumps(comparison)} if comparison else {})
            version = self._log_version(name, run, artifact, manifest["window"], metrics, tags)
        return name, version, run.info.run_id

    def _log_version(
        self,
        name: str,
        run: Any,
        artifact: Path,
        window: dict[str, Any],
        metrics: dict[str, Any],
        tags: dict[str, str],
    ) -> int:
        """In the active ``run``: the deployable as TorchScript, ONNX and pyfunc, and a new
        registered version of it with ``tags``; its number."""
        import torch

        from .export import export_onnx

        mlflow = self.mlflow
        mlflow.log_artifact(str(artifact), "deploy")
        mlflow.log_artifact(str(export_onnx(artifact, artifact.with_suffix(".onnx"))), "deploy")
        torch_pin = f"torch=={torch.__version__.split('+')[0]}"  # no "+cpu" local label
        info = mlflow.pyfunc.log_model(
            name="model",
            python_model=str(Path(__file__).with_name("pyfunc_model.py")),
            artifacts={"torchscript": str(artifact)},
            signature=_signature(window, metrics["classes"]),
            metadata={"classes": metrics["classes"], "window": window},
            pip_requirements=[torch_pin],
        )
        version = self.client.create_model_version(
            name=self._ensure_model(name),
            source=info.model_uri,
            run_id=run.info.run_id,
            model_id=info.model_id,  # a tracking server refuses a models:/ source without it
            tags=tags,
        )
        return int(version.version)

    @reaching
    def log_calibrated(
        self, name: str, version: int, artifact: Path, calibration: dict[str, Any]
    ) -> int:
        """Register ``artifact``, a calibration of ``name`` v``version``, as a new version of
        the same model: the source run's parameters, metrics and tags, with ``calibrated_on``
        (the run) and ``calibrated_from`` (the version). It is never promoted here."""
        self._use()
        mlflow = self.mlflow
        _, mv = self.version(ModelRef(name, version))
        source = self.client.get_run(str(mv.run_id))
        metrics = json.loads(mlflow.artifacts.load_text(f"runs:/{mv.run_id}/metrics.json"))
        manifest = json.loads(
            mlflow.artifacts.load_text(f"runs:/{mv.run_id}/dataset_manifest.json")
        )
        run_on = calibration["run_id"]
        # The decision policy goes with the model it was chosen for: a calibrated version
        # detects with its source's policy (choosing one on it would score the source's
        # training runs through the new robot's offsets).
        kept = ("dataset", "dataset_version", "dataset_digest", "accuracy", POLICY_TAG)
        tags = {k: v for k, v in mv.tags.items() if k in kept}
        tags |= {"calibrated_on": run_on, "calibrated_from": str(version)}
        run_name = f"{source.info.run_name}-calibrated-on-{run_on}"
        with mlflow.start_run(experiment_id=self.experiment_id, run_name=run_name) as run:
            stretch = f"{calibration['start_s']:g}-{calibration['end_s']:g} s"
            mlflow.log_params(
                source.data.params
                | {"calibrated_on": run_on, "calibrated_from": version}
                | {"calibration_stretch": stretch}
            )
            mlflow.log_dict(metrics, "metrics.json")  # the source's own test split, as it was
            mlflow.log_dict(manifest, "dataset_manifest.json")
            mlflow.log_dict(calibration, "calibration.json")
            return self._log_version(name, run, artifact, manifest["window"], metrics, tags)

    def _ensure_model(self, name: str) -> str:
        from mlflow.exceptions import MlflowException

        try:
            self.client.get_registered_model(name)
        except MlflowException as err:
            if err.error_code != "RESOURCE_DOES_NOT_EXIST":
                raise
            self.client.create_registered_model(name, description="contactlab contact classifier")
        return name

    @reaching
    def version(self, ref: ModelRef) -> tuple[int, ModelVersion]:
        """(version number, MLflow ModelVersion) for a reference; TrainerError if unknown."""
        from mlflow.exceptions import MlflowException

        try:
            if ref.version is None:
                mv = self.client.get_model_version_by_alias(ref.name, CHAMPION)
            else:
                mv = self.client.get_model_version(ref.name, str(ref.version))
        except MlflowException as err:
            if not refused(err):
                raise
            names = self.names()
            hint = "" if ref.name in names else did_you_mean(ref.name, names)
            raise UnknownModelError(
                f"no model {ref.name}@{ref.alias or ref.version}{hint}"
            ) from err
        return int(mv.version), mv

    @reaching
    def names(self) -> list[str]:
        """The registered models' names, sorted."""
        return sorted(m.name for m in self.client.search_registered_models())

    def champion(self, name: str) -> int | None:
        try:
            return self.version(ModelRef(name, None, CHAMPION))[0]
        except TrainerError:
            return None

    @reaching
    def promote(self, name: str, version: int, reason: str) -> None:
        self.client.set_registered_model_alias(name, CHAMPION, str(version))
        self.client.set_model_version_tag(name, str(version), "promoted", reason)

    @reaching
    def artifact(self, name: str, version: int, fmt: str = "torchscript") -> Path:
        """The version's deployable file (TorchScript or ONNX) as a local path (downloaded
        once, then cached); UnknownModelError if the version has none in that format."""
        if fmt not in ARTIFACTS:
            raise TrainerError(f"unknown format {fmt!r}; choose {', '.join(ARTIFACTS)}")
        if fmt != "torchscript":  # versions registered before ONNX have only TorchScript
            _, mv = self.version(ModelRef(name, version))
            assert mv.run_id is not None  # every version here is registered from a run (log)
            stored = {a.path for a in self.client.list_artifacts(mv.run_id, "deploy")}
            if ARTIFACTS[fmt] not in stored:
                raise UnknownModelError(f"{name} v{version} has no {fmt} file")
        return self._cached(name, version, ARTIFACTS[fmt])

    @reaching
    def plot(self, name: str, version: int, plot: str) -> Path:
        return self._cached(name, version, f"plots/{plot}")

    @reaching
    def artifact_uri(self, name: str, version: int) -> str:
        """Where the version's run keeps its artifacts (plots/, deploy/), for people to open."""
        _, mv = self.version(ModelRef(name, version))
        assert mv.run_id is not None  # every version here is registered from a run (log)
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

    @reaching
    def versions(self, name: str) -> list[dict[str, Any]]:
        from mlflow.exceptions import MlflowException

        try:
            rows = self.client.search_model_versions(f"name = '{name}'")
        except MlflowException as err:
            if not refused(err):
                raise
            return []  # a name no filter can hold (a quote in it): no such model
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
                    "recipe": self.client.get_run(mv.run_id).data.params if mv.run_id else {},
                    "metrics": metrics,
                    "comparison": json.loads(mv.tags[COMPARISON])
                    if COMPARISON in mv.tags
                    else None,
                }
            )
        return out

    @reaching
    def log_evaluation(
        self, result: dict[str, Any], manifest: dict[str, Any], dataset_path: str
    ) -> str:
        """Log one ``evaluate`` (``result``: model, version, split, metrics) as a run of the
        ``evaluations`` experiment, the scored dataset version as its input; returns its id."""
        self._use()
        mlflow = self.mlflow
        experiment_id = self._experiment(EVALUATIONS, self.artifact_root / EVALUATIONS)
        model = f"{result['model']}@{result['version']}"
        dataset = f"{manifest['name']}@{manifest['version']}"
        split = result["split"]
        tags = {"model": result["model"], "model_version": str(result["version"])}
        tags |= {"dataset": dataset, "split": split}
        _, mv = self.version(ModelRef(result["model"], result["version"]))
        with mlflow.start_run(
            experiment_id=experiment_id, run_name=f"{model}-on-{dataset}-{split}", tags=tags
        ) as run:
            logged = _log_dataset(mlflow, manifest, dataset_path, "evaluation")
            flat = _flat_metrics(result["metrics"])
            mlflow.log_metrics(
                {f"{split}_{key}": value for key, value in flat.items()},
                model_id=_logged_model_id(mv),  # shown on the model's page, by dataset
                dataset=logged,
            )
            mlflow.log_dict(result["metrics"], "metrics.json")
        return str(run.info.run_id)


def _logged_model_id(mv: Any) -> str | None:
    """MLflow's logged model behind a version: its source is ``models:/<model id>`` (the SQL
    registry keeps no model_id on the version itself)."""
    source = str(mv.source)
    return source.removeprefix("models:/") if source.startswith("models:/m-") else None


def _signature(window: dict[str, Any], classes: list[str]) -> Any:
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


def _log_dataset(
    mlflow: Any, manifest: dict[str, Any], dataset_path: Path | str, context: str
) -> Any:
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


def _flat_metrics(metrics: dict[str, Any]) -> dict[str, float]:
    flat = {"accuracy": metrics["accuracy"], "contact_accuracy": metrics["contact_accuracy"]}
    for cls, row in metrics["per_class"].items():
        for key in ("precision", "recall", "detection_failures", "false_alarms"):
            flat[f"{cls}.{key}"] = float(row[key])
    return flat
