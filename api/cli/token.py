"""``contactlab token``: API tokens."""

from __future__ import annotations

from typing import Any

import click

from labeling import ROLES, Token, issue_token, list_tokens, revoke_token

from ..services.workspace import Workspace
from .main import Output, choice, main, with_workspace


@main.group()
def token() -> None:
    """API tokens."""


@token.command("create")
@click.option("--role", type=choice(ROLES), required=True)
@click.option("--name", default="", help="Who or what the token is for.")
@click.option("--expires", default=None, help="Lifetime: 30d, 12h, 45m or 2w (default: never).")
@with_workspace
def token_create(ws: Workspace, output: Output, role: str, name: str, expires: str | None) -> None:
    """Create an API token (shown once; only its hash is stored)."""
    with ws.session() as session:
        secret, row = issue_token(session, role, name, expires)
        info = _token_info(row)
    output.emit({"token": secret} | info, secret)


@token.command("list")
@with_workspace
def token_list(ws: Workspace, output: Output) -> None:
    """List tokens (never their secrets), revoked and expired ones included."""
    with ws.reader() as session:
        rows = [_token_info(row) for row in list_tokens(session)]
    for info in rows:
        until = info["revoked_at"] and f"revoked {info['revoked_at']}"
        until = until or (info["expires_at"] and f"expires {info['expires_at']}") or "no expiry"
        output.emit(info, f"{info['id']}  {info['role']:7s} {info['name']:24s} {until}")


@token.command("revoke")
@click.argument("token_id")
@with_workspace
def token_revoke(ws: Workspace, output: Output, token_id: str) -> None:
    """Revoke a token by id: its next request is refused."""
    with ws.session() as session:
        info = _token_info(revoke_token(session, token_id))
    output.emit(info, f"revoked {info['id']} ({info['name']}, {info['role']})")


def _token_info(row: Token) -> dict[str, Any]:
    """What may be shown of a token: everything but its secret."""
    moments = {key: getattr(row, key) for key in ("created_at", "expires_at", "revoked_at")}
    return {"id": row.id, "name": row.name, "role": row.role} | {
        key: value and value.isoformat() for key, value in moments.items()
    }
