"""The CSV recordings that the paper's authors published (``rezayati/contactInterpretation``).

One row per robot state at about 200 Hz: ``index``, ``time`` (seconds; adjacent rows may
repeat a stamp), seven columns (joints 0–6) each of ``tau_J``, ``tau_J_d``, ``tau_ext``, ``q``,
``q_d``, ``dq``, ``dq_d``, ``e``, ``de``, ``etau_J``, then ``label`` (0 no contact, 1 contact).

``open`` reads and checks the whole file (the header, every cell a number, every label 0 or
1), so a bad file is refused before anything is stored. The reader offers one topic whose
messages are the six joint vectors the windows need (``shapes.CSV_ROW``), each row as 42
little-endian float64s: ``decode.RowDecoder`` reads them, and the pipeline resamples and cuts
them exactly as it does a bag's. ``labels`` turns the label column into label intervals.
"""

from __future__ import annotations

import csv
from collections.abc import Iterator
from pathlib import Path
from typing import Protocol

import numpy as np

from dataset.schema import CONTACT_LABELS, N_JOINTS, NO_CONTACT

from ..errors import InvalidLogError, UnsupportedLogError
from ..shapes import CSV_ROW
from .base import ROW_DTYPE, ROWS_ENCODING, RawBatch, ReaderBase, Topic

GROUPS = ("tau_J", "tau_J_d", "tau_ext", "q", "q_d", "dq", "dq_d", "e", "de", "etau_J")
HEADER = ("index", "time", *(f"{g}{j}" for g in GROUPS for j in range(N_JOINTS)), "label")
HEADER_START = b"index,time,"  # what sniffing recognises; ``open`` checks the rest
TOPIC = "csv"
PARSE_ROWS = 4096  # rows converted to numbers at a time
SHOWN = 4  # columns named in a layout refusal

# Columns of the six vectors, in the order the decoder returns them (tau_J, tau_ext, q, ...).
VECTOR_COLUMNS = [
    HEADER.index(f"{prefix}{j}") for prefix in CSV_ROW.fields.values() for j in range(N_JOINTS)
]
TIME, LABEL = HEADER.index("time"), HEADER.index("label")


class _Rows(Protocol):
    """``csv.reader``'s object: rows, and the file line it has reached."""

    line_num: int

    def __iter__(self) -> Iterator[list[str]]: ...

    def __next__(self) -> list[str]: ...


def csv_header_line(head: bytes) -> str | None:
    """The first line of ``head`` if the file looks like a CSV text file at all, else None."""
    line = head.removeprefix(b"\xef\xbb\xbf").split(b"\n", 1)[0].rstrip(b"\r")
    try:
        text = line.decode("utf-8")
    except UnicodeDecodeError:
        return None
    return text if "," in text and text.isprintable() else None


