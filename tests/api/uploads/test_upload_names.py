"""An uploaded log keeps the name it was uploaded under, as metadata of its run."""

from __future__ import annotations

import httpx
import pytest

from tests.api.uploads.test_resumable_uploads import auth, create, patch
from tests.api.uploads.test_uploads import sim_log, wait

pytestmark = pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)


def test_a_run_shows_the_name_its_log_was_uploaded_under(live_server, tmp_path):
    base, tokens = live_server
    form_log = sim_log(tmp_path, "a.bag", seed=8)
    with form_log.open("rb") as f:
        sent = httpx.post(
            f"{base}/api/v1/runs",
            headers=auth(tokens),
            files={"file": ("Franka 2026-12-01 pick.bag", f)},
            timeout=60,
        )
    assert sent.status_code == 202, sent.text
    (form_run,) = wait(base, tokens["labeler"], sent.json()["job_id"])["result"]["run_ids"]
    data = sim_log(tmp_path, "b.bag", seed=9).read_bytes()
    # tus metadata is the client's text: a path and a control character do not survive
    url = create(base, tokens, len(data), filename="../../lab\\résumé run\x07.bag")
    assert patch(url, tokens, 0, data).status_code == 204
    job_id = httpx.get(url, headers=auth(tokens)).json()["job_id"]
    (tus_run,) = wait(base, tokens["labeler"], job_id)["result"]["run_ids"]
    runs = {r["run_id"]: r for r in httpx.get(f"{base}/api/v1/runs", headers=auth(tokens)).json()}
    assert runs[form_run]["filename"] == "Franka 2026-12-01 pick.bag"
    assert runs[tus_run]["filename"] == "résumé run.bag"
    assert runs[form_run]["source"].startswith("logs/")  # where it is stored, as before
