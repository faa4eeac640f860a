"""The training child process: what it runs, how it is tied to its worker, how its death
reads in the job's error."""

from __future__ import annotations

import ctypes
import logging
import multiprocessing
import os
import signal
import sys
import traceback
from typing import TYPE_CHECKING, Any

from ..services.errors import job_error, status_for

if TYPE_CHECKING:
    from multiprocessing.connection import Connection
    from pathlib import Path

    from ..services.settings import Settings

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
    params: dict[str, Any],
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
