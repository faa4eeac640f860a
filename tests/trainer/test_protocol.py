"""The evaluation protocol: folds, intervals, paired differences, event counting, baselines."""

from __future__ import annotations

import json
import random

import numpy as np
import pytest

from dataset.schema import WindowSpec
from dataset.window_labels import LabelInterval
from trainer.baselines import ThresholdDetector
from trainer.corpus import Corpus
from trainer.data import Windows
from trainer.errors import TrainerError
from trainer.events import Stream, class_intervals, score_stream, streams
from trainer.folds import assign_folds, fold_runs
from trainer.protocol import ProtocolSpec, run_protocol
from trainer.stats import bootstrap, paired

from .simulated import build_source_and_target

RUNS = [f"run-{i:02d}" for i in range(10)]


def test_each_run_is_tested_exactly_once_in_folds_of_equal_size():
    folds = assign_folds(RUNS, 5)
    assert sorted(folds) == RUNS
    tested = [run for k in range(5) for run in fold_runs(folds, k)[1]]
    assert sorted(tested) == RUNS  # every run once, none twice
    for k in range(5):
        train, test = fold_runs(folds, k)
        assert len(test) == 2 and not set(train) & set(test)
        assert sorted(train + test) == RUNS
    # Only the set of run ids decides: order and repetition of the input change nothing.
    shuffled = RUNS * 2
    random.Random(3).shuffle(shuffled)
    assert assign_folds(shuffled, 5) == folds
    assert sorted(np.bincount(list(assign_folds(RUNS[:7], 3).values())).tolist()) == [2, 2, 3]


def test_impossible_fold_counts_are_refused():
    with pytest.raises(TrainerError, match="5 folds need at least 5 runs; the dataset has 3"):
        assign_folds(RUNS[:3], 5)
    with pytest.raises(TrainerError, match="--folds must be at least 2, not 1"):
        assign_folds(RUNS, 1)


def _corpus(runs: list[str], per_run: int = 30, seed: int = 0) -> Corpus:
    """Windows whose class shows in τ_ext: contact windows carry a step on joint 1."""
    rng = np.random.default_rng(seed)
    x = rng.normal(0, 0.1, size=(len(runs) * per_run, 28, 28)).astype(np.float32)
    y = np.tile(np.arange(per_run) % 3, len(runs))
    x[:, :, 7] += (y * 3.0)[:, None]
    run_ids = np.repeat(np.array(runs, dtype=object), per_run)
    return Corpus("toy", 1, Windows(x, y, run_ids), runs, {}, {}, 5_000_000,
                  ("non_contact", "intentional", "collision"))  # fmt: skip


def test_every_recipe_and_seed_sees_the_same_folds():
    corpus = _corpus(RUNS[:6])
    recipes = [("facenet", "ce"), ("baseline", "threshold"), ("baseline", "trees")]
    spec = ProtocolSpec(folds=3, seeds=2, epochs=1, events=False, threads=1)
    folds, results = run_protocol(corpus, recipes, spec)
    assert folds == assign_folds(RUNS[:6], 3)
    expected = {k: fold_runs(folds, k)[1] for k in range(3)}
    for r in results:
        assert r.test.runs == expected[r.fold]
    # The network ran every fold × seed; the deterministic baselines every fold once.
    assert sorted((r.fold, r.seed) for r in results if r.recipe == ("facenet", "ce")) == [
        (f, s) for f in range(3) for s in range(2)
    ]
    assert sorted(r.fold for r in results if r.recipe[0] == "baseline") == [0, 0, 1, 1, 2, 2]
    for recipe in recipes:  # every run scored once per seed, by the fold that held it out
        for seed in {r.seed for r in results if r.recipe == recipe}:
            scored = [run for r in results if r.recipe == recipe and r.seed == seed
                      for run in r.test.runs]  # fmt: skip
            assert sorted(scored) == RUNS[:6]


