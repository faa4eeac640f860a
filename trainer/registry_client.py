"""The registry's connection to MLflow: the tracking URI, the experiments, and looking a
model version up by its reference.

``Registry`` (``trainer.registry``) builds on it with what is logged, listed and promoted.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

from dataset.errors import did_you_mean

from .errors import TrainerError, UnknownModelError
from .model_ref import CHAMPION, ModelRef
from .registry_errors import reaching, refused

if TYPE_CHECKING:
    from mlflow.entities.model_registry import ModelVersion

__all__ = ["EXPERIMENT", "RegistryClient"]

EXPERIMENT = "contactlab"


class RegistryClient:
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
