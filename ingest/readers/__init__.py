"""Log readers, one per format, behind the ``LogReader`` protocol."""

from __future__ import annotations

from pathlib import Path

from ..errors import UnsupportedLogError
from .base import LogReader, RawBatch, Topic
from .labelled_csv import HEADER_START, LabelledCsvReader, csv_header_line
from .mcap import McapReader
from .rosbag1 import Rosbag1Reader
from .rosbag2 import Rosbag2Reader

ROSBAG1_MAGIC = b"#ROSBAG V2.0\n"
MCAP_MAGIC = b"\x89MCAP0\r\n"
SNIFF_BYTES = 4096  # enough for a CSV header line (the authors' is about 700 bytes)


def open_log(path: str | Path) -> LogReader:
    """The reader for ``path``, chosen by what the file is, not by its name."""
    path = Path(path)
    if path.is_dir():
        return Rosbag2Reader(path)
    if not path.is_file():
        raise UnsupportedLogError(f"{path}: no such file or folder")
    with path.open("rb") as f:
        head = f.read(SNIFF_BYTES)
    if head.startswith(ROSBAG1_MAGIC):
        return Rosbag1Reader(path)
    if head.startswith(MCAP_MAGIC):
        return McapReader(path)
    if head.removeprefix(b"\xef\xbb\xbf").startswith(HEADER_START):
        return LabelledCsvReader(path)
    if not head:
        raise UnsupportedLogError(f"{path.name}: file is empty")
    if (line := csv_header_line(head)) is not None:
        raise UnsupportedLogError(
            f"{path.name}: a CSV of another layout than the authors' recordings (header "
            f"index,time,tau_J0,…,label); its header begins {line[:40]!r}"
        )
    raise UnsupportedLogError(
        f"{path.name}: not a ROS1 bag, rosbag2 folder or MCAP file, nor a CSV recording"
    )


__all__ = [
    "SNIFF_BYTES",
    "LabelledCsvReader",
    "LogReader",
    "McapReader",
    "RawBatch",
    "Rosbag1Reader",
    "Rosbag2Reader",
    "Topic",
    "csv_header_line",
    "open_log",
]