def test_paired_difference_cancels_what_the_cells_share():
    # Runs of very different difficulty; cell a is right on 10 more windows of every
    # 100-window run than cell b: the paired difference is exactly 0.1 in every draw, while
    # either cell's own interval is wide.
    counts = np.array([100.0, 100.0, 100.0, 100.0])
    b = np.array([[20.0, 50.0, 70.0, 85.0], [25.0, 45.0, 75.0, 80.0]])  # two seeds
    a = b + 10
    diff = paired(a, b, counts)
    assert (diff.mean, diff.low, diff.high) == pytest.approx((0.1, 0.1, 0.1))
    alone = bootstrap(a, counts)
    assert alone.high - alone.low > 0.2


def test_paired_interval_of_two_runs_spans_their_differences():
    # One replicate, two equal runs with differences 0.0 and 0.2: a draw picks both runs
    # from one (probability 1/4 each) or one of each (1/2), so the draws are 0.0, 0.1, 0.2
    # and the 2.5th and 97.5th percentiles are the two runs' own differences.
    counts = np.array([50.0, 50.0])
    a, b = np.array([[30.0, 40.0]]), np.array([[30.0, 30.0]])
    diff = paired(a, b, counts)
    assert diff.mean == pytest.approx(0.1)
    assert (diff.low, diff.high) == pytest.approx((0.0, 0.2))


PERIOD = 5_000_000  # 200 Hz
MS = 1_000_000


def _stream(n: int, samples: int = 4) -> Stream:
    t = np.arange(n, dtype=np.int64) * PERIOD
    x = np.zeros((n - samples + 1, samples, 28), np.float32)
    return Stream("r", t[samples - 1 :], t[: n - samples + 1], x)


def test_event_counting_and_delay_on_a_hand_made_sequence():
    # 100 samples (0..495 ms), windows of 4 samples: window i holds samples i..i+3 and
    # answers at its newest sample, (i + 3) × 5 ms.
    stream = _stream(100)
    intervals = [
        (0, 100 * MS, 0),
        (100 * MS, 200 * MS, 1),  # intentional
        (200 * MS, 300 * MS, 0),
        (300 * MS, 340 * MS, 2),  # collision
        (340 * MS, 500 * MS, 0),
    ]
    predicted = np.zeros(97, dtype=np.int64)
    predicted[23:30] = 1  # first intentional answer at (23 + 3) × 5 = 130 ms: delay 30 ms
    predicted[60:64] = 1  # the collision (windows 57..67 touch it) is called intentional
    predicted[5:7] = 2  # two false-alarm episodes in quiet time: windows 5-6 and 80
    predicted[80] = 1
    counts = score_stream(stream, predicted, intervals, PERIOD)
    assert counts.events == {1: 1, 2: 1}
    assert counts.failures == {1: 0, 2: 1}
    assert counts.delays_ms == {1: [30.0], 2: []}
    # Wholly quiet windows: i = 0..16 (newest < 100 ms), 40..56 and 68..96.
    assert counts.quiet_windows == 17 + 17 + 29
    assert (counts.alarm_windows, counts.alarm_episodes) == (3, 2)
    assert counts.quiet_minutes == pytest.approx(63 * 5 / 60_000)
    # A detector that names no class finds both events; the collision at its first window
    # touching it that calls contact, window 60: (60 + 3) × 5 − 300 = 15 ms.
    binary = score_stream(stream, (predicted != 0).astype(np.int64), intervals, PERIOD,
                          contact_only=True)  # fmt: skip
    assert binary.failures == {1: 0, 2: 0}
    assert binary.delays_ms == {1: [30.0], 2: [15.0]}


def test_stride_one_windows_are_the_runs_own_samples_and_stop_at_holes():
    spec = WindowSpec(samples=28, stride=14)
    rng = np.random.default_rng(1)
    signal = rng.normal(size=(98, 28)).astype(np.float32)
    starts = np.arange(0, 98 - 27, 14)
    features = np.stack([signal[s : s + 28] for s in starts])
    t0 = np.int64(1_700_000_000_000_000_000)
    (only,) = streams("r", t0 + starts * PERIOD, np.zeros(len(starts)), features.reshape(-1), spec)
    assert len(only.t_ns) == 98 - 27
    for i in (0, 13, 50, 70):
        np.testing.assert_array_equal(only.x[i], signal[i : i + 28])
        assert only.t_ns[i] == t0 + (i + 27) * PERIOD and only.start_ns[i] == t0 + i * PERIOD
    # Without the windows at 28 and 42, samples 42..55 are missing: two streams, none across.
    keep = ~np.isin(starts, [28, 42])
    parts = streams("r", t0 + starts[keep] * PERIOD, np.zeros(keep.sum()),
                    features[keep].reshape(-1), spec)  # fmt: skip
    assert [len(p.t_ns) for p in parts] == [42 - 27, 42 - 27]
    np.testing.assert_array_equal(parts[1].x[0], signal[56:84])


