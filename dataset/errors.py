"""Errors raised by the dataset package, and the base of every "your input" error."""

import difflib
from collections.abc import Iterable


class BadInputError(Exception):
    """The caller's input cannot be used; the message says why in one line.

    Every package's own error base derives from it, so the CLI exits 2 and the HTTP API
    answers 4xx for all of them (the table is ``api.services.errors.ERRORS``).
    """


class DatasetError(BadInputError):
    """A request about windows or dataset versions that cannot be met (bad name, bad option)."""


class StorageError(DatasetError):
    """The windows table or a stored file could not be read or written."""


class UnknownDatasetError(DatasetError):
    """No dataset, or no version, by that name."""


class CorruptTableError(StorageError):
    """A stored table is damaged (a data file missing, its log unreadable): not the user's fault."""


def did_you_mean(name: str, known: Iterable[str]) -> str:
    """``"; did you mean 'x'?"`` for the closest known names, or "" when none is close."""
    close = difflib.get_close_matches(name, list(known), n=3, cutoff=0.6)
    if not close:
        return ""
    return "; did you mean " + " or ".join(repr(c) for c in close) + "?"
