"""Predictions ready before they are asked for: the worker scores runs with each champion.

Every few seconds (and at once after an ingest) the worker's scoring lane looks for runs that
no champion's cached predictions cover: a run that just arrived, every run once a new champion
is promoted, and whatever was ingested from the command line while no worker ran, which the
first look after a worker starts finds. It queues one ``score`` job for those runs, per model;
``GET /jobs`` shows it, with its progress over the runs. ``GET /runs/{id}/predictions`` on a
run that is not scored yet answers 202 with the job that scores it (queueing one if none does),
so no request scores a whole run while the labeller waits.

No duplicates: a run already in a queued or running score job for that version is left out,
and two workers that find the same runs make the same job (``ScoreJob.key``). A job whose
version is no longer the champion when it comes to a run stops there: the new champion has
its own job.
"""

from __future__ import annotations

import logging
import time
import traceback
from collections.abc import Callable, Iterable, Sequence
from typing import NotRequired, TypedDict

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from labeling import Run, get_run

from ..services.predictions import score_once, scored_runs
from ..services.training import registry_for
from ..services.workspace import Workspace
from . import queue
from .models import LIVE_STATES, Job, JobState
from .requests import ScoreJob

log = logging.getLogger("contactlab.worker")
CHECK_EVERY_S = 5.0  # how often the scoring lane looks for unscored runs
SCORE_KINDS = (ScoreJob.kind,)  # what the worker's scoring lane runs


def _score_jobs(
    session: Session, model: str, version: int, states: Sequence[JobState]
) -> list[Job]:
    prefix = f"score:{model}@{version}:"
    return list(
        session.scalars(
            select(Job).where(
                Job.kind == ScoreJob.kind,
                Job.state.in_(list(states)),
                Job.key.startswith(prefix, autoescape=True),
            )
        )
    )


def pending(session: Session, model: str, version: int) -> dict[str, Job]:
    """The runs a queued or running score job of this version holds, with the job."""
    held: dict[str, Job] = {}
    for job in _score_jobs(session, model, version, LIVE_STATES):
        for run_id in job.params["run_ids"]:
            held.setdefault(run_id, job)
    return held


def enqueue(session: Session, model: str, version: int, run_ids: Iterable[str]) -> Job:
    """The score job for these runs (scored in this order): the live one with the same runs,
    or a new one."""
    runs = tuple(dict.fromkeys(run_ids))
    prefix = ScoreJob.runs_key(model, version, runs)
    done = session.scalar(
        select(func.count())
        .select_from(Job)
        .where(
            Job.kind == ScoreJob.kind,
            Job.state == JobState.SUCCEEDED,
            Job.key.startswith(prefix, autoescape=True),
        )
    )
    return queue.enqueue(session, ScoreJob(model, version, runs, int(done or 0)))


def request_scoring(session: Session, model: str, version: int, run_id: str) -> Job:
    """The job that scores this run for this version: the one that holds it, else a new one."""
    return pending(session, model, version).get(run_id) or enqueue(
        session, model, version, [run_id]
    )


def champions(ws: Workspace) -> dict[str, int]:
    """Each registered model's champion version. A data dir without a registry has none,
    found without loading MLflow (a worker that never trains never needs it)."""
    settings = ws.settings
    if settings.mlflow_uri is None and not (settings.data_dir / "mlflow.db").exists():
        return {}
    registry = registry_for(settings)
    found = {name: registry.champion(name) for name in registry.names()}
    return {name: v for name, v in found.items() if v is not None}


class ScoreSweep:
    """One worker's look for unscored runs, every ``CHECK_EVERY_S`` seconds and at its start.

    Each run is queued at most once per champion version by this worker (``tried``), so a run
    whose own job failed is not queued again on every look: its next request, or the next
    worker, tries again. A run another job held is looked at again once that job is over."""

    def __init__(self, ws: Workspace, every_s: float = CHECK_EVERY_S) -> None:
        self.ws = ws
        self.every_s = every_s
        self._last = float("-inf")
        self._tried: dict[tuple[str, int], set[str]] = {}

    def wake(self) -> None:
        """Look at the next chance (a run has just arrived)."""
        self._last = float("-inf")

    def tick(self) -> None:
        """Look if it is time to: at the lane's start, then every ``every_s``. A failed look is
        logged, and the next one retries."""
        if time.monotonic() - self._last < self.every_s:
            return
        try:
            self.sweep()
        except Exception:
            log.error("looking for unscored runs failed:\n%s", traceback.format_exc())

    def sweep(self) -> list[Job]:
        """Queue scoring for the runs no champion has scored or is scoring, the newest first
        (the likeliest to be opened next); the jobs queued."""
        self._last = time.monotonic()
        current = champions(self.ws)
        self._tried = {k: v for k, v in self._tried.items() if current.get(k[0]) == k[1]}
        if not current:
            return []
        with self.ws.reader() as session:  # ids only: this runs every few seconds
            run_ids = list(session.scalars(select(Run.run_id).order_by(Run.t_start_ns.desc())))
        jobs = []
        for model, version in current.items():
            tried = self._tried.setdefault((model, version), set())
            if not (todo := [r for r in run_ids if r not in tried]):
                continue
            with self.ws.reader() as session:
                held = pending(session, model, version)
            # A run held by a live job is looked at again next time, in case that job fails.
            if not (free := [r for r in todo if r not in held]):
                continue
            stored = scored_runs(self.ws.tables, model, version)
            tried.update(r for r in free if r in stored)
            if missing := [r for r in free if r not in stored]:
                with self.ws.session() as session:
                    job = enqueue(session, model, version, missing)
                    jobs.append(job)
                tried.update(missing)
                log.info("queued job %s: %s v%d on %d run(s)", job.id, model, version, len(missing))
        return jobs


class ScoreResult(TypedDict):
    """A score job's result: of its runs, how many it scored and how many already were."""

    model: str
    version: int
    runs: int
    scored: int
    already_scored: int
    superseded_by: NotRequired[int | None]  # the champion that took over half-way


def score_runs(
    ws: Workspace,
    job: ScoreJob,
    progress: Callable[[float, str], None],
    check: Callable[[], None],
) -> ScoreResult:
    """A score job's work: each of its runs scored and stored, unless it already is.

    ``check`` raises to stop the job (a cancel, the server stopping, a lost lease); it is
    called before each run and after each chunk of windows, so at most one chunk is lost."""
    registry = registry_for(ws.settings)
    stored = scored_runs(ws.tables, job.model, job.version)
    n, scored, already = len(job.run_ids), 0, 0
    superseded = False
    for i, run_id in enumerate(job.run_ids):
        check()
        champion = registry.champion(job.model)
        if champion != job.version:
            superseded = True  # the new champion's own job scores the runs
            break
        with ws.reader() as session:
            run = get_run(session, run_id)
        if run is None or run_id in stored:
            already += run is not None
            continue

        def step(fraction: float, at: int = i, run_id: str = run_id) -> None:
            progress((at + fraction) / n, run_id)
            check()

        score_once(ws, run, job.model, job.version, step)
        scored += 1
    result: ScoreResult = {
        "model": job.model,
        "version": job.version,
        "runs": n,
        "scored": scored,
        "already_scored": already,
    }
    if superseded:
        result["superseded_by"] = champion
    return result
