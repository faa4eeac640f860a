"""``contactlab serve`` and ``contactlab worker``: the long-running processes."""

from __future__ import annotations

import click

from ..services.settings import Settings
from ..services.workspace import Workspace
from .main import Output, common, main, with_workspace


@main.command()
@click.option("--host", default="127.0.0.1", show_default=True)
@click.option("--port", type=int, default=8000, show_default=True)
@click.option(
    "--worker/--no-worker",
    default=True,
    show_default=True,
    help="Run the background worker in this process (--no-worker: `contactlab worker`"
    " runs it elsewhere).",
)
@common
def serve(settings: Settings, output: Output, host: str, port: int, worker: bool) -> None:
    """Run the HTTP API, the web UI and (by default) the background worker."""
    import uvicorn

    from labeling import create_token, token_count

    from ..http.app import create_app

    ws = Workspace(settings)
    try:
        with ws.session() as session:
            first = token_count(session) == 0
            secret = create_token(session, "admin", "first-login") if first else None
    finally:
        ws.close()
    if secret:
        click.echo(f"No tokens yet: created an admin token (shown once): {secret}", err=True)
    uvicorn.run(create_app(settings, run_worker=worker), host=host, port=port, log_level="info")


@main.command("worker")
@with_workspace
def worker_command(ws: Workspace, output: Output) -> None:
    """Run only the background worker: jobs and automatic retraining, no HTTP."""
    import logging
    import signal
    import threading

    from ..jobs.worker import Worker, start_up

    # A worker runs unattended: what it claims and why a job failed go to stderr.
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")

    start_up(ws)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    worker = Worker(ws)
    worker.start()
    click.echo(f"worker {worker.name} running on {ws.settings.data_dir}; Ctrl-C stops it", err=True)
    try:
        stop.wait()
    except KeyboardInterrupt:
        pass
    finally:
        worker.stop()
