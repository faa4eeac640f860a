"""Domain errors to HTTP statuses, in one place. Every error body is {"detail": "..."}."""

from __future__ import annotations

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse

from dataset import DatasetError, UnknownDatasetError
from ingest import IngestError
from labeling import (
    AuthError,
    InvalidLabelError,
    LabelConflictError,
    LabelingError,
    UnknownLabelError,
    UnknownRunError,
)

from .uploads import UploadTooLargeError

STATUS: list[tuple[type[Exception], int]] = [  # first match wins: subclasses before bases
    (UnknownRunError, 404),
    (UnknownLabelError, 404),
    (UnknownDatasetError, 404),
    (LabelConflictError, 409),
    (InvalidLabelError, 422),
    (AuthError, 401),
    (UploadTooLargeError, 413),
    (IngestError, 422),
    (DatasetError, 422),
    (LabelingError, 422),
]


def install(app: FastAPI) -> None:
    for kind, _ in STATUS:
        app.add_exception_handler(kind, _handle)


async def _handle(request: Request, exc: Exception) -> JSONResponse:
    status = next(code for kind, code in STATUS if isinstance(exc, kind))
    return JSONResponse({"detail": " ".join(str(exc).split())}, status_code=status)
