"""Serving the detector to many streams: frames, one batched forward pass, bounded queues.

A client sends samples as frames. A text frame is a JSON array of samples, each either
``[stamp_ns, c1, …, c28]`` (the 28 channels) or ``{"stamp_ns", "msgtype", "fields"}`` (a Panda
state message's fields). A binary frame is records of ``<int64 stamp_ns, 28 × float32>``
(120 bytes each, little-endian). A frame that breaks this, holds a non-finite value or moves
the clock back past the reorder horizon is malformed (``FrameError``): its connection is closed
with the reason. ``Batcher`` runs the windows of every stream of one model version through it
in one forward pass, on a thread of its own, so the event loop never waits for torch and
fifty streams cost one call per tick, not fifty.
"""

from __future__ import annotations

import asyncio
import json
import queue
import threading
from typing import Any

import numpy as np

from dataset.errors import BadInputError
from dataset.schema import N_CHANNELS
from ingest.stream import message_channels

from .detect import Model

RECORD = np.dtype([("stamp_ns", "<i8"), ("x", "<f4", (N_CHANNELS,))])  # 120 bytes
MAX_FRAME_SAMPLES = 1024  # a frame holds at most ~1 s of a 1 kHz source
QUEUE_FRAMES = 32  # frames a connection may have waiting; more are dropped, and counted


class FrameError(BadInputError):
    """A frame that is not samples as the detector takes them; the message says why."""


def encode_binary(t: np.ndarray, x: np.ndarray) -> bytes:
    records = np.empty(len(t), RECORD)
    records["stamp_ns"], records["x"] = t, x
    return records.tobytes()


def decode_frame(frame: bytes | str) -> tuple[np.ndarray, np.ndarray]:
    """(stamps, (n, 28) channels) of one frame; FrameError for anything malformed."""
    if isinstance(frame, bytes):
        if len(frame) % RECORD.itemsize:
            raise FrameError(
                f"binary frame of {len(frame)} bytes: not records of {RECORD.itemsize} bytes "
                "(int64 stamp_ns, 28 float32)"
            )
        records = np.frombuffer(frame, RECORD)
        t, x = records["stamp_ns"].astype(np.int64), records["x"].astype(np.float64)
    else:
        t, x = _decode_json(frame)
    if len(t) > MAX_FRAME_SAMPLES:
        raise FrameError(f"frame of {len(t)} samples; at most {MAX_FRAME_SAMPLES}")
    bad = ~np.isfinite(x)
    if bad.any():
        row = int(np.argwhere(bad)[0][0])
        raise FrameError(f"non-finite value in the sample stamped {int(t[row])}")
    return t, x


def _decode_json(text: str) -> tuple[np.ndarray, np.ndarray]:
    try:
        samples = json.loads(text)
    except json.JSONDecodeError as err:
        raise FrameError(f"text frame is not JSON: {err}") from err
    if not isinstance(samples, list):
        raise FrameError("text frame is not a JSON array of samples")
    t = np.empty(len(samples), np.int64)
    x = np.empty((len(samples), N_CHANNELS))
    for i, sample in enumerate(samples):
        try:
            if isinstance(sample, dict):
                t[i] = int(sample["stamp_ns"])
                x[i] = message_channels(str(sample["msgtype"]), sample["fields"])
            elif isinstance(sample, list) and len(sample) == N_CHANNELS + 1:
                t[i] = int(sample[0])
                x[i] = np.asarray(sample[1:], np.float64)
            else:
                raise FrameError(
                    f"sample {i} is not [stamp_ns, 28 channels] nor a message's fields"
                )
        except (KeyError, TypeError, ValueError, OverflowError, BadInputError) as err:
            if isinstance(err, FrameError):
                raise
            raise FrameError(f"sample {i}: {err}") from err
    return t, x


class Batcher:
    """One model version's forward passes for every stream, batched, on one thread."""

    def __init__(self, model: Model) -> None:
        self.model = model
        self.calls = 0
        self.windows = 0
        self.threads = 0  # the intra-op threads of its forward passes
        self._queue: queue.SimpleQueue[tuple[np.ndarray, asyncio.Future[np.ndarray]]] = (
            queue.SimpleQueue()
        )
        ready, failed = threading.Event(), list[BaseException]()
        threading.Thread(
            target=self._run, args=(ready, failed), name="contactlab-detect", daemon=True
        ).start()
        ready.wait()  # warm before the first stream is told it is ready, as ever
        if failed:
            raise failed[0]

    def _run(self, ready: threading.Event, failed: list[BaseException]) -> None:
        try:
            self.threads = _one_intra_op_thread()
            self.model.warm()  # on this thread: at the thread count it will serve with
        except BaseException as err:
            failed.append(err)
            return
        finally:
            ready.set()
        self._serve()

    async def probabilities(self, features: np.ndarray) -> np.ndarray:
        future: asyncio.Future[np.ndarray] = asyncio.get_running_loop().create_future()
        self._queue.put((features, future))
        return await future

    def _serve(self) -> None:
        while True:
            pending = [self._queue.get()]
            while not self._queue.empty():
                pending.append(self._queue.get_nowait())
            sizes = [len(f) for f, _ in pending]
            try:
                probs = self.model.probabilities(np.concatenate([f for f, _ in pending]))
            except Exception as err:  # never leave a stream waiting
                for _, future in pending:
                    future.get_loop().call_soon_threadsafe(_fail, future, err)
                continue
            self.calls += 1
            self.windows += sum(sizes)
            at = 0
            for (_, future), n in zip(pending, sizes, strict=True):
                future.get_loop().call_soon_threadsafe(_set, future, probs[at : at + n])
                at += n


# Batches of a few dozen windows want one intra-op thread, not a pool spinning against the
# event loop for the same cores (on a loaded machine it is the pool that loses). But
# torch.set_num_threads is no setting of one thread: under the OpenMP backend it sets the
# calling thread's OpenMP team and also torch's default, which every thread that touches torch
# later starts with (request threads, a training in this process). So the batcher's own
# thread takes one thread and a throwaway thread puts the default back; other live threads
# keep theirs (OpenMP's count is per thread). Under another backend (native, TBB) the pool is
# the process's: the count is left alone there. (A thread whose first torch call falls in the
# microseconds between the two would start with one thread: a cost in speed, never in results.)
_DEFAULT_LOCK = threading.Lock()  # batchers starting together: each restores the true default


def _one_intra_op_thread() -> int:
    """Run a fresh thread's torch operations on one intra-op thread where that count is the
    thread's own; returns its count. (Fresh: its first torch call reads the default.)"""
    import torch

    if "ATen parallel backend: OpenMP" not in torch.__config__.parallel_info():
        return torch.get_num_threads()
    with _DEFAULT_LOCK:
        default = torch.get_num_threads()  # a thread's first look: the count new threads get
        torch.set_num_threads(1)
        restore = threading.Thread(target=torch.set_num_threads, args=(default,))
        restore.start()
        restore.join()
    return torch.get_num_threads()


def _set(future: asyncio.Future[np.ndarray], value: np.ndarray) -> None:
    if not future.done():
        future.set_result(value)


def _fail(future: asyncio.Future[np.ndarray], err: Exception) -> None:
    if not future.done():
        future.set_exception(err)


def decisions_message(
    t_ns: np.ndarray, reported: np.ndarray, p: np.ndarray, classes: Any
) -> dict[str, Any]:
    """Each window's newest-sample time, reported class and that class's probability."""
    return {
        "type": "decisions",
        "t_ns": t_ns.tolist(),
        "label": [classes[int(c)] for c in reported],
        "probability": np.round(p, 6).tolist(),
    }
