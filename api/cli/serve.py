"""``contactlab serve`` and ``contactlab worker``: the long-running processes."""

from __future__ import annotations

import os
import subprocess
import sys

import click

from ..services.settings import Settings, usable_cores
from ..services.workspace import Workspace
from .main import Output, common, main, with_workspace


@main.command()
@click.option("--host", default="127.0.0.1", show_default=True)
@click.option("--port", type=int, default=8000, show_default=True)
@click.option(
    "--worker/--no-worker",
    default=True,
    show_default=True,
    help="Run the background worker (--no-worker: `contactlab worker` runs it elsewhere).",
)
@click.option(
    "--workers",
    type=click.IntRange(min=1),
    default=1,
    show_default=True,
    help="API processes. With more than one, the background worker runs in a process of its"
    " own beside them (as `contactlab worker`), stopped with them.",
)
@common
def serve(
    settings: Settings, output: Output, host: str, port: int, worker: bool, workers: int
) -> None:
    """Run the HTTP API, the web UI and (by default) the background worker."""
    import uvicorn

    from labeling import create_token, token_count

    from ..http.app import create_app

    ws = Workspace(settings)  # migrates the schema once, before any API process starts
    try:
        with ws.session() as session:
            first = token_count(session) == 0
            secret = create_token(session, "admin", "first-login") if first else None
    finally:
        ws.close()
    if secret:
        click.echo(f"No tokens yet: created an admin token (shown once): {secret}", err=True)
    if workers == 1:
        app = create_app(settings, run_worker=worker)
        uvicorn.run(app, host=host, port=port, log_level="info")
        return
    # Each API process builds its app from the environment (uvicorn imports the factory in
    # every process it starts); the data dir is the one setting that may come from a flag.
    os.environ["CONTACTLAB_DATA_DIR"] = str(settings.data_dir.resolve())
    if not settings.bulk_read_slots:  # the processes share the cores' bulk-read turns
        os.environ["CONTACTLAB_BULK_READ_SLOTS"] = str(max(1, usable_cores() // workers))
    job_worker = _start_worker(settings) if worker else None
    try:
        uvicorn.run(
            "api.http.app:app_from_environment",
            factory=True,
            workers=workers,
            host=host,
            port=port,
            log_level="info",
        )
    finally:
        if job_worker is not None:
            _stop(job_worker)


def _start_worker(settings: Settings) -> subprocess.Popen[bytes]:
    """``contactlab worker`` on the same data dir, as a child that the kernel stops (SIGTERM)
    if this process dies without stopping it."""
    command = [sys.executable, "-m", "api", "worker", "--data-dir", str(settings.data_dir)]
    return subprocess.Popen(command, preexec_fn=_stop_with_parent)


def _stop_with_parent() -> None:
    """In the child, before it runs: SIGTERM it when its parent dies (Linux prctl)."""
    if sys.platform == "linux":
        import ctypes
        import signal

        pr_set_pdeathsig = 1
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(pr_set_pdeathsig, signal.SIGTERM)


def _stop(process: subprocess.Popen[bytes]) -> None:
    """SIGTERM, then SIGKILL if the worker has not stopped within its lease's heartbeat."""
    process.terminate()
    try:
        process.wait(timeout=30)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()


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
