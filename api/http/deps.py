"""FastAPI dependencies: the workspace, a session, the caller's token and role checks, the
model registry."""

from __future__ import annotations

import threading
from collections.abc import AsyncIterator, Callable
from contextlib import AbstractContextManager, AsyncExitStack, asynccontextmanager
from functools import partial
from typing import Annotated, Any, TypeVar

import anyio
from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session

from labeling import Token, authenticate, has_role
from trainer.registry import Registry

from ..services.errors import RoleError
from ..services.training import open_registry
from ..services.workspace import Turns, Workspace
from .server_timing import timed

bearer = HTTPBearer(auto_error=False, description="An API token from `contactlab token create`.")
T = TypeVar("T")


# Dependencies that do no I/O are async: FastAPI runs a sync one in the shared threadpool, a
# hop that costs a loaded server milliseconds per request for an attribute read.
async def get_workspace(request: Request) -> Workspace:
    workspace: Workspace = request.app.state.workspace  # set by create_app
    return workspace


WorkspaceDep = Annotated[Workspace, Depends(get_workspace)]


def current_token(
    ws: WorkspaceDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)],
) -> Token:
    with timed("auth"), ws.reader() as session:  # an AuthError is a 401 (api.http.errors)
        return authenticate(session, credentials.credentials if credentials else None)


CurrentToken = Annotated[Token, Depends(current_token)]


async def _take(held: AsyncExitStack, turns: Turns) -> None:
    """One of ``turns``, held until ``held`` closes; the wait is the request's ``turn`` figure
    (Server-Timing)."""
    with timed("turn"):
        await held.enter_async_context(turns.take())


@asynccontextmanager
async def _in_turn(turns: Turns, cm: AbstractContextManager[Session]) -> AsyncIterator[Session]:
    """``cm`` inside one of ``turns``: entered here, on the event loop (a session does no I/O
    until its first statement, in the route's thread), and exited in a thread of its own, as
    FastAPI exits sync dependencies: the turn never waits for the shared threadpool but to
    run the route and write its response.
    """
    async with AsyncExitStack() as held:
        await _take(held, turns)
        session = cm.__enter__()
        limiter = anyio.CapacityLimiter(1)
        try:
            yield session
        except BaseException as err:
            with anyio.CancelScope(shield=True):
                exit_ = partial(cm.__exit__, type(err), err, err.__traceback__)
                if not await anyio.to_thread.run_sync(exit_, limiter=limiter):
                    raise
        else:
            with anyio.CancelScope(shield=True):
                await anyio.to_thread.run_sync(cm.__exit__, None, None, None, limiter=limiter)


async def get_session(ws: WorkspaceDep, _: CurrentToken) -> AsyncIterator[Session]:
    """A writing session for one request, committed before the response is sent.

    The request waits for its write turn here, on the event loop: a waiting writer holds no
    thread, so the writer whose turn it is always gets the threads it needs (its route body,
    the response, the commit), and the wait is bounded (503). Callers authenticate first, so
    no turn is spent on a bad token.
    """
    async with _in_turn(ws.write_turns, ws.session()) as session:
        yield session


async def get_reader(ws: WorkspaceDep, _: CurrentToken) -> AsyncIterator[Session]:
    """A reading session for one request: as ``get_session``, in one of the read turns."""
    async with _in_turn(ws.read_turns, ws.reader()) as session:
        yield session


async def written(ws: Workspace, write: Callable[[Session], T]) -> T:
    """``write(session)`` and its commit, in one thread and one of the write turns: what a
    route that only writes calls, instead of a ``SessionDep`` committed in a second thread.

    The turn is waited for on the event loop, as ``get_session`` does; the write and the
    commit then run in a thread of their own (the turn bounds how many), never waiting for
    the shared threadpool. The result is returned only once committed; a request cancelled
    meanwhile (the client left) still finishes its thread, so a write either commits whole
    or rolls back, and nothing is acknowledged that was not kept.
    """

    def run() -> T:
        with ws.session() as session:
            return write(session)

    return await _in_own_thread(ws.write_turns, run)


async def bulk_read(ws: Workspace, read: Callable[[], T]) -> T:
    """``read()`` in a thread, in one of the workspace's bulk-read turns (one per core): what
    a route that decodes and encodes megabytes calls. Waiting for the turn holds no thread, so
    the label writes and the light reads behind it never wait for a thread these hold."""
    return await _in_own_thread(ws.bulk_reads, read)


async def _in_own_thread(turns: Turns, work: Callable[[], T]) -> T:
    """``work()`` inside one of ``turns``, waited for on the event loop, in a thread of its own
    (a limiter of one), never queued behind the shared threadpool."""
    async with AsyncExitStack() as held:
        await _take(held, turns)
        with timed("work"):
            return await anyio.to_thread.run_sync(work, limiter=anyio.CapacityLimiter(1))


# scope="function": closed when the route returns, before the response is sent; a commit that
# fails is then an error response, never an acknowledged write that was not kept.
SessionDep = Annotated[Session, Depends(get_session, scope="function")]  # requests that write
ReaderDep = Annotated[Session, Depends(get_reader, scope="function")]  # requests that only read


def require(role: str) -> Any:  # Any: what fastapi.Depends is typed to give
    """A route dependency: the caller's token must have ``role`` (or a higher one)."""

    async def check(token: CurrentToken) -> Token:
        if not has_role(token, role):
            raise RoleError(f"this needs the {role} role; the token has {token.role}")
        return token

    check.role = role  # type: ignore[attr-defined]  # read by api.http.openapi (403 or not)
    return Depends(check)


Viewer = Annotated[Token, require("viewer")]
Labeler = Annotated[Token, require("labeler")]
Admin = Annotated[Token, require("admin")]


_opening = threading.Lock()


def get_registry(request: Request) -> Callable[[], Registry]:
    """The app's model registry, as a function that opens it on its first call and keeps it
    on the app, opened from the workspace's settings. Called in the route, so only a request
    that passed validation and its token check opens it (FastAPI runs dependencies even for a
    request it then refuses). An open that fails (MLflow unreachable: a 503) keeps nothing,
    so the next request tries again."""
    return partial(_registry_of, request.app.state)


def _registry_of(state: Any) -> Registry:  # the app's Starlette State
    with _opening:  # one open per app, not one per concurrent first request
        if getattr(state, "registry", None) is None:
            state.registry = open_registry(state.workspace.settings)
        registry: Registry = state.registry
    return registry


RegistryDep = Annotated[Callable[[], Registry], Depends(get_registry)]
