"""What each error means to a caller, in one table: its HTTP status and the CLI's exit code.

Domain errors live in their packages' ``errors.py``; every one that is the caller's input
derives from ``dataset.errors.BadInputError``. The HTTP error handlers and the CLI's group both
read ``ERRORS``, so a refusal gets the same verdict on either side. Anything not in the table is
a bug: HTTP 500, exit 1.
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
from trainer.errors import RegistryUnavailableError, UnknownModelError


class RoleError(AuthError):
    """A known token whose role is below the one the request needs."""


class UnknownFileError(BadInputError):
    """No static file of the web UI, or no plot of a model version, by that name."""


class UploadTooLargeError(BadInputError):
    """An upload, an archive's contents or a request body over its size limit."""


class UnknownUploadError(BadInputError):
    """No resumable upload with that id (never created, finished and removed, or terminated)."""


class UploadOffsetError(BadInputError):
    """A resumable upload's PATCH that does not start where the upload stands, or that races
    another PATCH of the same upload."""


class TusVersionError(BadInputError):
    """A request in a tus protocol version other than 1.0.0."""


class UploadContentTypeError(BadInputError):
    """A PATCH whose body is not application/offset+octet-stream."""


class DatabaseUnavailableError(Exception):
    """The database cannot serve the request now (HTTP 503); retrying helps if retry_after_s."""

    retry_after_s: int | None = None


class DatabaseBusyError(DatabaseUnavailableError):
    retry_after_s = 1
    subject = "database"  # what a refused turn says is busy


class ServerBusyError(DatabaseBusyError):
    """Every slot for bulk reads (plots, window pages) stayed taken past the wait (HTTP 503)."""

    subject = "server"


class DatabaseMissingError(DatabaseUnavailableError):
    """The data dir's SQLite file is gone: refusing beats writing to a new, empty one."""


class UploadNotStoredError(DatabaseUnavailableError):
    """A resumable upload's every byte is here, but the database refused its job past the
    retries: it stays as it is until the database is back, and is then stored (HTTP 503)."""

    retry_after_s = 5


class UnknownJobError(BadInputError):
    """No job with that id."""


class NotCancellableError(BadInputError):
    """The job has finished, or runs work that cannot be stopped half-way."""


class NoPredictionsError(BadInputError):
    """Nothing to rank label suggestions by: the model has no champion, or the run no windows."""


# (error, HTTP status, CLI exit code); the first row an error matches wins: subclasses first.
ERRORS: tuple[tuple[type[Exception], int, int], ...] = (
    (UnknownRunError, 404, 2),
    (UnknownLabelError, 404, 2),
    (UnknownTokenError, 404, 2),
    (UnknownDatasetError, 404, 2),
    (UnknownModelError, 404, 2),
    (UnknownJobError, 404, 2),
    (UnknownUploadError, 404, 2),
    (UnknownFileError, 404, 2),
    (LabelConflictError, 409, 2),
    (NotCancellableError, 409, 2),
    (NoPredictionsError, 409, 2),
    (UploadOffsetError, 409, 2),
    (TusVersionError, 412, 2),
    (UploadContentTypeError, 415, 2),
    (RoleError, 403, 2),
    (AuthError, 401, 2),
    (UploadTooLargeError, 413, 2),
    (CorruptTableError, 503, 1),  # a dataset error, but the store's fault, not the caller's
    (BadInputError, 422, 2),
    # A used data dir without its database: restore the file; a new, empty one would hide it.
    (DatabaseMissingError, 503, 2),
    (DatabaseUnavailableError, 503, 1),  # busy past db_wait_s (with Retry-After)
    (RegistryUnavailableError, 503, 1),  # MLflow unreachable or failing: never "no model"
)


def _row(err: BaseException) -> tuple[type[Exception], int, int] | None:
    return next((row for row in ERRORS if isinstance(err, row[0])), None)


def status_for(err: BaseException) -> int | None:
    """The HTTP status of a known error; None for anything else (a bug, a crash: 500)."""
    row = _row(err)
    return row[1] if row else None


def exit_code(err: BaseException) -> int:
    """The CLI's exit code: 2 for what the caller can fix, 1 for everything else."""
    row = _row(err)
    return row[2] if row else 1


def one_line(err: BaseException) -> str:
    return " ".join(str(err).split()) or type(err).__name__


def job_error(err: BaseException) -> str:
    """A failed job's error: the reason for a known error, type and message for a crash."""
    if status_for(err) is not None:
        return one_line(err)
    return f"internal error: {type(err).__name__}: {one_line(err)}"
