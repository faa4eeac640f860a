"""Domain errors to HTTP statuses, in one place. Every error body is {"detail": "..."}."""

from __future__ import annotations

from functools import cache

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
from .workspace import DatabaseUnavailableError

BASE_STATUS: list[tuple[type[Exception], int]] = [  # first match wins: subclasses first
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
    (DatabaseUnavailableError, 503),  # busy past db_wait_s (with Retry-After), or gone
]


@cache
def status_table() -> tuple[tuple[type[Exception], int], ...]:
    try:  # the trainer needs torch, an optional extra
        from trainer.errors import TrainerError, UnknownModelError
    except ImportError:
        return tuple(BASE_STATUS)
    return ((UnknownModelError, 404), *BASE_STATUS, (TrainerError, 422))


def install(app: FastAPI) -> None:
    for kind, _ in status_table():
        app.add_exception_handler(kind, _handle)


async def _handle(request: Request, exc: Exception) -> JSONResponse:
    status = next(code for kind, code in status_table() if isinstance(exc, kind))
    retry_after = getattr(exc, "retry_after_s", None)
    headers = {"Retry-After": str(retry_after)} if retry_after else None
    return JSONResponse({"detail": " ".join(str(exc).split())}, status_code=status, headers=headers)
