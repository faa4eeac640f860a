"""Decoding Panda state messages: the bulk numpy decoder and the per-message reference.

``BulkDecoder`` reads the six joint vectors and the header stamp of a whole batch of
equally laid-out messages with a handful of numpy operations (layout from ``layout.py``).
``reference_decode`` uses rosbags' own deserializer one message at a time: it is the fallback
for batches whose layout differs, and the oracle the tests compare the bulk decoder with.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from rosbags.typesys.store import Typestore

from .errors import InvalidLogError, LayoutError
from .layout import MessageLayout, derive_layout
from .readers.base import ROW_DTYPE, RawBatch
from .shapes import PandaShape

VECTOR_NAMES = ("tau_J", "tau_ext", "q", "q_d", "dq", "dq_d")
N_JOINTS = 7


@dataclass
class DecodedBatch:
    stamp_ns: np.ndarray  # (n,) int64, 0 where the header stamp is unset
    vectors: np.ndarray  # (n, 6, 7) float64 in VECTOR_NAMES order


def message_field(msg: object, path: str) -> Any:
    """The field at dotted ``path`` of a rosbags message, whose classes are made at run time."""
    value = msg
    for part in path.split("."):
        value = getattr(value, part)
    return value


def reference_decode(
    typestore: Typestore, shape: PandaShape, msgtype: str, raw: bytes, encoding: str
) -> tuple[int, np.ndarray]:
    """One message through rosbags' deserializer: (stamp_ns, (6, 7) vectors)."""
    if encoding == "ros1":
        msg = typestore.deserialize_ros1(raw, msgtype)
    else:
        msg = typestore.deserialize_cdr(raw, msgtype)
    vectors = np.empty((len(VECTOR_NAMES), N_JOINTS))
    for i, path in enumerate(shape.fields.values()):
        array = np.asarray(message_field(msg, path), dtype=np.float64)
        if array.shape != (N_JOINTS,):
            raise InvalidLogError(f"field {path} has {array.size} values, expected {N_JOINTS}")
        vectors[i] = array
    stamp = message_field(msg, "header.stamp")
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec), vectors


class BulkDecoder:
    """Decodes batches of one topic; falls back to the reference decoder where it must."""

    def __init__(self, typestore: Typestore, shape: PandaShape, msgtype: str, encoding: str):
        self.typestore = typestore
        self.shape = shape
        self.msgtype = msgtype
        self.encoding = encoding
        self.layout: MessageLayout | None = None
        self._layout_tried = False
        self.fallback_messages = 0

    def _reference(self, raw: bytes) -> tuple[int, np.ndarray]:
        try:
            return reference_decode(self.typestore, self.shape, self.msgtype, raw, self.encoding)
        except InvalidLogError:
            raise
        except Exception as err:  # rosbags raises several types for malformed bytes
            raise InvalidLogError(f"cannot decode a {self.msgtype} message: {err}") from err

    def _derive(self, template: bytes) -> None:
        """Derive the layout from one message and check it against the reference decoder."""
        self._layout_tried = True
        try:
            layout = derive_layout(self.typestore, self.msgtype, template, self.encoding)
            for path in (*self.shape.fields.values(), "header.stamp.sec", "header.stamp.nanosec"):
                if path not in layout.slots:
                    return
            matrix = np.frombuffer(template, dtype=np.uint8).reshape(1, -1)
            stamp, vectors = self._extract(layout, matrix)
        except LayoutError:
            return
        ref_stamp, ref_vectors = self._reference(template)
        if stamp[0] == ref_stamp and np.array_equal(vectors[0], ref_vectors, equal_nan=True):
            self.layout = layout

    @staticmethod
    def _matches(layout: MessageLayout, matrix: np.ndarray) -> bool:
        if matrix.shape[1] != layout.size:
            return False
        if layout.encoding == "cdr" and not np.all(matrix[:, 1] == 1):  # little-endian CDR
            return False
        for offset, value in layout.length_prefixes:
            column = np.ascontiguousarray(matrix[:, offset : offset + 4]).view("<u4")
            if not np.all(column == value):
                return False
        return True

    def _extract(self, layout: MessageLayout, matrix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = matrix.shape[0]
        vectors = np.empty((n, len(VECTOR_NAMES), N_JOINTS))
        for i, path in enumerate(self.shape.fields.values()):
            slot = layout.slots[path]
            if slot.count != N_JOINTS:
                raise InvalidLogError(f"field {path} has {slot.count} values, expected {N_JOINTS}")
            raw = matrix[:, slot.offset : slot.offset + 8 * N_JOINTS]
            vectors[:, i, :] = np.ascontiguousarray(raw).view(slot.dtype)
        sec_slot = layout.slots["header.stamp.sec"]
        nsec_slot = layout.slots["header.stamp.nanosec"]
        sec = np.ascontiguousarray(matrix[:, sec_slot.offset : sec_slot.offset + 4])
        nsec = np.ascontiguousarray(matrix[:, nsec_slot.offset : nsec_slot.offset + 4])
        stamp = sec.view(sec_slot.dtype).astype(np.int64)[:, 0] * 1_000_000_000
        stamp += nsec.view(nsec_slot.dtype).astype(np.int64)[:, 0]
        return stamp, vectors

    def decode(self, batch: RawBatch) -> DecodedBatch:
        if len(batch) == 0:
            return DecodedBatch(np.empty(0, np.int64), np.empty((0, len(VECTOR_NAMES), N_JOINTS)))
        matrix = batch.matrix
        if not self._layout_tried:
            self._derive(matrix[0].tobytes() if matrix is not None else bytes(batch.payloads()[0]))
        if self.layout is not None and matrix is None:
            payloads = batch.payloads()
            if all(len(p) == self.layout.size for p in payloads):
                matrix = np.frombuffer(b"".join(payloads), dtype=np.uint8)
                matrix = matrix.reshape(len(payloads), self.layout.size)
        if self.layout is not None and matrix is not None and self._matches(self.layout, matrix):
            stamp, vectors = self._extract(self.layout, matrix)
            return DecodedBatch(stamp, vectors)
        return self.decode_reference(batch.payloads())

    def decode_reference(self, payloads: Sequence[bytes]) -> DecodedBatch:
        """The slow path: every message through rosbags."""
        self.fallback_messages += len(payloads)
        stamps = np.empty(len(payloads), np.int64)
        vectors = np.empty((len(payloads), len(VECTOR_NAMES), N_JOINTS))
        for i, raw in enumerate(payloads):
            stamps[i], vectors[i] = self._reference(bytes(raw))
        return DecodedBatch(stamps, vectors)


class RowDecoder:
    """Rows a reader has already parsed into numbers (a CSV recording's): each message is the
    six joint vectors as 42 little-endian float64s, in VECTOR_NAMES order, with no stamp of
    its own (the pipeline then takes the reader's time)."""

    fallback_messages = 0  # nothing to fall back from: the bulk path is the only path

    def decode(self, batch: RawBatch) -> DecodedBatch:
        n = len(batch)
        if batch.matrix is not None:
            values = np.ascontiguousarray(batch.matrix).view(ROW_DTYPE)
        else:
            values = np.frombuffer(b"".join(batch.payloads()), ROW_DTYPE)
        if values.size != n * len(VECTOR_NAMES) * N_JOINTS:
            raise InvalidLogError(
                f"a row holds {values.size // max(n, 1)} values, expected "
                f"{len(VECTOR_NAMES) * N_JOINTS}"
            )
        vectors = values.reshape(n, len(VECTOR_NAMES), N_JOINTS).astype(np.float64)
        return DecodedBatch(np.zeros(n, np.int64), vectors)