def test_class_intervals_map_labels_to_classes_in_time_order():
    labels = [
        LabelInterval("r", 50, 60, "incidental_link6"),
        LabelInterval("r", 0, 50, "non_contact"),
        LabelInterval("r", 60, 90, "intentional_link5"),
    ]
    to_class = {"non_contact": 0, "intentional_link5": 1, "incidental_link6": 2}
    assert class_intervals(labels, to_class) == [(0, 50, 0), (50, 60, 2), (60, 90, 1)]


def test_threshold_is_fitted_between_quiet_and_contact_windows():
    rng = np.random.default_rng(0)
    x = rng.normal(0.0, 0.1, size=(200, 28, 28)).astype(np.float32)
    x[:, :, 7:14] += 5.0  # a constant τ_ext offset, which the detector must take out
    y = np.zeros(200, dtype=np.int64)
    y[150:] = 1
    x[150:, 20, 9] += 3.0  # contact: a 3 Nm bump on joint 3 (30 noise std)
    detector = ThresholdDetector().fit(Windows(x, y, np.array(["r"] * 200, dtype=object)))
    quiet = detector.scores(x[:150]).max()
    assert quiet <= detector.threshold < detector.scores(x[150:]).min()
    np.testing.assert_array_equal(detector.predict(x), y)


@pytest.fixture(scope="module")
def small_datasets(tmp_path_factory):
    from api.services.settings import Settings
    from api.services.workspace import Workspace

    root = tmp_path_factory.mktemp("protocol")
    ws = Workspace(Settings(data_dir=root / "data"))
    build_source_and_target(ws, root, 12.0)
    ws.close()
    return root / "data"


def test_sweep_with_folds_on_the_command_line(small_datasets):
    from click.testing import CliRunner

    from api.cli import main

    args = ["sweep", "--data-dir", str(small_datasets), "--dataset", "source", "--arch",
            "facenet", "--loss", "ce", "--epochs", "1", "--seeds", "1", "--transfer", "target",
            "--json"]  # fmt: skip
    done = CliRunner().invoke(main, [*args, "--folds", "3"], catch_exceptions=False)
    assert done.exit_code == 0, done.output
    lines = [json.loads(line) for line in done.stdout.splitlines()]
    models, summary = lines[:-1], lines[-1]
    assert sorted((m["loss"], m["fold"]) for m in models) == [
        (loss, f) for loss in ("ce", "threshold", "trees") for f in range(3)
    ]
    assert sorted(r for m in models if m["loss"] == "ce" for r in m["test_runs"]) == sorted(
        summary["folds"]
    )
    rows = {row["loss"]: row for row in summary["table"]}
    assert rows["threshold"]["test"]["accuracy"] is None  # it names no class
    for row in rows.values():
        side = row["test"]
        assert side["runs"] == 3
        interval = side["contact_accuracy"]
        assert 0.0 <= interval["low"] <= interval["high"] <= 1.0
        assert side["events"]["quiet_windows"] > 0
        assert row["transfer"]["runs"] == 1
    events = rows["ce"]["test"]["events"]["classes"]
    assert set(events) <= {"intentional", "collision"} and events

    refused = CliRunner().invoke(main, [*args, "--folds", "4"])
    assert refused.exit_code == 2
    assert "4 folds need at least 4 runs; the dataset has 3" in refused.output
    without_folds = CliRunner().invoke(main, args)  # --transfer means nothing without --folds
    assert without_folds.exit_code == 2 and "need --folds" in without_folds.output
