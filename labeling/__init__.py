"""The label store: runs, label intervals and their revisions (SQLite or PostgreSQL)."""

from .db import make_engine, migrate, session_factory
from .errors import LabelingError, UnknownRunError
from .models import Base, Run
from .runs import add_run, get_run, list_runs, require_run

__all__ = [
    "Base",
    "LabelingError",
    "Run",
    "UnknownRunError",
    "add_run",
    "get_run",
    "list_runs",
    "make_engine",
    "migrate",
    "require_run",
    "session_factory",
]
