"""Writing simulated runs as real logs: ROS1 bags, rosbag2 folders, MCAP files, streaming.

Messages are serialized the way a Panda driver would publish them. One template message per
log goes through rosbags' serializer; the numeric fields of every sample are then written into
copies of it with numpy (``layout.derive_layout`` gives their offsets). The reference decoder
reads them back field by field in tests.

A ``Simulation`` is written chunk by chunk as it is generated, so memory stays flat in the
log's duration. ROS1 bags take whole batches of message records at once: they are built with
numpy and handed to rosbags' writer exactly as its per-message ``write`` would lay them out
(a test compares the bytes), which removes the per-message Python cost.
"""

from __future__ import annotations

import json
import struct
from collections import defaultdict
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.interfaces import Connection, Nodetype
from rosbags.rosbag1.reader import RecordType
from rosbags.rosbag1.writer import MAXSIZE, WriteChunk
from rosbags.rosbag1.writer import Header as Rosbag1Header
from rosbags.rosbag1.writer import Writer as Rosbag1Writer
from rosbags.typesys.store import Typestore

from ..decode import message_field
from ..layout import derive_layout
from ..shapes import bundled_typestore
from .scenario import SimulatedRun, Simulation

FORMATS = ("rosbag1", "rosbag2", "mcap")
JOINT_NAMES = [f"panda_joint{i}" for i in range(1, 8)]
CHUNK = 8192


@dataclass(frozen=True)
class MessageKind:
    msgtype: str
    ros_version: int
    topic: str


FRANKA_STATE = MessageKind(
    "franka_msgs/msg/FrankaState", 1, "/franka_state_controller/franka_states"
)
FRANKA_ROBOT_STATE = MessageKind(
    "franka_msgs/msg/FrankaRobotState", 2, "/franka_robot_state_broadcaster/robot_state"
)
FRANKAPY_STATE = MessageKind(
    "franka_interface_msgs/msg/RobotState", 1, "/robot_state_publisher_node_1/robot_state"
)


def default_message(store: Typestore, msgtype: str, sizes: dict[str, int] | None = None) -> object:
    """A message with every field zero or empty; ``sizes`` sets sequence lengths by path."""
    sizes = sizes or {}

    def build(typename: str, prefix: str) -> object:
        values: dict[str, Any] = {}
        # Field descriptors are (kind, detail) tuples; comparing the kind narrows the detail.
        for name, desc in store.fielddefs[typename][1]:
            path = prefix + name
            if desc[0] == Nodetype.NAME:
                values[name] = build(desc[1], path + ".")
            elif desc[0] == Nodetype.BASE:
                base = desc[1][0]
                values[name] = "" if base == "string" else (False if base == "bool" else 0)
            else:
                sub, count = desc[1]
                if desc[0] == Nodetype.SEQUENCE:
                    count = sizes.get(path, 0)
                if sub[0] == Nodetype.NAME:
                    values[name] = [build(sub[1], f"{path}.{i}.") for i in range(count)]
                elif sub[1][0] == "string":
                    values[name] = [""] * count
                else:
                    # numpy reads "char" as a byte string; ROS means an unsigned byte.
                    dtype = np.dtype("uint8" if sub[1][0] == "char" else sub[1][0])
                    values[name] = np.zeros(count, dtype=dtype)
        return store.types[typename](**values)

    return build(msgtype, "")


def _fields(kind: MessageKind, run: SimulatedRun, rows: slice) -> dict[str, np.ndarray]:
    """Per-message values by field path, for the rows of ``run`` in ``rows``."""
    stamp = run.stamp_ns[rows]
    sec, nsec = stamp // 1_000_000_000, stamp % 1_000_000_000
    n = len(stamp)
    values: dict[str, np.ndarray] = {"header.stamp.sec": sec, "header.stamp.nanosec": nsec}
    if kind.ros_version == 1:
        values["header.seq"] = run.index[rows]
        values |= {
            "q": run.q[rows],
            "q_d": run.q_d[rows],
            "dq": run.dq[rows],
            "dq_d": run.dq_d[rows],
            "ddq_d": run.ddq_d[rows],
            "tau_J": run.tau_J[rows],
            "tau_J_d": run.tau_J_d[rows],
            "tau_ext_hat_filtered": run.tau_ext[rows],
            "O_T_EE": run.O_T_EE[rows],
            "theta": run.q[rows],
            "dtheta": run.dq[rows],
            "robot_mode": np.full(n, 2),
        }
        values["robot_time" if kind is FRANKAPY_STATE else "time"] = run.time_s[rows]
        return values
    for js in (
        "measured_joint_state",
        "desired_joint_state",
        "measured_joint_motor_state",
        "tau_ext_hat_filtered",
    ):
        values[f"{js}.header.stamp.sec"] = sec
        values[f"{js}.header.stamp.nanosec"] = nsec
    values |= {
        "measured_joint_state.position": run.q[rows],
        "measured_joint_state.velocity": run.dq[rows],
        "measured_joint_state.effort": run.tau_J[rows],
        "desired_joint_state.position": run.q_d[rows],
        "desired_joint_state.velocity": run.dq_d[rows],
        "desired_joint_state.effort": run.tau_J_d[rows],
        "measured_joint_motor_state.position": run.q[rows],
        "measured_joint_motor_state.velocity": run.dq[rows],
        "tau_ext_hat_filtered.effort": run.tau_ext[rows],
        "ddq_d": run.ddq_d[rows],
        "o_t_ee.pose.position.x": run.O_T_EE[rows, 12],
        "o_t_ee.pose.position.y": run.O_T_EE[rows, 13],
        "o_t_ee.pose.position.z": run.O_T_EE[rows, 14],
        "time": run.time_s[rows],
        "robot_mode": np.full(n, 2),
    }
    return values


