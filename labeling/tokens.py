"""API tokens: random secrets shown once, stored as sha256, each with a role."""

from __future__ import annotations

import hashlib
import secrets

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from .errors import AuthError, LabelingError
from .models import Token

ROLES = ("viewer", "labeler", "admin")  # each role may do what the ones before it may


def _hash(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def create_token(session: Session, role: str, name: str = "") -> str:
    if role not in ROLES:
        raise LabelingError(f"unknown role {role!r}; choose {', '.join(ROLES)}")
    token = "cl_" + secrets.token_urlsafe(32)
    session.add(Token(token_hash=_hash(token), name=name or role, role=role))
    session.flush()
    return token


def authenticate(session: Session, token: str | None) -> Token:
    if not token:
        raise AuthError("missing bearer token")
    row = session.get(Token, _hash(token))
    if row is None:
        raise AuthError("unknown token")
    return row


def has_role(token: Token, needed: str) -> bool:
    return ROLES.index(token.role) >= ROLES.index(needed)


def token_count(session: Session) -> int:
    return session.scalar(select(func.count()).select_from(Token)) or 0
