"""Data access for runs: plain functions taking the session explicitly."""

from __future__ import annotations

from collections.abc import Sequence

from sqlalchemy import select
from sqlalchemy.orm import Session

from dataset.errors import did_you_mean

from .errors import UnknownRunError
from .models import Run


def get_run(session: Session, run_id: str) -> Run | None:
    return session.get(Run, run_id)


def require_run(session: Session, run_id: str) -> Run:
    run = session.get(Run, run_id)
    if run is None:
        raise unknown_run(session, run_id)
    return run


def unknown_run(session: Session, run_id: str) -> UnknownRunError:
    """The "no run X" error, naming the closest run ids where one is close (a typo)."""
    known = session.scalars(select(Run.run_id)).all()
    return UnknownRunError(f"no run {run_id}{did_you_mean(run_id, known)}")


def lock_run(session: Session, run_id: str) -> Run:
    """The run, locked for this transaction: label writes on one run happen one at a time.

    PostgreSQL takes a row lock; SQLite write transactions already run one at a time
    (``db.make_engine`` begins them IMMEDIATE).
    """
    run = session.scalar(select(Run).where(Run.run_id == run_id).with_for_update())
    if run is None:
        raise unknown_run(session, run_id)
    return run


def missing_runs(session: Session, run_ids: Sequence[str]) -> list[str]:
    """Those of ``run_ids`` that name no run, in the order given."""
    found = set(session.scalars(select(Run.run_id).where(Run.run_id.in_(set(run_ids)))))
    return [r for r in dict.fromkeys(run_ids) if r not in found]


def list_runs(session: Session) -> Sequence[Run]:
    return session.scalars(select(Run).order_by(Run.t_start_ns, Run.run_id)).all()


def add_run(session: Session, run: Run) -> Run:
    session.add(run)
    session.flush()
    return run
