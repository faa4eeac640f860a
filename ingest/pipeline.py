"""One log in, window batches out: reader → bulk decoder → timeline → windower.

``plan_log`` opens a log, finds its Panda topics and fingerprints it; each ``RunIngest`` then
streams one topic's windows as Arrow record batches, so a caller can hand them straight to the
windows table (one commit) without ever holding the log in memory.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa

from dataset.schema import N_CHANNELS, WindowSpec, window_schema

from .decode import BulkDecoder, DecodedBatch, RowDecoder
from .digest import log_digest, log_size, run_id_for
from .errors import InvalidLogError, NoPandaTopicError
from .readers import LogReader, Topic, open_log
from .readers.base import ROWS_ENCODING
from .resample import Quality, Timeline, Windower
from .shapes import (
    PandaShape,
    bundled_typestore,
    normalize_msgtype,
    shape_for,
    typestore_from_definition,
)

BATCH_MESSAGES = 16_384
# A gap longer than this many grid periods (or source periods, whichever is longer) ends a segment.
GAP_PERIODS = 3
# ... and so does any gap longer than this, whatever the source rate: interpolating across
# more than a contact's duration invents a signal (a log sampled hourly has no "gaps" otherwise).
MAX_GAP_NS = 50_000_000
# Windows a log may yield per KiB of its bytes. A real Panda log at 1 kHz gives about one per
# 30 KiB; a sparse or tiny log that would expand beyond this is refused, not stored.
MAX_WINDOWS_PER_KIB = 16

Progress = Callable[[int], None]  # called with the number of messages just processed


@dataclass
class RunInfo:
    run_id: str
    source: str
    format: str
    topic: str
    msgtype: str
    digest: str
    messages_expected: int
    samples: int = 0
    windows: int = 0
    t_start_ns: int | None = None
    t_end_ns: int | None = None
    quality: Quality = field(default_factory=Quality)
    bulk_fraction: float = 0.0
    # Intervals the log carries itself (a CSV recording's label column), as a truth file has them.
    labels: list[dict[str, object]] = field(default_factory=list)

    def as_dict(self) -> dict[str, object]:
        return {
            "run_id": self.run_id,
            "source": self.source,
            "format": self.format,
            "topic": self.topic,
            "msgtype": self.msgtype,
            "digest": self.digest,
            "samples": self.samples,
            "windows": self.windows,
            "t_start_ns": self.t_start_ns,
            "t_end_ns": self.t_end_ns,
            "quality": self.quality.as_dict(),
        }


def panda_topics(reader: LogReader, topic: str | None) -> list[Topic]:
    topics = reader.topics()
    if topic is not None:
        chosen = [t for t in topics if t.name == topic]
        if not chosen:
            raise NoPandaTopicError(f"{reader.path.name}: no topic {topic}")
        if shape_for(chosen[0].msgtype) is None:
            raise NoPandaTopicError(
                f"{reader.path.name}: topic {topic} has type {chosen[0].msgtype}, "
                "not a Panda state message"
            )
        return chosen
    chosen = [t for t in topics if shape_for(t.msgtype) is not None]
    if not chosen:
        seen = ", ".join(sorted({normalize_msgtype(t.msgtype) for t in topics})) or "none"
        raise NoPandaTopicError(
            f"{reader.path.name}: no Panda state topic (FrankaState, FrankaRobotState or "
            f"RobotState); types in the log: {seen}"
        )
    return chosen


class RunIngest:
    """Streams the windows of one Panda topic of an open log."""

    def __init__(self, reader: LogReader, topic: Topic, info: RunInfo, spec: WindowSpec):
        self.reader = reader
        self.topic = topic
        self.info = info
        self.spec = spec
        # Never None: panda_topics hands on only the topics whose shape shape_for knows.
        self.shape: PandaShape = shape_for(topic.msgtype)  # type: ignore[assignment]
        self.source_bytes = log_size(reader.path)

    def decoder(self) -> BulkDecoder | RowDecoder:
        if self.topic.encoding == ROWS_ENCODING:
            return RowDecoder()
        msgtype = normalize_msgtype(self.topic.msgtype)
        if self.topic.msgdef.strip():
            typestore = typestore_from_definition(msgtype, self.topic.msgdef)
        else:  # e.g. rosbag2 bags recorded before Iron embed no definitions
            typestore = bundled_typestore(self.shape.ros_version)
        return BulkDecoder(typestore, self.shape, msgtype, self.topic.encoding)

    def sample_batches(
        self, decoder: BulkDecoder | RowDecoder, progress: Progress | None
    ) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        """(times, channels) in log order, decoded per reader batch (a bag chunk, say) and
        gathered to about BATCH_MESSAGES so the timeline's numpy work amortises."""
        times: list[np.ndarray] = []
        channels: list[np.ndarray] = []
        size = 0
        for raw in self.reader.batches(self.topic):
            t, x = _samples(decoder.decode(raw), raw.log_ns)
            times.append(t)
            channels.append(x)
            size += len(t)
            if progress:
                progress(len(t))
            if size >= BATCH_MESSAGES:
                yield np.concatenate(times), np.concatenate(channels)
                times, channels, size = [], [], 0
        if times:
            yield np.concatenate(times), np.concatenate(channels)

    def batches(self, progress: Progress | None = None) -> Iterator[pa.RecordBatch]:
        """Window record batches without the run id column (the id needs the log's digest,
        which may still be computing); the run's counts and quality are final once exhausted."""
        if self.topic.count == 0:
            raise InvalidLogError(f"{self.reader.path.name}: topic {self.topic.name} is empty")
        decoder = self.decoder()
        timeline = Timeline(self.spec.duration_ns)
        windower: Windower | None = None
        pending: list[tuple[np.ndarray, np.ndarray]] = []
        schema = window_schema(self.spec)
        info = self.info
        for samples in self.sample_batches(decoder, progress):
            t, x = timeline.push(*samples)
            if windower is None:
                # Wait for enough samples to know the source period, which sets the gap limit.
                pending.append((t, x))
                if timeline.nominal_period_ns is None:
                    continue
                windower = Windower(self.spec, self._gap_ns(timeline.nominal_period_ns))
                for pt, px in pending:
                    yield from self._record(windower, pt, px, schema)
                pending = []
            else:
                yield from self._record(windower, t, x, schema)
        t, x = timeline.finish()
        if windower is None:
            nominal = timeline.nominal_period_ns or self.spec.period_ns
            windower = Windower(self.spec, self._gap_ns(nominal))
            for pt, px in pending:
                yield from self._record(windower, pt, px, schema)
        yield from self._record(windower, t, x, schema)
        info.quality = timeline.quality
        info.quality.segments = windower.segments
        info.samples = windower.grid_samples
        total = max(info.quality.messages, 1)
        info.bulk_fraction = 1.0 - decoder.fallback_messages / total
        if info.windows == 0:
            raise InvalidLogError(
                f"{self.reader.path.name}: topic {self.topic.name} is too short: "
                f"{info.samples} samples at {self.spec.rate_hz} Hz in {windower.segments} "
                f"segment(s) (a gap over {MAX_GAP_NS // 1_000_000} ms ends one), none holds a "
                f"{self.spec.samples}-sample window"
            )

    def _gap_ns(self, nominal_ns: float) -> int:
        return min(int(GAP_PERIODS * max(self.spec.period_ns, nominal_ns)), MAX_GAP_NS)

    def _record(
        self, windower: Windower, t: np.ndarray, x: np.ndarray, schema: pa.Schema
    ) -> Iterator[pa.RecordBatch]:
        if len(t) == 0:
            return
        info = self.info
        if info.t_start_ns is None:
            info.t_start_ns = int(t[0])
        info.t_end_ns = int(t[-1])
        windows = windower.push(t, x)
        if len(windows.t_start_ns) == 0:
            return
        info.windows += len(windows.t_start_ns)
        limit = int(self.source_bytes * MAX_WINDOWS_PER_KIB / 1024)
        if info.windows > limit:
            raise InvalidLogError(
                f"{self.reader.path.name}: topic {self.topic.name} expands to more than {limit} "
                f"windows from {self.source_bytes} bytes (at most {MAX_WINDOWS_PER_KIB} per KiB): "
                "too sparse to interpolate"
            )
        features = pa.FixedSizeListArray.from_arrays(
            pa.array(windows.features.reshape(-1), pa.float32()),
            schema.field("features").type.list_size,
        )
        yield pa.RecordBatch.from_arrays(
            [
                pa.array(windows.segment, pa.int32()),
                pa.array(windows.t_start_ns, pa.int64()),
                pa.array(windows.t_start_ns + self.spec.duration_ns, pa.int64()),
                features,
            ],
            schema=schema.remove(schema.get_field_index("run_id")),
        )


