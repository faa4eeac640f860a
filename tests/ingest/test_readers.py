"""The chunk-parsing ROS1 reader gives exactly the messages rosbags' reader gives."""

from __future__ import annotations

from pathlib import Path

import pytest
from rosbags.rosbag1 import Reader as RosbagsReader
from rosbags.rosbag1 import Writer
from rosbags.typesys import Stores, get_typestore

from ingest.errors import ReaderNotOpenError
from ingest.readers import Rosbag1Reader, open_log
from ingest.shapes import bundled_typestore
from ingest.simulate.messages import FRANKA_STATE, serialized_messages
from tests.conftest import write_variant


def reference(path: Path, topic: str) -> list[tuple[int, bytes]]:
    with RosbagsReader(path) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        return [(t, bytes(raw)) for _, t, raw in reader.messages(connections=conns)]


def write_bag(path: Path, run, *, chatter: bool, compression=None) -> None:
    ros1 = get_typestore(Stores.ROS1_NOETIC)
    hello = ros1.types["std_msgs/msg/String"]
    writer = Writer(path)
    if compression is not None:
        writer.set_compression(compression)  # before the context manager opens the bag
    with writer:
        state = writer.add_connection(
            FRANKA_STATE.topic, FRANKA_STATE.msgtype, typestore=bundled_typestore(1)
        )
        other = (
            writer.add_connection("/chatter", "std_msgs/msg/String", typestore=ros1)
            if chatter
            else None
        )
        for i, (log_ns, raw) in enumerate(serialized_messages(FRANKA_STATE, run, "ros1")):
            writer.write(state, log_ns, raw)
            if other is not None and i % 7 == 0:  # interleaved: chunks are no longer one stride
                writer.write(
                    other,
                    log_ns,
                    bytes(ros1.serialize_ros1(hello(data="x" * (i % 5)), "std_msgs/msg/String")),
                )


@pytest.mark.parametrize("chatter", [False, True], ids=["one-topic", "interleaved"])
def test_chunk_reader_matches_rosbags(chatter, tmp_path: Path, short_run):
    path = tmp_path / "log.bag"
    write_bag(path, short_run, chatter=chatter)
    with open_log(path) as reader:
        assert isinstance(reader, Rosbag1Reader)
        (topic,) = [t for t in reader.topics() if t.name == FRANKA_STATE.topic]
        assert topic.count == len(short_run.stamp_ns)
        batches = list(reader.batches(topic))
        ours = [m for b in batches for m in zip(b.log_ns.tolist(), b.payloads(), strict=True)]
    assert ours == reference(path, FRANKA_STATE.topic)
    fixed_stride = [b.matrix is not None for b in batches]
    assert all(fixed_stride) if not chatter else not any(fixed_stride[1:])


@pytest.mark.parametrize(
    "compression", [Writer.CompressionFormat.LZ4, Writer.CompressionFormat.BZ2]
)
def test_compressed_chunks_are_read(compression, tmp_path: Path, short_run):
    path = tmp_path / "log.bag"
    write_bag(path, short_run, chatter=False, compression=compression)
    with open_log(path) as reader:
        (topic,) = reader.topics()
        assert list(reader.messages(topic)) == reference(path, FRANKA_STATE.topic)


@pytest.mark.parametrize("interleaved", [False, True])
def test_mcap_chunk_reader_matches_the_mcap_library(interleaved, tmp_path: Path, short_run):
    from mcap.reader import make_reader
    from mcap.writer import Writer as McapWriter

    from ingest.simulate.messages import FRANKA_ROBOT_STATE

    path = tmp_path / "log.mcap"
    msgdef, _ = bundled_typestore(2).generate_msgdef(FRANKA_ROBOT_STATE.msgtype, ros_version=2)
    with path.open("wb") as f:
        writer = McapWriter(f, chunk_size=64 * 1024)
        writer.start(profile="ros2")
        schema = writer.register_schema(FRANKA_ROBOT_STATE.msgtype, "ros2msg", msgdef.encode())
        state = writer.register_channel(FRANKA_ROBOT_STATE.topic, "cdr", schema)
        other = writer.register_channel("/other", "cdr", schema)
        for i, (log_ns, raw) in enumerate(
            serialized_messages(FRANKA_ROBOT_STATE, short_run, "cdr")
        ):
            writer.add_message(state, log_ns, raw, log_ns)
            if interleaved and i % 5 == 0:
                writer.add_message(other, log_ns, raw[: len(raw) // 2], log_ns)
        writer.finish()
    with path.open("rb") as f:
        expected = [
            (m.log_time, m.data)
            for _, c, m in make_reader(f).iter_messages(log_time_order=False)
            if c.topic == FRANKA_ROBOT_STATE.topic
        ]
    with open_log(path) as reader:
        (topic,) = [t for t in reader.topics() if t.name == FRANKA_ROBOT_STATE.topic]
        batches = list(reader.batches(topic))
        ours = [m for b in batches for m in zip(b.log_ns.tolist(), b.payloads(), strict=True)]
    assert ours == expected
    assert all(b.matrix is not None for b in batches) != interleaved


@pytest.mark.parametrize("variant", ["rosbag1", "rosbag2-sqlite3", "mcap-cdr-zstd"])
def test_a_closed_reader_says_so(variant, tmp_path: Path, short_run) -> None:
    path = write_variant(short_run, tmp_path, variant)
    reader = open_log(path)
    with reader:
        (topic,) = [t for t in reader.topics() if "state" in t.name]
    with pytest.raises(ReaderNotOpenError, match=r"reader is not open; call open\(\)"):
        next(iter(reader.batches(topic)))
