"""The two fallbacks of decoding: per-message rosbags for odd batches, bundled definitions."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
from mcap.writer import CompressionType, Writer

from ingest.decode import BulkDecoder, reference_decode
from ingest.readers.base import RawBatch
from ingest.shapes import bundled_typestore, shape_for
from ingest.simulate.messages import FRANKA_ROBOT_STATE, serialized_messages


def _messages(run, count: int) -> list[tuple[int, bytes]]:
    out = []
    for item in serialized_messages(FRANKA_ROBOT_STATE, run, "cdr"):
        out.append(item)
        if len(out) == count:
            break
    return out


def _with_frame_id(raw: bytes, frame_id: str) -> bytes:
    """The same message with another frame_id: a longer string shifts every later field."""
    store = bundled_typestore(2)
    msg = store.deserialize_cdr(raw, FRANKA_ROBOT_STATE.msgtype)
    msg.header.frame_id = frame_id
    return bytes(store.serialize_cdr(msg, FRANKA_ROBOT_STATE.msgtype))


def test_a_batch_of_another_layout_falls_back_to_rosbags_and_decodes_the_same(short_run) -> None:
    msgtype = FRANKA_ROBOT_STATE.msgtype
    store, shape = bundled_typestore(2), shape_for(msgtype)
    assert shape is not None
    messages = _messages(short_run, 40)
    decoder = BulkDecoder(store, shape, msgtype, "cdr")

    uniform = RawBatch(
        np.array([t for t, _ in messages[:20]], np.int64), [raw for _, raw in messages[:20]]
    )
    bulk = decoder.decode(uniform)
    assert decoder.layout is not None and decoder.fallback_messages == 0

    # Every other message carries a longer frame_id: the batch no longer has one stride.
    odd = [
        _with_frame_id(raw, "panda_link0_with_a_longer_name") if i % 2 else raw
        for i, (_, raw) in enumerate(messages[20:])
    ]
    mixed = RawBatch(np.array([t for t, _ in messages[20:]], np.int64), odd)
    slow = decoder.decode(mixed)
    assert decoder.fallback_messages == 20

    for batch, decoded in ((uniform, bulk), (mixed, slow)):
        for i, raw in enumerate(batch.payloads()):
            stamp, vectors = reference_decode(store, shape, msgtype, raw, "cdr")
            assert decoded.stamp_ns[i] == stamp
            np.testing.assert_array_equal(decoded.vectors[i], vectors)
    assert not np.array_equal(bulk.vectors, slow.vectors)  # two different stretches of the run


def _write_mcap(run, path: Path, *, embed_definition: bool) -> None:
    store = bundled_typestore(2)
    msgdef, _ = store.generate_msgdef(FRANKA_ROBOT_STATE.msgtype, ros_version=2)
    with path.open("xb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD)
        writer.start(profile="ros2", library="contactlab tests")
        schema = writer.register_schema(
            FRANKA_ROBOT_STATE.msgtype,
            "ros2msg",
            msgdef.encode() if embed_definition else b"",
        )
        channel = writer.register_channel(FRANKA_ROBOT_STATE.topic, "cdr", schema)
        for seq, (log_ns, raw) in enumerate(serialized_messages(FRANKA_ROBOT_STATE, run, "cdr")):
            writer.add_message(channel, log_ns, raw, log_ns, sequence=seq)
        writer.finish()


def test_a_log_without_embedded_definitions_decodes_with_the_bundled_ones(
    short_run, tmp_path: Path, cli
) -> None:
    with_def, without_def = tmp_path / "with.mcap", tmp_path / "without.mcap"
    _write_mcap(short_run, with_def, embed_definition=True)
    _write_mcap(short_run, without_def, embed_definition=False)

    tables = []
    for path in (with_def, without_def):
        (run,) = cli.json("ingest", str(path))
        assert run["quality"]["bulk_decoded_fraction"] == 1.0
        out = tmp_path / f"{path.stem}.parquet"
        cli.json("windows", run["run_id"], "--out", str(out))
        tables.append(pq.read_table(out))
    embedded, bundled = tables
    assert bundled.num_rows == embedded.num_rows > 0
    assert bundled.column("t_start_ns").equals(embedded.column("t_start_ns"))
    assert bundled.column("features").equals(embedded.column("features"))
