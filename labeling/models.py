"""Tables of the label store (SQLAlchemy 2 declarative models).

The schema itself is owned by the Alembic migrations in ``migrations/``; these classes must
match them (a test compares the two).
"""

from __future__ import annotations

from datetime import UTC, datetime

from sqlalchemy import JSON, BigInteger, DateTime, Float, Integer, String
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column


def utcnow() -> datetime:
    return datetime.now(UTC)


class Base(DeclarativeBase):
    pass


class Run(Base):
    """One Panda topic of one ingested log; its windows live in the windows table."""

    __tablename__ = "runs"

    run_id: Mapped[str] = mapped_column(String(32), primary_key=True)
    source: Mapped[str] = mapped_column(String(1024))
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
    quality: Mapped[dict] = mapped_column(JSON)
    table_version: Mapped[int] = mapped_column(Integer)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
