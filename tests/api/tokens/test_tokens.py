"""Tokens over HTTP and on the command line: list, revoke, expiry; secrets never listed."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

import pytest
from sqlalchemy import update

from api.services.workspace import Workspace
from labeling import Token, parse_lifetime


def bearer(secret: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {secret}"}


def test_revoked_token_is_refused_at_once(api):
    made = api("POST", "/tokens", json={"role": "labeler", "name": "temp"}).json()
    assert api("GET", "/runs", role=None, headers=bearer(made["token"])).status_code == 200
    revoked = api("POST", f"/tokens/{made['id']}/revoke")
    assert revoked.status_code == 200 and revoked.json()["revoked_at"] is not None
    refused = api("GET", "/runs", role=None, headers=bearer(made["token"]))
    assert refused.status_code == 401
    assert refused.json()["detail"] == f"token {made['id']} was revoked"
    again = api("POST", f"/tokens/{made['id']}/revoke")  # harmless, keeps the first time
    assert again.json()["revoked_at"] == revoked.json()["revoked_at"]


def test_expired_token_is_refused(api):
    made = api("POST", "/tokens", json={"role": "viewer", "expires": "30d"}).json()
    expires = datetime.fromisoformat(made["expires_at"])
    assert timedelta(days=29, hours=23) < expires - datetime.now(UTC) <= timedelta(days=30)
    assert api("GET", "/runs", role=None, headers=bearer(made["token"])).status_code == 200
    ws = Workspace(api.settings)  # thirty days pass
    with ws.session() as session:
        session.execute(
            update(Token)
            .where(Token.id == made["id"])
            .values(expires_at=datetime.now(UTC) - timedelta(seconds=1))
        )
    ws.close()
    refused = api("GET", "/runs", role=None, headers=bearer(made["token"]))
    assert refused.status_code == 401 and refused.json()["detail"] == f"token {made['id']} expired"


def test_list_shows_every_token_but_no_secret(api):
    made = api("POST", "/tokens", json={"role": "viewer", "name": "ci"}).json()
    listed = api("GET", "/tokens")
    assert listed.status_code == 200
    rows = {row["name"]: row for row in listed.json()}
    assert set(rows) == {"viewer-user", "labeler-user", "admin-user", "ci"}
    assert rows["ci"]["id"] == made["id"] and rows["ci"]["role"] == "viewer"
    text = listed.text
    assert made["token"] not in text and all(secret not in text for secret in api.tokens.values())
    assert all("token" not in row and "token_hash" not in row for row in listed.json())


@pytest.mark.parametrize("role", ["viewer", "labeler"])
def test_only_admins_list_and_revoke(api, role):
    assert api("GET", "/tokens", role=role).status_code == 403
    admin_id = next(r["id"] for r in api("GET", "/tokens").json() if r["role"] == "admin")
    refused = api("POST", f"/tokens/{admin_id}/revoke", role=role)
    assert refused.status_code == 403
    assert refused.json()["detail"] == f"this needs the admin role; the token has {role}"
    assert api("GET", "/tokens").status_code == 200  # the admin token still works


def test_bad_token_requests(api):
    unknown = api("POST", "/tokens/0123456789abcdef/revoke")
    assert unknown.status_code == 404
    assert unknown.json()["detail"] == "no token with id '0123456789abcdef'"
    bad = api("POST", "/tokens", json={"role": "viewer", "expires": "banana"})
    assert bad.status_code == 422
    assert bad.json()["detail"] == "expiry 'banana' is not a lifetime like 30d, 12h, 45m or 2w"
    assert len(api("GET", "/tokens").json()) == 3  # nothing made


@pytest.mark.parametrize(
    ("text", "lifetime"),
    [("45m", timedelta(minutes=45)), ("12h", timedelta(hours=12)), ("2w", timedelta(days=14))],
)
def test_lifetimes(text, lifetime):
    assert parse_lifetime(text) == lifetime


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("0d", "is not a lifetime"),
        ("30", "is not a lifetime"),
        ("-1d", "is not a lifetime"),
        ("999999w", "over the ten-year limit"),
    ],
)
def test_bad_lifetimes(text, reason):
    from labeling import LabelingError

    with pytest.raises(LabelingError, match=reason):
        parse_lifetime(text)


def test_cli_create_list_revoke(cli):
    (made,) = cli.json("token", "create", "--role", "labeler", "--name", "alice", "--expires", "2w")
    assert made["token"].startswith("cl_") and made["role"] == "labeler"
    assert made["expires_at"] and made["revoked_at"] is None
    (listed,) = cli.json("token", "list")
    assert listed["id"] == made["id"] and listed["name"] == "alice"
    assert "token" not in listed and made["token"] not in cli("token", "list").stdout
    (revoked,) = cli.json("token", "revoke", made["id"])
    assert revoked["id"] == made["id"] and revoked["revoked_at"]
    assert "revoked" in cli("token", "list").stdout


def test_cli_bad_input_exits_2(cli):
    bad = cli("token", "create", "--role", "viewer", "--expires", "banana")
    assert bad.exit_code == 2
    assert bad.stderr.strip() == (
        "contactlab: error: expiry 'banana' is not a lifetime like 30d, 12h, 45m or 2w"
    )
    assert cli.json("token", "list") == []  # nothing half-made
    unknown = cli("token", "revoke", "nope")
    assert unknown.exit_code == 2
    assert unknown.stderr.strip() == "contactlab: error: no token with id 'nope'"
