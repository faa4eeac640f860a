"""The streaming timeline and windower on hand-made sample streams."""

from __future__ import annotations

import numpy as np
import pytest

from dataset.schema import WindowSpec
from ingest.errors import InvalidLogError
from ingest.resample import Timeline, Windower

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
