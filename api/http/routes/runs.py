"""Runs: upload and ingest, metadata, signals for plotting, label intervals, windows."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Request
from fastapi.responses import Response
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool

from dataset.pyramid import SignalPyramid
from dataset.schema import CONTACT_LABELS
from dataset.signals import run_signals
from labeling import (
    Interval,
    LabelRevision,
    Run,
    UnknownLabelError,
    add_label,
    current_labels,
    label_history,
    require_run,
)
from labeling import delete_label as delete_interval
from labeling import list_runs as stored_runs
from labeling import update_label as update_interval

from ...jobs.finish_upload import store_and_submit
from ...services.label_files import MEDIA_TYPES, LabelFormat, label_rows, write_labels
from ..deps import Labeler, ReaderDep, Viewer, WorkspaceDep, bulk_read, written
from ..multipart import FIELDS, receive_upload
from ..payloads import WINDOW_RESPONSES, WindowFormat, windows_response
from ..schemas import (
    INT64_MAX,
    INT64_MIN,
    JobAccepted,
    LabelCreate,
    LabelPublic,
    LabelRevisionPublic,
    LabelUpdate,
    PathName,
    RunPublic,
    Signals,
    errors,
)

router = APIRouter(prefix="/runs", tags=["runs"])


def _public(run: Run, labelled_ns: int) -> RunPublic:
    span = max(run.t_end_ns - run.t_start_ns, 1)
    return RunPublic.model_validate(run).model_copy(
        update={"labelled_fraction": round(min(labelled_ns / span, 1.0), 4)}
    )


@router.get("", response_model=list[RunPublic])
def list_runs(session: ReaderDep, _: Viewer) -> list[RunPublic]:
    covered: dict[str, int] = {}
    for interval in current_labels(session):
        covered[interval.run_id] = (
            covered.get(interval.run_id, 0) + interval.end_ns - interval.start_ns
        )
    return [_public(r, covered.get(r.run_id, 0)) for r in stored_runs(session)]


@router.get("/{run_id}", response_model=RunPublic, responses=errors(404))
def get_run(run_id: PathName, session: ReaderDep, _: Viewer) -> RunPublic:
    labelled = sum(i.end_ns - i.start_ns for i in current_labels(session, run_id))
    return _public(require_run(session, run_id), labelled)


# The form is read by the route itself, as a stream, so FastAPI is told its shape here.
UPLOAD_SCHEMA = {
    "type": "object",
    "required": ["file"],
    "properties": {
        "file": {
            "type": "string",
            "format": "binary",
            "description": ".bag, .mcap, a rosbag2 folder as .zip/.tar, or a .csv recording "
            "of the paper's authors (its label column becomes the run's labels)",
        },
        "robot": {"type": "string", "maxLength": FIELDS["robot"], "default": "panda"},
        "topic": {"type": "string", "maxLength": FIELDS["topic"]},
        "contact_label": {
            "type": "string",
            "enum": list(CONTACT_LABELS),
            "description": "what a 1 in a .csv recording's label column stands for",
        },
    },
}
UPLOAD_FORM = {
    "requestBody": {"required": True, "content": {"multipart/form-data": {"schema": UPLOAD_SCHEMA}}}
}


@router.post(
    "",
    response_model=JobAccepted,
    status_code=202,
    openapi_extra=UPLOAD_FORM,
    responses=errors(413, 422),
)
async def upload_run(request: Request, ws: WorkspaceDep, _: Labeler) -> JobAccepted:
    """Store the log (content-addressed, deduplicated) and ingest it in a background job.

    The token is checked before the body is read; the body streams to disk under the limit.
    """
    settings = ws.settings
    received = await receive_upload(request, settings.layout.logs_dir, settings.upload_limit_bytes)
    return JobAccepted(job_id=await run_in_threadpool(store_and_submit, ws, received))


@router.get("/{run_id}/signals", response_model=Signals, responses=errors(404))
async def get_signals(
    run_id: PathName,
    ws: WorkspaceDep,
    _: Viewer,
    start_ns: Annotated[int | None, Query(ge=INT64_MIN, le=INT64_MAX)] = None,
    end_ns: Annotated[int | None, Query(ge=INT64_MIN, le=INT64_MAX)] = None,
    max_points: Annotated[int, Query(ge=2, le=100_000)] = 2000,
) -> Response:
    """The 28 channels between two times, min/max-downsampled to at most max_points each."""

    def read() -> Response:
        # The run's row in the bulk turn, not a ReaderDep's: a request waiting for its turn
        # holds none of the read turns that the light reads need.
        with ws.reader() as session:
            found = require_run(session, run_id)
            span = (found.t_start_ns, found.t_end_ns)
        start = span[0] if start_ns is None else start_ns
        end = span[1] + 1 if end_ns is None else end_ns
        pyramid = SignalPyramid(ws.tables, ws.windows.spec)
        signals = run_signals(
            pyramid, run_id, start, end, max_points, span=span, windows=ws.windows
        )
        # Validated and encoded here, in the turn's thread: FastAPI would do both on the event
        # loop for an async route (56,000 floats, 3-4 ms).
        body = Signals.model_validate(dict(signals)).model_dump_json()
        return Response(body, media_type="application/json")

    return await bulk_read(ws, read)


LABEL_PUBLIC = {"$ref": "#/components/schemas/LabelPublic"}
LABEL_FILE = {
    "type": "array",
    "items": {
        "type": "object",
        "required": ["start_ns", "end_ns", "label"],
        "properties": {
            "start_ns": {"type": "integer"},
            "end_ns": {"type": "integer"},
            "label": {"type": "string"},
        },
    },
}


@router.get(
    "/{run_id}/labels",
    response_model=None,  # the shape depends on format: see responses
    responses={
        **errors(404),
        200: {
            "description": "The standing intervals; with format=json or csv, the label file "
            "that `contactlab label import` reads",
            "content": {
                "application/json": {
                    "schema": {
                        "anyOf": [
                            {
                                "type": "array",
                                "items": {"$ref": "#/components/schemas/LabelPublic"},
                            },
                            LABEL_FILE,
                        ]
                    }
                },
                "text/csv": {"schema": {"type": "string"}},
            },
        },
    },
)
def list_labels(
    run_id: PathName, session: ReaderDep, _: Viewer, format: LabelFormat | None = None
) -> list[LabelPublic] | Response:
    require_run(session, run_id)
    intervals = current_labels(session, run_id)
    if format is None:
        return [LabelPublic.model_validate(i) for i in intervals]
    text = write_labels(label_rows(intervals), format)
    filename = f"{run_id}-labels.{format}"
    return Response(
        text,
        media_type=MEDIA_TYPES[format],
        headers={"Content-Disposition": f'attachment; filename="{filename}"'},
    )


@router.post(
    "/{run_id}/labels",
    response_model=LabelPublic,
    status_code=201,
    responses=errors(404, 409),
)
async def create_label(
    run_id: PathName, body: LabelCreate, ws: WorkspaceDep, token: Labeler
) -> Interval:
    def write(session: Session) -> Interval:
        interval, _created = add_label(
            session, run_id, body.start_ns, body.end_ns, body.label, token.name
        )
        return interval

    return await written(ws, write)


@router.patch("/{run_id}/labels/{label_id}", response_model=LabelPublic, responses=errors(404, 409))
async def update_label(
    run_id: PathName, label_id: PathName, body: LabelUpdate, ws: WorkspaceDep, token: Labeler
) -> Interval:
    def write(session: Session) -> Interval:
        return update_interval(
            session,
            run_id,
            label_id,
            token.name,
            start_ns=body.start_ns,
            end_ns=body.end_ns,
            label=body.label,
        )

    return await written(ws, write)


@router.delete("/{run_id}/labels/{label_id}", status_code=204, responses=errors(404))
async def delete_label(
    run_id: PathName, label_id: PathName, ws: WorkspaceDep, token: Labeler
) -> Response:
    def write(session: Session) -> None:
        delete_interval(session, run_id, label_id, token.name)

    await written(ws, write)
    return Response(status_code=204)


@router.get(
    "/{run_id}/labels/{label_id}/history",
    response_model=list[LabelRevisionPublic],
    responses=errors(404),
)
def get_label_history(
    run_id: PathName, label_id: PathName, session: ReaderDep, _: Viewer
) -> list[LabelRevision]:
    require_run(session, run_id)
    rows = [r for r in label_history(session, label_id) if r.run_id == run_id]
    if not rows:
        raise UnknownLabelError(f"no label {label_id} on run {run_id}")
    return rows


@router.get(
    "/{run_id}/windows",
    response_class=Response,
    responses=WINDOW_RESPONSES | errors(404),
)
async def get_run_windows(
    run_id: PathName, ws: WorkspaceDep, _: Viewer, format: WindowFormat = "arrow"
) -> Response:
    def read() -> Response:
        with ws.reader() as session:  # in the bulk turn, as get_signals
            require_run(session, run_id)
        return windows_response(ws.windows.read_run(run_id), format)

    return await bulk_read(ws, read)
