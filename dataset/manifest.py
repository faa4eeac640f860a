"""The manifest of a dataset version: what it was built from and what it holds.

It rides in the metadata of the Delta commit that wrote the version, as JSON, and is handed
out as that JSON's dict; these types give the dict its fixed shape.
"""

from __future__ import annotations

from typing import NotRequired, TypedDict

__all__ = ["BuildInputs", "Manifest", "SplitInputs"]


class SplitInputs(TypedDict):
    method: str  # a split method (``SPLIT_METHODS``)
    test_fraction: float
    seed: int


class BuildInputs(TypedDict):
    """What a build read and how it labelled and split: equal inputs, the same version."""

    windows_table_version: int
    label_revision: int
    runs: list[str] | None  # None: every run
    policy: str
    split: SplitInputs


class Manifest(TypedDict):
    name: str
    version: int
    delta_version: NotRequired[int]  # since schema 2 (before, version - 1): ``delta_version``
    schema_version: NotRequired[int]  # since schema 2
    inputs: BuildInputs
    window: dict[str, int]  # the WindowSpec's fields
    windows: int
    counts: dict[str, int]  # windows per label
    splits: dict[str, int]  # windows per split name
    counts_by_split: dict[str, dict[str, int]]
    runs_by_split: dict[str, list[str]]
    excluded_ambiguous: int
    excluded_unlabelled: int
    digest: str  # ``dataset.build.content_digest``
    created_at: str  # ISO 8601, UTC
