"""A run the champion has not scored yet, in a real browser: the plot at once, "scoring…"
beside the strip's legend, and the strip (then the label next list) once a worker has scored it."""

from __future__ import annotations

import pytest

from api.jobs.worker import Worker
from api.services.training import train_model
from api.services.workspace import Workspace
from tests.api.jobs.test_jobs import labelled_dataset
from tests.api.labels.test_suggestions import unlabelled_run
from trainer.train import TrainConfig

from .browser import login_and_open, needs_chromium, open_browser

pytestmark = needs_chromium
STRIP_CELLS = """() => document.getElementById('plot').data
    .filter((t) => t.type === 'heatmap').reduce((n, t) => n + t.x.length, 0)"""


@pytest.fixture
def unscored(api_settings, tmp_path):
    """A champion, and a run it has not scored."""
    labelled_dataset(api_settings, tmp_path, "source")
    ws = Workspace(api_settings)
    train_model(ws, "source", None, TrainConfig(arch="facenet", objective="ce", epochs=1, seed=0))
    run = unlabelled_run(ws, tmp_path, 31, seconds=10.0)
    ws.close()
    return run


def test_the_plot_comes_at_once_and_the_strip_after_scoring(
    unscored, live_server_without_worker, api_settings
):
    from playwright.sync_api import expect, sync_playwright

    base, tokens = live_server_without_worker
    with sync_playwright() as pw:
        browser, page = open_browser(pw, base, [])
        login_and_open(page, base, tokens["labeler"], unscored.run_id)  # the plots are drawn
        state = page.locator("#strip-state")
        # Loading the champion takes a while; no worker runs, so its job waits in the queue.
        expect(state).to_have_text("scoring… (queued)", timeout=60_000)
        expect(page.locator("#label-next")).to_contain_text("once the champion has scored")
        page.wait_for_timeout(1500)  # a poll or two of the job: still nothing to draw
        assert page.evaluate(STRIP_CELLS) == 0
        assert page.evaluate("() => document.getElementById('plot').data.length") >= 28

        ws = Workspace(api_settings)
        worker = Worker(ws)
        worker.start()  # a worker starts and scores the run
        try:
            page.wait_for_function(f"() => ({STRIP_CELLS})() > 0", timeout=120_000)
            expect(state).to_have_text("")
            expect(page.locator("#label-next li").first).to_be_visible(timeout=60_000)
        finally:
            worker.stop()
            ws.close()
        browser.close()
