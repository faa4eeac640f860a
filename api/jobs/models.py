"""The job tables: jobs, the retrain policy and its events (SQLAlchemy 2 declarative models).

They share the label store's ``Base``, so one Alembic history (``labeling/migrations``) owns the
whole schema; these classes must match it (``tests/labeling/test_store.py`` compares the two).
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import JSON, DateTime, Float, Index, Integer, String, text
from sqlalchemy.orm import Mapped, mapped_column

from labeling.models import Base, UtcDateTime, utcnow

__all__ = ["Job", "RetrainEvent", "RetrainPolicy"]


class Job(Base):
    """Long work (ingest, dataset build, training) run by the background worker."""

    __tablename__ = "jobs"
    # One live (not failed) job per kind and key: the database, not a lock, decides which of
    # two racing submits made it (api.jobs.queue.submit).
    __table_args__ = (
        Index(
            "uq_jobs_live_key",
            "kind",
            "key",
            unique=True,
            sqlite_where=text("state != 'failed'"),
            postgresql_where=text("state != 'failed'"),
        ),
    )

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    kind: Mapped[str] = mapped_column(String(32))
    # Same kind and key: the same work; a retried request gets the existing job.
    key: Mapped[str] = mapped_column(String(256), index=True)
    state: Mapped[str] = mapped_column(String(16), index=True)  # queued running succeeded failed
    progress: Mapped[float] = mapped_column(Float, default=0.0)
    # The request (``requests.JobRequest.params``) and the handler's result: JSON of their own.
    params: Mapped[dict[str, Any]] = mapped_column(JSON)
    result: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    error: Mapped[str | None] = mapped_column(String(2048), nullable=True)
    worker: Mapped[str | None] = mapped_column(String(64), nullable=True)
    # A claim: a fresh token per claim, and the time its lease runs out unless renewed. Every
    # write by the claiming worker names its token, so a worker that lost the claim writes nothing.
    claim_token: Mapped[str | None] = mapped_column(String(32), nullable=True)
    lease_expires_at: Mapped[datetime | None] = mapped_column(UtcDateTime, nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class RetrainPolicy(Base):
    """The automatic-retraining policy (one row): when to retrain, and what recipe."""

    __tablename__ = "retrain_policy"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    # The fields set over the defaults (``api.jobs.retrain.Policy``).
    policy: Mapped[dict[str, Any]] = mapped_column(JSON)
    updated_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class RetrainEvent(Base):
    """One automatic retrain: why it fired, the job that ran it, what came of it."""

    __tablename__ = "retrain_events"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    reason: Mapped[str] = mapped_column(String(512))
    new_windows: Mapped[int] = mapped_column(Integer)
    label_revision: Mapped[int] = mapped_column(Integer)
    job_id: Mapped[str] = mapped_column(String(32))
