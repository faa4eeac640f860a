"""Tables of the label store (SQLAlchemy 2 declarative models).

The schema itself is owned by the Alembic migrations in ``migrations/``; these classes must
match them (a test compares the two). ``Base`` is shared: the job tables (``api.jobs.models``)
are declared on it too, so the one migration history covers them.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    String,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column
from sqlalchemy.types import TypeDecorator


def utcnow() -> datetime:
    return datetime.now(UTC)


class UtcDateTime(TypeDecorator[datetime]):
    """A timezone-aware UTC datetime on every backend (SQLite hands back naive ones)."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_result_value(self, value: datetime | None, dialect: object) -> datetime | None:
        return value.replace(tzinfo=UTC) if value and value.tzinfo is None else value


class Base(DeclarativeBase):
    pass


class Run(Base):
    """One Panda topic of one ingested log; its windows live in the windows table."""

    __tablename__ = "runs"

    run_id: Mapped[str] = mapped_column(String(32), primary_key=True)
    source: Mapped[str] = mapped_column(String(1024))
    # The name the log was uploaded under (multipart filename, tus metadata); None: not uploaded.
    filename: Mapped[str | None] = mapped_column(String(255), nullable=True)
    format: Mapped[str] = mapped_column(String(16))
    topic: Mapped[str] = mapped_column(String(256))
    msgtype: Mapped[str] = mapped_column(String(256))
    digest: Mapped[str] = mapped_column(String(64), index=True)
    robot: Mapped[str] = mapped_column(String(64))
    samples: Mapped[int] = mapped_column(Integer)
    windows: Mapped[int] = mapped_column(Integer)
    t_start_ns: Mapped[int] = mapped_column(BigInteger)
    t_end_ns: Mapped[int] = mapped_column(BigInteger)
    rate_hz: Mapped[int] = mapped_column(Integer)
    source_rate_hz: Mapped[float] = mapped_column(Float)
    quality: Mapped[dict[str, Any]] = mapped_column(JSON)
    table_version: Mapped[int] = mapped_column(Integer)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class LabelRevision(Base):
    """One event in a label interval's history: created, updated or deleted.

    Nothing is ever updated in place. The state at revision R is, for every ``label_id``, its
    newest row with ``revision <= R``, unless that row is a deletion.
    """

    __tablename__ = "label_revisions"
    __table_args__ = (Index("ix_label_revisions_run_span", "run_id", "start_ns"),)

    revision: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    label_id: Mapped[str] = mapped_column(String(32), index=True)
    run_id: Mapped[str] = mapped_column(String(32), ForeignKey("runs.run_id"), index=True)
    action: Mapped[str] = mapped_column(String(8))  # create | update | delete
    start_ns: Mapped[int] = mapped_column(BigInteger)
    end_ns: Mapped[int] = mapped_column(BigInteger)
    label: Mapped[str] = mapped_column(String(32))
    annotator: Mapped[str] = mapped_column(String(128))
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class Token(Base):
    """An API token; only its sha256 is stored. ``id`` names it for listing and revoking."""

    __tablename__ = "tokens"

    token_hash: Mapped[str] = mapped_column(String(64), primary_key=True)
    id: Mapped[str] = mapped_column(String(16), unique=True)
    name: Mapped[str] = mapped_column(String(128))
    role: Mapped[str] = mapped_column(String(16))
    created_at: Mapped[datetime] = mapped_column(UtcDateTime, default=utcnow)
    expires_at: Mapped[datetime | None] = mapped_column(UtcDateTime, nullable=True)
    # Revoked tokens stay listed (who had access, and until when) but never authenticate.
    revoked_at: Mapped[datetime | None] = mapped_column(UtcDateTime, nullable=True)
