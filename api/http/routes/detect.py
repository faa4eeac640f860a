"""``WS /api/v1/models/{name}/detect``: samples in, decisions and contact events out.

The token (``Authorization: Bearer …``, or ``?token=`` where a client cannot set headers) is
checked before any sample is read: a missing or bad one closes the socket with 4401, a role
below viewer with 4403, an unknown model with 4404 (the HTTP status plus 4000), each with the
one-line reason. Frames are those of ``api.services.detect_stream``; a malformed one closes
the socket with 1007 and its reason. Each connection keeps at most ``QUEUE_FRAMES`` frames
waiting: a client that sends faster than its windows are decided has the rest dropped, counted,
and is told (``{"type": "behind", ...}``). A text frame ``{"type": "finish"}`` asks for the
last decisions and a summary, then the server closes (1000).
"""

from __future__ import annotations

import asyncio
import json
import time
from typing import Any

import anyio
import numpy as np
from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from dataset.errors import BadInputError
from labeling import authenticate, has_role

from ...services.detect import Detector, Model, Step, load_model
from ...services.detect_stream import (
    MAX_FRAME_SAMPLES,
    QUEUE_FRAMES,
    RECORD,
    Batcher,
    decode_frame,
)
from ...services.detect_stream import decisions_message as decisions
from ...services.errors import RoleError, one_line, status_for
from ...services.workspace import Workspace

router = APIRouter(tags=["models"])
ROLE = "viewer"  # the lowest role: every valid token may detect
MALFORMED = 1007  # RFC 6455: data inconsistent with the message's type
BEHIND_EVERY_S = 0.1  # at most this often a client is told it is behind


@router.websocket("/models/{name}/detect")
async def detect_stream(
    websocket: WebSocket,
    name: str,
    version: str = "champion",
    policy: str | None = None,
    token: str | None = None,
) -> None:
    await websocket.accept()
    ws: Workspace = websocket.app.state.workspace
    header = websocket.headers.get("authorization", "")
    secret = header[7:] if header.lower().startswith("bearer ") else token
    try:
        model = await anyio.to_thread.run_sync(_admit, ws, secret, name, version, policy)
        batcher = _batcher(websocket, model)
    except Exception as err:  # closed with 4000 + the table's status: 4401, 4403, 4404, 4503
        status = status_for(err)
        if status is None:
            raise
        return await websocket.close(4000 + status, _reason(err))
    await websocket.send_text(json.dumps(_ready(model)))
    await Connection(websocket, model, batcher).serve()


def _admit(ws: Workspace, secret: str | None, name: str, version: str, policy: str | None) -> Model:
    from trainer.decision import Policy

    with ws.reader() as session:
        token = authenticate(session, secret)
    if not has_role(token, ROLE):
        raise RoleError(f"this needs the {ROLE} role; the token has {token.role}")
    return load_model(ws, f"{name}@{version}", Policy.parse(policy) if policy else None)


def _batcher(websocket: WebSocket, model: Model) -> Batcher:
    """One batcher per model version and policy, shared by the app's connections."""
    state = websocket.app.state
    if not hasattr(state, "detect_batchers"):
        state.detect_batchers = {}
    key = (model.name, model.version)
    if key not in state.detect_batchers:
        state.detect_batchers[key] = Batcher(model)
    batcher: Batcher = state.detect_batchers[key]
    return batcher


def _ready(model: Model) -> dict[str, Any]:
    return {
        "type": "ready",
        "model": model.name,
        "version": model.version,
        "classes": list(model.classes),
        "policy": str(model.policy),
        "record_bytes": RECORD.itemsize,
        "queue_frames": QUEUE_FRAMES,
    }


def _reason(err: BaseException) -> str:
    return one_line(err).encode()[:120].decode(errors="ignore")  # a close reason: ≤ 123 bytes


