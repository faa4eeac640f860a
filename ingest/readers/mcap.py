"""MCAP files with ROS1 or ROS2 (CDR) messages, through the mcap library."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

from mcap.exceptions import McapError
from mcap.reader import make_reader

from ..errors import UnsupportedLogError
from .base import ReaderBase, Topic

ENCODINGS = {"ros1": "ros1", "cdr": "cdr"}


class McapReader(ReaderBase):
    format = "mcap"

    def __init__(self, path: Path) -> None:
        self.path = path
        self._file: BinaryIO | None = None
        self._topics: list[Topic] = []
        self._channel_ids: dict[str, list[int]] = {}

    def open(self) -> None:
        self._file = self.path.open("rb")
        try:
            reader = make_reader(self._file)
            summary = reader.get_summary()
        except (McapError, OSError, ValueError, EOFError, KeyError) as err:
            self.close()
            raise UnsupportedLogError(f"{self.path.name}: not a readable MCAP file: {err}") from err
        if summary is None:
            self.close()
            raise UnsupportedLogError(f"{self.path.name}: MCAP file has no summary (truncated?)")
        counts = summary.statistics.channel_message_counts if summary.statistics else {}
        topics: dict[str, Topic] = {}
        for channel in summary.channels.values():
            schema = summary.schemas.get(channel.schema_id)
            encoding = ENCODINGS.get(channel.message_encoding)
            if schema is None or encoding is None:
                continue  # not a ROS message channel (JSON, protobuf, ...)
            old = topics.get(channel.topic)
            count = counts.get(channel.id, 0) + (old.count if old else 0)
            msgdef = schema.data.decode("utf-8", errors="replace")
            topics[channel.topic] = Topic(channel.topic, schema.name, msgdef, encoding, count)
            self._channel_ids.setdefault(channel.topic, []).append(channel.id)
        self._topics = list(topics.values())

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def topics(self) -> list[Topic]:
        return list(self._topics)

    def messages(self, topic: Topic) -> Iterator[tuple[int, bytes]]:
        assert self._file is not None
        self._file.seek(0)
        reader = make_reader(self._file)
        try:
            for _schema, _channel, message in reader.iter_messages(
                topics=[topic.name], log_time_order=False
            ):
                yield message.log_time, message.data
        except (McapError, OSError, ValueError, EOFError) as err:
            raise UnsupportedLogError(f"{self.path.name}: corrupt MCAP file: {err}") from err
