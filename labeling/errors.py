"""Errors raised by the label store; the API maps each to an HTTP status in one place."""

from dataset.errors import BadInputError


class LabelingError(BadInputError):
    """A request the label store refuses; the message says why in one line."""


class UnknownRunError(LabelingError):
    """No run with that id."""


class UnknownLabelError(LabelingError):
    """No current label interval with that id on that run."""


class InvalidLabelError(LabelingError):
    """Not a known label, an empty interval, or outside the run."""


class LabelConflictError(LabelingError):
    """The interval overlaps another one on the same run; ``conflict`` is that one's
    ``{"label_id", "start_ns", "end_ns", "label"}`` (for the HTTP 409 body)."""

    def __init__(self, message: str, conflict: dict[str, object] | None = None) -> None:
        super().__init__(message)
        self.conflict = conflict


class UnknownTokenError(LabelingError):
    """No token with that id."""


class AuthError(LabelingError):
    """Missing, unknown or insufficient token."""