class LabelledCsvReader(ReaderBase):
    format = "csv"

    def __init__(self, path: Path) -> None:
        self.path = path
        self._times_ns: np.ndarray | None = None
        self._vectors = np.empty((0, len(VECTOR_COLUMNS)), ROW_DTYPE)
        self._contact = np.empty(0, bool)

    def open(self) -> None:
        try:
            with self.path.open(newline="", encoding="utf-8-sig") as f:
                rows = csv.reader(f)
                self._check_header(next(rows, []))
                parts = list(self._parse(rows))
        except (OSError, UnicodeDecodeError, csv.Error) as err:
            raise UnsupportedLogError(f"{self.path.name}: not a readable CSV file: {err}") from err
        table = np.concatenate(parts) if parts else np.empty((0, len(HEADER)))
        if not len(table):
            raise InvalidLogError(f"{self.path.name}: the CSV has a header and no rows")
        self._times_ns = np.rint(table[:, TIME] * 1e9).astype(np.int64)
        self._vectors = np.ascontiguousarray(table[:, VECTOR_COLUMNS], ROW_DTYPE)
        self._contact = table[:, LABEL] == 1

    def close(self) -> None:
        self._times_ns = None

    def topics(self) -> list[Topic]:
        self._opened(self._times_ns)
        return [Topic(TOPIC, CSV_ROW.msgtype, "", ROWS_ENCODING, len(self._vectors))]

    def messages(self, topic: Topic) -> Iterator[tuple[int, bytes]]:
        times = self._opened(self._times_ns)
        for t, row in zip(times.tolist(), self._vectors, strict=True):
            yield t, row.tobytes()

    def batches(self, topic: Topic) -> Iterator[RawBatch]:
        times = self._opened(self._times_ns)
        for i in range(0, len(times), self.BATCH):
            rows = self._vectors[i : i + self.BATCH]
            yield RawBatch(times[i : i + self.BATCH], matrix=rows.view(np.uint8))

    def labels(self, topic: Topic, contact_label: str | None) -> list[dict[str, object]]:
        """The label column as intervals covering the run: each stretch of 1s becomes one
        interval of ``contact_label``, each stretch of 0s one of non_contact (as the
        simulator's truth files do). Of rows sharing a stamp the first counts, as it does for
        the signals; an interval ends where the next begins, the last one a period after its
        final row."""
        times = self._opened(self._times_ns)
        order = np.argsort(times, kind="stable")
        t, contact = times[order], self._contact[order]
        first = np.concatenate([[True], t[1:] != t[:-1]])
        t, contact = t[first], contact[first]
        if contact.any():
            if contact_label is None:
                raise InvalidLogError(
                    f"{self.path.name}: {int(self._contact.sum())} rows are labelled 1 (contact): "
                    f"name the label a 1 stands for with --contact-label (HTTP: the form field "
                    f"contact_label), one of {', '.join(CONTACT_LABELS)}"
                )
            if contact_label not in CONTACT_LABELS:
                raise InvalidLogError(
                    f"{self.path.name}: contact label {contact_label!r} is not one of "
                    f"{', '.join(CONTACT_LABELS)}"
                )
        period = int(np.median(np.diff(t))) if len(t) > 1 else 0
        bounds = [0, *(np.flatnonzero(contact[1:] != contact[:-1]) + 1).tolist(), len(t)]
        ends = [*t[bounds[1:-1]].tolist(), int(t[-1]) + max(period, 1)]
        return [
            {
                "start_ns": int(t[a]),
                "end_ns": end,
                "label": contact_label if contact[a] else NO_CONTACT,
            }
            for a, end in zip(bounds[:-1], ends, strict=True)
        ]

    def _check_header(self, header: list[str]) -> None:
        if tuple(header) == HEADER:
            return
        missing = [c for c in HEADER if c not in header]
        unexpected = [c for c in header if c not in HEADER]
        if missing or unexpected:
            said = [f"{n} missing: {', '.join(missing[:SHOWN])}" for n in [len(missing)] if n]
            said += [
                f"{n} unexpected: {', '.join(unexpected[:SHOWN])}" for n in [len(unexpected)] if n
            ]
            detail = "; ".join(said)
        else:
            detail = "the columns are in another order or repeated"
        raise UnsupportedLogError(
            f"{self.path.name}: a CSV of another layout than the authors' recordings "
            f"(index,time,tau_J0…6,…,etau_J0…6,label; {len(HEADER)} columns): {detail}"
        )

    def _parse(self, rows: _Rows) -> Iterator[np.ndarray]:
        """The rows as float64, PARSE_ROWS at a time, each cell and label checked."""
        chunk: list[list[str]] = []
        lines: list[int] = []
        for row in rows:
            if not row:
                continue  # a blank line, e.g. at the end
            if len(row) != len(HEADER):
                raise UnsupportedLogError(
                    f"{self.path.name}: line {rows.line_num} has {len(row)} cells, "
                    f"the header {len(HEADER)}"
                )
            chunk.append(row)
            lines.append(rows.line_num)
            if len(chunk) == PARSE_ROWS:
                yield self._numbers(chunk, lines)
                chunk, lines = [], []
        if chunk:
            yield self._numbers(chunk, lines)

    def _numbers(self, chunk: list[list[str]], lines: list[int]) -> np.ndarray:
        try:
            table = np.array(chunk, dtype=np.float64)
        except ValueError:
            for row, line in zip(chunk, lines, strict=True):
                for name, cell in zip(HEADER, row, strict=True):
                    try:
                        float(cell)
                    except ValueError:
                        raise UnsupportedLogError(
                            f"{self.path.name}: line {line}, column {name}: {cell!r} is not a "
                            "number"
                        ) from None
            raise
        time = table[:, TIME]
        if not np.isfinite(time).all():
            at = int(np.flatnonzero(~np.isfinite(time))[0])
            raise InvalidLogError(
                f"{self.path.name}: line {lines[at]}: non-finite time ({time[at]})"
            )
        label = table[:, LABEL]
        if bad := np.flatnonzero((label != 0) & (label != 1)).tolist():
            at = bad[0]
            raise InvalidLogError(
                f"{self.path.name}: line {lines[at]}: label {chunk[at][LABEL]!r} is neither "
                "0 (no contact) nor 1 (contact)"
            )
        return table
