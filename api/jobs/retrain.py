"""Automatic retraining: when enough newly labelled windows exist, build, train, promote.

The policy (stored in the database, visible and editable over HTTP) fires when at least
``min_new_windows`` labelled windows exist beyond the label revision of the champion's dataset
(or of the last retrain, so an unpromoted retrain does not repeat itself on the same labels),
and no retrain was started in the last ``debounce_minutes``. The retrain itself is a job: build
the next dataset version, train the recipe, register, and promote only under the champion rule.

A retrain that fails is not re-fired at once on the same labels (a recipe that runs out of
memory would do so again): after the n-th consecutive failure on one label revision the next
try waits ``BACKOFF_S`` · 2ⁿ⁻¹ (at most ``BACKOFF_MAX_S``) from that failure; new labels, a new
revision, start afresh. The history says when the next try may come.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any, TypedDict, cast

from sqlalchemy import select
from sqlalchemy.orm import Session

from dataset.schema import WindowSpec
from dataset.versions import get_manifest
from labeling import Interval, current_labels, latest_revision
from trainer.vocabulary import DEFAULT_INPUTS

from ..services.workspace import Workspace
from . import queue
from .models import LIVE_STATES, Job, JobState, RetrainEvent, RetrainPolicy
from .requests import RecipeChoice, RetrainJob


class RetrainSettings(TypedDict):
    """When to retrain, and what recipe (``RetrainPolicyPublic`` over HTTP)."""

    enabled: bool
    min_new_windows: int
    debounce_minutes: float
    check_every_s: float
    dataset: str  # "auto": the policy's own dataset
    arch: str
    loss: str
    target: str
    epochs: int
    batch_size: int
    inputs: str


DEFAULT_POLICY: RetrainSettings = {
    "enabled": True,
    "min_new_windows": 200,
    "debounce_minutes": 10.0,
    "check_every_s": 30.0,
    "dataset": "auto",
    "arch": "conv1d",
    "loss": "triplet",
    "target": "3class",
    "epochs": 30,
    "batch_size": 64,
    "inputs": DEFAULT_INPUTS,
}
BACKOFF_S = 60.0
BACKOFF_MAX_S = 6 * 3600.0


def get_policy(session: Session, enabled_by_default: bool = True) -> RetrainSettings:
    """The stored policy over the defaults (``CONTACTLAB_RETRAIN_ENABLED`` sets ``enabled``)."""
    row = session.get(RetrainPolicy, 1)
    stored = row.policy if row else {}  # checked on the way in (``RetrainPolicyUpdate``)
    return cast(RetrainSettings, {**DEFAULT_POLICY, "enabled": enabled_by_default, **stored})


def set_policy(
    session: Session, changes: Mapping[str, Any], enabled_by_default: bool = True
) -> RetrainSettings:
    policy = cast(RetrainSettings, {**get_policy(session, enabled_by_default), **changes})
    row = session.get(RetrainPolicy, 1)
    if row is None:
        session.add(RetrainPolicy(id=1, policy={**policy}))
    else:
        row.policy = {**policy}
        row.updated_at = datetime.now(UTC)
    session.flush()
    return policy


def labelled_windows(intervals: Iterable[Interval], spec: WindowSpec = WindowSpec()) -> int:
    """How many whole windows the intervals hold (a cheap count, no table scan)."""
    total = 0
    for i in intervals:
        span = i.end_ns - i.start_ns - spec.duration_ns
        if span >= 0:
            total += span // (spec.stride * spec.period_ns) + 1
    return total


def _baseline_revision(ws: Workspace, session: Session, target: str) -> int:
    """The label revision the current state is compared with."""
    revisions = [0]
    last = session.scalar(select(RetrainEvent).order_by(RetrainEvent.id.desc()).limit(1))
    if last is not None:
        job = session.get(Job, last.job_id)
        if job is not None and job.state == JobState.SUCCEEDED:
            revisions.append(last.label_revision)
    from trainer.model_ref import ModelRef, model_name

    from ..services.training import registry_for

    registry = registry_for(ws.settings)
    name = model_name(target)
    if registry.champion(name) is not None:
        _, mv = registry.version(ModelRef(name, None, "champion"))
        manifest = get_manifest(ws.tables, mv.tags["dataset"], int(mv.tags["dataset_version"]))
        revisions.append(manifest["inputs"]["label_revision"])
    return max(revisions)


def _aware(t: datetime) -> datetime:
    return t if t.tzinfo else t.replace(tzinfo=UTC)  # SQLite returns naive UTC times


def _events(session: Session) -> list[tuple[RetrainEvent, Job | None]]:
    """Every retrain event with its job, oldest first, read in one statement. On PostgreSQL
    each statement of a session sees the latest commits: a row's state and its backoff read
    apart could disagree (a job failing between the two reads showed as failed, no backoff)."""
    rows = session.execute(
        select(RetrainEvent, Job)
        .outerjoin(Job, Job.id == RetrainEvent.job_id)
        .order_by(RetrainEvent.id)
        .execution_options(populate_existing=True)  # this read's state, not one held before
    )
    return [(event, job) for event, job in rows]


@dataclass(frozen=True)
class Backoff:
    """A failed retrain's place in its revision's run of failures, and what follows from it."""

    failures: int
    retry_after: datetime  # the earliest the next retry on that revision may start
    backoff: str  # the same, in words


def _backoffs(events: list[tuple[RetrainEvent, Job | None]]) -> dict[int, Backoff]:
    """Per event id of a failed retrain: its backoff."""
    out: dict[int, Backoff] = {}
    streak: dict[int, int] = {}
    for event, job in events:
        if job is None or job.state != JobState.FAILED:
            streak[event.label_revision] = 0
            continue
        n = streak[event.label_revision] = streak.get(event.label_revision, 0) + 1
        wait = min(BACKOFF_S * 2 ** (n - 1), BACKOFF_MAX_S)
        out[event.id] = Backoff(
            failures=n,
            retry_after=_aware(job.updated_at) + timedelta(seconds=wait),
            backoff=(
                f"failure {n} in a row on label revision {event.label_revision}: "
                f"the next retry on it waits {wait:.0f} s"
            ),
        )
    return out


def _retrain_pending(session: Session) -> bool:
    return (
        session.scalar(
            select(Job.id).where(Job.kind == RetrainJob.kind, Job.state.in_(LIVE_STATES))
        )
        is not None
    )


def evaluate_trigger(ws: Workspace, now: datetime | None = None) -> RetrainEvent | None:
    """Start a retrain job if the policy says so; the event records why.

    The decision is read in a reader session (the champion lookup in MLflow is slow, and a
    write session would hold every labeller's write turn meanwhile); only the job and its
    event are written, in a short write session that checks again that no retrain is pending.
    """
    now = now or datetime.now(UTC)
    with ws.reader() as session:
        policy = get_policy(session, ws.settings.retrain_enabled)
        if not policy["enabled"] or _retrain_pending(session):
            return None
        last = session.scalar(select(RetrainEvent).order_by(RetrainEvent.id.desc()).limit(1))
        debounce = timedelta(minutes=policy["debounce_minutes"])
        if last is not None and now - _aware(last.created_at) < debounce:
            return None
        revision = latest_revision(session)
        if last is not None and last.label_revision == revision:
            backoff = _backoffs(_events(session)).get(last.id)
            if backoff is not None and now < backoff.retry_after:
                return None
        baseline = _baseline_revision(ws, session, policy["target"])
        new = labelled_windows(current_labels(session, at_revision=revision)) - (
            labelled_windows(current_labels(session, at_revision=baseline)) if baseline else 0
        )
    if new < policy["min_new_windows"]:
        return None
    recipe: RecipeChoice = {  # the policy's recipe fields
        "arch": policy["arch"],
        "loss": policy["loss"],
        "target": policy["target"],
        "epochs": policy["epochs"],
        "batch_size": policy["batch_size"],
        "inputs": policy["inputs"],
    }
    request = RetrainJob(policy["dataset"], revision, recipe)
    with ws.session() as session:
        if _retrain_pending(session):  # another worker decided the same meanwhile
            return None
        job = queue.enqueue(session, request)
        event = RetrainEvent(
            reason=(
                f"{new} newly labelled windows since label revision {baseline} "
                f"(threshold {policy['min_new_windows']})"
            ),
            new_windows=new,
            label_revision=revision,
            job_id=job.id,
        )
        session.add(event)
        session.flush()
        return event


class RetrainRow(TypedDict):
    """One retrain in the history (``RetrainEventPublic`` over HTTP)."""

    id: int
    created_at: datetime
    reason: str
    new_windows: int
    label_revision: int
    job_id: str
    state: str  # the job's, or "unknown" once the job is gone
    error: str | None
    result: dict[str, Any] | None
    comparison: object  # the champion gate's verdict, from the result
    backoff: str | None
    retry_after: datetime | None


def history(session: Session) -> list[RetrainRow]:
    rows: list[RetrainRow] = []
    events = _events(session)  # once: each row's state and backoff from the same read
    backoffs = _backoffs(events)
    for event, job in events:
        backoff = backoffs.get(event.id)
        result = job.result if job else None
        rows.append(
            {
                "id": event.id,
                "created_at": event.created_at,
                "reason": event.reason,
                "new_windows": event.new_windows,
                "label_revision": event.label_revision,
                "job_id": event.job_id,
                "state": job.state if job else "unknown",
                "error": job.error if job else None,
                "result": result,
                "comparison": (result or {}).get("comparison"),
                "backoff": backoff.backoff if backoff else None,
                "retry_after": backoff.retry_after if backoff else None,
            }
        )
    return rows
