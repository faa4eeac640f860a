"""A dataset version as the protocol scores it: its labelled windows and, for event scoring,
each run's stride-1 streams from the windows table version the dataset was built from, with
the runs' label intervals as classes."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from dataset.schema import LABEL_TO_CLASS_3, WindowSpec
from dataset.storage import TableStore
from dataset.versions import get_manifest
from dataset.window_labels import LabelInterval
from dataset.windows import WindowsTable

from .data import Windows, classes_for, load_windows
from .events import Stream, class_intervals, streams

__all__ = ["Corpus", "load_corpus"]


@dataclass
class Corpus:
    """A dataset version as the protocol scores it: windows, runs, stride-1 streams, events."""

    name: str
    version: int
    windows: Windows
    runs: list[str]
    streams: dict[str, list[Stream]]
    intervals: dict[str, list[tuple[int, int, int]]]
    period_ns: int
    classes: tuple[str, ...]


def load_corpus(
    tables: TableStore,
    name: str,
    version: int | None,
    target: str,
    labels: Mapping[str, list[LabelInterval]] | None,
) -> Corpus:
    """All labelled windows of ``name@version``; with ``labels`` (per run), also the runs'
    stride-1 streams from the windows table version the dataset was built from."""
    manifest = get_manifest(tables, name, version)
    v = manifest["version"]
    windows = load_windows(tables, name, v, None, target)
    runs = sorted(set(windows.run_ids.tolist()))
    spec = WindowSpec(**manifest["window"])
    by_run: dict[str, list[Stream]] = {}
    intervals: dict[str, list[tuple[int, int, int]]] = {}
    classes = classes_for(target)
    if labels is not None:
        to_class = {
            label: classes.index(LABEL_TO_CLASS_3[label] if target == "3class" else label)
            for label in LABEL_TO_CLASS_3
        }
        table = WindowsTable(tables, spec)
        for run in runs:
            data = table.read_run(run, version=manifest["inputs"]["windows_table_version"])
            by_run[run] = streams(
                run,
                data.column("t_start_ns").to_numpy(),
                data.column("segment").to_numpy(),
                data.column("features").combine_chunks().flatten().to_numpy(),
                spec,
            )
            intervals[run] = class_intervals(labels.get(run, []), to_class)
    return Corpus(name, v, windows, runs, by_run, intervals, spec.period_ns, classes_for(target))
