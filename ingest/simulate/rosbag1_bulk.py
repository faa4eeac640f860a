"""ROS1 bags written a batch of message records at a time.

The records are built with numpy and handed to rosbags' writer exactly as its per-message
``write`` would lay them out (a test compares the bytes), which removes the per-message
Python cost.
"""

from __future__ import annotations

import struct
from collections import defaultdict
from io import BytesIO

import numpy as np
from rosbags.interfaces import Connection
from rosbags.rosbag1.reader import RecordType
from rosbags.rosbag1.writer import MAXSIZE, WriteChunk
from rosbags.rosbag1.writer import Header as Rosbag1Header
from rosbags.rosbag1.writer import Writer as Rosbag1Writer

__all__ = ["Rosbag1Batches"]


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
