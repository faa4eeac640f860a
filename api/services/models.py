"""Models as a use case: listing registered models and versions, their files (the deployable,
the plots), predictions, and calibrating a version for a new robot.

Each function is handed the registry it works on (the HTTP app keeps its own, ``deps``), so
no route calls MLflow or torch itself. A model or version that is not there is
UnknownModelError (404); a registry that cannot answer is RegistryUnavailableError (503),
never an empty list.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, TypedDict

from sqlalchemy.orm import Session

from labeling import require_run
from trainer.errors import UnknownModelError

from .errors import UnknownFileError
from .training import registry_for
from .workspace import Workspace

if TYPE_CHECKING:  # torch and MLflow load on first use
    import numpy as np

    from trainer.records import VersionRecord
    from trainer.registry import Registry

PLOTS = ("confusion_matrix.png", "embedding_pca.png", "training_curves.png")


class Predicted(TypedDict):
    """Windows scored by a version (``predict``): a probability per class, and the top one."""

    model: str
    version: int
    classes: list[str]
    probabilities: list[list[float]]
    predicted: list[str]


def model_names(registry: Registry) -> list[str]:
    return registry.names()


def model_versions(registry: Registry, name: str) -> list[VersionRecord]:
    """Every version of ``name``, oldest first, with metrics, lineage and the champion mark."""
    rows = registry.versions(name)
    if not rows:
        raise UnknownModelError(f"no model {name}")
    return rows


def champion_version(registry: Registry, name: str) -> VersionRecord:
    for row in model_versions(registry, name):
        if row["champion"]:
            return row
    raise UnknownModelError(f"model {name} has no champion")


def artifact_file(registry: Registry, name: str, version: int, fmt: str) -> Path:
    """The version's deployable file (``torchscript`` or ``onnx``), local."""
    return registry.artifact(name, version, fmt)


def plot_file(registry: Registry, name: str, version: int, plot: str) -> Path:
    if plot not in PLOTS:
        raise UnknownFileError(f"no plot {plot}; plots are {', '.join(PLOTS)}")
    return registry.plot(name, version, plot)


def predict(registry: Registry, name: str, version: int | None, windows: np.ndarray) -> Predicted:
    """Class probabilities of (n, 784) raw windows by v``version`` of ``name`` (None: the
    champion), through its own artifact: {model, version, classes, probabilities, predicted}."""
    from trainer.evaluate import predict as run_model
    from trainer.export import load
    from trainer.model_ref import ModelRef

    number, _ = registry.version(ModelRef(name, version, None if version else "champion"))
    module, meta = load(registry.artifact(name, number))
    probs, _ = run_model(module, windows.reshape(-1, 28, 28))
    classes = list(meta["classes"])
    return {
        "model": name,
        "version": number,
        "classes": classes,
        "probabilities": probs.round(6).tolist(),
        "predicted": [classes[i] for i in probs.argmax(axis=1)],
    }


def check_calibration(
    registry: Registry,
    session: Session,
    name: str,
    version: int,
    run_id: str,
    start_s: float,
    end_s: float,
) -> None:
    """Refuse a calibration now, before it is queued: an unknown version or run, or a
    stretch too short (what only fitting can tell fails the job instead)."""
    from trainer.calibration import check_span
    from trainer.model_ref import ModelRef

    registry.version(ModelRef(name, version))
    require_run(session, run_id)
    check_span(start_s, end_s)


def calibrate_model(
    ws: Workspace, name: str, version: int | None, run_id: str, start_s: float, end_s: float
) -> dict[str, Any]:  # a job's result, as api/jobs stores it: trainer.records.CalibrationResult
    """A new version of ``name`` (v``version``; None: the champion) calibrated on ``run_id``'s
    contact-free ``start_s``–``end_s``: {model, version, calibrated_on, calibrated_from}.

    The run is checked against the label store first (an unknown one is 404 with the nearest
    ids), then ``trainer.calibrated`` fits and registers on this data dir's tables and registry.
    """
    from trainer.calibrated import calibrate
    from trainer.model_ref import ModelRef

    with ws.reader() as session:
        require_run(session, run_id)
    registry = registry_for(ws.settings)
    number, _ = registry.version(ModelRef(name, version, None if version else "champion"))
    return dict(calibrate(ws.tables, registry, name, number, run_id, start_s, end_s))
