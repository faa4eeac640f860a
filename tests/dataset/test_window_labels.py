"""Window labelling, splits and the content digest, each against a slow, obvious reference."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest

from dataset.build import assign_splits, content_digest
from dataset.schema import LABELS, WindowSpec
from dataset.versions import BuildRequest
from dataset.window_labels import SUBSTANTIAL, LabelInterval, label_windows

SPEC = WindowSpec()


def windows_table(run_ids: list[str], starts: list[int], seed: int = 0) -> pa.Table:
    rng = np.random.default_rng(seed)
    n = len(run_ids)
    features = rng.normal(size=(n, SPEC.samples * 28)).astype(np.float32)
    return pa.table(
        {
            "run_id": run_ids,
            "segment": pa.array(np.zeros(n, np.int32)),
            "t_start_ns": pa.array(starts, pa.int64()),
            "t_end_ns": pa.array([s + SPEC.duration_ns for s in starts], pa.int64()),
            "features": pa.array(list(features), pa.list_(pa.float32())),
        }
    )


def majority_by_loop(start: int, intervals: list[LabelInterval]) -> tuple[str, bool]:
    """Sample by sample: the label of each of the window's 28 sample *spans*, then a vote."""
    step = SPEC.period_ns
    cover = dict.fromkeys(LABELS, 0.0)
    for k in range(SPEC.samples):
        lo, hi = start + k * step, start + (k + 1) * step
        for iv in intervals:
            overlap = min(hi, iv.end_ns) - max(lo, iv.start_ns)
            if overlap > 0:
                cover[iv.label] += overlap / SPEC.duration_ns
    ranked = sorted(cover.items(), key=lambda kv: -kv[1])
    (best, top), (_, second) = ranked[0], ranked[1]
    if top < 0.5:
        return "", False
    if second >= SUBSTANTIAL:
        return "", True
    return best, False


def causal_by_loop(start: int, intervals: list[LabelInterval]) -> str:
    newest = start + (SPEC.samples - 1) * SPEC.period_ns
    found = ""
    for iv in intervals:
        if iv.start_ns <= newest < iv.end_ns:
            found = iv.label
    return found


