"""The web labelling UI: static files on the API's own origin, nothing from the internet.

Plotly's JavaScript comes from the ``plotly`` Python package installed with contactlab (labs
run this on isolated robot networks). The UI holds no rules: it calls the same API as curl.
"""

from __future__ import annotations

from pathlib import Path

import plotly
from fastapi import APIRouter, HTTPException
from fastapi.responses import FileResponse

STATIC = Path(__file__).with_name("static")
PLOTLY_JS = Path(plotly.__file__).with_name("package_data") / "plotly.min.js"
TYPES = {".js": "text/javascript", ".css": "text/css", ".html": "text/html"}

router = APIRouter(include_in_schema=False)


@router.get("/")
def index() -> FileResponse:
    return FileResponse(STATIC / "index.html", media_type="text/html")


@router.get("/static/{name}")
def static(name: str) -> FileResponse:
    if name == "plotly.min.js":
        return FileResponse(PLOTLY_JS, media_type="text/javascript")
    path = STATIC / name
    if "/" in name or path.suffix not in TYPES or not path.is_file():
        raise HTTPException(404, f"no static file {name}")
    return FileResponse(path, media_type=TYPES[path.suffix])
