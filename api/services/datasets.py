"""Dataset builds: the label snapshot from the store, the windows from the table."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from dataset.build import build_version
from dataset.manifest import Manifest
from dataset.schema import LABELS
from dataset.versions import BuildRequest
from labeling import current_labels, latest_revision

from .workspace import Workspace


def build_dataset(
    ws: Workspace, request: BuildRequest, progress: Callable[[float, str], None] | None = None
) -> tuple[Manifest, bool]:
    """Build the next version of a dataset from the current labels; (manifest, created)."""
    with ws.session() as session:
        revision = latest_revision(session)
        labels = current_labels(session, at_revision=revision)
    return build_version(ws.windows, ws.tables, request, labels, revision, progress)


def manifest_summary(manifest: Mapping[str, Any]) -> dict[str, Any]:
    """The fields INTERFACE.md promises for ``dataset build``."""
    keys = ("name", "version", "windows", "splits", "excluded_ambiguous", "digest")
    counts = {label: manifest["counts"][label] for label in LABELS}  # vocabulary order
    return {k: manifest[k] for k in keys} | {"counts": counts}
