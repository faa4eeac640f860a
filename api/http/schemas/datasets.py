"""Dataset versions: building one, and its manifest."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from .common import Body, Policy, RunId, SplitMethod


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
