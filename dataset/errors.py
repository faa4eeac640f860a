"""Errors raised by the dataset package."""


class DatasetError(Exception):
    """A request about windows or dataset versions that cannot be met (bad name, bad option)."""


class StorageError(DatasetError):
    """The windows table or a stored file could not be read or written."""


class UnknownDatasetError(DatasetError):
    """No dataset, or no version, by that name."""


class CorruptTableError(StorageError):
    """A stored table is damaged (a data file missing, its log unreadable): not the user's fault."""
