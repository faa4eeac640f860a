"""Errors raised by the trainer."""

from dataset.errors import BadInputError


class TrainerError(BadInputError):
    """A training or evaluation request that cannot be met; the message says why."""


class UnknownModelError(TrainerError):
    """No registered model or version by that name."""


class CalibrationError(TrainerError):
    """A stretch of a run that cannot calibrate a model; the message says why."""


class RegistryUnavailableError(Exception):
    """The model registry (MLflow) cannot serve the request now: unreachable, or failing. Not
    the caller's input, so no BadInputError: an empty answer would read as "no model"."""
