"""Request and response models of the HTTP API: what goes in, and what may come out."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Annotated, Any, Literal

from fastapi import Path
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, field_validator

from dataset.schema import LABELS, TARGETS, WINDOW_FEATURES
from dataset.versions import NAME_PATTERN
from dataset.vocabulary import POLICIES, SPLIT_METHODS, SPLIT_NAMES
from labeling.tokens import ROLES
from trainer.vocabulary import (
    ARCHITECTURES,
    CALIBRATION_STRETCH_S,
    DEFAULT_INPUTS,
    HEADS,
    INPUTS,
    OBJECTIVES,
)

from ..jobs.models import JobState

JOB_STATES = tuple(s.value for s in JobState)  # the stored strings, for the Literal below

# Literals made from the vocabularies, so the schema offers exactly what the code accepts.
# (mypy cannot see through a tuple variable in Literal; pydantic and the OpenAPI spec do.)
LabelName = Literal[LABELS]  # type: ignore[valid-type]  # a tuple; pydantic reads it
Architecture = Literal[ARCHITECTURES]  # type: ignore[valid-type]  # a tuple; pydantic reads it
Objective = Literal[OBJECTIVES]  # type: ignore[valid-type]  # a tuple; pydantic reads it
Target = Literal[TARGETS]  # type: ignore[valid-type]  # a tuple; pydantic reads it
Head = Literal[HEADS]  # type: ignore[valid-type]  # a tuple; pydantic reads it
Inputs = Literal[INPUTS]  # type: ignore[valid-type]  # a tuple; pydantic reads it
Policy = Literal[POLICIES]  # type: ignore[valid-type]  # a tuple; pydantic reads it
SplitMethod = Literal[SPLIT_METHODS]  # type: ignore[valid-type]  # a tuple; pydantic reads it
SplitName = Literal[SPLIT_NAMES]  # type: ignore[valid-type]  # a tuple; pydantic reads it
Role = Literal[ROLES]  # type: ignore[valid-type]  # a tuple; pydantic reads it
JobStateName = Literal[JOB_STATES]  # type: ignore[valid-type]  # a tuple; pydantic reads it

INT64_MIN, INT64_MAX = -(2**63), 2**63 - 1
# Nanosecond times are stored as 64-bit integers (Arrow, SQLite, PostgreSQL BIGINT).
Nanoseconds = Annotated[int, Field(ge=INT64_MIN, le=INT64_MAX)]


def _utc(value: datetime) -> datetime:
    return value if value.tzinfo else value.replace(tzinfo=UTC)  # SQLite drops the zone


# Every stored time is UTC; SQLite hands it back naive, and RFC 3339 needs the offset.
Timestamp = Annotated[datetime, AfterValidator(_utc)]

# A name or an id in a path: letters, digits, '.', '_', '-', never a control character or a
# slash. Pydantic's patterns match the whole value ("panda\n" fails; re.match's "$" let it by).
NAME = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$"
DATASET_NAME = f"^{NAME_PATTERN.pattern}$"
PathName = Annotated[str, Path(pattern=NAME)]
DatasetPathName = Annotated[str, Path(pattern=DATASET_NAME)]
RunId = Annotated[str, Field(pattern=NAME)]  # a run named in a body
# Windows per training batch: at least 4, as `contactlab train --batch-size`; at most 65,536
# (205 MB of inputs), so a typo fails here and not as a training child out of memory.
BatchSize = Annotated[int, Field(ge=4, le=65_536)]


class Body(BaseModel):
    """Base of every request body: values of the documented JSON type (no `false` for a
    number), finite numbers only, and text any database can store.

    (Lone surrogates are refused by pydantic itself; PostgreSQL text cannot hold NUL.)
    """

    model_config = ConfigDict(allow_inf_nan=False, strict=True)

    @field_validator("*", mode="after")
    @classmethod
    def _no_nul(cls, value: Any) -> Any:
        for text in value if isinstance(value, list) else [value]:
            if isinstance(text, str) and "\x00" in text:
                raise ValueError("text must not contain NUL characters")
        return value


class ConflictingLabel(BaseModel):
    label_id: str
    start_ns: int
    end_ns: int
    label: str


class ErrorBody(BaseModel):
    detail: str | list[Any] = Field(description="why, in one line (422: the invalid fields)")
    conflict: ConflictingLabel | None = Field(
        None, description="409 on a label: the stored interval the request overlaps"
    )


def errors(*codes: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses`` for error statuses, all with the {"detail": ...} body."""
    reasons = {
        401: "missing or unknown token",
        403: "the token's role may not do this",
        404: "no such object",
        409: "conflicts with what is stored",
        412: "a tus protocol version other than 1.0.0",
        413: "request body or upload over its size limit",
        415: "the body is not application/offset+octet-stream",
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
    quality: dict[str, Any]
    labelled_fraction: float = 0.0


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


class DatasetBuild(Body):
    runs: list[RunId] | None = Field(None, min_length=1, description="default: every run")
    policy: Policy = "majority"
    split: SplitMethod = "run"
    test_fraction: float = Field(0.2, gt=0.0, lt=1.0)
    seed: int = Field(0, ge=0, le=2**32 - 1)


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


class TokenCreate(Body):
    role: Role
    # No control character (NUL: ``Body`` refuses it, with its own reason).
    name: str = Field("", max_length=128, pattern=r"^[^\x01-\x1f\x7f]*$")
    expires: str | None = Field(
        None, max_length=16, description="lifetime, like 30d, 12h, 45m or 2w; none: never"
    )


class TokenPublic(BaseModel):
    """A token as listed: never its secret."""

    model_config = ConfigDict(from_attributes=True)

    id: str
    name: str
    role: str
    created_at: Timestamp
    expires_at: Timestamp | None
    revoked_at: Timestamp | None


class TokenCreated(TokenPublic):
    token: str  # the secret, shown this once


class TrainingRequest(Body):
    dataset: str = Field(pattern=DATASET_NAME)
    version: int | None = None
    arch: Architecture = "conv1d"
    loss: Objective = "triplet"
    target: Target = "3class"
    epochs: int = Field(30, ge=1, le=500)
    seed: int = Field(0, ge=0, le=2**32 - 1)
    head: Head = "finetune"
    batch_size: BatchSize = 64
    inputs: Inputs = DEFAULT_INPUTS


class ModelVersionPublic(BaseModel):
    name: str
    version: int
    run_id: str
    champion: bool
    tags: dict[str, str]
    recipe: dict[str, str] = Field(
        description="the training run's parameters as MLflow holds them: arch, loss, target, "
        "epochs, seed, head, batch_size, inputs, …"
    )
    metrics: dict[str, Any]
    comparison: dict[str, Any] | None = Field(
        None, description="the champion gate's verdict against the champion of its time"
    )


PREDICT_MAX_WINDOWS = 4096  # one predict request
# The longest a float prints in JSON is 24 characters ("-2.2250738585072014e-308"), then ", ":
# the largest body of PREDICT_MAX_WINDOWS windows of 784 values, whatever they hold.
PREDICT_BODY_LIMIT_BYTES = PREDICT_MAX_WINDOWS * (WINDOW_FEATURES * 26 + 4) + (1 << 20)


class CalibrationRequest(Body):
    run_id: RunId = Field(description="a run of the new robot")
    start_s: float = Field(CALIBRATION_STRETCH_S[0], description="seconds from its first sample")
    end_s: float = Field(CALIBRATION_STRETCH_S[1], description="a contact-free, still stretch")


class PredictRequest(Body):
    windows: list[list[float]] = Field(min_length=1, max_length=PREDICT_MAX_WINDOWS)
    version: int | None = Field(None, description="default: the champion")


class Prediction(BaseModel):
    model: str
    version: int
    classes: list[str]
    probabilities: list[list[float]]
    predicted: list[str]


class PredictionSegment(BaseModel):
    t_start_ns: int
    t_end_ns: int
    predicted: str
    confidence: float = Field(description="mean top probability over the segment's windows")


class RunPredictions(BaseModel):
    model: str
    version: int
    classes: list[str]
    segments: list[PredictionSegment]


class PredictionsPending(BaseModel):
    """A run the champion has not scored yet: the worker's job that scores it. Follow the job
    (``GET /jobs/{job_id}``) or ask again; once it succeeds the answer is 200 with segments."""

    model: str
    version: int
    run_id: str
    status: Literal["scoring"] = "scoring"
    job_id: str
    state: JobStateName
    progress: float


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
    comparison: dict[str, Any] | None = Field(
        None, description="the champion gate's verdict on the retrained version"
    )
    backoff: str | None = Field(None, description="after a failure: how long the retry waits")
    retry_after: Timestamp | None = Field(
        None, description="after a failure: the earliest time a retry on these labels starts"
    )
