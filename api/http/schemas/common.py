"""What every schema shares: names made from the vocabularies, times, names in paths, the
request body's base, and the error body with the OpenAPI ``responses`` that point at it."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Annotated, Any, Literal

from fastapi import Path
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, field_validator

from dataset.schema import LABELS, TARGETS
from dataset.versions import NAME_PATTERN
from dataset.vocabulary import POLICIES, SPLIT_METHODS, SPLIT_NAMES
from labeling.tokens import ROLES
from trainer.model_ref import MODEL_VERSION_MAX
from trainer.vocabulary import ARCHITECTURES, HEADS, INPUTS, OBJECTIVES

from ...jobs.models import JobState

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
# A version number the registry can store (trainer.model_ref): past it, a 422, not an overflow.
ModelVersionPath = Annotated[int, Path(ge=1, le=MODEL_VERSION_MAX)]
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
