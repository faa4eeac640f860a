"""Label files: a run's intervals as the truth/label JSON or CSV that ``label import`` reads.

JSON is a list of ``{"start_ns", "end_ns", "label"}``; CSV has the header
``start_ns,end_ns,label`` and a row per interval. Both are sorted by start, so exporting,
importing elsewhere and exporting again gives the same bytes. The CLI and the HTTP API both
write and read them here.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Iterable
from typing import Literal

from dataset.errors import BadInputError
from labeling import Interval

LabelFormat = Literal["json", "csv"]
FIELDS = ("start_ns", "end_ns", "label")
MEDIA_TYPES = {"json": "application/json", "csv": "text/csv; charset=utf-8"}


class LabelFileError(BadInputError):
    """A label file that is neither the JSON list nor the CSV that ``label import`` reads."""


def label_rows(intervals: Iterable[Interval]) -> list[dict[str, object]]:
    rows = [{"start_ns": i.start_ns, "end_ns": i.end_ns, "label": i.label} for i in intervals]
    return sorted(rows, key=lambda r: (r["start_ns"], r["end_ns"]))


def write_labels(rows: list[dict[str, object]], fmt: LabelFormat) -> str:
    if fmt == "json":
        return json.dumps(rows) + "\n"
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=FIELDS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return out.getvalue()


def read_labels(text: str, name: str) -> list[dict[str, object]]:
    """Intervals from a label file: CSV if it is named .csv or starts with the CSV header,
    else JSON. Values are checked by ``import_labels``, which names the bad interval."""
    first_line = text.lstrip("\ufeff").split("\n", 1)[0].strip()
    if name.lower().endswith(".csv") or first_line == ",".join(FIELDS):
        reader = csv.DictReader(io.StringIO(text.lstrip("\ufeff")))
        if tuple(reader.fieldnames or ()) != FIELDS:
            raise LabelFileError(f"{name}: a CSV label file has the header {','.join(FIELDS)}")
        return [dict(row) for row in reader]
    try:
        intervals = json.loads(text)
    except json.JSONDecodeError as err:
        raise LabelFileError(f"{name}: not a JSON file: {err}") from err
    if not isinstance(intervals, list):
        raise LabelFileError(f"{name}: expected a JSON list of intervals")
    return intervals
