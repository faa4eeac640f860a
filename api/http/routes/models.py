"""Training jobs and the model registry: versions, metrics, lineage, the artifact, predictions."""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from fastapi import APIRouter, HTTPException
from fastapi.responses import FileResponse

from dataset.versions import get_manifest
from labeling import require_run

from ...jobs import queue
from ...jobs.requests import RECIPE, TrainJob
from ...services.training import registry_for
from ..deps import Admin, ReaderDep, SessionDep, Viewer, WorkspaceDep
from ..schemas import (
    JobAccepted,
    ModelVersionPublic,
    Prediction,
    PredictRequest,
    TrainingRequest,
    WindowPrediction,
    errors,
)

router = APIRouter(tags=["models"])


@router.post("/training-jobs", response_model=JobAccepted, status_code=202, responses=errors(404))
def create_training_job(
    body: TrainingRequest, ws: WorkspaceDep, session: SessionDep, _: Admin
) -> JobAccepted:
    """Train, evaluate and register a model in a background job (progress per epoch).

    The same recipe on the same dataset version is the same job: a retry gets its id.
    """
    manifest = get_manifest(ws.tables, body.dataset, body.version)
    job = TrainJob(body.dataset, manifest["version"], body.model_dump(include=set(RECIPE)))
    job.config()  # refused now, not when the worker gets to it
    return JobAccepted(job_id=queue.enqueue(session, job).id)


def _registry(ws):  # type: ignore[no-untyped-def]
    return registry_for(ws.settings)


@router.get("/models", response_model=list[str])
def list_models(ws: WorkspaceDep, _: Viewer) -> list[str]:
    return sorted(m.name for m in _registry(ws).client.search_registered_models())


@router.get(
    "/models/{name}/versions", response_model=list[ModelVersionPublic], responses=errors(404)
)
def list_model_versions(name: str, ws: WorkspaceDep, _: Viewer) -> list[dict[str, Any]]:
    rows = _registry(ws).versions(name)
    if not rows:
        raise HTTPException(404, f"no model {name}")
    return rows


@router.get("/models/{name}/champion", response_model=ModelVersionPublic, responses=errors(404))
def get_champion(name: str, ws: WorkspaceDep, _: Viewer) -> dict[str, Any]:
    for row in _registry(ws).versions(name):
        if row["champion"]:
            return row
    raise HTTPException(404, f"model {name} has no champion")


@router.get(
    "/models/{name}/versions/{version}/artifact",
    response_class=FileResponse,
    responses=errors(404)
    | {
        200: {
            "content": {"application/octet-stream": {}},
            "description": "TorchScript file: torch.jit.load(f)(x) → probabilities; or ONNX "
            "file: windows (n, 784) → probabilities, embeddings (classes in its metadata)",
        }
    },
)
def get_artifact(
    name: str,
    version: int,
    ws: WorkspaceDep,
    _: Viewer,
    format: Literal["torchscript", "onnx"] = "torchscript",
) -> FileResponse:
    path = _registry(ws).artifact(name, version, format)
    suffix = ".onnx" if format == "onnx" else ".pt"
    return FileResponse(
        path, media_type="application/octet-stream", filename=f"{name}-v{version}{suffix}"
    )


@router.post("/models/{name}/predict", response_model=Prediction, responses=errors(404))
def predict(name: str, body: PredictRequest, ws: WorkspaceDep, _: Viewer) -> Prediction:
    """Windows (row-major 28 × 28 = 784 values each) in, class probabilities out."""
    from trainer.evaluate import predict as run_model
    from trainer.export import load
    from trainer.registry import ModelRef

    registry = _registry(ws)
    number, _mv = registry.version(
        ModelRef(name, body.version, None if body.version else "champion")
    )
    module, meta = load(registry.artifact(name, number))
    x = np.asarray(body.windows, dtype=np.float32)
    if x.ndim != 2 or x.shape[1] != 784 or not np.isfinite(x).all():
        raise HTTPException(422, "windows must be finite lists of 784 values (28 × 28, row-major)")
    probs, _ = run_model(module, x.reshape(-1, 28, 28))
    return Prediction(
        model=name,
        version=number,
        classes=meta["classes"],
        probabilities=probs.round(6).tolist(),
        predicted=[meta["classes"][i] for i in probs.argmax(axis=1)],
    )


PLOTS = ("confusion_matrix.png", "embedding_pca.png", "training_curves.png")


@router.get(
    "/models/{name}/versions/{version}/plots/{plot}",
    response_class=FileResponse,
    responses=errors(404)
    | {200: {"content": {"image/png": {}}, "description": "A plot of the version (PNG)"}},
)
def get_plot(name: str, version: int, plot: str, ws: WorkspaceDep, _: Viewer) -> FileResponse:
    if plot not in PLOTS:
        raise HTTPException(404, f"no plot {plot}; plots are {', '.join(PLOTS)}")
    return FileResponse(_registry(ws).plot(name, version, plot), media_type="image/png")


@router.get(
    "/runs/{run_id}/predictions", response_model=list[WindowPrediction], responses=errors(404)
)
def list_run_predictions(
    run_id: str,
    ws: WorkspaceDep,
    session: ReaderDep,
    _: Viewer,
    model: str = "contact-3class",
    start_ns: int | None = None,
    end_ns: int | None = None,
) -> list[WindowPrediction]:
    """The champion's class for each window of a run in a time range (pre-labelling)."""
    from trainer.evaluate import predict as run_model
    from trainer.export import load
    from trainer.registry import ModelRef

    found = require_run(session, run_id)
    start = found.t_start_ns if start_ns is None else start_ns
    end = found.t_end_ns + 1 if end_ns is None else end_ns
    registry = _registry(ws)
    number, _mv = registry.version(ModelRef(model, None, "champion"))
    module, meta = load(registry.artifact(model, number))
    table = ws.windows.read_range(run_id, start, end)
    if table.num_rows == 0:
        return []
    x = table.column("features").combine_chunks().flatten().to_numpy().reshape(-1, 28, 28)
    probs, _ = run_model(module, x)
    classes = meta["classes"]
    return [
        WindowPrediction(t_start_ns=s, t_end_ns=e, predicted=classes[i], probability=float(p.max()))
        for s, e, i, p in zip(
            table.column("t_start_ns").to_pylist(),
            table.column("t_end_ns").to_pylist(),
            probs.argmax(axis=1),
            probs,
            strict=True,
        )
    ]
