"""Errors raised by the dataset package, and the base of every "your input" error."""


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