def _template(kind: MessageKind, store: Typestore) -> object:
    if kind.ros_version == 1:
        msg = default_message(store, kind.msgtype)
        message_field(msg, "header").frame_id = "panda_link0"
        return msg
    sizes = {}
    for js in ("measured_joint_state", "desired_joint_state", "measured_joint_motor_state"):
        for vec in ("name", "position", "velocity", "effort"):
            sizes[f"{js}.{vec}"] = 7
    sizes["tau_ext_hat_filtered.name"] = 7
    sizes["tau_ext_hat_filtered.effort"] = 7  # franka_ros2 fills only the effort of this one
    msg = default_message(store, kind.msgtype, sizes)
    message_field(msg, "header").frame_id = "base"
    for js in (
        "measured_joint_state",
        "desired_joint_state",
        "measured_joint_motor_state",
        "tau_ext_hat_filtered",
    ):
        message_field(msg, js).name = list(JOINT_NAMES)
    message_field(msg, "o_t_ee.pose.orientation").w = 1.0
    return msg


def _parts(run: SimulatedRun | Simulation) -> Iterable[SimulatedRun]:
    return run.chunks() if isinstance(run, Simulation) else (run,)


def serialized_batches(
    kind: MessageKind, run: SimulatedRun | Simulation, encoding: str
) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """(log times ns, (n, size) uint8 messages) for ``run``, batch by batch, in log order."""
    store = bundled_typestore(kind.ros_version)
    msg = _template(kind, store)
    if encoding == "ros1":
        template = bytes(store.serialize_ros1(msg, kind.msgtype))
    else:
        template = bytes(store.serialize_cdr(msg, kind.msgtype))
    layout = derive_layout(store, kind.msgtype, template, encoding)
    base = np.frombuffer(template, np.uint8)
    for part in _parts(run):
        for start in range(0, len(part.stamp_ns), CHUNK):
            rows = slice(start, start + CHUNK)
            values = _fields(kind, part, rows)
            n = len(part.stamp_ns[rows])
            matrix = np.tile(base, (n, 1))
            for path, data in values.items():
                slot = layout.slots[path]
                typed = np.asarray(data).astype(slot.dtype).reshape(n, -1)
                width = typed.shape[1] * typed.itemsize
                matrix[:, slot.offset : slot.offset + width] = typed.view(np.uint8)
            yield part.log_ns[rows], matrix


def serialized_messages(
    kind: MessageKind, run: SimulatedRun | Simulation, encoding: str
) -> Iterator[tuple[int, bytes]]:
    """(log time ns, bytes) for every message of ``run``, in log order."""
    for log_ns, matrix in serialized_batches(kind, run, encoding):
        for t, row in zip(log_ns.tolist(), matrix, strict=True):
            yield t, row.tobytes()


def write_log(
    run: SimulatedRun | Simulation,
    out: Path,
    fmt: str,
    *,
    storage: str = "sqlite3",
    encoding: str | None = None,
    compression: str = "zstd",
    msgtype: str = "franka",
) -> int:
    """Write ``run`` at ``out`` in ``fmt``; returns the number of messages written.

    A ``Simulation`` is generated and written chunk by chunk; a ``SimulatedRun`` in one go.
    """
    if fmt == "rosbag1":
        kind = FRANKAPY_STATE if msgtype == "frankapy" else FRANKA_STATE
        written = _write_rosbag1(run, out, kind)
    elif fmt == "rosbag2":
        written = _write_rosbag2(run, out, FRANKA_ROBOT_STATE, storage)
    elif fmt == "mcap":
        ros1 = (encoding or "cdr") == "ros1"
        kind = (
            (FRANKAPY_STATE if msgtype == "frankapy" else FRANKA_STATE)
            if ros1
            else FRANKA_ROBOT_STATE
        )
        written = _write_mcap(run, out, kind, "ros1" if ros1 else "cdr", compression)
    else:
        raise ValueError(f"unknown format {fmt!r}; choose from {', '.join(FORMATS)}")
    return written


def _write_rosbag1(run: SimulatedRun | Simulation, out: Path, kind: MessageKind) -> int:
    from rosbags.rosbag1 import Writer

    store = bundled_typestore(1)
    written = 0
    with Writer(out) as writer:
        conn = writer.add_connection(kind.topic, kind.msgtype, typestore=store)
        bulk = Rosbag1Batches(writer, conn)
        for log_ns, matrix in serialized_batches(kind, run, "ros1"):
            bulk.write(log_ns, matrix)
            written += len(log_ns)
        bulk.finish()
    return written


