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

The connection to MLflow and the lookup of a version by reference are ``RegistryClient``'s
(``trainer.registry_client``); what a run holds besides its parameters is ``trainer.mlflow_run``.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

from dataset.manifest import Manifest

from .decision import POLICY_TAG
from .errors import TrainerError, UnknownModelError
from .mlflow_run import flat_metrics, log_dataset, logged_model_id, signature
from .model_ref import CHAMPION, ModelRef, model_name
from .records import Calibration, ComparisonRecord, Evaluation, Metrics, RunParams, VersionRecord
from .registry_client import EXPERIMENT, RegistryClient
from .registry_errors import reaching, refused

if TYPE_CHECKING:
    from mlflow.entities import Run

__all__ = ["ARTIFACTS", "CHAMPION", "EXPERIMENT", "ModelRef", "Registry", "model_name"]

COMPARISON = "comparison"  # model-version tag: the champion gate's verdict, as JSON
EVALUATIONS = "evaluations"  # the experiment of `contactlab evaluate` runs
ARTIFACTS = {"torchscript": "deploy/model.pt", "onnx": "deploy/model.onnx"}


class Registry(RegistryClient):
    @reaching
    def log(
        self,
        *,
        params: RunParams,
        metrics: Metrics,
        manifest: Manifest,
        dataset_path: str,
        artifact: Path,
        plots: list[Path],
        history: dict[str, list[float]],
        target: str,
        comparison: ComparisonRecord | None = None,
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
            mlflow.log_params(dict(params))
            mlflow.log_metrics(flat_metrics(metrics))
            for step, (train_loss, val_loss) in enumerate(
                zip(history.get("train_loss", []), history.get("val_loss", []), strict=False)
            ):
                mlflow.log_metrics({"train_loss": train_loss, "val_loss": val_loss}, step=step)
            mlflow.log_dict(dict(metrics), "metrics.json")
            mlflow.log_dict(dict(manifest), "dataset_manifest.json")
            log_dataset(mlflow, manifest, dataset_path, "training")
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
        run: Run,
        artifact: Path,
        window: dict[str, int],
        metrics: Metrics,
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
            signature=signature(window, metrics["classes"]),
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
        self, name: str, version: int, artifact: Path, calibration: Calibration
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
            mlflow.log_dict(dict(calibration), "calibration.json")
            return self._log_version(name, run, artifact, manifest["window"], metrics, tags)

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
    def versions(self, name: str) -> list[VersionRecord]:
        from mlflow.exceptions import MlflowException

        try:
            rows = self.client.search_model_versions(f"name = '{name}'")
        except MlflowException as err:
            if not refused(err):
                raise
            return []  # a name no filter can hold (a quote in it): no such model
        champion = self.champion(name)
        self._use()
        out: list[VersionRecord] = []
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
    def log_evaluation(self, result: Evaluation, manifest: Manifest, dataset_path: str) -> str:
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
            logged = log_dataset(mlflow, manifest, dataset_path, "evaluation")
            flat = flat_metrics(result["metrics"])
            mlflow.log_metrics(
                {f"{split}_{key}": value for key, value in flat.items()},
                model_id=logged_model_id(mv),  # shown on the model's page, by dataset
                dataset=logged,
            )
            mlflow.log_dict(dict(result["metrics"]), "metrics.json")
        return str(run.info.run_id)
