"""What each error means to a caller, in one table: its HTTP status and so the CLI's exit code.

Domain errors live in their packages' ``errors.py``; every one that is the caller's input
derives from ``dataset.errors.BadInputError``. The HTTP error handlers and the CLI's group both
read ``STATUS``, so a refusal gets the same verdict on either side: a 4xx is exit 2, the rest 1.
"""

from __future__ import annotations

from dataset.errors import BadInputError, CorruptTableError, UnknownDatasetError
from labeling.errors import (
    AuthError,
    LabelConflictError,
    UnknownLabelError,
    UnknownRunError,
    UnknownTokenError,
)
from trainer.errors import UnknownModelError


class UploadTooLargeError(BadInputError):
    """An upload, an archive's contents or a request body over its size limit."""


class UnknownJobError(BadInputError):
    """No job with that id."""


class NotCancellableError(BadInputError):
    """The job has finished, or runs work that cannot be stopped half-way."""


STATUS: tuple[tuple[type[Exception], int], ...] = (  # first match wins: subclasses first
    (UnknownRunError, 404),
    (UnknownLabelError, 404),
    (UnknownTokenError, 404),
    (UnknownDatasetError, 404),
    (UnknownModelError, 404),
    (UnknownJobError, 404),
    (CorruptTableError, 503),
    (LabelConflictError, 409),
    (NotCancellableError, 409),
    (AuthError, 401),
    (UploadTooLargeError, 413),
    (BadInputError, 422),
)


def status_for(err: BaseException) -> int | None:
    """The HTTP status of a known error; None for anything else (a bug, a crash: 500)."""
    return next((code for kind, code in STATUS if isinstance(err, kind)), None)


def exit_code(err: BaseException) -> int:
    """The CLI's exit code: 2 for what the caller can fix, 1 for everything else."""
    status = status_for(err)
    return 2 if status is not None and 400 <= status < 500 else 1


def one_line(err: BaseException) -> str:
    return " ".join(str(err).split()) or type(err).__name__


def job_error(err: BaseException) -> str:
    """A failed job's error: the reason for a known error, type and message for a crash."""
    if status_for(err) is not None:
        return one_line(err)
    return f"internal error: {type(err).__name__}: {one_line(err)}"
