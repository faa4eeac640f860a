"""The decision policy is chosen on the training runs and recorded with the model version."""

from __future__ import annotations

import json

import numpy as np

from api.services.detect import load_model
from api.services.detect_policy import choose_policy
from api.services.training import labels_of_version, registry_for
from trainer.corpus import load_corpus
from trainer.data import load_windows
from trainer.decision import POLICY_TAG, Policy, debounce, figures
from trainer.model_ref import ModelRef

from .conftest import MODEL


def test_chosen_on_the_train_runs_only_recorded_and_used(served, served_ws):
    ws = served_ws
    test_runs = set(load_windows(ws.tables, "source", 1, "test", "3class").run_ids.tolist())
    train_runs = sorted(set(served.logs) - test_runs)
    assert test_runs and len(train_runs) == 2

    chosen = choose_policy(ws, MODEL)

    _, mv = registry_for(ws.settings).version(ModelRef("contact-3class", 1))
    stored = json.loads(mv.tags[POLICY_TAG])
    assert stored["chosen_on"] == {"dataset": "source", "version": 1, "split": "train"}
    assert stored["runs"] == 2
    policy = Policy(stored["kind"], stored["k"])
    assert load_model(ws, MODEL).policy == policy == Policy.parse(chosen["policy"])
    # The figures it chose on are those of the train runs, recomputed here from the protocol.
    corpus = load_corpus(ws.tables, "source", 1, "3class", labels_of_version(ws, "source", 1))
    model = load_model(ws, MODEL)
    scored = [
        (s, model.probabilities(s.x).argmax(axis=1), corpus.intervals[run])
        for run in train_runs
        for s in corpus.streams[run]
    ]
    for k in (1, 2, 4):
        expected = figures(debounce(k), scored, corpus.period_ns, corpus.classes)
        got = stored["candidates"][str(debounce(k))]
        assert got["alarms_per_minute"] == round(expected["alarms_per_minute"], 4)
        for name, c in expected["classes"].items():
            assert got["classes"][name]["failures"] == c["failures"]
    rates = [stored["candidates"][str(debounce(k))]["alarms_per_minute"] for k in (1, 12)]
    assert rates[1] <= rates[0]  # longer debouncing never raises more alarms here
    assert np.isfinite(rates).all()


def test_models_choose_policy_prints_what_it_stored(served):
    from tests.conftest import Cli

    cli = Cli(served.settings.data_dir)
    (line,) = cli.json("models", "choose-policy", MODEL)
    assert line["chosen_on"] == {"dataset": "source", "version": 1, "split": "train"}
    assert Policy.parse(line["policy"]) is not None and line["runs"] == 2
    result = cli("models", "choose-policy", "contact-3class@9")
    assert result.exit_code == 2 and "no model contact-3class@9" in result.stderr
