"""ROS1 bags, through rosbags."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

from rosbags.rosbag1 import Reader, ReaderError

from ..errors import UnsupportedLogError
from .base import ReaderBase, Topic


class Rosbag1Reader(ReaderBase):
    format = "rosbag1"

    def __init__(self, path: Path) -> None:
        self.path = path
        self._reader: Reader | None = None

    def open(self) -> None:
        try:
            self._reader = Reader(self.path)
            self._reader.open()
        except (ReaderError, OSError, ValueError, KeyError) as err:
            raise UnsupportedLogError(f"{self.path.name}: not a readable ROS1 bag: {err}") from err

    def close(self) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    def topics(self) -> list[Topic]:
        assert self._reader is not None
        counts: dict[str, int] = {}
        first: dict[str, Topic] = {}
        for conn in self._reader.connections:
            counts[conn.topic] = counts.get(conn.topic, 0) + conn.msgcount
            first.setdefault(
                conn.topic, Topic(conn.topic, conn.msgtype, conn.msgdef.data, "ros1", 0)
            )
        return [
            Topic(t.name, t.msgtype, t.msgdef, t.encoding, counts[t.name]) for t in first.values()
        ]

    def messages(self, topic: Topic) -> Iterator[tuple[int, bytes]]:
        assert self._reader is not None
        conns = [c for c in self._reader.connections if c.topic == topic.name]
        try:
            for _conn, timestamp, raw in self._reader.messages(connections=conns):
                yield timestamp, raw
        except (ReaderError, OSError, ValueError) as err:
            raise UnsupportedLogError(f"{self.path.name}: corrupt ROS1 bag: {err}") from err
