"""Choosing a model version's decision policy on its training runs, and recording it.

The version's dataset names its runs; only runs with no window in the test split are used
(with the paper's random window split there are none, and nothing is chosen). Each run is
scored at stride 1 over its stored samples, as the protocol scores runs, and the policy
``trainer.decision.choose`` picks is stored on the version as its ``decision_policy`` tag.
The model has seen these runs, so its false alarms there are fewer than on new runs: the
choice errs towards short debouncing, never towards peeking at the test runs.
"""

from __future__ import annotations

import json
from typing import Any

from .detect import load_model
from .training import labels_of_version, registry_for
from .workspace import Workspace


def choose_policy(ws: Workspace, ref: str) -> dict[str, Any]:
    """Pick and record ``ref``'s decision policy; returns what was stored, and where."""
    from trainer import decision
    from trainer.corpus import load_corpus
    from trainer.data import load_windows
    from trainer.errors import TrainerError

    model = load_model(ws, ref)
    tags = model.tags
    if "dataset" not in tags:
        raise TrainerError(f"{model.name} v{model.version} names no dataset to choose on")
    dataset, version = tags["dataset"], int(tags["dataset_version"])
    target = "3class" if len(model.classes) == 3 else "5class"
    corpus = load_corpus(
        ws.tables, dataset, version, target, labels_of_version(ws, dataset, version)
    )
    test = load_windows(ws.tables, dataset, version, "test", target)
    train_runs = sorted(set(corpus.runs) - set(test.run_ids.tolist()))
    if not train_runs:
        raise TrainerError(
            f"{dataset}@{version} has no run wholly in its train split (a random window "
            "split): a policy chosen on it would see test windows"
        )
    scored = [
        (stream, model.probabilities(stream.x).argmax(axis=1), corpus.intervals[run])
        for run in train_runs
        for stream in corpus.streams.get(run, [])
    ]
    policy, figures = decision.choose(scored, corpus.period_ns, corpus.classes)
    record = {
        **policy.as_dict(),
        "chosen_on": {"dataset": dataset, "version": version, "split": "train"},
        "runs": len(train_runs),
        "goal_alarms_per_minute": decision.MAX_ALARMS_PER_MINUTE,
        "candidates": {name: _compact(dict(f)) for name, f in figures.items()},
    }
    registry_for(ws.settings).client.set_model_version_tag(
        model.name, str(model.version), decision.POLICY_TAG, json.dumps(record)
    )
    return {"model": model.name, "version": model.version, "policy": str(policy), **record}


def _compact(figures: dict[str, Any]) -> dict[str, Any]:
    """A candidate's figures small enough for a tag (MLflow keeps 5000 characters)."""
    return {
        "alarms_per_minute": round(figures["alarms_per_minute"], 4),
        "classes": {
            name: {
                "events": c["events"],
                "failures": c["failures"],
                "delay_ms": {k: v if v is None else round(v, 1) for k, v in c["delay_ms"].items()},
            }
            for name, c in figures["classes"].items()
        },
    }
