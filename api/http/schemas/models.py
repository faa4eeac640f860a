"""Training, registered model versions, calibration and predictions."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from dataset.schema import WINDOW_FEATURES
from trainer.model_ref import MODEL_VERSION_MAX
from trainer.vocabulary import CALIBRATION_STRETCH_S, DEFAULT_INPUTS

from .common import (
    DATASET_NAME,
    Architecture,
    BatchSize,
    Body,
    Head,
    Inputs,
    JobStateName,
    Objective,
    RunId,
    Target,
)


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


class ClassMetricsPublic(BaseModel):
    """``trainer.records.ClassMetrics``: one class's scores on the test windows."""

    model_config = ConfigDict(extra="allow")  # a stored record is shown as it was stored

    support: int
    precision: float
    recall: float
    detection_failures: int = Field(description="windows of the class called something else")
    false_alarms: int = Field(description="windows of other classes called this one")


class MetricsPublic(BaseModel):
    """``trainer.records.Metrics``: a version's scores on its dataset version's test split."""

    model_config = ConfigDict(extra="allow")

    accuracy: float
    contact_accuracy: float = Field(description="contact vs no contact")
    classes: list[str]
    confusion_matrix: list[list[int]] = Field(description="rows: true class, columns: predicted")
    per_class: dict[str, ClassMetricsPublic]
    windows: int


class ComparisonPublic(BaseModel):
    """``trainer.records.ComparisonRecord``: the champion gate's verdict, as stored."""

    model_config = ConfigDict(extra="allow")

    champion_version: int
    windows: int
    accuracy: float
    champion_accuracy: float
    new_only_correct: int
    champion_only_correct: int
    p_value: float = Field(description="exact McNemar, two-sided")
    false_alarms: int
    champion_false_alarms: int
    promote: bool
    reason: str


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
    metrics: MetricsPublic
    comparison: ComparisonPublic | None = Field(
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
    version: int | None = Field(
        None, ge=1, le=MODEL_VERSION_MAX, description="default: the champion"
    )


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
