"""An independent reading of a log: other decoders, whole-log numpy, no streaming.

ROS1 bags and rosbag2 folders go through rosbags' per-message deserializer with the bundled
definitions; MCAP files through the mcap project's own ROS1 and ROS2 decoders. Resampling is
``np.interp`` over the whole sorted log. None of it shares code with the ingest pipeline's
bulk decoder, timeline or windower.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dataset.schema import WindowSpec
from ingest.shapes import bundled_typestore, shape_for

GAP_PERIODS = 3


def _vectors(msg: object, msgtype: str) -> list[np.ndarray]:
    shape = shape_for(msgtype)
    assert shape is not None
    out = []
    for path in shape.fields.values():
        value = msg
        for part in path.split("."):
            value = getattr(value, part)
        out.append(np.asarray(value, dtype=np.float64))
    return out


def _stamp(msg: object) -> int:
    stamp = msg.header.stamp  # type: ignore[attr-defined]
    sec = getattr(stamp, "sec", getattr(stamp, "secs", 0))
    nsec = getattr(stamp, "nanosec", getattr(stamp, "nsecs", 0))
    return int(sec) * 1_000_000_000 + int(nsec)


def read_samples(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(t_ns, (n, 28) channels) in log order."""
    rows: list[tuple[int, list[np.ndarray]]] = []
    if path.is_dir():
        from rosbags.rosbag2 import Reader

        store = bundled_typestore(2)
        with Reader(path) as reader:
            for conn, log_ns, raw in reader.messages():
                msg = store.deserialize_cdr(raw, conn.msgtype)
                rows.append((_stamp(msg) or log_ns, _vectors(msg, conn.msgtype)))
    elif path.suffix == ".bag":
        from rosbags.rosbag1 import Reader

        store = bundled_typestore(1)
        with Reader(path) as reader:
            for conn, log_ns, raw in reader.messages():
                msg = store.deserialize_ros1(raw, conn.msgtype)
                rows.append((_stamp(msg) or log_ns, _vectors(msg, conn.msgtype)))
    else:
        from mcap.reader import make_reader
        from mcap_ros1.decoder import DecoderFactory as Ros1Decoders
        from mcap_ros2.decoder import DecoderFactory as Ros2Decoders

        with path.open("rb") as f:
            reader = make_reader(f, decoder_factories=[Ros1Decoders(), Ros2Decoders()])
            for schema, _channel, message, msg in reader.iter_decoded_messages(
                log_time_order=False
            ):
                rows.append((_stamp(msg) or message.log_time, _vectors(msg, schema.name)))
    t = np.array([r[0] for r in rows], np.int64)
    v = np.array([r[1] for r in rows])  # (n, 6, 7): tau_J, tau_ext, q, q_d, dq, dq_d
    x = np.concatenate([v[:, 0], v[:, 1], v[:, 3] - v[:, 2], v[:, 5] - v[:, 4]], axis=1)
    return t, x


def expected_windows(
    t: np.ndarray, x: np.ndarray, spec: WindowSpec
) -> tuple[np.ndarray, np.ndarray]:
    """(t_start_ns, (k, 784) features) of every window the log should give."""
    order = np.argsort(t, kind="stable")
    t, x = t[order], x[order]
    keep = np.concatenate([[True], np.diff(t) != 0])
    t, x = t[keep], x[keep]
    period = spec.period_ns
    gap = GAP_PERIODS * max(period, float(np.median(np.diff(t))))
    cuts = np.flatnonzero(np.diff(t) > gap) + 1
    starts, features = [], []
    for seg_t, seg_x in zip(np.split(t, cuts), np.split(x, cuts), strict=True):
        first = -(-int(seg_t[0]) // period) * period
        grid = np.arange(first, int(seg_t[-1]) + 1, period)
        # Relative times: float64 cannot hold epoch nanoseconds exactly (256 ns steps at 1.7e18).
        rel_grid, rel_t = (grid - seg_t[0]).astype(float), (seg_t - seg_t[0]).astype(float)
        values = np.stack(
            [np.interp(rel_grid, rel_t, seg_x[:, c]) for c in range(x.shape[1])], axis=1
        )
        for i in range(0, len(grid) - spec.samples + 1, spec.stride):
            starts.append(grid[i])
            features.append(values[i : i + spec.samples].reshape(-1))
    return np.array(starts, np.int64), np.array(features, np.float32)
