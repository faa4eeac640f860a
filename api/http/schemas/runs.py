"""Runs, their labels and their signals."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

from .common import Body, LabelName, Nanoseconds, Timestamp


class RunPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    run_id: str
    source: str
    filename: str | None = Field(None, description="the name the log was uploaded under")
    format: str
    topic: str
    msgtype: str
    robot: str
    samples: int
    windows: int
    t_start_ns: int
    t_end_ns: int
    rate_hz: int
    source_rate_hz: float
    quality: dict[str, int | float] = Field(
        description="how the log was recorded: messages, duplicates, reordered, jitter, …"
    )
    labelled_fraction: float = 0.0


class LabelCreate(Body):
    start_ns: Nanoseconds = Field(description="inclusive, nanoseconds of the log's clock")
    end_ns: Nanoseconds = Field(description="exclusive")
    label: LabelName


class LabelUpdate(Body):
    start_ns: Nanoseconds | None = None
    end_ns: Nanoseconds | None = None
    label: LabelName | None = None


class LabelPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    label_id: str
    run_id: str
    start_ns: int
    end_ns: int
    label: str
    annotator: str
    revision: int
    created_at: Timestamp


class LabelRevisionPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    revision: int
    label_id: str
    action: str
    start_ns: int
    end_ns: int
    label: str
    annotator: str
    created_at: Timestamp


class Signals(BaseModel):
    run_id: str
    start_ns: int
    end_ns: int
    period_ns: int
    downsampled: bool
    level: int = Field(0, description="pyramid level read: 0 the samples, k buckets of 16**k")
    bucket_samples: int = Field(1, description="samples summarised by each pair of points")
    t_ns: list[int]
    channels: dict[str, list[float]]
