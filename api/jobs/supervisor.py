"""The training child process: what it runs, how it is tied to its worker, how its death
reads in the job's error, and the worker's side of it (``train_isolated``).

Training (``train``, ``retrain``, and the champion's re-scoring for the gate) runs in a child
process started with ``spawn``: the child gets the job's parameters and the settings, never
live objects, and sends back progress and then its result through a pipe. If the child dies
(the kernel's OOM killer, a signal, a crash) only the job fails, with the cause. The model is
registered by the worker, after the child has returned a complete result: the registry's
several writes (run, artifacts, version, alias) then never start for a child that did not
finish, and a child killed at any point, by a cancel or otherwise, leaves nothing registered.
"""

from __future__ import annotations

import ctypes
import logging
import multiprocessing
import os
import signal
import sys
import traceback
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from ..services.errors import job_error, status_for
from .lease import JobStoppedError

if TYPE_CHECKING:
    from multiprocessing.connection import Connection
    from pathlib import Path

    from trainer.records import Recipe
    from trainer.train import TrainConfig

    from ..services.settings import Settings
    from ..services.workspace import Workspace
    from .queue import JobResult

log = logging.getLogger("contactlab.worker")
PR_SET_PDEATHSIG = 1  # prctl(2)


def death(exitcode: int | None) -> str:
    if exitcode is not None and exitcode < 0:
        sig = -exitcode
        name = signal.Signals(sig).name if sig in signal.valid_signals() else "?"
        hint = " — out of memory?" if sig == signal.SIGKILL else ""
        return f"training process killed by signal {sig} ({name}){hint}"
    return f"training process exited with code {exitcode} before returning a result"


def _die_with_parent() -> None:
    """Ask the kernel to SIGKILL this process when the worker dies (PR_SET_PDEATHSIG): a
    SIGKILLed worker runs no clean-up, and the pipe only tells a child that writes to it."""
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) != 0:
            log.warning("PR_SET_PDEATHSIG failed (errno %d)", ctypes.get_errno())
    parent = multiprocessing.parent_process()
    if parent is not None and os.getppid() != parent.pid:
        os._exit(1)  # the worker died before the tie was made


def train_child(
    conn: Connection,
    settings: Settings,
    dataset: str,
    version: int,
    params: Recipe,
    champion: tuple[int, Path] | None,
) -> None:
    """The child process: fit and score one recipe (and the champion), send the result."""
    _die_with_parent()
    try:
        from trainer.lifecycle import fit_and_score
        from trainer.train import TrainConfig

        def progress(fraction: float, what: str) -> None:
            conn.send(("progress", fraction, what))

        config = TrainConfig.from_params(params)
        fitted = fit_and_score(settings.table_store(), dataset, version, config, progress, champion)
        conn.send(("done", fitted))
    except Exception as err:
        if status_for(err) is None:
            log.error("training process failed:\n%s", traceback.format_exc())
        conn.send(("failed", job_error(err)))
    finally:
        conn.close()


def train_isolated(
    ws: Workspace,
    job_id: str,
    dataset: str,
    version: int,
    config: TrainConfig,
    *,
    update: Callable[[float, str], None],
    check: Callable[[], None],
    require_lease: Callable[[], None],
    poll_s: float,
) -> JobResult:
    """Fit and score in a child process, then register here; JobStoppedError if the child died
    or the job was cancelled (the child is killed: at most one epoch's work is lost). ``update``
    relays the child's progress, ``check`` raises once the job is cancelled, every ``poll_s``,
    and ``require_lease`` before registering."""
    from trainer.lifecycle import champion_for

    from ..services.training import register, registry_for

    config.validate()
    champion = champion_for(registry_for(ws.settings), config.target)
    ctx = multiprocessing.get_context("spawn")
    receive, send = ctx.Pipe(duplex=False)
    child = ctx.Process(
        target=train_child,
        args=(send, ws.settings, dataset, version, config.params(), champion),
        name=f"contactlab-train-{job_id[:8]}",
        daemon=True,  # ended when the worker exits; if it is killed: _die_with_parent
    )
    child.start()
    send.close()  # the child holds the only writing end: EOF once it is gone
    message: tuple[Any, ...] = ("running",)
    try:
        while message[0] in ("running", "progress"):
            check()
            if receive.poll(poll_s):
                try:
                    message = receive.recv()
                except EOFError:  # the child is gone without a result
                    break
                if message[0] == "progress":
                    update(message[1], message[2])
            elif not child.is_alive() and not receive.poll():
                break
    finally:
        if child.is_alive() and message[0] != "done":
            child.kill()
        child.join()
        receive.close()
    if message[0] == "failed":
        raise JobStoppedError(message[1])
    if message[0] != "done":
        raise JobStoppedError(death(child.exitcode))
    check()  # a cancel that came while the child finished
    require_lease()  # a model is registered only by a worker that holds the job
    return register(ws, dataset, version, message[1])
