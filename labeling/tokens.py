"""API tokens: random secrets shown once, stored as sha256, each with a role.

A token may expire, and may be revoked; either stops it at its next request, since every
request looks its token up afresh.
"""

from __future__ import annotations

import hashlib
import re
import secrets
from datetime import timedelta

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from .errors import AuthError, LabelingError, UnknownTokenError
from .models import Token, utcnow

ROLES = ("viewer", "labeler", "admin")  # each role may do what the ones before it may
UNITS = {"m": "minutes", "h": "hours", "d": "days", "w": "weeks"}
LIFETIME = re.compile(r"([1-9][0-9]{0,5})([mhdw])")  # 30d, 12h, 45m, 2w
MAX_LIFETIME = timedelta(days=3660)


def _hash(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def parse_lifetime(text: str) -> timedelta:
    """``30d`` → 30 days; a number and one of m, h, d, w, up to ten years."""
    match = LIFETIME.fullmatch(text.strip())
    if match is None:
        raise LabelingError(f"expiry {text!r} is not a lifetime like 30d, 12h, 45m or 2w")
    lifetime = timedelta(**{UNITS[match[2]]: int(match[1])})
    if lifetime > MAX_LIFETIME:
        raise LabelingError(f"expiry {text!r} is over the ten-year limit")
    return lifetime


def create_token(session: Session, role: str, name: str = "", expires: str | None = None) -> str:
    """A new secret (see ``issue_token``)."""
    return issue_token(session, role, name, expires)[0]


def issue_token(
    session: Session, role: str, name: str = "", expires: str | None = None
) -> tuple[str, Token]:
    """A new secret and its row; ``expires`` is a lifetime like ``30d`` (None: never)."""
    if role not in ROLES:
        raise LabelingError(f"unknown role {role!r}; choose {', '.join(ROLES)}")
    expires_at = utcnow() + parse_lifetime(expires) if expires else None
    secret = "cl_" + secrets.token_urlsafe(32)
    row = Token(
        token_hash=_hash(secret),
        id=secrets.token_hex(8),
        name=name or role,
        role=role,
        expires_at=expires_at,
    )
    session.add(row)
    session.flush()
    return secret, row


def authenticate(session: Session, token: str | None) -> Token:
    if not token:
        raise AuthError("missing bearer token")
    row = session.get(Token, _hash(token))
    if row is None:
        raise AuthError("unknown token")
    if row.revoked_at is not None:
        raise AuthError(f"token {row.id} was revoked")
    if row.expires_at is not None and row.expires_at <= utcnow():
        raise AuthError(f"token {row.id} expired")
    return row


def list_tokens(session: Session) -> list[Token]:
    return list(session.scalars(select(Token).order_by(Token.created_at, Token.id)))


def revoke_token(session: Session, token_id: str) -> Token:
    """Marks the token revoked (idempotent: revoking twice keeps the first time)."""
    row = session.scalar(select(Token).where(Token.id == token_id).with_for_update())
    if row is None:
        raise UnknownTokenError(f"no token with id {token_id!r}")
    if row.revoked_at is None:
        row.revoked_at = utcnow()
        session.flush()
    return row


def has_role(token: Token, needed: str) -> bool:
    return ROLES.index(token.role) >= ROLES.index(needed)


def token_count(session: Session) -> int:
    return session.scalar(select(func.count()).select_from(Token)) or 0
