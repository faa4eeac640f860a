"""ROS1 bags (format 2.0), read chunk by chunk.

rosbags' reader builds a Python object per message from the bag's index before yielding the
first one, then hands out messages one at a time. Here the index is skipped: the chunk info
records at the end of the bag give each chunk's position, and each decompressed chunk is
parsed at once. A chunk of one topic whose messages all have the same size (every Panda state
log) is a fixed-stride array of records, so its message bytes come out as one numpy matrix
with no per-message Python at all. Other chunks are parsed record by record.

Record layout (http://wiki.ros.org/Bags/Format/2.0): ``header_len u32, header fields
(field_len u32, name=value)..., data_len u32, data``.
"""

from __future__ import annotations

import bz2
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import lz4.frame
import numpy as np

from ..errors import BagFormatError, UnsupportedLogError
from .base import RawBatch, ReaderBase, Topic

MAGIC = b"#ROSBAG V2.0\n"
OP_MSG_DATA, OP_BAG_HEADER, OP_CHUNK, OP_CONNECTION, OP_CHUNK_INFO = 0x02, 0x03, 0x05, 0x07, 0x06


def parse_header(buf: bytes | memoryview) -> dict[str, bytes]:
    fields, pos = {}, 0
    while pos < len(buf):
        if pos + 4 > len(buf):
            raise BagFormatError("record header ends inside a field length")
        (size,) = struct.unpack_from("<I", buf, pos)
        field = bytes(buf[pos + 4 : pos + 4 + size])
        name, sep, value = field.partition(b"=")
        if not sep or pos + 4 + size > len(buf):
            raise BagFormatError("malformed record header field")
        fields[name.decode()] = value
        pos += 4 + size
    return fields


def _u32(fields: dict[str, bytes], name: str) -> int:
    value: int = struct.unpack("<I", fields[name])[0]
    return value


def _u64(fields: dict[str, bytes], name: str) -> int:
    value: int = struct.unpack("<Q", fields[name])[0]
    return value


def _time(value: bytes) -> int:
    sec, nsec = struct.unpack("<II", value)
    stamp: int = sec * 1_000_000_000 + nsec
    return stamp


@dataclass
class _Connection:
    conn_id: int
    topic: str
    msgtype: str
    msgdef: str


class Rosbag1Reader(ReaderBase):
    format = "rosbag1"

    def __init__(self, path: Path) -> None:
        self.path = path
        self._file: BinaryIO | None = None
        self._connections: dict[int, _Connection] = {}
        self._chunks: list[tuple[int, dict[int, int]]] = []  # (position, {conn: count})

    def _read_record(self, f: BinaryIO) -> tuple[dict[str, bytes], bytes]:
        head = f.read(4)
        if len(head) < 4:
            raise BagFormatError("file ends inside a record")
        (header_len,) = struct.unpack("<I", head)
        header = f.read(header_len)
        size_bytes = f.read(4)
        if len(header) < header_len or len(size_bytes) < 4:
            raise BagFormatError("file ends inside a record header")
        (data_len,) = struct.unpack("<I", size_bytes)
        data = f.read(data_len)
        if len(data) < data_len:
            raise BagFormatError("file ends inside a record")
        return parse_header(header), data

    def open(self) -> None:
        self._file = self.path.open("rb")
        try:
            self._read_index(self._file)
        except (BagFormatError, KeyError, struct.error, UnicodeDecodeError, OSError) as err:
            self.close()
            raise UnsupportedLogError(f"{self.path.name}: not a readable ROS1 bag: {err}") from err

    def _read_index(self, f: BinaryIO) -> None:
        if f.read(len(MAGIC)) != MAGIC:
            raise BagFormatError("no ROS bag 2.0 magic")
        header, _ = self._read_record(f)
        if header.get("op") != bytes([OP_BAG_HEADER]):
            raise BagFormatError("first record is not the bag header")
        index_pos = _u64(header, "index_pos")
        if index_pos == 0:
            raise BagFormatError("bag is not indexed (still recording, or not closed cleanly)")
        f.seek(index_pos)
        for _ in range(_u32(header, "conn_count")):
            fields, data = self._read_record(f)
            if fields.get("op") != bytes([OP_CONNECTION]):
                raise BagFormatError("index does not start with connection records")
            info = parse_header(data)
            conn_id = _u32(fields, "conn")
            self._connections[conn_id] = _Connection(
                conn_id,
                fields["topic"].decode(),
                info["type"].decode(),
                info.get("message_definition", b"").decode(),
            )
        for _ in range(_u32(header, "chunk_count")):
            fields, data = self._read_record(f)
            if fields.get("op") != bytes([OP_CHUNK_INFO]):
                raise BagFormatError("index holds a record that is not chunk info")
            counts = dict(struct.iter_unpack("<II", data))
            self._chunks.append((_u64(fields, "chunk_pos"), counts))
        self._chunks.sort()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def topics(self) -> list[Topic]:
        topics: dict[str, Topic] = {}
        for conn in self._connections.values():
            count = sum(c.get(conn.conn_id, 0) for _, c in self._chunks)
            old = topics.get(conn.topic)
            count += old.count if old else 0
            topics[conn.topic] = Topic(conn.topic, conn.msgtype, conn.msgdef, "ros1", count)
        return list(topics.values())

    def _chunk_data(self, position: int) -> bytes:
        file = self._opened(self._file)
        file.seek(position)
        fields, data = self._read_record(file)
        compression = fields.get("compression", b"none").decode()
        if compression == "none":
            return data
        if compression == "lz4":
            plain: bytes = lz4.frame.decompress(data)  # lz4 ships no type hints
            return plain
        if compression == "bz2":
            return bz2.decompress(data)
        raise BagFormatError(f"unknown chunk compression {compression}")

    def batches(self, topic: Topic) -> Iterator[RawBatch]:
        """Each chunk's messages of ``topic``, as a matrix where the chunk has a fixed stride."""
        self._opened(self._file)
        wanted = {c.conn_id for c in self._connections.values() if c.topic == topic.name}
        try:
            for position, counts in self._chunks:
                if wanted.isdisjoint(counts):
                    continue
                yield _parse_chunk(memoryview(self._chunk_data(position)), wanted)
        except (BagFormatError, KeyError, struct.error, OSError, RuntimeError) as err:
            raise UnsupportedLogError(f"{self.path.name}: corrupt ROS1 bag: {err}") from err

    def messages(self, topic: Topic) -> Iterator[tuple[int, bytes]]:
        for batch in self.batches(topic):
            yield from zip(batch.log_ns.tolist(), batch.payloads(), strict=True)


