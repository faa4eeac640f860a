"""Request and response models of the HTTP API: what goes in, and what may come out."""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from dataset.schema import LABELS

LabelName = Literal[LABELS]  # type: ignore[valid-type]


class ErrorBody(BaseModel):
    detail: str | list[Any]


def errors(*codes: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses`` for error statuses, all with the {"detail": ...} body."""
    reasons = {
        401: "missing or unknown token",
        403: "the token's role may not do this",
        404: "no such object",
        409: "conflicts with what is stored",
        413: "upload over the size limit",
        422: "invalid input",
    }
    return {code: {"model": ErrorBody, "description": reasons[code]} for code in codes}


class Health(BaseModel):
    status: Literal["ok"]
    version: str


class RunPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    run_id: str
    source: str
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
    quality: dict[str, Any]
    labelled_fraction: float = 0.0


class JobPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: str
    kind: str
    state: Literal["queued", "running", "succeeded", "failed"]
    progress: float
    error: str | None
    result: dict[str, Any] | None
    created_at: datetime
    updated_at: datetime


class JobAccepted(BaseModel):
    job_id: str


class LabelCreate(BaseModel):
    start_ns: int = Field(description="inclusive, nanoseconds of the log's clock")
    end_ns: int = Field(description="exclusive")
    label: LabelName


class LabelUpdate(BaseModel):
    start_ns: int | None = None
    end_ns: int | None = None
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
    created_at: datetime


class LabelRevisionPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    revision: int
    label_id: str
    action: str
    start_ns: int
    end_ns: int
    label: str
    annotator: str
    created_at: datetime


class Signals(BaseModel):
    run_id: str
    start_ns: int
    end_ns: int
    period_ns: int
    downsampled: bool
    t_ns: list[int]
    channels: dict[str, list[float]]


class DatasetBuild(BaseModel):
    runs: list[str] | None = None
    policy: Literal["majority", "causal"] = "majority"
    split: Literal["run", "random"] = "run"
    test_fraction: float = Field(0.2, gt=0.0, lt=1.0)
    seed: int = 0


class Manifest(BaseModel):
    model_config = ConfigDict(extra="allow")

    name: str
    version: int
    windows: int
    counts: dict[str, int]
    splits: dict[str, int]
    excluded_ambiguous: int
    digest: str
    inputs: dict[str, Any]


class DatasetPublic(BaseModel):
    name: str
    latest: Manifest


class TokenCreate(BaseModel):
    role: Literal["admin", "labeler", "viewer"]
    name: str = Field("", max_length=128)


class TokenCreated(BaseModel):
    token: str
    role: str


class TrainingRequest(BaseModel):
    dataset: str
    version: int | None = None
    arch: Literal["conv1d", "conv2d", "facenet"] = "conv1d"
    loss: Literal["triplet", "pairwise", "magnet", "ce"] = "triplet"
    target: Literal["3class", "5class"] = "3class"
    epochs: int = Field(30, ge=1, le=500)
    seed: int = 0
    head: Literal["frozen", "finetune"] = "finetune"


class ModelVersionPublic(BaseModel):
    name: str
    version: int
    run_id: str
    champion: bool
    tags: dict[str, str]
    metrics: dict[str, Any]


class PredictRequest(BaseModel):
    windows: list[list[float]] = Field(min_length=1, max_length=4096)
    version: int | None = Field(None, description="default: the champion")


class Prediction(BaseModel):
    model: str
    version: int
    classes: list[str]
    probabilities: list[list[float]]
    predicted: list[str]


class WindowPrediction(BaseModel):
    t_start_ns: int
    t_end_ns: int
    predicted: str
    probability: float


class RetrainPolicyPublic(BaseModel):
    enabled: bool
    min_new_windows: int
    debounce_minutes: float
    check_every_s: float
    dataset: str
    arch: Literal["conv1d", "conv2d", "facenet"]
    loss: Literal["triplet", "pairwise", "magnet", "ce"]
    target: Literal["3class", "5class"]
    epochs: int


class RetrainPolicyUpdate(BaseModel):
    enabled: bool | None = None
    min_new_windows: int | None = Field(None, ge=1)
    debounce_minutes: float | None = Field(None, ge=0)
    check_every_s: float | None = Field(None, ge=0.1)
    dataset: str | None = Field(None, pattern=r"^[a-z0-9][a-z0-9._-]{0,63}$")
    arch: Literal["conv1d", "conv2d", "facenet"] | None = None
    loss: Literal["triplet", "pairwise", "magnet", "ce"] | None = None
    target: Literal["3class", "5class"] | None = None
    epochs: int | None = Field(None, ge=1, le=500)


class RetrainEventPublic(BaseModel):
    id: int
    created_at: datetime
    reason: str
    new_windows: int
    label_revision: int
    job_id: str
    state: str
    error: str | None
    result: dict[str, Any] | None
