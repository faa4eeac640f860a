"""FastAPI dependencies: the workspace, a session, the caller's token and role checks."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, HTTPException, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session

from labeling import AuthError, Token, authenticate, has_role

from ..services.workspace import Workspace

bearer = HTTPBearer(auto_error=False, description="An API token from `contactlab token create`.")


def get_workspace(request: Request) -> Workspace:
    return request.app.state.workspace


WorkspaceDep = Annotated[Workspace, Depends(get_workspace)]


def get_session(ws: WorkspaceDep) -> Iterator[Session]:
    with ws.session() as session:
        yield session


def get_reader(ws: WorkspaceDep) -> Iterator[Session]:
    with ws.reader() as session:
        yield session


SessionDep = Annotated[Session, Depends(get_session)]  # for requests that write
ReaderDep = Annotated[Session, Depends(get_reader)]  # for requests that only read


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
