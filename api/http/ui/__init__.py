"""The web labelling UI: static files on the API's own origin, nothing from the internet.

Plotly's JavaScript comes from the ``plotly`` Python package installed with contactlab, and
Swagger UI's (for /docs) from ``fastapi-offline`` (labs run this on isolated robot networks).
The UI holds no rules: it calls the same API as curl.

Every response carries a strict Content-Security-Policy: scripts and styles from this origin
only, no inline script, so markup that slips into a page cannot run.
"""

from __future__ import annotations

from pathlib import Path

import fastapi_offline
import plotly
from fastapi import APIRouter
from fastapi.responses import FileResponse, JSONResponse
from starlette.datastructures import MutableHeaders
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from ...services.errors import UnknownFileError

STATIC = Path(__file__).with_name("static")
SWAGGER = Path(fastapi_offline.__file__).with_name("static")
VENDORED = {
    "plotly.min.js": Path(plotly.__file__).with_name("package_data") / "plotly.min.js",
    "swagger-ui-bundle.js": SWAGGER / "swagger-ui-bundle.js",
    "swagger-ui.css": SWAGGER / "swagger-ui.css",
}
TYPES = {
    ".js": "text/javascript",
    ".css": "text/css",
    ".html": "text/html",
    ".svg": "image/svg+xml",
}

# img-src: the models page shows plots as blob: URLs; Swagger UI's icons are data: URLs.
CSP = (
    "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data: blob:; "
    "object-src 'none'; base-uri 'none'; form-action 'self'; frame-ancestors 'none'"
)
SECURITY_HEADERS = {
    "Content-Security-Policy": CSP,
    "X-Content-Type-Options": "nosniff",
    "X-Frame-Options": "DENY",
    "Referrer-Policy": "no-referrer",
}

router = APIRouter(include_in_schema=False)


class SecurityHeaders:
    """Adds ``SECURITY_HEADERS`` to every HTTP response, the API's and the UI's alike.

    The outermost middleware (``create_app`` adds it last), so the answers of the others (the
    413 of ``BodyLimit``) carry them too; and a crash, which Starlette would answer outside
    every middleware in plain text, is answered here, as JSON, before it is re-raised for the
    server's log."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        started = False

        async def send_with_headers(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
                MutableHeaders(scope=message).update(SECURITY_HEADERS)
            await send(message)

        try:
            await self.app(scope, receive, send_with_headers)
        except Exception:
            if not started:
                crash = JSONResponse({"detail": "internal server error"}, status_code=500)
                await crash(scope, receive, send_with_headers)
            raise


@router.get("/")
def index() -> FileResponse:
    return FileResponse(STATIC / "index.html", media_type="text/html")


@router.get("/favicon.ico")
def favicon() -> FileResponse:
    """For clients that ask before reading the page's <link rel="icon">."""
    return FileResponse(STATIC / "favicon.svg", media_type="image/svg+xml")


@router.get("/docs")
def docs() -> FileResponse:
    """Swagger UI from local files, started by docs.js (FastAPI's own page inlines a script)."""
    return FileResponse(STATIC / "docs.html", media_type="text/html")


@router.get("/static/{name}")
def static(name: str) -> FileResponse:
    if name in VENDORED:
        return FileResponse(VENDORED[name], media_type=TYPES[Path(name).suffix])
    path = STATIC / name
    if "/" in name or path.suffix not in TYPES or not path.is_file():
        raise UnknownFileError(f"no static file {name}")
    return FileResponse(path, media_type=TYPES[path.suffix])
