"""The signal pyramid against a slow by-hand bucketing, and an impact at every level."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from dataset.pyramid import BUCKET_GROWTH, LEVELS, PyramidBuilder, SignalPyramid
from dataset.schema import CHANNELS, N_CHANNELS, WindowSpec, window_schema
from dataset.signals import run_signals
from dataset.storage import TableStore

SPEC = WindowSpec()
P = SPEC.period_ns
T0 = 1_700_000_000_000_000_000


def by_hand(t: np.ndarray, x: np.ndarray, size: int) -> tuple[list[int], np.ndarray]:
    """Per bucket of ``size`` samples (the last may be shorter): its first and last time, and
    per channel its min and max in the order they occur — one bucket at a time, in loops."""
    times, values = [], []
    for lo in range(0, len(t), size):
        chunk = x[lo : lo + size]
        pair = np.empty((2, x.shape[1]), x.dtype)
        for c in range(x.shape[1]):
            i_min, i_max = int(np.argmin(chunk[:, c])), int(np.argmax(chunk[:, c]))
            first, second = sorted((i_min, i_max))
            pair[0, c], pair[1, c] = chunk[first, c], chunk[second, c]
        times += [int(t[lo]), int(t[min(lo + size, len(t)) - 1])]
        values.append(pair)
    return times, np.concatenate(values)


def store_with(tmp_path: Path, run_id: str, t: np.ndarray, x: np.ndarray) -> SignalPyramid:
    store = TableStore.local(tmp_path / "tables")
    builder = PyramidBuilder(store.lock_dir, SPEC)
    try:
        for lo in range(0, len(t), 5000):  # fed in pieces that do not align with any bucket
            builder.add_samples(t[lo : lo + 5000], x[lo : lo + 5000])
        pyramid = SignalPyramid(store, SPEC)
        pyramid.write(run_id, builder.batches(run_id))
    finally:
        builder.close()
    assert not list((tmp_path / "tables").glob(".pyramid-*")), "spill file left behind"
    return pyramid


def points(pyramid: SignalPyramid, run_id: str, level: int) -> tuple[list[int], np.ndarray]:
    table = pyramid.read(run_id, level, 0, 2**63 - 1)
    x = np.stack([table.column(c).to_numpy() for c in CHANNELS], axis=1)
    return table.column("t_ns").to_pylist(), x


def test_every_level_matches_bucketing_by_hand(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    n = 3 * BUCKET_GROWTH**3 + 1234  # three full level-3 buckets and a ragged tail
    t = T0 + np.arange(n, dtype=np.int64) * P
    x = rng.normal(size=(n, N_CHANNELS)).astype(np.float32)
    pyramid = store_with(tmp_path, "r1", t, x)
    got_t, got_x = points(pyramid, "r1", 0)
    assert got_t == t.tolist() and np.array_equal(got_x, x)
    for level in range(1, LEVELS + 1):
        want_t, want_x = by_hand(t, x, BUCKET_GROWTH**level)
        got_t, got_x = points(pyramid, "r1", level)
        assert got_t == want_t, level
        assert np.array_equal(got_x, want_x), level


def test_windows_give_each_sample_once(tmp_path: Path) -> None:
    """Overlapping windows (stride 14 of 28), across a gap: level 0 is the samples themselves."""
    rng = np.random.default_rng(1)
    n = 600
    t = T0 + np.arange(n, dtype=np.int64) * P
    t[300:] += 40 * P  # a gap: a second segment
    x = rng.normal(size=(n, N_CHANNELS)).astype(np.float32)
    starts = [s for seg in (range(0, 300), range(300, 600)) for s in seg[:-27:14]]
    covered = sorted({i for s in starts for i in range(s, s + 28)})
    batch = pa.RecordBatch.from_pydict(
        {
            "run_id": ["r"] * len(starts),
            "segment": [int(s >= 300) for s in starts],
            "t_start_ns": [int(t[s]) for s in starts],
            "t_end_ns": [int(t[s]) + SPEC.duration_ns for s in starts],
            "features": [x[s : s + 28].reshape(-1).tolist() for s in starts],
        },
        schema=window_schema(SPEC),
    )
    store = TableStore.local(tmp_path / "tables")
    builder = PyramidBuilder(store.lock_dir, SPEC)
    builder.add_windows(batch.slice(0, 7))
    builder.add_windows(batch.slice(7))
    pyramid = SignalPyramid(store, SPEC)
    pyramid.write("r", builder.batches("r"))
    builder.close()
    got_t, got_x = points(pyramid, "r", 0)
    assert got_t == t[covered].tolist()
    assert np.array_equal(got_x, x[covered])


@pytest.mark.parametrize("max_points", [2, 10, 100, 1500, 20_000])
def test_an_impact_stays_visible_at_every_level(tmp_path: Path, max_points: int) -> None:
    """A 20 ms spike (4 samples) in 10 minutes of small noise is the maximum of every view."""
    rng = np.random.default_rng(2)
    n = 10 * 60 * SPEC.rate_hz
    t = T0 + np.arange(n, dtype=np.int64) * P
    x = (0.1 * rng.normal(size=(n, N_CHANNELS))).astype(np.float32)
    hit = 77_777
    x[hit : hit + 4, CHANNELS.index("tau_ext_2")] = [20.0, 45.0, 40.0, 12.0]
    pyramid = store_with(tmp_path, "r", t, x)
    span = (int(t[0]), int(t[-1]))
    levels_seen = set()
    for start, end in [(t[0], t[-1] + 1), (t[hit] - 60 * 10**9, t[hit] + 60 * 10**9)]:
        out = run_signals(pyramid, "r", int(start), int(end), max_points, span=span)
        levels_seen.add(out["level"])
        assert len(out["t_ns"]) <= max(max_points, 2)
        assert max(out["channels"]["tau_ext_2"]) == pytest.approx(45.0)
        assert max(out["channels"]["tau_ext_1"]) < 1.0  # and only where it happened
        i = int(np.argmax(out["channels"]["tau_ext_2"]))
        width = out["bucket_samples"] * P * max(1, len(t) // max_points)
        assert abs(out["t_ns"][i] - int(t[hit])) <= width
    assert out["t_ns"] == sorted(out["t_ns"])


def test_every_level_is_chosen_somewhere(tmp_path: Path) -> None:
    """Zooming out walks up the levels, and the impact is the maximum at each one."""
    n = 2 * BUCKET_GROWTH**4
    t = T0 + np.arange(n, dtype=np.int64) * P
    x = np.zeros((n, N_CHANNELS), np.float32)
    x[n // 3 : n // 3 + 4, 0] = 9.0
    pyramid = store_with(tmp_path, "r", t, x)
    seen = {}
    for max_points in (100_000, 5_000, 500, 20, 2):
        out = run_signals(pyramid, "r", int(t[0]), int(t[-1]) + 1, max_points)
        seen[out["level"]] = max(out["channels"]["tau_J_1"])
    assert sorted(seen) == list(range(LEVELS + 1))
    assert set(seen.values()) == {9.0}


def test_a_bucket_straddling_the_views_edge_keeps_its_extremes(tmp_path: Path) -> None:
    """A bucket's max, stamped with its first sample's time, lies before the view's start while
    the spike itself lies inside the view: reading the level must still return it."""
    size = BUCKET_GROWTH**3
    n = 3 * size
    t = T0 + np.arange(n, dtype=np.int64) * P
    x = np.zeros((n, N_CHANNELS), np.float32)
    channel = CHANNELS.index("tau_ext_3")
    x[size + 110, channel] = 9.0  # the maximum first, then the minimum: max stored at the start
    x[size + 3000, channel] = -5.0
    pyramid = store_with(tmp_path, "r", t, x)
    view = pyramid.read("r", 3, int(t[size + 100]), int(t[2 * size + 100]))
    values = view.column("tau_ext_3").to_numpy()
    assert values.max() == 9.0 and values.min() == -5.0


def test_a_range_read_returns_what_filtering_the_whole_table_returns(tmp_path: Path) -> None:
    """``read`` decodes only the row groups its statistics allow: for ranges inside one group,
    across groups, before and after the run and empty, every level, it must return exactly the
    rows (and their order) that pyarrow's own filter over the whole table returns."""
    import pyarrow.compute as pc

    n = 5 * 4096 + 123  # level 0 alone spans six row groups
    t = T0 + np.arange(n, dtype=np.int64) * P
    x = np.random.default_rng(3).normal(size=(n, N_CHANNELS)).astype(np.float32)
    pyramid = store_with(tmp_path, "r", t, x)
    whole = pyramid.store.table("signals", "r").to_pyarrow_dataset().to_table()
    rng = np.random.default_rng(4)
    starts = [
        int(t[0]) - 10 * P,
        int(t[4095]),
        int(t[-1]),
        int(t[-1]) + P,
        *rng.integers(t[0], t[-1], 6),
    ]
    for level in range(LEVELS + 1):
        for start in starts:
            for length in (P, 300 * P, 5000 * P, n * P):
                got = pyramid.read("r", level, int(start), int(start) + length)
                pad = (BUCKET_GROWTH**level - 1) * P if level else 0
                lo, hi = int(start) - pad, int(start) + length + pad
                where = (
                    (pc.field("level") == level)
                    & (pc.field("t_ns") >= lo)
                    & (pc.field("t_ns") < hi)
                )
                expected = whole.filter(where).select(["t_ns", *CHANNELS]).sort_by("t_ns")
                assert got.equals(expected), (level, start, length)
    assert pyramid.read("absent", 0, 0, 2**63 - 1).num_rows == 0