def random_intervals(rng: np.random.Generator, run: str, span: int) -> list[LabelInterval]:
    """Non-overlapping intervals of random labels and lengths, some shorter than a window."""
    out, t = [], int(rng.integers(0, SPEC.duration_ns))
    while t < span:
        length = int(rng.integers(SPEC.period_ns, 3 * SPEC.duration_ns))
        if rng.uniform() < 0.8:
            out.append(LabelInterval(run, t, t + length, LABELS[int(rng.integers(0, 5))]))
        t += length + int(rng.integers(0, SPEC.duration_ns // 2))
    return out


@pytest.mark.parametrize("seed", range(5))
def test_majority_and_causal_match_the_sample_loop(seed: int) -> None:
    rng = np.random.default_rng(seed)
    stride = SPEC.stride * SPEC.period_ns
    runs, starts, intervals = [], [], []
    for run in ("a", "b"):
        n = 60
        runs += [run] * n
        starts += [i * stride for i in range(n)]
        intervals += random_intervals(rng, run, n * stride)

    table = windows_table(runs, starts)
    majority, ambiguous = label_windows(table, intervals, "majority", SPEC)
    causal, _ = label_windows(table, intervals, "causal", SPEC)

    expected = [
        majority_by_loop(s, [iv for iv in intervals if iv.run_id == r])
        for r, s in zip(runs, starts, strict=True)
    ]
    assert majority.tolist() == [label for label, _ in expected]
    assert ambiguous == sum(flag for _, flag in expected)
    assert causal.tolist() == [
        causal_by_loop(s, [iv for iv in intervals if iv.run_id == r])
        for r, s in zip(runs, starts, strict=True)
    ]
    # The random intervals must exercise every outcome, or the comparison proves little.
    assert ambiguous > 0 and "" in majority.tolist() and len(set(majority.tolist())) > 2


def test_the_ambiguity_threshold_is_a_quarter_of_the_window() -> None:
    """Split a window 70/30 (ambiguous) and 80/20 (kept): the rule bites between them."""
    duration, period = SPEC.duration_ns, SPEC.period_ns
    table = windows_table(["r", "r"], [0, 10 * duration])
    cut_ambiguous = 0 + round(0.7 * SPEC.samples) * period  # 70 % / 30 %
    cut_clear = 10 * duration + round(0.8 * SPEC.samples) * period  # ~80 % / 20 %
    labels = [
        LabelInterval("r", 0, cut_ambiguous, "non_contact"),
        LabelInterval("r", cut_ambiguous, duration, "incidental_link5"),
        LabelInterval("r", 10 * duration, cut_clear, "intentional_link6"),
        LabelInterval("r", cut_clear, 11 * duration, "non_contact"),
    ]
    result, ambiguous = label_windows(table, labels, "majority", SPEC)
    assert result.tolist() == ["", "intentional_link6"]
    assert ambiguous == 1


def test_run_split_keeps_whole_runs_and_follows_the_seed() -> None:
    runs = np.array([f"run{i}" for i in range(10) for _ in range(7)])
    seen = set()
    for seed in range(6):
        splits = assign_splits(runs, BuildRequest("d", test_fraction=0.2, seed=seed))
        for run in set(runs.tolist()):
            assert len(set(splits[runs == run].tolist())) == 1, "a run straddles the split"
        test_runs = frozenset(runs[splits == "test"].tolist())
        assert len(test_runs) == 2  # round(10 × 0.2)
        assert (splits == assign_splits(runs, BuildRequest("d", seed=seed))).all()
        seen.add(test_runs)
    assert len(seen) > 1, "the seed never changed which runs are held out"


def test_run_split_holds_out_at_least_one_run_and_none_of_a_single_run() -> None:
    two = np.array(["a", "a", "b"])
    assert sorted(set(assign_splits(two, BuildRequest("d", test_fraction=0.05)))) == [
        "test",
        "train",
    ]
    one = np.array(["a"] * 5)
    assert set(assign_splits(one, BuildRequest("d")).tolist()) == {"train"}


def test_random_split_draws_each_window_with_the_test_fraction() -> None:
    runs = np.array(["a"] * 20_000)
    splits = assign_splits(
        runs, BuildRequest("d", split_method="random", test_fraction=0.3, seed=4)
    )
    share = float((splits == "test").mean())
    assert abs(share - 0.3) < 0.015  # ~4.6 standard errors of a binomial at n = 20,000
    again = assign_splits(runs, BuildRequest("d", split_method="random", test_fraction=0.3, seed=4))
    other = assign_splits(runs, BuildRequest("d", split_method="random", test_fraction=0.3, seed=5))
    assert (splits == again).all() and not (splits == other).all()


def labelled(table: pa.Table, labels: list[str], splits: list[str]) -> pa.Table:
    return table.append_column("label", pa.array(labels)).append_column("split", pa.array(splits))


def test_content_digest_sees_every_value_and_ignores_chunking() -> None:
    base = windows_table(["a", "a", "b"], [0, 70_000_000, 0])
    labels, splits = ["non_contact", "incidental_link5", "non_contact"], ["train"] * 2 + ["test"]
    digest = content_digest(labelled(base, labels, splits))

    rechunked = pa.concat_tables([base.slice(0, 1), base.slice(1)])
    assert content_digest(labelled(rechunked, labels, splits)) == digest

    features = np.stack(base.column("features").to_numpy(zero_copy_only=False))
    features[2, 783] = np.nextafter(features[2, 783], np.float32(np.inf))
    nudged = base.set_column(
        4, "features", pa.array(list(features.astype(np.float32)), pa.list_(pa.float32()))
    )
    changed = [
        labelled(nudged, labels, splits),
        labelled(base, ["non_contact", "incidental_link6", "non_contact"], splits),
        labelled(base, labels, ["train", "test", "test"]),
        labelled(base.take([1, 0, 2]), [labels[1], labels[0], labels[2]], splits),
        labelled(
            base.set_column(2, "t_start_ns", pa.array([0, 70_000_001, 0], pa.int64())),
            labels,
            splits,
        ),
    ]
    digests = [content_digest(t) for t in changed]
    assert digest not in digests and len(set(digests)) == len(digests)


def test_a_build_request_is_stored_with_its_method_under_split_and_read_back_whole() -> None:
    request = BuildRequest("d", ("a", "b"), "causal", "random", 0.3, 4)
    stored = {
        "name": "d",
        "runs": ("a", "b"),
        "policy": "causal",
        "split": "random",
        "test_fraction": 0.3,
        "seed": 4,
    }
    assert request.params() == stored  # the spelling of jobs queued before the rename
    assert BuildRequest.from_params(stored | {"runs": ["a", "b"]}) == request  # JSON: a list
    assert BuildRequest.from_params({"name": "d"}) == BuildRequest("d")