def _parse_chunk(chunk: memoryview, wanted: set[int]) -> RawBatch:
    """Message records of ``wanted`` connections in one decompressed chunk."""
    times: list[int] = []
    payloads: list[bytes] = []
    pos = 0
    while pos < len(chunk):
        (header_len,) = struct.unpack_from("<I", chunk, pos)
        fields = parse_header(chunk[pos + 4 : pos + 4 + header_len])
        data_start = pos + 8 + header_len
        (data_len,) = struct.unpack_from("<I", chunk, data_start - 4)
        end = data_start + data_len
        if end > len(chunk):
            raise BagFormatError("chunk ends inside a record")
        if fields.get("op") == bytes([OP_MSG_DATA]) and _u32(fields, "conn") in wanted:
            if not payloads:
                matrix = _fixed_stride(chunk, pos, end - pos, header_len, fields)
                if matrix is not None:
                    return matrix
            times.append(_time(fields["time"]))
            payloads.append(bytes(chunk[data_start:end]))
        pos = end
    return RawBatch(np.array(times, np.int64), payloads)


def _fixed_stride(
    chunk: memoryview, start: int, stride: int, header_len: int, fields: dict[str, bytes]
) -> RawBatch | None:
    """The rest of the chunk as a matrix, if it is records identical to this one but for time."""
    rest = len(chunk) - start
    if rest % stride:
        return None
    records = np.frombuffer(chunk, np.uint8, count=rest, offset=start).reshape(-1, stride)
    header = bytes(chunk[start + 4 : start + 4 + header_len])
    time_at = header.find(b"time=")
    if time_at < 0 or header.count(b"time=") != 1:
        return None
    time_col = 4 + time_at + 5
    # Every record must repeat the first one's bytes everywhere in its header except the time.
    same = np.ones(len(records), bool)
    for lo, hi in ((0, time_col), (time_col + 8, 8 + header_len)):
        same &= np.all(records[:, lo:hi] == records[0, lo:hi], axis=1)
    if not same.all():
        return None
    stamp = np.ascontiguousarray(records[:, time_col : time_col + 8]).view("<u4")
    log_ns = stamp[:, 0].astype(np.int64) * 1_000_000_000 + stamp[:, 1]
    return RawBatch(log_ns, matrix=records[:, 8 + header_len :])
