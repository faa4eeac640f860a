"""Errors as HTTP responses, statuses from the one table in ``api.services.errors``; every
body is {"detail": ...}. Routes and dependencies raise the table's errors, never an
HTTPException: what remains of those here is the framework's own (no route, a body it cannot
parse)."""

from __future__ import annotations

import re

from fastapi import FastAPI, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from starlette.exceptions import HTTPException

from ..services.errors import ERRORS, status_for


def install(app: FastAPI) -> None:
    for kind, _status, _exit in ERRORS:
        app.add_exception_handler(kind, _handle)
    # Starlette types a handler as taking any Exception; each of these two takes the one class
    # it is registered for, which is all it is ever called with.
    app.add_exception_handler(
        RequestValidationError,
        _invalid,  # type: ignore[arg-type]  # takes this class only
    )
    app.add_exception_handler(HTTPException, _http)  # type: ignore[arg-type]  # this class only


async def _handle(request: Request, exc: Exception) -> JSONResponse:
    status = status_for(exc) or 500
    detail = " ".join(str(exc).split())
    if ws := getattr(request.app.state, "workspace", None):
        detail = ws.settings.without_paths(detail)
    retry_after = getattr(exc, "retry_after_s", None)
    headers = {"Retry-After": str(retry_after)} if retry_after else {}
    if status == 401:  # RFC 9110: a 401 names the scheme that would authenticate
        headers["WWW-Authenticate"] = "Bearer"
    body: dict[str, object] = {"detail": detail}
    if conflict := getattr(exc, "conflict", None):  # a label conflict: the interval in the way
        body["conflict"] = conflict
    return JSONResponse(body, status_code=status, headers=headers)


async def _invalid(request: Request, exc: RequestValidationError) -> JSONResponse:
    """FastAPI's 422 without echoing the input: NaN or a lone surrogate there would make the
    error body itself unserialisable (a 500)."""
    detail = [
        {"loc": [_printable(p) for p in e["loc"]], "msg": _printable(e["msg"]), "type": e["type"]}
        for e in exc.errors()
    ]
    return JSONResponse({"detail": detail}, status_code=422)


def _printable(part: object) -> object:
    return part.encode("utf-8", "backslashreplace").decode() if isinstance(part, str) else part


async def _http(request: Request, exc: HTTPException) -> Response:
    cause = exc.__cause__
    if isinstance(cause, Exception) and status_for(cause) is not None:
        # FastAPI wraps what reading the body raised (BodyLimit's UploadTooLargeError) in its
        # 400: the error itself has its row.
        return await _handle(request, cause)
    if exc.status_code == 400 and exc.__cause__ is not None:
        # FastAPI's "error parsing the body" (not UTF-8, a broken multipart): invalid input.
        return JSONResponse({"detail": "the request body cannot be parsed"}, status_code=422)
    # Starlette's 405 lists one route's methods, but a path has a route per method: list the
    # methods the spec documents for the path instead.
    if exc.status_code == 405 and (allowed := _allowed(request)):
        exc.headers = {**(exc.headers or {}), "Allow": allowed}
    return await http_exception_handler(request, exc)


def _allowed(request: Request) -> str:
    path = request.url.path
    methods: set[str] = set()
    for template, operations in request.app.openapi()["paths"].items():
        if re.fullmatch(re.sub(r"\{[^}]+\}", "[^/]+", template), path):
            methods |= {m.upper() for m in operations if m != "parameters"}
    return ", ".join(sorted(methods))
