"""The one interface every log reader offers."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Protocol, Self


@dataclass(frozen=True)
class Topic:
    name: str
    msgtype: str  # as the log spells it
    msgdef: str  # embedded definition text; "" when the log has none
    encoding: str  # "ros1" or "cdr"
    count: int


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

    def __enter__(self) -> Self: ...

    def __exit__(
        self, typ: type[BaseException] | None, val: BaseException | None, tb: TracebackType | None
    ) -> None: ...


class ReaderBase:
    """Context-manager plumbing shared by the readers."""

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
