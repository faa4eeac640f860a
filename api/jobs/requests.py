"""One typed request per kind of job, built alike by HTTP routes and the retrain policy.

A request is stored as its job's params and read back by the worker with ``job_request``;
``key()`` says what makes two requests the same work, so a retried request finds the job the
first one made instead of queueing it twice.
"""

from __future__ import annotations

import enum
import hashlib
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, TypedDict, cast

from dataset.versions import BuildRequest

if TYPE_CHECKING:  # torch loads in the worker's training process, not at import
    from trainer.train import TrainConfig


class JobKind(enum.StrEnum):
    """What a job does; each kind has one request type below (``REQUESTS``) and one handler
    (``api.jobs.dispatch``). The values are what the jobs table and the API hold."""

    INGEST = "ingest"
    DATASET_BUILD = "dataset_build"
    TRAIN = "train"
    RETRAIN = "retrain"
    CALIBRATE = "calibrate"
    SCORE = "score"


# What a job stores as its params (JSON out) and reads back from them (JSON in, unchecked).
Params = dict[str, object]
StoredParams = Mapping[str, Any]


class RecipeChoice(TypedDict, total=False):
    """The recipe fields a training request may set; the rest of TrainConfig keeps its
    defaults. (Names as ``trainer.records.Recipe`` spells them.)"""

    arch: str
    loss: str
    target: str
    epochs: int
    seed: int
    head: str
    batch_size: int
    inputs: str


RECIPE = tuple(RecipeChoice.__annotations__)


def _stored_recipe(params: StoredParams) -> RecipeChoice:
    """A stored job's recipe; jobs queued before recipes were nested kept it flat."""
    recipe = params.get("recipe")
    fields = dict(recipe) if recipe is not None else {k: params[k] for k in RECIPE if k in params}
    return cast(RecipeChoice, fields)  # checked when the job runs (``_recipe``)


def _recipe(recipe: RecipeChoice) -> TrainConfig:
    from trainer.errors import TrainerError
    from trainer.train import TrainConfig

    if unknown := sorted(set(recipe) - set(RECIPE)):  # a typo in a policy, say
        raise TrainerError(f"unknown recipe field(s) {', '.join(unknown)}")
    config = TrainConfig.from_params(recipe)
    config.validate()
    return config


@dataclass(frozen=True)
class IngestJob:
    """An uploaded log, already stored and checked, to be ingested."""

    kind: ClassVar[JobKind] = JobKind.INGEST
    path: str
    digest: str
    robot: str = "panda"
    topic: str | None = None
    log_uri: str | None = None  # on S3: where a worker on another machine fetches the log
    log_entry: str | None = None
    contact_label: str | None = None  # what a CSV recording's 1s stand for
    filename: str | None = None  # as uploaded; not in the key: the same bytes are the same run

    def key(self) -> str:
        label = f":{self.contact_label}" if self.contact_label else ""  # old keys unchanged
        return f"{self.digest}:{self.robot}:{self.topic}{label}"

    def params(self) -> Params:
        return asdict(self)

    @classmethod
    def from_params(cls, params: StoredParams) -> IngestJob:
        return cls(**params)


@dataclass(frozen=True)
class BuildJob:
    """The next version of a dataset. The build reads the windows table and labels current when
    it runs; the state at submit time only keys the job, so asking again before anything
    changed finds the same job."""

    kind: ClassVar[JobKind] = JobKind.DATASET_BUILD
    request: BuildRequest
    # What the build reads: the same request on the same state is the same version.
    windows_version: int | None = None
    label_revision: int = 0

    def key(self) -> str:
        state = (self.windows_version, self.label_revision)
        return f"{self.request.name}:{sorted(self.request.params().items())!r}:{state!r}"

    def params(self) -> Params:
        return self.request.params() | {
            "windows_version": self.windows_version,
            "label_revision": self.label_revision,
        }

    @classmethod
    def from_params(cls, params: StoredParams) -> BuildJob:
        fields = dict(params)
        state = fields.pop("windows_version", None), fields.pop("label_revision", 0)
        return cls(BuildRequest.from_params(fields), *state)


