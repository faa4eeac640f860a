"""Byte layout of a serialized message, derived from its definition and one sample message.

Panda state messages have a fixed layout in practice: every field is a fixed-size number or
array except a few strings and sequences (frame ids, joint names, JointState vectors) whose
lengths never change within one log. Walking one message with the definition gives the byte
offset of every numeric field and the position of every length prefix. A batch whose messages
all have the same size and the same length prefixes has exactly that layout, so its fields can
be read with numpy over the whole batch at once (see ``decode.BulkDecoder``).

Wire formats: ROS1 (packed little-endian, strings without NUL) and CDR as used by ROS2
(4-byte encapsulation header, natural alignment relative to the end of that header).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

from rosbags.interfaces import Nodetype
from rosbags.interfaces.typing import BaseDesc, NameDesc
from rosbags.typesys.store import Typestore

from .errors import LayoutError

PRIMITIVE_SIZE = {
    "bool": 1,
    "byte": 1,
    "char": 1,
    "int8": 1,
    "uint8": 1,
    "int16": 2,
    "uint16": 2,
    "int32": 4,
    "uint32": 4,
    "float32": 4,
    "int64": 8,
    "uint64": 8,
    "float64": 8,
}
PRIMITIVE_DTYPE = {
    "bool": "u1",
    "byte": "u1",
    "char": "u1",
    "int8": "i1",
    "uint8": "u1",
    "int16": "<i2",
    "uint16": "<u2",
    "int32": "<i4",
    "uint32": "<u4",
    "float32": "<f4",
    "int64": "<i8",
    "uint64": "<u8",
    "float64": "<f8",
}
CDR_HEADER_SIZE = 4


@dataclass(frozen=True)
class FieldSlot:
    """Where one numeric field (scalar or array) lies in the message."""

    offset: int
    count: int
    dtype: str


@dataclass
class MessageLayout:
    size: int
    encoding: str  # "ros1" or "cdr"
    slots: dict[str, FieldSlot] = field(default_factory=dict)
    # (offset, value) of every uint32 length prefix; equal prefixes imply equal layout.
    length_prefixes: list[tuple[int, int]] = field(default_factory=list)


def derive_layout(typestore: Typestore, msgtype: str, raw: bytes, encoding: str) -> MessageLayout:
    """Walk ``raw`` (one message of ``msgtype``) and record every field's position."""
    if encoding not in ("ros1", "cdr"):
        raise ValueError(f"unknown encoding {encoding!r}")
    walker = _Walker(typestore, memoryview(raw), encoding)
    walker.walk(msgtype, "")
    slack = len(raw) - walker.pos
    # CDR writers may pad the end to a multiple of 4; ROS1 has no padding at all.
    if slack < 0 or slack > (3 if encoding == "cdr" else 0):
        raise LayoutError(f"message is {len(raw)} bytes, its definition describes {walker.pos}")
    return MessageLayout(len(raw), encoding, walker.slots, walker.prefixes)


class _Walker:
    def __init__(self, typestore: Typestore, raw: memoryview, encoding: str) -> None:
        self.types = typestore.fielddefs
        self.raw = raw
        self.cdr = encoding == "cdr"
        self.pos = CDR_HEADER_SIZE if self.cdr else 0
        self.slots: dict[str, FieldSlot] = {}
        self.prefixes: list[tuple[int, int]] = []

    def align(self, size: int) -> None:
        if self.cdr:
            self.pos += -(self.pos - CDR_HEADER_SIZE) % size

    def read_length(self) -> int:
        self.align(4)
        if self.pos + 4 > len(self.raw):
            raise LayoutError("message ends inside a length prefix")
        value: int = struct.unpack_from("<I", self.raw, self.pos)[0]
        self.prefixes.append((self.pos, value))
        self.pos += 4
        return value

    def skip_string(self) -> None:
        length = self.read_length()  # advances past the prefix first
        self.pos += length

    def primitives(self, path: str, typ: str, count: int) -> None:
        size = PRIMITIVE_SIZE[typ]
        if count:
            self.align(size)
        self.slots[path] = FieldSlot(self.pos, count, PRIMITIVE_DTYPE[typ])
        self.pos += size * count
        if self.pos > len(self.raw):
            raise LayoutError(f"message ends inside field {path}")

    def elements(self, path: str, sub: BaseDesc | NameDesc, count: int) -> None:
        # Field descriptors are (kind, detail) tuples; comparing the kind narrows the detail.
        if sub[0] == Nodetype.BASE and sub[1][0] != "string":
            self.primitives(path, sub[1][0], count)
        elif sub[0] == Nodetype.BASE:
            for _ in range(count):
                self.skip_string()
        else:
            for i in range(count):
                self.walk(sub[1], f"{path}.{i}.")

    def walk(self, msgtype: str, prefix: str) -> None:
        if msgtype not in self.types:
            raise LayoutError(f"no definition for {msgtype}")
        for name, desc in self.types[msgtype][1]:
            path = prefix + name
            if desc[0] == Nodetype.NAME:
                self.walk(desc[1], path + ".")
            elif desc[0] == Nodetype.BASE:
                if desc[1][0] == "string":
                    self.skip_string()
                else:
                    self.primitives(path, desc[1][0], 1)
            elif desc[0] == Nodetype.ARRAY:
                sub, count = desc[1]
                self.elements(path, sub, count)
            elif desc[0] == Nodetype.SEQUENCE:
                sub, _bound = desc[1]
                self.elements(path, sub, self.read_length())
            else:  # pragma: no cover - rosbags has no other node types
                raise LayoutError(f"unsupported field kind {desc[0]} for {path}")
