"""The label store: runs, label intervals and their revisions (SQLite or PostgreSQL)."""

from .db import make_engine, migrate, session_factory
from .errors import (
    AuthError,
    InvalidLabelError,
    LabelConflictError,
    LabelingError,
    UnknownLabelError,
    UnknownRunError,
)
from .labels import (
    Interval,
    add_label,
    current_labels,
    delete_label,
    import_labels,
    label_history,
    latest_revision,
    update_label,
)
from .models import Base, Job, LabelRevision, Run, Token
from .runs import add_run, get_run, list_runs, lock_run, require_run
from .tokens import ROLES, authenticate, create_token, has_role, token_count

__all__ = [
    "ROLES",
    "AuthError",
    "Base",
    "Interval",
    "InvalidLabelError",
    "Job",
    "LabelConflictError",
    "LabelRevision",
    "LabelingError",
    "Run",
    "Token",
    "UnknownLabelError",
    "UnknownRunError",
    "add_label",
    "add_run",
    "authenticate",
    "create_token",
    "current_labels",
    "delete_label",
    "get_run",
    "has_role",
    "import_labels",
    "label_history",
    "latest_revision",
    "list_runs",
    "lock_run",
    "make_engine",
    "migrate",
    "require_run",
    "session_factory",
    "token_count",
    "update_label",
]