def _samples(decoded: DecodedBatch, log_times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sample times (header stamp when set, else log time) and the 28 channels."""
    t = np.where(decoded.stamp_ns > 0, decoded.stamp_ns, log_times)
    v = decoded.vectors  # tau_J, tau_ext, q, q_d, dq, dq_d
    x = np.empty((len(t), N_CHANNELS))
    x[:, 0:7] = v[:, 0]
    x[:, 7:14] = v[:, 1]
    x[:, 14:21] = v[:, 3] - v[:, 2]  # e = q_d - q
    x[:, 21:28] = v[:, 5] - v[:, 4]  # e_dot = dq_d - dq
    return t, x


@dataclass
class LogPlan:
    """An open log, its Panda topics, and its sha256, which a thread computes meanwhile.

    Hashing a multi-GB log takes as long as decoding it; hashlib releases the GIL, so the
    two overlap. ``resolve`` waits for the digest and gives every run its id.
    """

    reader: LogReader
    runs: list[RunIngest]
    digest: Future[str]

    def resolve(self) -> None:
        digest = self.digest.result()
        for job in self.runs:
            job.info.digest = digest
            job.info.run_id = run_id_for(digest, job.topic.name)

    def close(self) -> None:
        self.digest.cancel()
        self.reader.close()


def plan_log(
    path: str | Path,
    *,
    topic: str | None = None,
    spec: WindowSpec = WindowSpec(),
    contact_label: str | None = None,
) -> LogPlan:
    """Open ``path``, choose its Panda topics and start fingerprinting it; close it after.

    ``contact_label`` says what a log's own "contact" labels stand for (a CSV recording's
    1s); a log that has some and is not told is refused here, before anything is stored."""
    path = Path(path)
    reader = open_log(path)
    reader.open()
    try:
        topics = panda_topics(reader, topic)
        labels = [reader.labels(t, contact_label) for t in topics]
    except BaseException:
        reader.close()
        raise
    digest = _HASHER.submit(log_digest, path)
    runs = []
    for t, carried in zip(topics, labels, strict=True):
        info = RunInfo(
            run_id="",  # set by LogPlan.resolve once the digest is known
            source=str(path.resolve()),
            format=reader.format,
            topic=t.name,
            msgtype=normalize_msgtype(t.msgtype),
            digest="",
            messages_expected=t.count,
            labels=carried,
        )
        runs.append(RunIngest(reader, t, info, spec))
    return LogPlan(reader, runs, digest)


_HASHER = ThreadPoolExecutor(max_workers=1, thread_name_prefix="contactlab-digest")
