"""The Panda state message shapes contactlab understands, and their typestores.

Each shape names, for one message type, the fields that hold the six joint vectors the
windows need. Types are matched by name in either spelling (``pkg/Name`` or ``pkg/msg/Name``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cache
from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

MSGDEF_DIR = Path(__file__).with_name("msgdefs")


@dataclass(frozen=True)
class PandaShape:
    """Field paths (dotted) of the joint vectors in one Panda state message type."""

    msgtype: str  # normalised: pkg/msg/Name
    ros_version: int  # the ROS generation whose bundled definitions describe it
    tau_J: str
    tau_ext: str
    q: str
    q_d: str
    dq: str
    dq_d: str

    @property
    def fields(self) -> dict[str, str]:
        """Vector name → field path, in the order the decoder returns them."""
        return {
            "tau_J": self.tau_J,
            "tau_ext": self.tau_ext,
            "q": self.q,
            "q_d": self.q_d,
            "dq": self.dq,
            "dq_d": self.dq_d,
        }


FRANKA_STATE = PandaShape(  # franka_ros (ROS1)
    "franka_msgs/msg/FrankaState",
    1,
    tau_J="tau_J",
    tau_ext="tau_ext_hat_filtered",
    q="q",
    q_d="q_d",
    dq="dq",
    dq_d="dq_d",
)
FRANKA_ROBOT_STATE = PandaShape(  # franka_ros2: joint vectors nested in sensor_msgs/JointState
    "franka_msgs/msg/FrankaRobotState",
    2,
    tau_J="measured_joint_state.effort",
    tau_ext="tau_ext_hat_filtered.effort",
    q="measured_joint_state.position",
    q_d="desired_joint_state.position",
    dq="measured_joint_state.velocity",
    dq_d="desired_joint_state.velocity",
)
# frankapy's franka-interface (ROS1) names the vectors as franka_ros does.
FRANKAPY_ROBOT_STATE = replace(FRANKA_STATE, msgtype="franka_interface_msgs/msg/RobotState")
# The paper's authors' CSV recordings name their columns as franka_ros names the fields
# (tau_J0…tau_J6, q0…, …), but for tau_ext. Not a ROS message (ros_version 0): their reader
# hands on rows already parsed into numbers.
CSV_ROW = replace(
    FRANKA_STATE, msgtype="contactInterpretation/msg/LabeledRow", ros_version=0, tau_ext="tau_ext"
)
SHAPES = {s.msgtype: s for s in (FRANKA_STATE, FRANKA_ROBOT_STATE, FRANKAPY_ROBOT_STATE, CSV_ROW)}


def normalize_msgtype(name: str) -> str:
    """``franka_msgs/FrankaState`` → ``franka_msgs/msg/FrankaState``."""
    parts = name.strip().split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return name.strip()


def shape_for(msgtype: str) -> PandaShape | None:
    return SHAPES.get(normalize_msgtype(msgtype))


# Bundled definitions: (package, file stem) pairs per ROS generation. ROS1 files are flat
# (pkg__Name.msg), ROS2 ones carry the msg/ level (pkg__msg__Name.msg).
_BUNDLED = {
    1: (
        "franka_msgs__Errors",
        "franka_msgs__FrankaState",
        "franka_interface_msgs__Errors",
        "franka_interface_msgs__RobotState",
    ),
    2: (
        "franka_msgs__msg__CollisionIndicators",
        "franka_msgs__msg__Elbow",
        "franka_msgs__msg__Errors",
        "franka_msgs__msg__FrankaRobotState",
    ),
}


@cache
def bundled_typestore(ros_version: int) -> Typestore:
    """ROS Noetic or Humble standard types plus the Panda messages shipped with contactlab.

    Used to write simulated logs and, as a fallback, to decode logs without embedded
    definitions.
    """
    store = get_typestore(Stores.ROS1_NOETIC if ros_version == 1 else Stores.ROS2_HUMBLE)
    for stem in _BUNDLED[ros_version]:
        name = normalize_msgtype(stem.replace("__msg__", "/").replace("__", "/"))
        store.register(get_types_from_msg((MSGDEF_DIR / f"{stem}.msg").read_text(), name))
    return store


def typestore_from_definition(msgtype: str, msgdef: str) -> Typestore:
    """A typestore built only from a log's embedded definition (ROS1 or ROS2 ``.msg`` text)."""
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(msgdef, normalize_msgtype(msgtype)))
    return store
