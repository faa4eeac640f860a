"""Simulated runs as Panda driver messages, serialized in bulk.

Messages are serialized the way a Panda driver would publish them. One template message per
log goes through rosbags' serializer; the numeric fields of every sample are then written into
copies of it with numpy (``layout.derive_layout`` gives their offsets). The reference decoder
reads them back field by field in tests.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
from rosbags.interfaces import Nodetype
from rosbags.typesys.store import Typestore

from ..decode import message_field
from ..layout import derive_layout
from ..shapes import bundled_typestore
from .simulation import SimulatedRun, Simulation

__all__ = [
    "FRANKAPY_STATE",
    "FRANKA_ROBOT_STATE",
    "FRANKA_STATE",
    "MessageKind",
    "default_message",
    "serialized_batches",
    "serialized_messages",
]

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
        values: dict[str, Any] = {}  # keyword arguments of the message type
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
    kind: MessageKind,
    run: SimulatedRun | Simulation,
    encoding: str,
    progress: Callable[[int], None] | None = None,
) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """(log times ns, (n, size) uint8 messages) for ``run``, batch by batch, in log order;
    ``progress`` hears each batch's message count once the batch has been consumed."""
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
            if progress:
                progress(n)


def serialized_messages(
    kind: MessageKind,
    run: SimulatedRun | Simulation,
    encoding: str,
    progress: Callable[[int], None] | None = None,
) -> Iterator[tuple[int, bytes]]:
    """(log time ns, bytes) for every message of ``run``, in log order."""
    for log_ns, matrix in serialized_batches(kind, run, encoding, progress):
        for t, row in zip(log_ns.tolist(), matrix, strict=True):
            yield t, row.tobytes()
