"""The job tables: jobs, the retrain policy and its events (SQLAlchemy 2 declarative models).

They share the label store's ``Base``, so one Alembic history (``labeling/migrations``) owns the
whole schema; these classes must match it (``tests/labeling/test_store.py`` compares the two).
A job's kind and state are read back as ``JobKind`` and ``JobState``: the stored strings are
the enums' values, and a row holding one that is not known is refused with what it holds.
"""

from __future__ import annotations

import enum
from datetime import datetime
from typing import Any, TypeVar

from sqlalchemy import JSON, DateTime, Float, Index, Integer, String, text
from sqlalchemy.orm import Mapped, mapped_column
from sqlalchemy.types import TypeDecorator

from labeling.models import Base, UtcDateTime, utcnow

from .requests import JobKind

__all__ = ["Job", "JobKind", "JobState", "RetrainEvent", "RetrainPolicy", "UnknownValueError"]


class JobState(enum.StrEnum):
    """Where a job is. A cancelled job is failed, with "cancelled by ..." as its error."""

    QUEUED = "queued"
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    FAILED = "failed"


LIVE_STATES = (JobState.QUEUED, JobState.RUNNING)  # a worker has it, or will
EnumT = TypeVar("EnumT", bound=enum.StrEnum)


class UnknownValueError(ValueError):
    """A kind or state this code does not know, stored or about to be."""


class EnumText(TypeDecorator[EnumT]):
    """A str enum stored as its value in a plain string column (the schema stays VARCHAR)."""

    impl = String
    cache_ok = True

    def __init__(self, enum_type: type[EnumT], length: int) -> None:
        super().__init__(length)
        self.enum_type = enum_type

    def _known(self, value: str) -> EnumT:
        try:
            return self.enum_type(value)
        except ValueError:
            known = ", ".join(self.enum_type)
            raise UnknownValueError(
                f"unknown {self.enum_type.__name__} {value!r} (known: {known})"
            ) from None

    def process_bind_param(self, value: EnumT | str | None, dialect: object) -> str | None:
        return None if value is None else self._known(value).value

    def process_result_value(self, value: str | None, dialect: object) -> EnumT | None:
        return None if value is None else self._known(value)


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
            sqlite_where=text(f"state != '{JobState.FAILED}'"),
            postgresql_where=text(f"state != '{JobState.FAILED}'"),
        ),
    )

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    kind: Mapped[JobKind] = mapped_column(EnumText(JobKind, 32))
    # Same kind and key: the same work; a retried request gets the existing job.
    key: Mapped[str] = mapped_column(String(256), index=True)
    state: Mapped[JobState] = mapped_column(EnumText(JobState, 16), index=True)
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
    # The fields set over the defaults (``api.jobs.retrain.RetrainSettings``).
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
