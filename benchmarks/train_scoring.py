"""``python benchmarks/train.py --scoring``: stride-1 scoring of a campaign, before and after.

Before: ``evaluate.classify`` over each stream's stride-1 windows (what ``protocol.score`` ran
until issue 21). After: ``stride_one.stream_classes``. Both score the same streams with the
same model in this run; the event counts of both are compared, and every window's class.
"""

from __future__ import annotations

import os
import time

import numpy as np
import torch

from api.services.training import labels_of_version
from api.services.workspace import Workspace
from dataset.versions import get_manifest
from trainer.corpus import load_corpus
from trainer.data import load_windows
from trainer.evaluate import classify
from trainer.events import EventCounts, score_stream
from trainer.stride_one import stream_classes
from trainer.train import TrainConfig, train


def report(ws: Workspace, source: str, target: str, epochs: int, arch: str = "conv1d") -> None:
    version = get_manifest(ws.tables, source)["version"]
    data = load_windows(ws.tables, source, version, "train", "3class")
    config = TrainConfig(arch=arch, objective="ce", epochs=epochs, seed=0)
    model = train(config, data, ("non_contact", "intentional", "collision")).model
    corpus = load_corpus(ws.tables, target, None, "3class", labels_of_version(ws, target, None))
    streams = [(run, s) for run in corpus.runs for s in corpus.streams[run]]
    windows = sum(len(s.x) for _, s in streams)
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    print(
        f"{target}: {len(corpus.runs)} runs, {len(streams)} streams, {windows:,} stride-1 "
        f"windows; {arch} + CE ({epochs} epochs); torch threads {torch.get_num_threads()}; "
        f"load average {load}",
        flush=True,
    )
    results = {}
    for name, predict in (("before", classify), ("after", stream_classes)):
        started = time.perf_counter()
        classes = [predict(model, s.x) for _, s in streams]
        seconds = time.perf_counter() - started
        counts = EventCounts()
        for (run, s), predicted in zip(streams, classes, strict=True):
            counts.add(score_stream(s, predicted, corpus.intervals[run], corpus.period_ns))
        results[name] = (seconds, np.concatenate(classes), counts)
        print(f"{name:7s} {seconds:8.1f} s  {windows / seconds:10,.0f} windows/s", flush=True)
    (before, old, old_counts), (after, new, new_counts) = results["before"], results["after"]
    print(f"speed-up {before / after:.1f}×; windows whose class differs: {(old != new).sum()}")
    print(f"event counts identical: {old_counts == new_counts}; classes {np.bincount(new)}")
