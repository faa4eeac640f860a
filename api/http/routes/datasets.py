"""Dataset versions: build, list, read manifests, download labelled windows."""

from typing import Annotated

from fastapi import APIRouter, Query
from fastapi.responses import Response

from dataset.errors import DatasetError
from dataset.manifest import Manifest as StoredManifest
from dataset.versions import BuildRequest, get_manifest, list_versions, read_version
from dataset.versions import list_datasets as stored_datasets
from labeling import latest_revision, missing_runs

from ...jobs import queue
from ...jobs.requests import BuildJob
from ..deps import Admin, SessionDep, Viewer, WorkspaceDep, bulk_read
from ..payloads import WINDOW_RESPONSES, WindowFormat, windows_response
from ..schemas import (
    INT64_MAX,
    DatasetBuild,
    DatasetPathName,
    DatasetPublic,
    JobAccepted,
    Manifest,
    SplitName,
    errors,
)

router = APIRouter(prefix="/datasets", tags=["datasets"])


@router.post("/{name}/versions", response_model=JobAccepted, status_code=202)
def create_dataset_version(
    name: DatasetPathName, body: DatasetBuild, ws: WorkspaceDep, session: SessionDep, _: Admin
) -> JobAccepted:
    """Build the next version in a background job.

    The job is keyed by the request and the state it reads (windows table version, label
    revision): asking again before anything changed returns the same job.
    """
    runs = tuple(body.runs) if body.runs is not None else None
    if runs and (missing := missing_runs(session, runs)):
        more = f" and {len(missing) - 3} more" if len(missing) > 3 else ""
        raise DatasetError(f"no run {', '.join(missing[:3])}{more}: list the runs with GET /runs")
    request = BuildRequest(name, runs, body.policy, body.split, body.test_fraction, body.seed)
    request.validate()
    job = BuildJob(request, ws.windows.version(), latest_revision(session))
    return JobAccepted(job_id=queue.enqueue(session, job).id)


@router.get("", response_model=list[DatasetPublic])
def list_datasets(ws: WorkspaceDep, _: Viewer) -> list[DatasetPublic]:
    tables = ws.tables
    return [
        DatasetPublic(name=n, latest=Manifest.model_validate(get_manifest(tables, n)))
        for n in stored_datasets(tables)
    ]


@router.get("/{name}/versions", response_model=list[Manifest], responses=errors(404))
def list_dataset_versions(
    name: DatasetPathName, ws: WorkspaceDep, _: Viewer
) -> list[StoredManifest]:
    get_manifest(ws.tables, name)  # 404 for an unknown dataset
    return list_versions(ws.tables, name)


@router.get("/{name}/versions/{version}", response_model=Manifest, responses=errors(404))
def get_dataset_version(
    name: DatasetPathName, version: int, ws: WorkspaceDep, _: Viewer
) -> StoredManifest:
    return get_manifest(ws.tables, name, version)


@router.get(
    "/{name}/versions/{version}/windows",
    response_class=Response,
    responses=WINDOW_RESPONSES | errors(404),
)
async def get_dataset_windows(
    name: DatasetPathName,
    version: int,
    ws: WorkspaceDep,
    _: Viewer,
    split: SplitName | None = None,
    format: WindowFormat = "arrow",
    offset: Annotated[int, Query(ge=0, le=INT64_MAX)] = 0,
    limit: Annotated[int | None, Query(ge=1, le=INT64_MAX, description="default: all")] = None,
) -> Response:
    def read() -> Response:
        table = read_version(ws.tables, name, version, split=split, offset=offset, limit=limit)
        return windows_response(table, format)

    return await bulk_read(ws, read)
