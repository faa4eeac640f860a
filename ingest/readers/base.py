"""The one interface every log reader offers."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Protocol, Self, TypeVar

import numpy as np

from ..errors import ReaderNotOpenError

T = TypeVar("T")
# Topic.encoding of messages a reader has already parsed into numbers (a CSV recording's):
# each is one row of float64s in this byte order.
ROWS_ENCODING = "rows"
ROW_DTYPE = np.dtype("<f8")


@dataclass(frozen=True)
class Topic:
    name: str
    msgtype: str  # as the log spells it
    msgdef: str  # embedded definition text; "" when the log has none
    encoding: str  # "ros1", "cdr" or ROWS_ENCODING
    count: int


@dataclass
class RawBatch:
    """Messages of one topic in log order: a list of payloads, or one (n, size) byte matrix."""

    log_ns: np.ndarray  # (n,) int64
    payload_list: Sequence[bytes] | None = None
    matrix: np.ndarray | None = None  # uint8, every message the same size

    def __len__(self) -> int:
        return len(self.log_ns)

    def payloads(self) -> Sequence[bytes]:
        if self.payload_list is not None:
            return self.payload_list
        if self.matrix is None:
            raise ValueError("a RawBatch needs a payload list or a byte matrix")
        return [row.tobytes() for row in self.matrix]


class LogReader(Protocol):
    """Reads raw messages; decoding is not its concern.

    The constructor only checks its argument; ``open`` does the I/O and raises
    ``UnsupportedLogError`` for files it cannot read.
    """

    path: Path
    format: str

    def open(self) -> None: ...

    def close(self) -> None: ...

    def topics(self) -> list[Topic]: ...

    def messages(self, topic: Topic) -> Iterator[tuple[int, bytes]]:
        """(log time ns, raw bytes) for every message of ``topic``, in log order."""
        ...

    def batches(self, topic: Topic) -> Iterator[RawBatch]:
        """The same messages in batches; readers that can skip per-message work override it."""
        ...

    def labels(self, topic: Topic, contact_label: str | None) -> list[dict[str, object]]:
        """Label intervals the log itself carries (a CSV recording's label column); [] if none.

        ``contact_label`` names the label that the log's "contact" flag stands for."""
        ...

    def __enter__(self) -> Self: ...

    def __exit__(
        self, typ: type[BaseException] | None, val: BaseException | None, tb: TracebackType | None
    ) -> None: ...


class ReaderBase:
    """Context-manager plumbing and per-message batching shared by the readers."""

    BATCH = 4096
    path: Path

    def _opened(self, handle: T | None) -> T:
        """``handle`` of an open reader; a readable error, not an assert, when it is closed."""
        if handle is None:
            raise ReaderNotOpenError(
                f"{self.path.name}: reader is not open; call open() or use it in a with block"
            )
        return handle

    def messages(self, topic: Topic) -> Iterator[tuple[int, bytes]]:
        raise NotImplementedError

    def batches(self, topic: Topic) -> Iterator[RawBatch]:
        times: list[int] = []
        payloads: list[bytes] = []
        for log_ns, raw in self.messages(topic):
            times.append(log_ns)
            payloads.append(raw)
            if len(times) == self.BATCH:
                yield RawBatch(np.array(times, np.int64), payloads)
                times, payloads = [], []
        if times:
            yield RawBatch(np.array(times, np.int64), payloads)

    def labels(self, topic: Topic, contact_label: str | None) -> list[dict[str, object]]:
        return []  # ROS logs carry no labels

    def open(self) -> None:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Self:
        self.open()
        return self

    def __exit__(
        self, typ: type[BaseException] | None, val: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
