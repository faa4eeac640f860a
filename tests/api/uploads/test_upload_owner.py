"""Resumable uploads belong to the token that created them."""

from __future__ import annotations

import httpx
import pytest

from api.services.settings import Settings
from api.services.workspace import Workspace
from tests.api.uploads.test_resumable_uploads import TUS, create, patch

pytestmark = pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)


def _second_labeler(settings: Settings) -> str:
    from labeling import create_token

    ws = Workspace(settings)
    try:
        with ws.session() as session:
            return create_token(session, "labeler", "another-labeler")
    finally:
        ws.close()


def test_another_labeler_cannot_see_or_touch_an_upload_and_an_admin_may_delete_it(
    live_server, api_settings: Settings
):
    base, tokens = live_server
    other = {"labeler": _second_labeler(api_settings)}
    url = create(base, tokens, 100, filename="mine.bag")
    assert patch(url, tokens, 0, b"a" * 10).status_code == 204

    def as_(token: str) -> dict[str, str]:
        return TUS | {"Authorization": f"Bearer {token}"}

    stranger = as_(other["labeler"])
    for answer in (
        httpx.head(url, headers=stranger),
        httpx.get(url, headers=stranger),
        patch(url, other, 10, b"b" * 10),
        httpx.delete(url, headers=stranger),
    ):
        assert answer.status_code == 404, answer.request.method
    not_found = httpx.get(url, headers=stranger).json()["detail"]
    assert not_found == f"no upload {url.rsplit('/', 1)[1]}"  # as if it did not exist
    owner = as_(tokens["labeler"])
    assert httpx.head(url, headers=owner).headers["Upload-Offset"] == "10"  # nothing changed
    assert httpx.get(url, headers=as_(tokens["admin"])).json()["offset"] == 10
    assert httpx.delete(url, headers=as_(tokens["admin"])).status_code == 204
    assert httpx.head(url, headers=owner).status_code == 404
