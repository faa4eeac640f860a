"""FastAPI dependencies: the workspace, a session, the caller's token and role checks."""

from __future__ import annotations

from collections.abc import AsyncIterator
from typing import Annotated

from fastapi import Depends, HTTPException, Request
from fastapi.concurrency import contextmanager_in_threadpool
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session

from labeling import AuthError, Token, authenticate, has_role

from .workspace import Workspace

bearer = HTTPBearer(auto_error=False, description="An API token from `contactlab token create`.")


def get_workspace(request: Request) -> Workspace:
    return request.app.state.workspace


WorkspaceDep = Annotated[Workspace, Depends(get_workspace)]


def current_token(
    ws: WorkspaceDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)],
) -> Token:
    with ws.reader() as session:
        try:
            return authenticate(session, credentials.credentials if credentials else None)
        except AuthError as err:
            raise HTTPException(401, str(err), headers={"WWW-Authenticate": "Bearer"}) from err


CurrentToken = Annotated[Token, Depends(current_token)]


async def get_session(ws: WorkspaceDep, _: CurrentToken) -> AsyncIterator[Session]:
    """A writing session for one request, committed before the response is sent.

    The request waits for its write turn here, on the event loop: a waiting writer holds no
    thread, so the writer whose turn it is always gets the threads it needs (its route body,
    the response, the commit), and the wait is bounded (503). Callers authenticate first, so
    no turn is spent on a bad token.
    """
    async with ws.write_turns.take(), contextmanager_in_threadpool(ws.session()) as session:
        yield session


async def get_reader(ws: WorkspaceDep, _: CurrentToken) -> AsyncIterator[Session]:
    """A reading session for one request: as ``get_session``, in one of the read turns."""
    async with ws.read_turns.take(), contextmanager_in_threadpool(ws.reader()) as session:
        yield session


# scope="function": closed when the route returns, before the response is sent; a commit that
# fails is then an error response, never an acknowledged write that was not kept.
SessionDep = Annotated[Session, Depends(get_session, scope="function")]  # requests that write
ReaderDep = Annotated[Session, Depends(get_reader, scope="function")]  # requests that only read


def require(role: str):  # type: ignore[no-untyped-def]
    """A route dependency: the caller's token must have ``role`` (or a higher one)."""

    def check(token: CurrentToken) -> Token:
        if not has_role(token, role):
            raise HTTPException(403, f"this needs the {role} role; the token has {token.role}")
        return token

    return Depends(check)


Viewer = Annotated[Token, require("viewer")]
Labeler = Annotated[Token, require("labeler")]
Admin = Annotated[Token, require("admin")]
