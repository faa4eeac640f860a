"""MCAP files with ROS1 or ROS2 (CDR) messages, through the mcap library.

Chunked files are read chunk by chunk from the summary's chunk index: each chunk is
decompressed by the mcap library's own helper and, where it holds only equally sized messages
of one channel (a Panda state topic), its message records are a fixed-stride byte array that
numpy slices without a Python loop per message. Other chunks and unchunked files go through
the library's message iterator.
"""

from __future__ import annotations

import io
import struct
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Chunk, ChunkIndex
from mcap.stream_reader import get_chunk_data_stream

from ..errors import UnsupportedLogError
from .base import RawBatch, ReaderBase, Topic

# Message record: opcode u8, length u64, channel_id u16, sequence u32, log_time u64,
# publish_time u64, then the message bytes.
MESSAGE_HEADER = 1 + 8 + 2 + 4 + 8 + 8
LOG_TIME_AT = 1 + 8 + 2 + 4

ENCODINGS = {"ros1": "ros1", "cdr": "cdr"}


class McapReader(ReaderBase):
    format = "mcap"

    def __init__(self, path: Path) -> None:
        self.path = path
        self._file: BinaryIO | None = None
        self._topics: list[Topic] = []
        self._channel_ids: dict[str, list[int]] = {}
        self._chunk_indexes: list[ChunkIndex] = []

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
        self._chunk_indexes = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def topics(self) -> list[Topic]:
        return list(self._topics)

    def batches(self, topic: Topic) -> Iterator[RawBatch]:
        if not self._chunk_indexes:
            yield from super().batches(topic)
            return
        file = self._opened(self._file)
        wanted = set(self._channel_ids.get(topic.name, []))
        try:
            for index in self._chunk_indexes:
                if index.message_index_offsets and wanted.isdisjoint(index.message_index_offsets):
                    continue
                file.seek(index.chunk_start_offset + 1 + 8, io.SEEK_SET)
                chunk = Chunk.read(ReadDataStream(file))
                stream, length = get_chunk_data_stream(chunk, validate_crc=True)
                yield _parse_chunk(memoryview(stream.read(length)), wanted)
        except (McapError, OSError, ValueError, EOFError, struct.error) as err:
            raise UnsupportedLogError(f"{self.path.name}: corrupt MCAP file: {err}") from err

    def messages(self, topic: Topic) -> Iterator[tuple[int, bytes]]:
        file = self._opened(self._file)
        file.seek(0)
        reader = make_reader(file)
        try:
            for _schema, _channel, message in reader.iter_messages(
                topics=[topic.name], log_time_order=False
            ):
                yield message.log_time, message.data
        except (McapError, OSError, ValueError, EOFError) as err:
            raise UnsupportedLogError(f"{self.path.name}: corrupt MCAP file: {err}") from err


def _parse_chunk(records: memoryview, wanted: set[int]) -> RawBatch:
    """The message records of ``wanted`` channels in one decompressed chunk."""
    times: list[int] = []
    payloads: list[bytes] = []
    pos = 0
    while pos < len(records):
        opcode = records[pos]
        (length,) = struct.unpack_from("<Q", records, pos + 1)
        end = pos + 9 + length
        if end > len(records):
            raise McapError("chunk ends inside a record")
        if opcode == Opcode.MESSAGE:
            (channel_id,) = struct.unpack_from("<H", records, pos + 9)
            if channel_id in wanted:
                if not payloads:
                    batch = _fixed_stride(records, pos, end - pos)
                    if batch is not None:
                        return batch
                (log_time,) = struct.unpack_from("<Q", records, pos + LOG_TIME_AT)
                times.append(log_time)
                payloads.append(bytes(records[pos + MESSAGE_HEADER : end]))
        pos = end
    return RawBatch(np.array(times, np.int64), payloads)


def _fixed_stride(records: memoryview, start: int, stride: int) -> RawBatch | None:
    """The rest of the chunk as a matrix, if it is message records of one channel and size."""
    rest = len(records) - start
    if rest % stride:
        return None
    rows = np.frombuffer(records, np.uint8, count=rest, offset=start).reshape(-1, stride)
    # Opcode, record length and channel id (bytes 0-10) must repeat in every record.
    if not np.all(rows[:, :11] == rows[0, :11]):
        return None
    log_ns = np.ascontiguousarray(rows[:, LOG_TIME_AT : LOG_TIME_AT + 8]).view("<u8")[:, 0]
    return RawBatch(log_ns.astype(np.int64), matrix=rows[:, MESSAGE_HEADER:])
