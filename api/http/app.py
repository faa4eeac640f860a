"""The FastAPI application: routes, error mapping, and the worker, per app instance."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI

from ..jobs.worker import Worker, start_up
from ..services.settings import Settings
from ..services.workspace import Workspace
from . import errors, openapi
from .body_limit import BodyLimit
from .routes import api_router
from .server_timing import ServerTiming
from .ui import SecurityHeaders
from .ui import router as ui_router


def create_app(settings: Settings, *, run_worker: bool = True) -> FastAPI:
    """An app on its own data dir and database; tests build as many as they like."""

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        ws = Workspace(settings)
        start_up(ws)
        app.state.workspace = ws
        worker = Worker(ws) if run_worker else None
        app.state.worker = worker
        if worker:
            worker.start()
        try:
            yield
        finally:
            if worker:
                worker.stop()
            ws.close()

    app = FastAPI(
        title="contactlab",
        summary="Panda contact logs: upload, label, build datasets, download windows.",
        version="0.1.0",
        lifespan=lifespan,
        docs_url=None,  # served by the UI from local files (see api.http.ui)
        redoc_url=None,
        generate_unique_id_function=openapi.operation_id,
    )
    openapi.install(app)
    errors.install(app)
    app.add_middleware(BodyLimit, settings=settings)  # bodies bounded before any route reads
    app.add_middleware(ServerTiming)  # the app's own time, a 413 included
    app.add_middleware(SecurityHeaders)  # the last added is outermost: on every response
    app.include_router(api_router)
    app.include_router(ui_router)
    return app


def app_from_environment() -> FastAPI:
    """An API process of ``contactlab serve --workers N``: settings from ``CONTACTLAB_*``
    (the serving process set the data dir there), and no worker (it runs in its own)."""
    return create_app(Settings(), run_worker=False)
