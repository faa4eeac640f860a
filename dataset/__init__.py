"""The shared vocabulary of contactlab: window schema, channel names, labels, storage layout.

Every other package speaks in these names; this one imports none of them.
"""

from .errors import (
    BadInputError,
    CorruptTableError,
    DatasetError,
    StorageError,
    UnknownDatasetError,
)
from .schema import (
    CHANNELS,
    LABELS,
    N_CHANNELS,
    SAMPLE_RATE_HZ,
    WINDOW_FEATURES,
    WINDOW_SAMPLES,
    WindowSpec,
    window_schema,
)
from .storage import DataLayout
from .windows import WindowsTable

__all__ = [
    "CHANNELS",
    "LABELS",
    "N_CHANNELS",
    "SAMPLE_RATE_HZ",
    "WINDOW_FEATURES",
    "WINDOW_SAMPLES",
    "BadInputError",
    "CorruptTableError",
    "DataLayout",
    "DatasetError",
    "StorageError",
    "UnknownDatasetError",
    "WindowSpec",
    "WindowsTable",
    "window_schema",
]
