"""The run view's "label next" list in a real browser: j jumps to the champion's most
uncertain unlabelled stretch, a accepts its class as a label (a normal POST, corrected with
1–5 as any other), and a class that is several labels asks for the one it is."""

from __future__ import annotations

import httpx
import pytest

from api.services.training import train_model
from api.services.workspace import Workspace
from tests.api.jobs.test_jobs import labelled_dataset, wait_for
from tests.api.labels.test_suggestions import cache, segments, unlabelled_run
from trainer.train import TrainConfig

from .browser import login_and_open, needs_chromium, open_browser

pytestmark = needs_chromium


@pytest.fixture
def suggested(api_settings, tmp_path):
    """A champion, and an unlabelled run whose predictions are constructed: one unsure
    non_contact second, one less unsure collision second, the rest sure."""
    labelled_dataset(api_settings, tmp_path, "source")
    ws = Workspace(api_settings)
    train_model(ws, "source", None, TrainConfig(arch="facenet", objective="ce", epochs=1, seed=0))
    run = unlabelled_run(ws, tmp_path, 21, seconds=10.0)
    t0 = run.t_start_ns / 1e9
    rows = [
        (t0, t0 + 4, "non_contact", 0.97),
        (t0 + 4, t0 + 5, "non_contact", 0.40),
        (t0 + 5, t0 + 6, "collision", 0.50),
        (t0 + 6, t0 + 9.5, "non_contact", 0.95),
    ]
    cache(ws, segments(run.run_id, rows), run.run_id)
    ws.close()
    return run


def test_j_jumps_to_a_suggestion_and_a_accepts_its_class_as_a_correctable_label(
    suggested, live_server
):
    from playwright.sync_api import expect, sync_playwright

    base, tokens = live_server
    run_id = suggested.run_id
    api = httpx.Client(
        base_url=f"{base}/api/v1", headers={"Authorization": f"Bearer {tokens['admin']}"}
    )
    ranked = api.get(f"/runs/{run_id}/suggestions").json()
    assert [s["predicted"] for s in ranked[:2]] == ["non_contact", "collision"]
    top, second = ranked[0], ranked[1]

    def labels() -> list[dict]:
        return api.get(f"/runs/{run_id}/labels").json()

    with sync_playwright() as pw:
        browser, page = open_browser(pw, base, [])
        login_and_open(page, base, tokens["labeler"], run_id)
        items = page.locator("#label-next li")
        # Loading the champion takes a while.
        expect(items).to_have_count(len(ranked), timeout=60_000)
        expect(items.first).to_contain_text("non_contact")

        page.keyboard.press("j")
        expect(page.locator("#label-next li.selected")).to_have_count(1)
        expect(page.locator("#message")).to_contain_text("the champion says non_contact")
        page.keyboard.press("a")
        (made,) = wait_for(labels)
        assert (made["start_ns"], made["end_ns"]) == (top["start_ns"], top["end_ns"])  # exact
        assert (made["label"], made["annotator"]) == ("non_contact", "labeler-user")
        expect(items).to_have_count(len(ranked) - 1)  # the labelled stretch left the list
        expect(items.first).to_contain_text("collision")

        page.keyboard.press("4")  # the accepted label is selected: 1–5 relabels it
        wait_for(lambda: labels()[0]["label"] == "incidental_link5")
        history = api.get(f"/runs/{run_id}/labels/{made['label_id']}/history").json()
        assert [h["label"] for h in history] == ["non_contact", "incidental_link5"]

        page.keyboard.press("j")  # collision is two labels: a asks which, 1–5 answers
        page.keyboard.press("a")
        expect(page.locator("#message")).to_contain_text("collision is more than one label")
        assert len(labels()) == 1
        page.keyboard.press("5")
        wait_for(lambda: len(labels()) == 2)
        other = next(lab for lab in labels() if lab["label_id"] != made["label_id"])
        assert (other["start_ns"], other["end_ns"]) == (second["start_ns"], second["end_ns"])
        assert other["label"] == "incidental_link6"
        browser.close()
