"""The streaming timeline and windower on hand-made sample streams."""

from __future__ import annotations

import dataclasses
import re
import tracemalloc

import numpy as np
import pytest

from dataset.schema import WindowSpec
from ingest import pipeline
from ingest.errors import InvalidLogError
from ingest.pipeline import plan_log
from ingest.resample import Timeline, Windower
from ingest.simulate import SimulatedRun, write_log

SPEC = WindowSpec()
P = SPEC.period_ns
T0 = 1_000_000_000_000


def run_stream(t, x, batch=100, gap_ns=15_000_000):
    timeline, windower = Timeline(SPEC.duration_ns), Windower(SPEC, gap_ns)
    starts, segments, features = [], [], []
    for i in range(0, len(t), batch):
        for w in (windower.push(*timeline.push(t[i : i + batch], x[i : i + batch])),):
            starts.append(w.t_start_ns), segments.append(w.segment), features.append(w.features)
    w = windower.push(*timeline.finish())
    starts.append(w.t_start_ns), segments.append(w.segment), features.append(w.features)
    return (
        np.concatenate(starts),
        np.concatenate(segments),
        np.concatenate(features),
        timeline,
        windower,
    )


def linear_channels(t):
    """Channel c is (c + 1) × seconds since T0: linear, so interpolation is exact."""
    seconds = (t - T0) / 1e9
    return seconds[:, None] * np.arange(1, 29)[None, :]


def test_irregular_timestamps_resample_exactly_onto_the_grid():
    rng = np.random.default_rng(1)
    t = T0 + np.cumsum(rng.integers(300_000, 1_700_000, 4000))  # 0.3-1.7 ms, irregular
    starts, _, features, _, _ = run_stream(t, linear_channels(t))
    assert np.all(starts % P == 0)  # grid points are multiples of the period
    grid = starts[:, None] + np.arange(28)[None, :] * P
    expected = linear_channels(grid.reshape(-1)).reshape(len(starts), -1)
    np.testing.assert_allclose(features, expected, rtol=1e-6)
    assert np.all(np.diff(starts) == SPEC.stride * P)


def test_gap_starts_a_new_segment_and_no_window_crosses_it():
    t = T0 + np.arange(3000) * 1_000_000
    t = np.concatenate([t[:1500], t[1500:] + 500_000_000])  # half a second without messages
    starts, segments, _, _, windower = run_stream(t, linear_channels(t))
    assert windower.segments == 2
    gap_start, gap_end = t[1499], t[1500]
    ends = starts + SPEC.duration_ns - P  # time of each window's last sample
    assert not np.any((starts <= gap_start) & (ends >= gap_end))
    assert set(segments[starts < gap_start].tolist()) == {0}
    assert set(segments[starts > gap_end].tolist()) == {1}


def test_small_reorders_and_repeated_stamps_are_normal():
    t = T0 + np.arange(2000) * 1_000_000
    shuffled = t.copy()
    shuffled[100], shuffled[101] = shuffled[101], shuffled[100]  # transport reorder
    shuffled = np.insert(shuffled, 500, shuffled[499])  # repeated stamp
    x = linear_channels(shuffled)
    a, _, fa, timeline, _ = run_stream(shuffled, x)
    b, _, fb, _, _ = run_stream(t, linear_channels(t))
    assert a.tolist() == b.tolist()
    np.testing.assert_allclose(fa, fb)
    assert timeline.quality.duplicates == 1
    assert timeline.quality.reordered == 1  # only the swapped message is older than its predecessor


def test_clock_jumping_back_more_than_a_window_is_refused():
    t = T0 + np.arange(2000) * 1_000_000
    t[1200:] -= 400_000_000  # a reset: back by 400 ms
    with pytest.raises(InvalidLogError, match=r"clock jumps backwards by \d+\.\d ms"):
        run_stream(t, linear_channels(t))


