"""Errors raised by the trainer."""


class TrainerError(Exception):
    """A training or evaluation request that cannot be met; the message says why."""


class UnknownModelError(TrainerError):
    """No registered model or version by that name."""
