"""Request bodies bounded while they stream in, before any route or form parser holds them."""

from __future__ import annotations

from starlette.datastructures import Headers
from starlette.responses import JSONResponse
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from ..services.errors import UploadTooLargeError, status_for
from ..services.settings import Settings
from .schemas import PREDICT_BODY_LIMIT_BYTES

UPLOAD = ("POST", "/api/v1/runs")
RESUMABLE = ("PATCH", "/api/v1/uploads/")  # a tus PATCH: a piece of an upload
PREDICT = ("POST", "/api/v1/models/", "/predict")  # up to 4,096 windows
MULTIPART_SLACK = 1 << 20  # the form's boundaries, headers and text fields around the file


class BodyLimit:
    """Pure ASGI: 413 once a body passes its limit (the upload limit for uploads, the largest
    body of 4,096 windows for a predict, else ``body_limit_bytes``), counted as it arrives; a
    declared length over it is refused unread."""

    def __init__(self, app: ASGIApp, settings: Settings) -> None:
        self.app = app
        self.settings = settings

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        method, path = scope["method"], scope["path"]
        upload = (method, path.rstrip("/")) == UPLOAD or (
            method == RESUMABLE[0] and path.startswith(RESUMABLE[1])
        )
        predict = method == PREDICT[0] and path.startswith(PREDICT[1]) and path.endswith(PREDICT[2])
        if upload:
            limit = self.settings.upload_limit_bytes + MULTIPART_SLACK
        elif predict:
            limit = PREDICT_BODY_LIMIT_BYTES
        else:
            limit = self.settings.body_limit_bytes
        reason = f"request body exceeds the {limit} byte limit"
        declared = Headers(scope=scope).get("content-length", "")
        if declared.isdigit() and int(declared) > limit:
            # Answered here, outside the app and its error handlers: the table's status still.
            status = status_for(UploadTooLargeError(reason))
            await JSONResponse({"detail": reason}, status_code=status or 413)(scope, receive, send)
            return
        received = 0

        async def limited() -> Message:
            nonlocal received
            message = await receive()
            received += len(message.get("body", b""))
            if received > limit:  # met inside a route: its handler (api.http.errors) answers
                raise UploadTooLargeError(reason)
            return message

        await self.app(scope, limited, send)
