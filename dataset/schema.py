"""Window layout, channel names and the label vocabulary (paper, section II.C).

A window is 28 consecutive samples of 28 channels on a uniform 200 Hz grid, stored row-major
as (time, channel): ``features[k * 28 + c]`` is channel ``c`` at sample ``k``.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass

import pyarrow as pa

SAMPLE_RATE_HZ = 200
WINDOW_SAMPLES = 28
N_JOINTS = 7

# Channel order of INTERFACE.md: tau_J 1-7, tau_ext 1-7, e 1-7, e_dot 1-7,
# with e = q_d - q and e_dot = dq_d - dq.
CHANNEL_GROUPS = ("tau_J", "tau_ext", "e", "e_dot")
CHANNELS = tuple(f"{group}_{j}" for group in CHANNEL_GROUPS for j in range(1, N_JOINTS + 1))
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
# The paper's three training classes: incidental contact is a collision.
CLASSES_3 = ("non_contact", "intentional", "collision")
LABEL_TO_CLASS_3 = {
    "non_contact": "non_contact",
    "intentional_link5": "intentional",
    "intentional_link6": "intentional",
    "incidental_link5": "collision",
    "incidental_link6": "collision",
}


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


def window_schema(spec: WindowSpec = WindowSpec(), *, fixed_size: bool = True) -> pa.Schema:
    """Arrow schema of a windows payload.

    ``fixed_size`` gives ``FixedSizeList<float32, 784>`` (exports, HTTP); Delta Lake has no
    fixed-size list type, so the table itself stores a plain list of the same values.
    """
    n = spec.samples * N_CHANNELS
    features = pa.list_(pa.float32(), n) if fixed_size else pa.list_(pa.float32())
    metadata = {
        "contactlab.channels": json.dumps(list(CHANNELS)),
        "contactlab.window": spec.to_json(),
        "contactlab.layout": "row-major (time, channel)",
    }
    return pa.schema(
        [
            pa.field("run_id", pa.string(), nullable=False),
            pa.field("segment", pa.int32(), nullable=False),
            pa.field("t_start_ns", pa.int64(), nullable=False),
            pa.field("t_end_ns", pa.int64(), nullable=False),
            pa.field("features", features, nullable=False),
        ],
        metadata=metadata,
    )
