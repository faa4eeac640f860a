"""Label intervals as an append-only history of revisions.

Every create, update and delete appends a row to ``label_revisions``; the global revision
number orders all of them, so "the labels at revision R" is a well-defined snapshot that a
dataset version can name. Intervals on one run never overlap: a request that would make them
(whatever the labels) is refused with the conflicting interval named. Posting an interval that
exists exactly as asked returns it (a retried request changes nothing).
"""

from __future__ import annotations

import uuid
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from sqlalchemy import Select, func, literal, select
from sqlalchemy.orm import Session

from dataset.schema import LABELS, WindowSpec
from dataset.window_labels import LabelInterval

from .errors import InvalidLabelError, LabelConflictError, UnknownLabelError
from .models import LabelRevision, Run
from .runs import lock_run

# Label intervals may reach a window past the recorded samples: a person marks what they
# saw, and the first and last samples are a stamp's jitter away from the recorder's clock.
EDGE_SLACK_NS = WindowSpec().duration_ns
CONFLICT_FIELDS = ("label_id", "start_ns", "end_ns", "label")  # of the interval in the way


@dataclass(frozen=True, kw_only=True)
class Interval(LabelInterval):
    """A label interval as it stands at some revision: the plain interval a dataset build
    reads, with the store's record of it (its id, who set it, and when)."""

    label_id: str
    annotator: str
    revision: int
    created_at: datetime


def latest_revision(session: Session) -> int:
    return session.scalar(select(func.max(LabelRevision.revision))) or 0


def current_labels(
    session: Session, run_id: str | None = None, *, at_revision: int | None = None
) -> list[Interval]:
    """The intervals standing at ``at_revision`` (default: now), by run and start time."""
    newest = select(LabelRevision.label_id, func.max(LabelRevision.revision).label("rev"))
    if run_id is not None:
        newest = newest.where(LabelRevision.run_id == run_id)
    if at_revision is not None:
        newest = newest.where(LabelRevision.revision <= at_revision)
    newest_sq = newest.group_by(LabelRevision.label_id).subquery()
    rows = session.scalars(
        select(LabelRevision)
        .join(newest_sq, LabelRevision.revision == newest_sq.c.rev)
        .where(LabelRevision.action != "delete")
        .order_by(LabelRevision.run_id, LabelRevision.start_ns)
    ).all()
    return [_interval(r) for r in rows]


def _standing(session: Session, label_ids: Select[Any]) -> list[Interval]:
    """The current state of the labels whose ids ``label_ids`` selects."""
    newest = (
        select(LabelRevision.label_id, func.max(LabelRevision.revision).label("rev"))
        .where(LabelRevision.label_id.in_(label_ids))
        .group_by(LabelRevision.label_id)
        .subquery()
    )
    rows = session.scalars(
        select(LabelRevision)
        .join(newest, LabelRevision.revision == newest.c.rev)
        .where(LabelRevision.action != "delete")
    ).all()
    return [_interval(r) for r in rows]


def overlapping(session: Session, run_id: str, start_ns: int, end_ns: int) -> list[Interval]:
    """Current intervals of a run that overlap [start_ns, end_ns).

    Only labels that ever touched the range are looked at (an index on run and start keeps
    that small), then judged by their newest revision: one may have moved away since.
    """
    touched = select(LabelRevision.label_id).where(
        LabelRevision.run_id == run_id,
        LabelRevision.start_ns < end_ns,
        LabelRevision.end_ns > start_ns,
    )
    return [i for i in _standing(session, touched) if i.start_ns < end_ns and start_ns < i.end_ns]


def label_history(session: Session, label_id: str) -> Sequence[LabelRevision]:
    return session.scalars(
        select(LabelRevision)
        .where(LabelRevision.label_id == label_id)
        .order_by(LabelRevision.revision)
    ).all()


def add_label(
    session: Session, run_id: str, start_ns: int, end_ns: int, label: str, annotator: str
) -> tuple[Interval, bool]:
    """Record a new interval; returns it and whether it was created (False: already there)."""
    run = lock_run(session, run_id)
    _validate(run, start_ns, end_ns, label)
    standing = overlapping(session, run_id, start_ns, end_ns)
    for other in standing:
        if (other.start_ns, other.end_ns, other.label) == (start_ns, end_ns, label):
            return other, False
    _refuse_overlap(standing, start_ns, end_ns, label, ignore=None)
    row = _append(
        session, uuid.uuid4().hex[:16], run_id, "create", start_ns, end_ns, label, annotator
    )
    return _interval(row), True


