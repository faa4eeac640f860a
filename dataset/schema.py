"""Window layout, channel names and units, the label vocabulary (paper, section II.C), and
the metadata that lets a table describe itself to any Arrow, Delta or Parquet reader.

A window is 28 consecutive samples of 28 channels on a uniform 200 Hz grid, stored row-major
as (time, channel): ``features[k * 28 + c]`` is channel ``c`` at sample ``k``.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass

import pyarrow as pa

from .vocabulary import SPLIT_NAMES

SAMPLE_RATE_HZ = 200
WINDOW_SAMPLES = 28
N_JOINTS = 7

# Channel order of INTERFACE.md: tau_J 1-7, tau_ext 1-7, e 1-7, e_dot 1-7,
# with e = q_d - q and e_dot = dq_d - dq.
CHANNEL_GROUPS = ("tau_J", "tau_ext", "e", "e_dot")
CHANNELS = tuple(f"{group}_{j}" for group in CHANNEL_GROUPS for j in range(1, N_JOINTS + 1))
GROUP_UNITS = {"tau_J": "N*m", "tau_ext": "N*m", "e": "rad", "e_dot": "rad/s"}
UNITS = tuple(GROUP_UNITS[group] for group in CHANNEL_GROUPS for _ in range(N_JOINTS))
N_CHANNELS = len(CHANNELS)
WINDOW_FEATURES = WINDOW_SAMPLES * N_CHANNELS

# The five labels, in the order DESIGN.md lists them; position is the 5-class index.
LABELS = (
    "non_contact",
    "intentional_link5",
    "intentional_link6",
    "incidental_link5",
    "incidental_link6",
)
NO_CONTACT = LABELS[0]
CONTACT_LABELS = LABELS[1:]  # what a recording's "contact" flag may stand for
# The paper's three training classes: incidental contact is a collision.
CLASSES_3 = ("non_contact", "intentional", "collision")
LABEL_TO_CLASS_3 = {
    "non_contact": "non_contact",
    "intentional_link5": "intentional",
    "intentional_link6": "intentional",
    "incidental_link5": "collision",
    "incidental_link6": "collision",
}
# What a model is trained to tell apart, each target's class names in class-index order: the
# paper's three classes, or the five labels.
TARGET_CLASSES: dict[str, tuple[str, ...]] = {"3class": CLASSES_3, "5class": LABELS}
TARGETS = tuple(TARGET_CLASSES)


@dataclass(frozen=True)
class WindowSpec:
    """How a run is cut into windows; recorded in every table and manifest that uses it."""

    rate_hz: int = SAMPLE_RATE_HZ
    samples: int = WINDOW_SAMPLES
    # Default stride: half a window (70 ms at 200 Hz). Neighbouring windows overlap by half,
    # so a 30 ms impact always lies wholly inside at least one window.
    stride: int = WINDOW_SAMPLES // 2

    def __post_init__(self) -> None:
        if self.rate_hz <= 0 or self.samples <= 0 or self.stride <= 0:
            raise ValueError("rate, window length and stride must be positive")
        if 1_000_000_000 % self.rate_hz:
            raise ValueError(f"rate {self.rate_hz} Hz does not give a whole-nanosecond period")

    @property
    def period_ns(self) -> int:
        return 1_000_000_000 // self.rate_hz

    @property
    def duration_ns(self) -> int:
        return self.samples * self.period_ns

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)


# The version of the tables' layout and metadata, written into every table, field and export.
# Version 1 is every table from before it (no field metadata, no label vocabulary): those read
# as before, and new appends to them keep their old Delta schema.
SCHEMA_VERSION = 2


def layout(spec: WindowSpec = WindowSpec()) -> str:
    return f"row-major (time {spec.samples}, channel {N_CHANNELS})"


def features_metadata(spec: WindowSpec = WindowSpec()) -> dict[str, str]:
    """What a reader needs to turn the 784 numbers back into a window, on the field itself.

    Only what is fixed for a table: Delta refuses an append whose field metadata differs from
    the table's, and the stride may differ between ingests (each commit records its own).
    """
    return {
        "contactlab.schema_version": str(SCHEMA_VERSION),
        "contactlab.shape": json.dumps([spec.samples, N_CHANNELS]),
        "contactlab.layout": layout(spec),
        "contactlab.channels": json.dumps(list(CHANNELS)),
        "contactlab.units": json.dumps(list(UNITS)),
        "contactlab.rate_hz": str(spec.rate_hz),
    }


def features_field(spec: WindowSpec = WindowSpec(), *, fixed_size: bool = True) -> pa.Field:
    """``features``: ``FixedSizeList<float32, 784>`` in exports and over HTTP.

    In a Delta table it is a plain list of the same values: Delta's type system has no
    fixed-size array (``ArrayType`` only). delta-rs 1.7 accepts a fixed-size list on write,
    logs it as ``ArrayType`` and keeps the fixed size only in each Parquet file's own Arrow
    schema, and polars' ``read_delta`` then refuses the table ("data type mismatch for column
    features: incoming: Array(Float32, 784) != target: List(Float32)"). The field metadata
    carries the shape, and contactlab's readers and exports hand out the fixed-size list.
    """
    n = spec.samples * N_CHANNELS
    kind = pa.list_(pa.float32(), n) if fixed_size else pa.list_(pa.float32())
    return pa.field("features", kind, nullable=False, metadata=features_metadata(spec))


def label_field() -> pa.Field:
    """``label``, with the vocabulary (in 5-class index order) and the 3-class mapping."""
    metadata = {
        "contactlab.labels": json.dumps(list(LABELS)),
        "contactlab.classes_3": json.dumps(list(CLASSES_3)),
        "contactlab.label_to_class_3": json.dumps(LABEL_TO_CLASS_3),
    }
    return pa.field("label", pa.string(), nullable=False, metadata=metadata)


def window_schema(spec: WindowSpec = WindowSpec(), *, fixed_size: bool = True) -> pa.Schema:
    """Arrow schema of a windows payload (``fixed_size``: exports, HTTP; else the Delta table)."""
    metadata = {
        "contactlab.schema_version": str(SCHEMA_VERSION),
        "contactlab.channels": json.dumps(list(CHANNELS)),
        "contactlab.units": json.dumps(list(UNITS)),
        "contactlab.window": spec.to_json(),
        "contactlab.layout": layout(spec),
    }
    return pa.schema(
        [
            pa.field("run_id", pa.string(), nullable=False),
            pa.field("segment", pa.int32(), nullable=False),
            pa.field("t_start_ns", pa.int64(), nullable=False),
            pa.field("t_end_ns", pa.int64(), nullable=False),
            features_field(spec, fixed_size=fixed_size),
        ],
        metadata=metadata,
    )


def describe_table(what: str, spec: WindowSpec = WindowSpec(), *, labelled: bool) -> str:
    """A table's Delta description: JSON saying what it holds, for people and programs alike.

    Written when the table is created (Delta keeps the first description); delta-rs refuses
    custom keys in a table's ``configuration`` on write, so this is the table-level record.
    """
    about: dict[str, object] = {
        "contactlab_schema_version": SCHEMA_VERSION,
        "table": what,
        "window": json.loads(spec.to_json()),
        "features": f"float32[{spec.samples * N_CHANNELS}], {layout(spec)}",
        "channels": list(CHANNELS),
        "units": list(UNITS),
        "times": "t_start_ns inclusive, t_end_ns exclusive, nanoseconds of the log's clock",
    }
    if labelled:
        about |= {
            "labels": list(LABELS),
            "splits": list(SPLIT_NAMES),
            "commits": "contactlab.manifest: the dataset version (Delta version + 1) it holds",
        }
    else:
        about["commits"] = "contactlab.window: the window spec of the run it appended"
    return json.dumps(about)
