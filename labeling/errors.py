"""Errors raised by the label store."""


class LabelingError(Exception):
    """A request the label store refuses; the message says why in one line."""


class UnknownRunError(LabelingError):
    """No run with that id."""