def update_label(
    session: Session,
    run_id: str,
    label_id: str,
    annotator: str,
    *,
    start_ns: int | None = None,
    end_ns: int | None = None,
    label: str | None = None,
) -> Interval:
    run = lock_run(session, run_id)
    old = _find(session, label_id, run_id)
    start = old.start_ns if start_ns is None else start_ns
    end = old.end_ns if end_ns is None else end_ns
    name = old.label if label is None else label
    if (start, end, name) == (old.start_ns, old.end_ns, old.label):
        return old  # nothing changes: no revision (it would look like new labels to retrain)
    _validate(run, start, end, name)
    _refuse_overlap(overlapping(session, run_id, start, end), start, end, name, ignore=label_id)
    return _interval(_append(session, label_id, run_id, "update", start, end, name, annotator))


def delete_label(session: Session, run_id: str, label_id: str, annotator: str) -> Interval:
    lock_run(session, run_id)
    old = _find(session, label_id, run_id)
    row = _append(
        session, label_id, run_id, "delete", old.start_ns, old.end_ns, old.label, annotator
    )
    return _interval(row)


def import_labels(
    session: Session, run_id: str, intervals: Iterable[dict[str, object]], annotator: str
) -> list[Interval]:
    """Add many intervals at once: all of them, or (on the first refusal) none."""
    added = []
    for i, item in enumerate(intervals):
        try:
            # Untrusted values: int() of a wrong type raises the TypeError caught below.
            start, end, label = int(item["start_ns"]), int(item["end_ns"]), str(item["label"])  # type: ignore[call-overload]
        except (KeyError, TypeError, ValueError) as err:
            raise InvalidLabelError(
                f"interval {i}: needs integer start_ns, end_ns and a label"
            ) from err
        try:
            interval, created = add_label(session, run_id, start, end, label, annotator)
        except InvalidLabelError as err:
            raise InvalidLabelError(f"interval {i}: {err}") from err
        except LabelConflictError as err:
            raise LabelConflictError(f"interval {i}: {err}", err.conflict) from err
        if created:
            added.append(interval)
    return added


def _validate(run: Run, start_ns: int, end_ns: int, label: str) -> None:
    if label not in LABELS:
        raise InvalidLabelError(f"unknown label {label!r}; labels are {', '.join(LABELS)}")
    if start_ns >= end_ns:
        raise InvalidLabelError(f"empty interval: start_ns {start_ns} >= end_ns {end_ns}")
    low, high = run.t_start_ns - EDGE_SLACK_NS, run.t_end_ns + EDGE_SLACK_NS
    if start_ns < low or end_ns > high:
        raise InvalidLabelError(
            f"interval [{start_ns}, {end_ns}) lies outside run {run.run_id} "
            f"[{run.t_start_ns}, {run.t_end_ns}]"
        )


def _refuse_overlap(
    standing: list[Interval], start_ns: int, end_ns: int, label: str, ignore: str | None
) -> None:
    for other in standing:
        if other.label_id != ignore and other.start_ns < end_ns and start_ns < other.end_ns:
            same = " (same label: edit that interval instead)" if other.label == label else ""
            conflict = {key: getattr(other, key) for key in CONFLICT_FIELDS}
            raise LabelConflictError(
                f"[{start_ns}, {end_ns}) overlaps label {other.label_id} {other.label} "
                f"[{other.start_ns}, {other.end_ns}){same}",
                conflict,
            )


def _find(session: Session, label_id: str, run_id: str) -> Interval:
    for interval in _standing(session, select(literal(label_id))):
        if interval.run_id == run_id:
            return interval
    raise UnknownLabelError(f"no label {label_id} on run {run_id}")


def _append(
    session: Session,
    label_id: str,
    run_id: str,
    action: str,
    start_ns: int,
    end_ns: int,
    label: str,
    annotator: str,
) -> LabelRevision:
    row = LabelRevision(
        label_id=label_id,
        run_id=run_id,
        action=action,
        start_ns=start_ns,
        end_ns=end_ns,
        label=label,
        annotator=annotator,
    )
    session.add(row)
    session.flush()
    return row


def _interval(row: LabelRevision) -> Interval:
    return Interval(
        row.run_id,
        row.start_ns,
        row.end_ns,
        row.label,
        label_id=row.label_id,
        annotator=row.annotator,
        revision=row.revision,
        created_at=row.created_at,
    )
