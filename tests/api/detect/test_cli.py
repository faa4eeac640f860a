"""``contactlab detect LOG``: events as detected, a summary, and the protocol's event figures."""

from __future__ import annotations

import json

import numpy as np
import pytest

from api.services.detect import load_model
from api.services.training import labels_of_version
from ingest.simulate import simulate_run, write_log, write_truth
from tests.conftest import Cli
from trainer import protocol
from trainer.corpus import load_corpus
from trainer.events import summary

from .conftest import MODEL


def protocol_figures(ws, run_id: str) -> dict:
    """The run's event figures as ``sweep --folds`` scores a test run: the model's argmax at
    stride 1 over the run's stored samples."""
    corpus = load_corpus(ws.tables, "source", 1, "3class", labels_of_version(ws, "source", 1))
    model = load_model(ws, MODEL)

    def argmax(x: np.ndarray) -> np.ndarray:
        return model.probabilities(x).argmax(axis=1)

    scores = protocol.score(protocol.Fitted(argmax, argmax, False), corpus, [run_id], True)
    assert scores.events is not None
    return summary(scores.events, corpus.classes)


def test_detect_s_events_are_the_protocol_s_on_a_labelled_run(served, served_ws):
    cli = Cli(served.settings.data_dir)
    for run_id, log in served.logs.items():
        *events, last = cli.json("detect", str(log), "--model", MODEL, "--policy", "argmax")
        assert last["run_id"] == run_id and last["policy"] == "argmax"
        assert last["scores"] == protocol_figures(served_ws, run_id)
        assert last["events"] == {
            c: sum(e["label"] == c for e in events) for c in ("intentional", "collision")
        }
        assert last["steps"] == served_ws.windows.run_window_count(run_id)  # stride 1 stored
        assert set(last["step_latency_ms"]) == {"p50", "p99"}
        assert 0 < last["step_latency_ms"]["p50"] <= last["step_latency_ms"]["p99"]
        for e in events:
            assert set(e) == {"label", "start_ns", "first_detected_ns", "end_ns", "probability"}
            assert e["start_ns"] <= e["first_detected_ns"] < e["end_ns"]
        # A truth file gives the same figures as the label store's intervals.
        truth = log.with_name(log.name + ".truth.json")
        write_truth(served.sims[run_id], truth)
        *_, from_file = cli.json(
            "detect", str(log), "--model", MODEL, "--policy", "argmax", "--labels", str(truth)
        )
        assert from_file["scores"] == last["scores"]


def test_an_unlabelled_log_has_no_scores_and_bad_input_is_refused(served, tmp_path):
    cli = Cli(served.settings.data_dir)
    sim = simulate_run(2.0, seed=9)
    log = tmp_path / "new.mcap"
    write_log(sim, log, "mcap")
    *_, last = cli.json("detect", str(log), "--model", "contact-3class@champion")
    assert "scores" not in last and last["steps"] > 0
    for args, reason in [
        (["--model", "nope@1"], "no model nope@1"),
        (["--model", MODEL, "--policy", "vote"], "bad decision policy 'vote'"),
        ([], "give --model NAME@VERSION or NAME@champion"),
    ]:
        result = cli("detect", str(log), *args)
        assert result.exit_code == 2 and reason in result.stderr, result.stderr
        assert result.stdout == ""
    text = tmp_path / "not-a-log.bag"
    text.write_text("hello")
    result = cli("detect", str(text), "--model", MODEL)
    assert result.exit_code == 2 and "not-a-log.bag" in result.stderr


# Paced runs tried before the test fails: a machine shared with other work can stall this
# process for longer than 50 ms (0.64 s was seen at a load of 15 on 2 cores), which no pacing
# undoes; a pacer that drifts, or sleeps past a sample's due time, misses on every run.
PACED_RUNS = 3


@pytest.mark.parametrize("seconds", [3.0])
def test_realtime_keeps_to_the_log_s_clock(served, tmp_path, seconds):
    """Within 5 % (or 0.25 s) of the log's span in total, each sample at most 50 ms late, on
    one of PACED_RUNS runs; never ahead of the log's clock, and the same steps, on any."""
    cli = Cli(served.settings.data_dir)
    log = tmp_path / "paced.bag"
    write_log(simulate_run(seconds, seed=4), log, "rosbag1")
    *_, fast = cli.json("detect", str(log), "--model", MODEL)
    assert fast["wall_s"] < 0.8 * fast["log_s"]  # unpaced, it runs ahead of the clock
    missed = []
    for _ in range(PACED_RUNS):
        *_, paced = cli.json("detect", str(log), "--model", MODEL, "--realtime")
        json.dumps(paced)
        assert paced["steps"] == fast["steps"]
        assert np.isclose(paced["log_s"], fast["log_s"])
        assert paced["wall_s"] >= paced["log_s"]  # paced: no sample before its time
        behind = paced["wall_s"] - paced["log_s"]
        if behind <= max(0.25, 0.05 * seconds) and paced["lag_ms"]["max"] <= 50:
            break
        missed.append(f"{behind:.3f} s behind at the end, lag {paced['lag_ms']} ms")
    else:
        raise AssertionError(f"behind the log's clock on every run: {missed}")