class Rosbag1Batches:
    """What ``writer.write(conn, t, row)`` per message would write, with records in bulk.

    A record is the header rosbags writes (op, conn, time), the data length, then the data;
    a chunk is closed after the first record that takes it past the writer's threshold, and
    its index (time, offset per message) is written from arrays. Only one connection.
    """

    def __init__(self, writer: Rosbag1Writer, conn: Connection) -> None:
        self.writer, self.conn = writer, conn
        probe = BytesIO()
        header = Rosbag1Header()
        header.set_uint32("conn", conn.id)
        header.set_time("time", 0)
        header.write(probe, RecordType.MSGDATA)
        self.head = probe.getvalue()
        self.time_at = len(self.head) - 8  # the time field closes the header
        self.stamps: list[np.ndarray] = []  # of the open chunk
        self.offsets: list[np.ndarray] = []

    def write(self, log_ns: np.ndarray, messages: np.ndarray) -> None:
        head = np.frombuffer(self.head + struct.pack("<L", messages.shape[1]), np.uint8)
        records = np.empty((len(log_ns), len(head) + messages.shape[1]), np.uint8)
        records[:, : len(head)] = head
        records[:, len(head) :] = messages
        records[:, self.time_at : self.time_at + 8] = _ros_time(log_ns).view(np.uint8)
        size, threshold = records.shape[1], self.writer.chunk_threshold
        done = 0
        while done < len(log_ns):
            data = self.writer.chunks[-1].data
            pos = data.tell()
            # Records up to and including the first one that ends past the threshold.
            take = slice(done, min(done + max((threshold - pos) // size + 1, 1), len(log_ns)))
            self.stamps.append(log_ns[take])
            self.offsets.append(pos + size * np.arange(take.stop - take.start))
            data.write(records[take].tobytes())
            done = take.stop
            if data.tell() > threshold:
                self._close_chunk()

    def finish(self) -> None:
        if self.stamps:
            self._close_chunk()

    def _close_chunk(self) -> None:
        """rosbags' ``write_chunk`` for a chunk of this one connection."""
        writer, chunk = self.writer, self.writer.chunks[-1]
        assert writer.bio is not None
        stamps, offsets = np.concatenate(self.stamps), np.concatenate(self.offsets)
        self.stamps, self.offsets = [], []
        chunk.start, chunk.end = min(chunk.start, int(stamps.min())), int(stamps.max())
        # close() only counts a connection's index entries: a range holds the count.
        chunk.connections[self.conn.id] = range(len(stamps))  # type: ignore[assignment]
        chunk.pos = writer.bio.tell()
        header = Rosbag1Header()
        header.set_string("compression", writer.compression_format)
        header.set_uint32("size", chunk.data.tell())
        header.write(writer.bio, RecordType.CHUNK)
        data = writer.compressor(chunk.data.getvalue())
        writer.bio.write(struct.pack("<L", len(data)) + data)
        header = Rosbag1Header()
        header.set_uint32("ver", 1)
        header.set_uint32("conn", self.conn.id)
        header.set_uint32("count", len(stamps))
        header.write(writer.bio, RecordType.IDXDATA)
        index = np.empty((len(stamps), 3), "<u4")
        index[:, :2], index[:, 2] = _ros_time(stamps), offsets
        writer.bio.write(struct.pack("<L", index.nbytes) + index.tobytes())
        chunk.data.close()
        writer.chunks.append(WriteChunk(BytesIO(), -1, MAXSIZE, 0, defaultdict(list)))


def _ros_time(ns: np.ndarray) -> np.ndarray:
    """(n, 2) little-endian uint32 seconds and nanoseconds, as ROS1 stores a time."""
    return np.stack([ns // 1_000_000_000, ns % 1_000_000_000], axis=1).astype("<u4")


def _write_rosbag2(
    run: SimulatedRun | Simulation, out: Path, kind: MessageKind, storage: str
) -> int:
    from rosbags.rosbag2 import StoragePlugin, Writer

    plugins = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}
    if storage not in plugins:
        raise ValueError(f"unknown rosbag2 storage {storage!r}; choose sqlite3 or mcap")
    store = bundled_typestore(2)
    written = 0
    with Writer(out, version=9, storage_plugin=plugins[storage]) as writer:
        conn = writer.add_connection(kind.topic, kind.msgtype, typestore=store)
        for log_ns, raw in serialized_messages(kind, run, "cdr"):
            writer.write(conn, log_ns, raw)
            written += 1
    return written


def _write_mcap(
    run: SimulatedRun | Simulation, out: Path, kind: MessageKind, encoding: str, compression: str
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
        for seq, (log_ns, raw) in enumerate(serialized_messages(kind, run, encoding), 1):
            writer.add_message(channel_id, log_ns, raw, log_ns, sequence=seq - 1)
        writer.finish()  # type: ignore[no-untyped-call]  # mcap 1.6 leaves finish() unannotated
    return seq


def write_truth(run: SimulatedRun | Simulation, path: Path) -> None:
    path.write_text(json.dumps(run.truth, indent=1) + "\n")