def test_non_finite_values_are_refused_with_the_channel():
    t = T0 + np.arange(500) * 1_000_000
    x = linear_channels(t)
    x[321, 16] = np.nan  # e, joint 3
    with pytest.raises(InvalidLogError, match=r"non-finite value \(nan\) in e joint 3"):
        run_stream(t, x)


def test_quality_reports_rate_jitter_and_dropouts():
    rng = np.random.default_rng(2)
    t = T0 + np.arange(10_000) * 1_000_000 + rng.normal(0, 20_000, 10_000).astype(np.int64)
    t = np.delete(t, [3000, 3001, 3002, 7000])  # 4 dropped messages
    *_, timeline, _ = run_stream(t, linear_channels(t), batch=1000)
    q = timeline.quality
    assert q.dropouts == 4
    assert abs(q.source_rate_hz - 1000) < 1
    assert 20 < q.jitter_us < 40  # two stamps' jitter per interval: sqrt(2) × 20 µs


def sparse_run(run: SimulatedRun, stamps_ns: np.ndarray) -> SimulatedRun:
    """The first len(stamps_ns) messages of ``run``, re-stamped (header and log time)."""
    n = len(stamps_ns)
    cut = {
        f.name: getattr(run, f.name)[:n]
        for f in dataclasses.fields(run)
        if isinstance(getattr(run, f.name), np.ndarray)
    }
    return dataclasses.replace(run, **cut | {"stamp_ns": stamps_ns, "log_ns": stamps_ns})


def ingest_all(path):
    plan = plan_log(path)
    try:
        return sum(batch.num_rows for batch in plan.runs[0].batches())
    finally:
        plan.close()


def test_messages_an_hour_apart_give_no_windows_in_bounded_memory(tmp_path, short_run):
    hour = 3_600_000_000_000
    path = tmp_path / "sparse.bag"
    write_log(sparse_run(short_run, T0 + np.arange(5) * hour), path, "rosbag1")
    tracemalloc.start()
    try:
        with pytest.raises(
            InvalidLogError,
            match=r"too short: 5 samples at 200 Hz in 5 segment\(s\) \(a gap over 50 ms ends one\)",
        ):
            ingest_all(path)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 32 << 20  # interpolating the 4 hours would take gigabytes


def test_no_interpolation_across_more_than_50_ms_at_any_source_rate(tmp_path, short_run):
    # 10 Hz: every interval is 100 ms, so the 3-periods rule alone would bridge them all.
    path = tmp_path / "10hz.bag"
    write_log(sparse_run(short_run, T0 + np.arange(200) * 100_000_000), path, "rosbag1")
    with pytest.raises(InvalidLogError, match=r"200 samples at 200 Hz in 200 segment\(s\)"):
        ingest_all(path)
    # 25 Hz (40 ms) stays one segment, upsampled onto the 200 Hz grid.
    path = tmp_path / "25hz.bag"
    write_log(sparse_run(short_run, T0 + np.arange(100) * 40_000_000), path, "rosbag1")
    expected = (99 * 8 + 1 - SPEC.samples) // SPEC.stride + 1  # grid points over 3.96 s
    assert ingest_all(path) == expected


def test_a_log_expanding_past_the_windows_per_byte_cap_is_refused(
    tmp_path, short_run, monkeypatch, cli
):
    path = tmp_path / "dense.bag"
    write_log(short_run, path, "rosbag1")
    # Real logs sit far under the cap; lower it so this one (84 windows, 15 MB) crosses it.
    monkeypatch.setattr(pipeline, "MAX_WINDOWS_PER_KIB", 0.001)
    result = cli("ingest", str(path))
    assert result.exit_code == 2
    assert re.search(
        r"dense\.bag: topic \S+ expands to more than \d+ windows from \d+ bytes", result.stderr
    ), result.stderr
    assert cli.json("runs") == []
    assert not list((cli.data_dir / "tables" / "windows").rglob("*.parquet"))
