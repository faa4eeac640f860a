"""Resumable uploads, tus 1.0.0 (core, creation, termination, expiration): a multi-GB log in
pieces.

``POST /uploads`` creates an upload of ``Upload-Length`` bytes, ``PATCH /uploads/{id}`` appends
at ``Upload-Offset``, ``HEAD`` says where it stands, so a client cut off resumes there. When the
last byte arrives the log is stored and its ingest queued exactly as ``POST /runs`` does, and
``GET /uploads/{id}`` gives the job. The state lives in ``api.services.resumable``. An upload
left unwritten for ``upload_ttl_s`` expires (``Upload-Expires`` says when): it is then 404, and
the worker's sweep removes it.

An upload belongs to the token that created it: to any other labeler it does not exist (404);
an admin may look at it and delete it, and only its owner sends its bytes.
"""

from __future__ import annotations

import contextlib
import re
from email.utils import formatdate
from pathlib import Path
from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import Response
from pydantic import BaseModel
from starlette.concurrency import run_in_threadpool
from starlette.requests import ClientDisconnect

from dataset.errors import BadInputError
from labeling import Token, has_role

from ...jobs.finish_upload import finish
from ...services import resumable
from ...services.errors import (
    TusVersionError,
    UploadContentTypeError,
    UploadOffsetError,
)
from ...services.log_archives import UPLOAD_CHUNK_BYTES
from ...services.log_store import BadUploadError
from ...services.workspace import Workspace
from ..deps import Labeler, WorkspaceDep
from ..multipart import check_contact_label
from ..schemas import PathName, errors

TUS_VERSION = "1.0.0"
PATCH_TYPE = "application/offset+octet-stream"

# Each route lists its own errors (401 and 403 come from the role check: api.http.openapi).
router = APIRouter(prefix="/uploads", tags=["uploads"])


class UploadPublic(BaseModel):
    id: str
    offset: int
    length: int
    complete: bool
    job_id: str | None
    error: str | None = None


def _tus(**headers: object) -> dict[str, str]:
    out = {"Tus-Resumable": TUS_VERSION, "Cache-Control": "no-store"}
    return out | {k.replace("_", "-"): str(v) for k, v in headers.items()}


def _check_version(request: Request) -> None:
    """Another version is refused (412); a request without the header is taken as 1.0.0."""
    asked = request.headers.get("tus-resumable", TUS_VERSION)
    if asked != TUS_VERSION:
        raise TusVersionError(f"Tus-Resumable must be {TUS_VERSION}; got {asked[:32]}")


def _header_int(request: Request, name: str) -> int:
    value = request.headers.get(name, "")
    # ASCII digits only, and at most 19 of them: str.isdigit takes '²' and 5,000-digit numbers,
    # which int() then refuses with a 500.
    if not re.fullmatch(r"[0-9]{1,19}", value):
        raise BadUploadError(f"{name} must be a non-negative integer; got {value[:32] or 'none'}")
    return int(value)


def _logs(ws: Workspace) -> Path:
    return ws.settings.layout.logs_dir


def _caller(token: Token, *, admin_may: bool = True) -> str | None:
    """Whose uploads ``token`` may reach (``resumable.find``): its own, or an admin's any."""
    return None if admin_may and has_role(token, "admin") else token.id


def _find(ws: Workspace, upload_id: str, caller: str | None) -> resumable.Resumable:
    """The upload, unless it expired: then 404, as after the sweep removed it."""
    return resumable.find(_logs(ws), upload_id, caller, ws.settings.upload_ttl_s)


def _expires(ws: Workspace, upload: resumable.Resumable) -> dict[str, str]:
    """tus expiration: ``Upload-Expires`` (RFC 7231 date) while the upload is incomplete."""
    at = None if upload.state.complete else upload.expires_at(ws.settings.upload_ttl_s)
    return {} if at is None else {"Upload_Expires": formatdate(at, usegmt=True)}


@router.options(
    "",
    status_code=204,
    response_class=Response,
    responses={204: {"description": "Tus-Version, Tus-Extension, Tus-Max-Size"}},
)
def tus_options(ws: WorkspaceDep) -> Response:
    """tus discovery: the version, the extensions and the largest upload this server takes."""
    return Response(
        status_code=204,
        headers=_tus(
            Tus_Version=TUS_VERSION,
            Tus_Extension="creation,termination,expiration",
            Tus_Max_Size=ws.settings.upload_limit_bytes,
        ),
    )


@router.post(
    "",
    status_code=201,
    response_class=Response,
    responses={201: {"description": "created; Location names it"}} | errors(412, 413, 422),
)
def create_upload(request: Request, ws: WorkspaceDep, token: Labeler) -> Response:
    """Create an upload of ``Upload-Length`` bytes (headers ``Tus-Resumable: 1.0.0``,
    ``Upload-Length``, ``Upload-Metadata``: base64 ``filename`` and optionally ``robot``,
    ``topic`` and ``contact_label``, as in ``POST /runs``); over the upload limit: 413."""
    _check_version(request)
    length = _header_int(request, "Upload-Length")
    metadata = resumable.parse_metadata(request.headers.get("upload-metadata", ""))
    check_contact_label(metadata.get("contact_label"))
    limit = ws.settings.upload_limit_bytes
    upload = resumable.create(_logs(ws), length, metadata, limit, owner=token.id)
    location = f"{request.scope.get('root_path', '')}/api/v1/uploads/{upload.state.id}"
    headers = _tus(Location=location, Upload_Offset=0, **_expires(ws, upload))
    return Response(status_code=201, headers=headers)