@dataclass(frozen=True)
class TrainJob:
    """One recipe trained on one dataset version, scored, registered, maybe promoted."""

    kind: ClassVar[JobKind] = JobKind.TRAIN
    dataset: str
    version: int
    recipe: RecipeChoice = field(default_factory=lambda: RecipeChoice())

    def config(self) -> TrainConfig:
        return _recipe(self.recipe)

    def key(self) -> str:
        return f"train:{self.dataset}@{self.version}:{sorted(self.recipe.items())!r}"

    def params(self) -> Params:
        return {"dataset": self.dataset, "version": self.version, "recipe": {**self.recipe}}

    @classmethod
    def from_params(cls, params: StoredParams) -> TrainJob:
        return cls(params["dataset"], params["version"], _stored_recipe(params))


@dataclass(frozen=True)
class RetrainJob:
    """The retrain policy's job: build the next version of its dataset, then train on it."""

    kind: ClassVar[JobKind] = JobKind.RETRAIN
    dataset: str
    label_revision: int
    recipe: RecipeChoice = field(default_factory=lambda: RecipeChoice())

    def config(self) -> TrainConfig:
        return _recipe(self.recipe)

    def key(self) -> str:
        return f"retrain:{self.label_revision}"

    def params(self) -> Params:
        return {
            "dataset": self.dataset,
            "label_revision": self.label_revision,
            "recipe": {**self.recipe},
        }

    @classmethod
    def from_params(cls, params: StoredParams) -> RetrainJob:
        return cls(params["dataset"], params["label_revision"], _stored_recipe(params))


@dataclass(frozen=True)
class CalibrateJob:
    """A registered version calibrated for a new robot on a contact-free stretch of its run."""

    kind: ClassVar[JobKind] = JobKind.CALIBRATE
    model: str
    version: int
    run_id: str
    start_s: float
    end_s: float

    def key(self) -> str:
        return f"calibrate:{self.model}@{self.version}:{self.run_id}:{self.start_s}-{self.end_s}"

    def params(self) -> Params:
        return asdict(self)

    @classmethod
    def from_params(cls, params: StoredParams) -> CalibrateJob:
        return cls(**params)


@dataclass(frozen=True)
class ScoreJob:
    """A champion's predictions for some runs, scored ahead of their first request.

    The key names the runs by a digest of their ids and counts the earlier jobs on the same
    runs that succeeded (``attempt``): two workers that find the same runs unscored make one
    job, and runs whose cached predictions were since removed can be scored again."""

    kind: ClassVar[JobKind] = JobKind.SCORE
    model: str
    version: int
    run_ids: tuple[str, ...]
    attempt: int = 0

    def key(self) -> str:
        return f"{self.runs_key(self.model, self.version, self.run_ids)}{self.attempt}"

    @staticmethod
    def runs_key(model: str, version: int, run_ids: tuple[str, ...]) -> str:
        """What every attempt's key begins with."""
        digest = hashlib.sha256("\n".join(sorted(run_ids)).encode()).hexdigest()[:32]
        return f"score:{model}@{version}:{digest}:"

    def params(self) -> Params:
        return asdict(self) | {"run_ids": list(self.run_ids)}

    @classmethod
    def from_params(cls, params: StoredParams) -> ScoreJob:
        return cls(**{**params, "run_ids": tuple(params["run_ids"])})  # stored as a JSON list


JobRequest = IngestJob | BuildJob | TrainJob | RetrainJob | CalibrateJob | ScoreJob
REQUESTS: dict[JobKind, type[JobRequest]] = {
    cls.kind: cls for cls in (IngestJob, BuildJob, TrainJob, RetrainJob, CalibrateJob, ScoreJob)
}
if missing := set(JobKind) - set(REQUESTS):  # a new kind names its request type here
    raise RuntimeError(f"job kinds without a request type: {', '.join(sorted(missing))}")


def job_request(kind: JobKind, params: StoredParams) -> JobRequest:
    """A stored job's request, typed again."""
    return REQUESTS[kind].from_params(params)
