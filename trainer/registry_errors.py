"""How the model registry's failures read: MLflow refusing a request (no such model: the
caller's) apart from MLflow failing to serve it (unreachable, erroring: RegistryUnavailableError,
a 503), so that neither turns into the other."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import ParamSpec, TypeVar
from urllib.parse import urlsplit

from .errors import RegistryUnavailableError

# MLflow's codes for a request it understood and refused (no such model, version or alias; a
# filter no name can match). Any other MlflowException is the registry failing.
REFUSALS = frozenset({"RESOURCE_DOES_NOT_EXIST", "INVALID_PARAMETER_VALUE"})
P = ParamSpec("P")
R = TypeVar("R")


def refused(err: Exception) -> bool:
    """Whether an MlflowException is MLflow refusing the request, not failing to serve it."""
    return getattr(err, "error_code", None) in REFUSALS


def reaching(method: Callable[P, R]) -> Callable[P, R]:
    """A Registry method whose MLflow failures (unreachable, erroring) are raised as
    RegistryUnavailableError with the reason; MLflow's refusals pass as they are."""

    @functools.wraps(method)
    def reach(*args: P.args, **kwargs: P.kwargs) -> R:
        from mlflow.exceptions import MlflowException

        try:
            return method(*args, **kwargs)
        except MlflowException as err:
            if refused(err):
                raise
            where = _shown(str(getattr(args[0], "uri", "")))
            raise RegistryUnavailableError(
                f"the model registry ({where}) is unavailable: {_reason(err)}"
            ) from err

    return reach


def _shown(uri: str) -> str:
    """The tracking URI without user and password, fit for an error message."""
    parts = urlsplit(uri)
    if parts.hostname is None or "@" not in parts.netloc:
        return uri
    return parts._replace(netloc=parts.netloc.rpartition("@")[2]).geturl()


def _reason(err: BaseException) -> str:
    """The innermost OS error under MLflow's retries and requests' wrappers ("[Errno 111]
    Connection refused") if there is one, else MLflow's own message; on one line."""
    seen: set[int] = set()
    cause: BaseException | None = err
    reason = str(err)
    while cause is not None and id(cause) not in seen:
        seen.add(id(cause))
        if isinstance(cause, OSError) and str(cause):
            reason = str(cause)  # requests' ConnectionError is one too: go on to the socket's
        cause = cause.__cause__ or cause.__context__
    return " ".join(reason.split())