@router.head(
    "/{upload_id}",
    status_code=200,
    response_class=Response,
    responses={200: {"description": "Upload-Offset, Upload-Length, Upload-Expires"}}
    | errors(404, 412),
)
def upload_offset(
    upload_id: PathName, request: Request, ws: WorkspaceDep, token: Labeler
) -> Response:
    """Where an upload stands: ``Upload-Offset`` of ``Upload-Length`` bytes, and until when it
    waits for the rest. One whose every byte arrived but whose log was not stored (the server
    stopped, or the database refused it) is stored first: 503 while the database refuses."""
    _check_version(request)
    upload = _find(ws, upload_id, _caller(token))
    _store_if_stranded(ws, upload)
    headers = _tus(
        Upload_Offset=upload.offset, Upload_Length=upload.state.length, **_expires(ws, upload)
    )
    return Response(status_code=200, headers=headers)


@router.patch(
    "/{upload_id}",
    status_code=204,
    response_class=Response,
    responses={204: {"description": "appended; Upload-Offset says where the upload stands"}}
    | errors(404, 409, 412, 413, 415, 422),
)
async def append_upload(
    upload_id: PathName, request: Request, ws: WorkspaceDep, token: Labeler
) -> Response:
    """Append the body (``application/offset+octet-stream``) at the ``Upload-Offset`` header,
    which must be where the upload stands (else 409). With the last byte the log is stored
    and its ingest queued (see ``GET``); if the database refuses the job past a few retries,
    503, and the upload, every byte kept, is stored once it is back."""
    _check_version(request)
    if request.headers.get("content-type", "").split(";")[0].strip() != PATCH_TYPE:
        raise UploadContentTypeError(f"a PATCH body must be {PATCH_TYPE}")
    start = _header_int(request, "Upload-Offset")
    caller = _caller(token, admin_may=False)  # only its owner sends an upload's bytes
    upload = await run_in_threadpool(_find, ws, upload_id, caller)
    with resumable.patching(upload):
        if upload.state.complete:
            raise UploadOffsetError(
                f"upload {upload_id} is complete: nothing more to send (GET it for its job)"
            )
        if start != upload.offset:
            raise UploadOffsetError(
                f"Upload-Offset {start} does not match the upload's offset {upload.offset}"
            )
        await _receive(request, upload, start)
        if upload.offset == upload.state.length:
            await run_in_threadpool(finish, ws, upload)
    headers = _tus(Upload_Offset=upload.offset, **_expires(ws, upload))
    return Response(status_code=204, headers=headers)


async def _receive(request: Request, upload: resumable.Resumable, start: int) -> None:
    """Stream the body to disk; bytes that arrived before a disconnect are kept (the client
    resumes from HEAD's offset), a body past the length adds nothing (413)."""
    appender = await run_in_threadpool(resumable.Appender, upload, start)
    try:
        async for chunk in request.stream():
            appender.add(chunk)
            if len(appender.pending) >= UPLOAD_CHUNK_BYTES:
                await run_in_threadpool(appender.flush)
    except ClientDisconnect:
        pass
    except BaseException:
        await run_in_threadpool(appender.abandon)
        raise
    await run_in_threadpool(appender.close)


def _store_if_stranded(ws: Workspace, upload: resumable.Resumable) -> None:
    """Store an upload whose every byte arrived but whose log never was (``finish``); one
    another request holds is that request's to finish, and a refused log's state says why."""
    if not upload.unfinished:
        return
    with contextlib.suppress(UploadOffsetError), resumable.patching(upload):
        if upload.unfinished:
            with contextlib.suppress(BadInputError):
                finish(ws, upload)


@router.get("/{upload_id}", response_model=UploadPublic, responses=errors(404))
def get_upload(upload_id: PathName, ws: WorkspaceDep, token: Labeler) -> dict[str, Any]:
    """An upload's offset and length, and once complete the ingest job it started (or why the
    log was refused). An upload whose every byte arrived but whose log was not stored (the
    server stopped, or the database refused it) is stored now: 503 while the database refuses."""
    upload = _find(ws, upload_id, _caller(token))
    _store_if_stranded(ws, upload)
    return upload.public()


@router.delete(
    "/{upload_id}",
    status_code=204,
    response_class=Response,
    responses={204: {"description": "forgotten"}} | errors(404, 409, 412),
)
def delete_upload(
    upload_id: PathName, request: Request, ws: WorkspaceDep, token: Labeler
) -> Response:
    """tus termination: forget the upload and its bytes (a job it started goes on)."""
    _check_version(request)
    upload = _find(ws, upload_id, _caller(token))
    with resumable.patching(upload):
        resumable.remove(_logs(ws), upload)
    return Response(status_code=204, headers=_tus())