class Connection:
    def __init__(self, websocket: WebSocket, model: Model, batcher: Batcher) -> None:
        self.websocket = websocket
        self.model = model
        self.batcher = batcher
        self.detector = Detector(model)
        self.frames: asyncio.Queue[Any] = asyncio.Queue(QUEUE_FRAMES)
        self.received = self.dropped_frames = self.dropped_samples = self.samples = 0
        self.events: dict[str, int] = {c: 0 for c in model.classes[1:]}
        self._told = 0.0

    async def serve(self) -> None:
        receiver = asyncio.create_task(self._receive())
        try:
            await self._process()
        except BadInputError as err:
            await self.websocket.close(MALFORMED, _reason(err))
        except WebSocketDisconnect:
            pass
        finally:
            receiver.cancel()

    async def _receive(self) -> None:
        while True:
            message = await self.websocket.receive()
            if message["type"] == "websocket.disconnect":
                return await self._put(None)
            frame: bytes | str = (
                message["bytes"] if message.get("bytes") is not None else message["text"]
            )
            if isinstance(frame, str) and frame.lstrip().startswith("{"):
                return await self._put(None)  # {"type": "finish"}
            try:
                samples = decode_frame(frame)
            except BadInputError as err:
                return await self._put(err)
            self.received += 1
            if self.frames.full():
                self.dropped_frames += 1
                self.dropped_samples += len(samples[0])
                await self._tell_behind()
                continue
            self.frames.put_nowait((self.received, *samples))

    async def _put(self, item: Any) -> None:
        """The end (or its error) goes in even past a full queue: the oldest frame makes room."""
        while self.frames.full():
            _, t, _ = self.frames.get_nowait()
            self.dropped_frames += 1
            self.dropped_samples += len(t)
        self.frames.put_nowait(item)

    async def _tell_behind(self) -> None:
        now = time.monotonic()
        if now - self._told >= BEHIND_EVERY_S:
            self._told = now
            await self.websocket.send_text(json.dumps(self._counts("behind")))

    def _counts(self, kind: str) -> dict[str, Any]:
        return {
            "type": kind,
            "samples": self.samples,
            "windows": self.detector.windows,
            "dropped_frames": self.dropped_frames,
            "dropped_samples": self.dropped_samples,
            "events": self.events,
        }

    async def _process(self) -> None:
        end: Any = False
        while end is False:
            first = await self.frames.get()
            taken, end = self._waiting(first)
            if not taken:
                continue
            frame = taken[-1][0]
            t = np.concatenate([f[1] for f in taken])
            x = np.concatenate([f[2] for f in taken])
            self.samples += len(t)
            batch = self.detector.cut(t, x)
            if len(batch.t_start_ns):
                probs = await self.batcher.probabilities(batch.features)
                await self._send(self.detector.decide(batch, probs), frame)
        if isinstance(end, BaseException):
            raise end
        batch = self.detector.flush()
        if len(batch.t_start_ns):
            probs = await self.batcher.probabilities(batch.features)
            await self._send(self.detector.decide(batch, probs), self.received)
        await self._send(Step(*(np.empty(0),) * 4, opened=[], closed=self.detector.end()), 0)
        await self.websocket.send_text(json.dumps(self._counts("summary")))
        await self.websocket.close(1000)

    def _waiting(self, first: Any) -> tuple[list[Any], Any]:
        """``first`` and the frames queued behind it, cut as one (a client behind pays the
        resampler's per-call cost once); the end or error met on the way, else False."""
        taken: list[Any] = []
        item = first
        while True:
            if item is None or isinstance(item, BaseException):
                return taken, item
            taken.append(item)
            if self.frames.empty() or sum(len(f[1]) for f in taken) >= MAX_FRAME_SAMPLES:
                return taken, False
            item = self.frames.get_nowait()

    async def _send(self, step: Step, frame: int) -> None:
        if len(step.t_ns):
            message = decisions(step.t_ns, step.reported, step.probability, self.model.classes)
            message.update(frame=frame, samples=self.samples)
            await self.websocket.send_text(json.dumps(message))
        for state, events in (("open", step.opened), ("closed", step.closed)):
            for event in events:
                if state == "closed":
                    self.events[event.label] += 1
                await self.websocket.send_text(
                    json.dumps({"type": "event", "state": state, **event.as_dict()})
                )
