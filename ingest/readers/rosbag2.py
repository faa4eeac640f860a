"""rosbag2 folders (sqlite3 or MCAP storage), through rosbags."""

from __future__ import annotations

import sqlite3
from collections.abc import Iterator
from pathlib import Path

from rosbags.interfaces import ConnectionExtRosbag2
from rosbags.rosbag2 import Reader, ReaderError

from ..errors import UnsupportedLogError
from .base import ReaderBase, Topic


class Rosbag2Reader(ReaderBase):
    format = "rosbag2"

    def __init__(self, path: Path) -> None:
        self.path = path
        self._reader: Reader | None = None

    def open(self) -> None:
        if not (self.path / "metadata.yaml").is_file():
            raise UnsupportedLogError(
                f"{self.path.name}: folder is not a rosbag2 (no metadata.yaml)"
            )
        try:
            self._reader = Reader(self.path)
            self._reader.open()
        except (ReaderError, OSError, ValueError, KeyError, sqlite3.Error) as err:
            raise UnsupportedLogError(f"{self.path.name}: not a readable rosbag2: {err}") from err

    def close(self) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    def topics(self) -> list[Topic]:
        topics: dict[str, Topic] = {}
        for conn in self._opened(self._reader).connections:
            # The rosbag2 reader gives every connection the rosbag2 extension; the type allows both.
            ext = conn.ext
            ros1 = isinstance(ext, ConnectionExtRosbag2) and ext.serialization_format == "ros1"
            encoding = "ros1" if ros1 else "cdr"
            old = topics.get(conn.topic)
            count = conn.msgcount + (old.count if old else 0)
            topics[conn.topic] = Topic(conn.topic, conn.msgtype, conn.msgdef.data, encoding, count)
        return list(topics.values())

    def messages(self, topic: Topic) -> Iterator[tuple[int, bytes]]:
        reader = self._opened(self._reader)
        conns = [c for c in reader.connections if c.topic == topic.name]
        try:
            for _conn, timestamp, raw in reader.messages(connections=conns):
                yield timestamp, raw
        except (ReaderError, OSError, ValueError, sqlite3.Error) as err:
            raise UnsupportedLogError(f"{self.path.name}: corrupt rosbag2: {err}") from err
