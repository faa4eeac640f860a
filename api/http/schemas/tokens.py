"""API tokens: creating one, and a token as listed (never its secret but once)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

from .common import Body, Role, Timestamp


class TokenCreate(Body):
    role: Role
    # No control character (NUL: ``Body`` refuses it, with its own reason).
    name: str = Field("", max_length=128, pattern=r"^[^\x01-\x1f\x7f]*$")
    expires: str | None = Field(
        None, max_length=16, description="lifetime, like 30d, 12h, 45m or 2w; none: never"
    )


class TokenPublic(BaseModel):
    """A token as listed: never its secret."""

    model_config = ConfigDict(from_attributes=True)

    id: str
    name: str
    role: str
    created_at: Timestamp
    expires_at: Timestamp | None
    revoked_at: Timestamp | None


class TokenCreated(TokenPublic):
    token: str  # the secret, shown this once
