"""Jobs, and the retraining policy with the retrainings it started."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from trainer.vocabulary import DEFAULT_INPUTS

from .common import (
    DATASET_NAME,
    Architecture,
    BatchSize,
    Body,
    Inputs,
    JobStateName,
    Objective,
    Target,
    Timestamp,
)
from .models import ComparisonPublic


class JobPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: str
    kind: str
    state: JobStateName
    progress: float
    error: str | None
    result: dict[str, Any] | None
    created_at: Timestamp
    updated_at: Timestamp


class JobAccepted(BaseModel):
    job_id: str


class RetrainPolicyPublic(BaseModel):
    enabled: bool
    min_new_windows: int
    debounce_minutes: float
    check_every_s: float
    dataset: str
    arch: Architecture
    loss: Objective
    target: Target
    epochs: int
    batch_size: int
    inputs: Inputs = DEFAULT_INPUTS  # policies stored before inputs were a recipe field


class RetrainPolicyUpdate(Body):
    enabled: bool | None = None
    min_new_windows: int | None = Field(None, ge=1, le=10**9)
    debounce_minutes: float | None = Field(None, ge=0, le=7 * 24 * 60)  # at most a week
    # At most an hour between checks: a huge interval would silently turn retraining off.
    check_every_s: float | None = Field(None, ge=0.1, le=3600)
    dataset: str | None = Field(None, pattern=DATASET_NAME)
    arch: Architecture | None = None
    loss: Objective | None = None
    target: Target | None = None
    epochs: int | None = Field(None, ge=1, le=500)
    batch_size: BatchSize | None = None
    inputs: Inputs | None = None


class RetrainEventPublic(BaseModel):
    id: int
    created_at: Timestamp
    reason: str
    new_windows: int
    label_revision: int
    job_id: str
    state: str
    error: str | None
    result: dict[str, Any] | None
    comparison: ComparisonPublic | None = Field(
        None, description="the champion gate's verdict on the retrained version"
    )
    backoff: str | None = Field(None, description="after a failure: how long the retry waits")
    retry_after: Timestamp | None = Field(
        None, description="after a failure: the earliest time a retry on these labels starts"
    )
