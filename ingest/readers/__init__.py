"""Log readers, one per format, behind the ``LogReader`` protocol."""

from __future__ import annotations

from pathlib import Path

from ..errors import UnsupportedLogError
from .base import LogReader, RawBatch, Topic
from .mcap import McapReader
from .rosbag1 import Rosbag1Reader
from .rosbag2 import Rosbag2Reader

ROSBAG1_MAGIC = b"#ROSBAG V2.0\n"
MCAP_MAGIC = b"\x89MCAP0\r\n"


def open_log(path: str | Path) -> LogReader:
    """The reader for ``path``, chosen by what the file is, not by its name."""
    path = Path(path)
    if path.is_dir():
        return Rosbag2Reader(path)
    if not path.is_file():
        raise UnsupportedLogError(f"{path}: no such file or folder")
    with path.open("rb") as f:
        head = f.read(16)
    if head.startswith(ROSBAG1_MAGIC):
        return Rosbag1Reader(path)
    if head.startswith(MCAP_MAGIC):
        return McapReader(path)
    if not head:
        raise UnsupportedLogError(f"{path.name}: file is empty")
    raise UnsupportedLogError(f"{path.name}: not a ROS1 bag, rosbag2 folder or MCAP file")


__all__ = [
    "LogReader",
    "McapReader",
    "RawBatch",
    "Rosbag1Reader",
    "Rosbag2Reader",
    "Topic",
    "open_log",
]
