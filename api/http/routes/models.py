"""Training jobs and the model registry: versions, metrics, lineage, the artifact, predictions.

Thin: each route hands the app's registry (``RegistryDep``, opened on first use) to
``api.services.models``, which does the MLflow and torch work."""

from __future__ import annotations

from typing import Annotated, Any, Literal, cast

from fastapi import APIRouter, Query, Request
from fastapi.responses import FileResponse, JSONResponse
from starlette.concurrency import run_in_threadpool

from dataset.versions import get_manifest
from labeling import require_run
from trainer.model_ref import MODEL_VERSION_MAX
from trainer.records import VersionRecord

from ...jobs import queue
from ...jobs.requests import RECIPE, CalibrateJob, RecipeChoice, TrainJob
from ...jobs.scoring import request_scoring
from ...services import models
from ...services.predictions import ready_predictions
from ..deps import Admin, RegistryDep, SessionDep, Viewer, WorkspaceDep
from ..payloads import ARROW_TYPE, predict_windows, window_array
from ..schemas import (
    INT64_MAX,
    INT64_MIN,
    CalibrationRequest,
    JobAccepted,
    ModelVersionPath,
    ModelVersionPublic,
    PathName,
    Prediction,
    PredictionsPending,
    PredictRequest,
    RunPredictions,
    TrainingRequest,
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
    recipe = cast(RecipeChoice, body.model_dump(include=set(RECIPE)))  # the schema checked it
    job = TrainJob(body.dataset, manifest["version"], recipe)
    job.config()  # refused now, not when the worker gets to it
    return JobAccepted(job_id=queue.enqueue(session, job).id)


@router.get("/models", response_model=list[str])
def list_models(_: Viewer, registry: RegistryDep) -> list[str]:
    return models.model_names(registry())


@router.get(
    "/models/{name}/versions", response_model=list[ModelVersionPublic], responses=errors(404)
)
def list_model_versions(name: PathName, _: Viewer, registry: RegistryDep) -> list[VersionRecord]:
    return models.model_versions(registry(), name)


@router.get("/models/{name}/champion", response_model=ModelVersionPublic, responses=errors(404))
def get_champion(name: PathName, _: Viewer, registry: RegistryDep) -> VersionRecord:
    return models.champion_version(registry(), name)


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
    name: PathName,
    version: ModelVersionPath,
    _: Viewer,
    registry: RegistryDep,
    format: Literal["torchscript", "onnx"] = "torchscript",
) -> FileResponse:
    path = models.artifact_file(registry(), name, version, format)
    suffix = ".onnx" if format == "onnx" else ".pt"
    return FileResponse(
        path, media_type="application/octet-stream", filename=f"{name}-v{version}{suffix}"
    )


@router.post(
    "/models/{name}/predict",
    response_model=Prediction,
    responses=errors(404, 422),
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {
                "application/json": {"schema": PredictRequest.model_json_schema()},
                ARROW_TYPE: {"schema": {"description": "a 'features' column, 784 values a row"}},
            },
        }
    },
)
async def predict(
    name: PathName,
    request: Request,
    _: Viewer,
    registry: RegistryDep,
    version: Annotated[
        int | None,
        Query(ge=1, le=MODEL_VERSION_MAX, description="with an Arrow body; default: champion"),
    ] = None,
) -> Prediction:
    """Windows (row-major 28 × 28 = 784 values each, up to 4,096) in, class probabilities out:
    JSON ``{"windows": [...], "version"}``, or an Arrow IPC stream with a ``features`` column."""
    kind = request.headers.get("content-type", "application/json").split(";")[0].strip()
    data = await request.body()  # bounded by BodyLimit: PREDICT_BODY_LIMIT_BYTES
    body = predict_windows(data, kind, version)

    def scored() -> models.Predicted:  # in a thread: the array and the model are CPU work
        return models.predict(registry(), name, body.version, window_array(body.windows))

    return Prediction(**await run_in_threadpool(scored))


@router.get(
    "/models/{name}/versions/{version}/plots/{plot}",
    response_class=FileResponse,
    responses=errors(404)
    | {200: {"content": {"image/png": {}}, "description": "A plot of the version (PNG)"}},
)
def get_plot(
    name: PathName, version: ModelVersionPath, plot: PathName, _: Viewer, registry: RegistryDep
) -> FileResponse:
    path = models.plot_file(registry(), name, version, plot)
    return FileResponse(path, media_type="image/png")


SCORING = {
    202: {
        "model": PredictionsPending,
        "description": "the champion is still scoring the run: the job that does it",
    }
}


@router.get(
    "/runs/{run_id}/predictions",
    response_model=RunPredictions,
    responses=errors(404) | SCORING,
)
def list_run_predictions(
    run_id: PathName,
    ws: WorkspaceDep,
    _: Viewer,
    model: str = "contact-3class",
    start_ns: Annotated[int | None, Query(ge=INT64_MIN, le=INT64_MAX)] = None,
    end_ns: Annotated[int | None, Query(ge=INT64_MIN, le=INT64_MAX)] = None,
) -> Any:
    """The champion's classes over a run as segments (pre-labelling), read from the cache the
    worker fills in the background. A run it has not scored yet: 202 with the job scoring it
    (queued here if none is), and ``Retry-After``; a request never scores a run itself."""
    with ws.reader() as session:
        found = require_run(session, run_id)
    start = found.t_start_ns if start_ns is None else start_ns
    end = found.t_end_ns + 1 if end_ns is None else end_ns
    version, ready = ready_predictions(ws, found, model, start, end)
    if ready is not None:
        return ready
    with ws.session() as session:  # a write turn only for a run that is not scored yet
        job = request_scoring(session, model, version, run_id)
        body = PredictionsPending(
            model=model,
            version=version,
            run_id=run_id,
            job_id=job.id,
            state=job.state,
            progress=job.progress,
        )
    return JSONResponse(body.model_dump(), status_code=202, headers={"Retry-After": "1"})


@router.post(
    "/models/{name}/versions/{version}/calibrations",
    response_model=JobAccepted,
    status_code=202,
    responses=errors(404, 422),
)
def create_calibration(
    name: PathName,
    version: ModelVersionPath,
    body: CalibrationRequest,
    session: SessionDep,
    _: Admin,
    registry: RegistryDep,
) -> JobAccepted:
    """Calibrate a version for a new robot in a background job: a new version, not promoted.

    An unknown version or run, or a stretch too short, is refused now; a stretch outside the
    run or holding contact or motion fails the job, with the reason.
    """
    models.check_calibration(
        registry(), session, name, version, body.run_id, body.start_s, body.end_s
    )
    job = CalibrateJob(name, version, body.run_id, body.start_s, body.end_s)
    return JobAccepted(job_id=queue.enqueue(session, job).id)
