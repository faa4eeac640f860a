"""Writing simulated runs as real logs: ROS1 bags, rosbag2 folders, MCAP files, streaming.

A ``Simulation`` is written chunk by chunk as it is generated, so memory stays flat in the
log's duration. The messages come from ``messages``; ROS1 bags take whole batches of message
records at once (``rosbag1_bulk``).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

from ..shapes import bundled_typestore
from .messages import (
    FRANKA_ROBOT_STATE,
    FRANKA_STATE,
    FRANKAPY_STATE,
    MessageKind,
    serialized_batches,
    serialized_messages,
)
from .rosbag1_bulk import Rosbag1Batches
from .simulation import SimulatedRun, Simulation

__all__ = ["FORMATS", "write_log", "write_truth"]

FORMATS = ("rosbag1", "rosbag2", "mcap")
Progress = Callable[[int], None] | None


def write_log(
    run: SimulatedRun | Simulation,
    out: Path,
    fmt: str,
    *,
    storage: str = "sqlite3",
    encoding: str | None = None,
    compression: str = "zstd",
    msgtype: str = "franka",
    progress: Callable[[int], None] | None = None,
) -> int:
    """Write ``run`` at ``out`` in ``fmt``; returns the number of messages written.

    A ``Simulation`` is generated and written chunk by chunk; a ``SimulatedRun`` in one go.
    ``progress`` hears the messages written, a batch at a time (for a progress bar).
    """
    if fmt == "rosbag1":
        kind = FRANKAPY_STATE if msgtype == "frankapy" else FRANKA_STATE
        written = _write_rosbag1(run, out, kind, progress)
    elif fmt == "rosbag2":
        written = _write_rosbag2(run, out, FRANKA_ROBOT_STATE, storage, progress)
    elif fmt == "mcap":
        ros1 = (encoding or "cdr") == "ros1"
        kind = (
            (FRANKAPY_STATE if msgtype == "frankapy" else FRANKA_STATE)
            if ros1
            else FRANKA_ROBOT_STATE
        )
        written = _write_mcap(run, out, kind, "ros1" if ros1 else "cdr", compression, progress)
    else:
        raise ValueError(f"unknown format {fmt!r}; choose from {', '.join(FORMATS)}")
    return written


def _write_rosbag1(
    run: SimulatedRun | Simulation, out: Path, kind: MessageKind, progress: Progress
) -> int:
    from rosbags.rosbag1 import Writer

    store = bundled_typestore(1)
    written = 0
    with Writer(out) as writer:
        conn = writer.add_connection(kind.topic, kind.msgtype, typestore=store)
        bulk = Rosbag1Batches(writer, conn)
        for log_ns, matrix in serialized_batches(kind, run, "ros1", progress):
            bulk.write(log_ns, matrix)
            written += len(log_ns)
        bulk.finish()
    return written


def _write_rosbag2(
    run: SimulatedRun | Simulation, out: Path, kind: MessageKind, storage: str, progress: Progress
) -> int:
    from rosbags.rosbag2 import StoragePlugin, Writer

    plugins = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}
    if storage not in plugins:
        raise ValueError(f"unknown rosbag2 storage {storage!r}; choose sqlite3 or mcap")
    store = bundled_typestore(2)
    written = 0
    with Writer(out, version=9, storage_plugin=plugins[storage]) as writer:
        conn = writer.add_connection(kind.topic, kind.msgtype, typestore=store)
        for log_ns, raw in serialized_messages(kind, run, "cdr", progress):
            writer.write(conn, log_ns, raw)
            written += 1
    return written


def _write_mcap(
    run: SimulatedRun | Simulation,
    out: Path,
    kind: MessageKind,
    encoding: str,
    compression: str,
    progress: Progress,
) -> int:
    from mcap.writer import CompressionType, Writer

    kinds = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
    if compression not in kinds:
        raise ValueError(f"unknown compression {compression!r}; choose zstd, lz4 or none")
    store = bundled_typestore(kind.ros_version)
    msgdef, _ = store.generate_msgdef(kind.msgtype, ros_version=kind.ros_version)
    ros1 = encoding == "ros1"
    schema_name = kind.msgtype.replace("/msg/", "/") if ros1 else kind.msgtype
    with out.open("xb") as f:
        writer = Writer(f, compression=kinds[compression], use_chunking=compression != "none")
        writer.start(profile="ros1" if ros1 else "ros2", library="contactlab simulate")
        schema_id = writer.register_schema(
            schema_name, "ros1msg" if ros1 else "ros2msg", msgdef.encode()
        )
        channel_id = writer.register_channel(kind.topic, "ros1" if ros1 else "cdr", schema_id)
        seq = 0
        for seq, (log_ns, raw) in enumerate(serialized_messages(kind, run, encoding, progress), 1):
            writer.add_message(channel_id, log_ns, raw, log_ns, sequence=seq - 1)
        writer.finish()  # type: ignore[no-untyped-call]  # mcap 1.6 leaves finish() unannotated
    return seq


def write_truth(run: SimulatedRun | Simulation, path: Path) -> None:
    path.write_text(json.dumps(run.truth, indent=1) + "\n")
