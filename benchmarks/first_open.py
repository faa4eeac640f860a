"""The first open of a run in chromium, as a new user meets it: the plot and the champion's strip.

A run the champion has not scored yet (its cached predictions are removed before each try, as
for a run that has just arrived) is opened from the runs page in a new browser page, against a
freshly started ``contactlab serve`` whose registry is already loaded (a GET of the models, as
any earlier page would have done). Timed inside the page, from the click on the run's row:

  * open: the four plots drawn with the server's detail for the whole run;
  * strip: the champion's prediction strip drawn,

both watched on every animation frame, medians of ``--repeats`` tries (the best in brackets).

Two ways to open it:

  * at once (default): right after the server is up. A server that scores on request scores the
    run while the page waits for the strip; one that scores in the background shows "scoring…"
    and draws the strip when its worker is done;
  * ``--ready``: only once the server says the run's predictions are ready (``/predictions``
    answers 200; it first answers 202 while the worker scores). The time from the server's
    start to that is reported as "scored in". A server that scores on request is refused here:
    asking it would score the run before the page does.

``--tree DIR`` serves from another checkout (e.g. ``git archive`` of an older commit), against
the same data dir, to measure the baseline in the same conditions. The run, its labels and the
champion are prepared as ``benchmarks/ui_browser.py`` prepares them, in the same ``--workdir``.

    python benchmarks/first_open.py [--minutes 60] [--repeats 3] [--ready] [--tree DIR]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import shutil
import statistics
import time
from pathlib import Path

import httpx

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
MODEL = "contact-3class"
READY_TIMEOUT_S = 1800.0
# Both times in one pass over the animation frames, so that the strip's is not late by a
# round trip to the page: the plots drawn with the whole run's detail, and the strip drawn.
BOTH = """(timeout) => new Promise((resolve) => {
  const times = {};
  const check = () => {
    const now = performance.now() - window.inputAt, gd = document.getElementById('plot');
    if (times.open === undefined && gd?._fullLayout?.xaxis && gd.data?.length >= 28) {
      const [a, b] = gd._fullLayout.xaxis.range, xs = gd.data[0].x, w = b - a;
      const near = (x, end) => Math.abs(x - end) <= 0.02 * w;
      if (xs.length && near(xs[0], a) && near(xs[xs.length - 1], b)) times.open = now;
    }
    if (times.strip === undefined && gd?.data?.some((t) => t.type === 'heatmap' && t.x.length))
      times.strip = now;
    if ((times.open !== undefined && times.strip !== undefined) || now > timeout) resolve(times);
    else requestAnimationFrame(check);
  };
  requestAnimationFrame(check);
})"""


def _load(name: str):  # type: ignore[no-untyped-def]
    """A sibling benchmark as a module (the benchmarks folder is not on the path: its api.py
    would hide the ``api`` package)."""
    spec = importlib.util.spec_from_file_location(f"bench_{name}", HERE / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def wait_until_scored(api: str, headers: dict, run_id: str) -> float:
    """Seconds until ``/predictions`` on the run answers 200; it must first answer 202."""
    t0 = time.perf_counter()
    url = f"{api}/runs/{run_id}/predictions"
    first = httpx.get(url, headers=headers, params={"model": MODEL}, timeout=600)
    if first.status_code == 200:
        raise SystemExit("this server scores on request (no 202 while scoring): --ready needs one")
    while time.perf_counter() - t0 < READY_TIMEOUT_S:
        got = httpx.get(url, headers=headers, params={"model": MODEL}, timeout=600)
        if got.status_code == 200:
            return time.perf_counter() - t0
        if got.status_code != 202:
            raise SystemExit(f"/predictions answered {got.status_code}: {got.text[:200]}")
        time.sleep(0.25)
    raise SystemExit("the run was not scored in time")


def one_try(browser, ui, work: Path, run_id: str, env: dict, ready: bool) -> dict:  # type: ignore[no-untyped-def]
    shutil.rmtree(work / "data" / "tables" / "predictions", ignore_errors=True)  # never scored
    started = time.perf_counter()
    proc, base, token = ui.serve(work / "data", env)
    up = time.perf_counter() - started
    api, headers = f"{base}/api/v1", {"Authorization": f"Bearer {token}"}
    try:
        for route in ("/models", f"/models/{MODEL}/versions", "/runs"):  # the registry loaded
            httpx.get(api + route, headers=headers, timeout=600).raise_for_status()
        scored = wait_until_scored(api, headers, run_id) + up if ready else None
        page = browser.new_page(viewport={"width": 1600, "height": 1100})
        page.add_init_script(f"sessionStorage.setItem('contactlab-token', {json.dumps(token)});")
        page.add_init_script(ui.INPUTS)
        page.goto(f"{base}/#/runs")
        page.wait_for_selector(f"tr[data-run='{run_id}']")
        page.click(f"tr[data-run='{run_id}']")
        times = page.evaluate(BOTH, READY_TIMEOUT_S * 1000)
        page.close()
    finally:
        proc.terminate()
        proc.wait(timeout=60)
    return {"open": times.get("open"), "strip": times.get("strip"), "scored": scored}


def seconds(values: list) -> str:
    """The median, and the best in brackets."""
    got = [v for v in values if v is not None]
    if not got:
        return "never" if values else "—"
    text = f"{statistics.median(got):.2f} s ({min(got):.2f} s)"
    return text + (" (some never)" if len(got) < len(values) else "")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--minutes", type=float, default=60.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--ready", action="store_true", help="open once the run is scored")
    parser.add_argument("--tree", type=Path, default=ROOT, help="the source tree to serve")
    parser.add_argument("--workdir", type=Path, default=Path("/tmp/contactlab-ui-bench"))
    args = parser.parse_args()
    from playwright.sync_api import sync_playwright

    ui = _load("ui_browser")
    base_env = {**os.environ, "CONTACTLAB_RETRAIN_ENABLED": "false"}
    args.workdir.mkdir(parents=True, exist_ok=True)
    run_id = ui.prepare(args.workdir, [args.minutes], base_env | {"PYTHONPATH": str(ROOT)})[
        args.minutes
    ]
    env = base_env | {"PYTHONPATH": str(args.tree.resolve())}
    tries = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=ui.CHROMIUM, headless=True, args=ui.FLAGS)
        for i in range(args.repeats):
            got = one_try(browser, ui, args.workdir, run_id, env, args.ready)
            got = {k: (v / 1000 if k != "scored" and v is not None else v) for k, v in got.items()}
            tries.append(got)
            print(f"try {i + 1}: {json.dumps(got)}", flush=True)
        browser.close()
    column = lambda key: [t[key] for t in tries]  # noqa: E731
    mode = "when scored" if args.ready else "at once"
    print("\n| server | run | opened | open | strip | scored in (from server start) |")
    print("| --- | ---: | --- | ---: | ---: | ---: |")
    print(
        f"| {args.tree} | {args.minutes:g} min | {mode} | {seconds(column('open'))} | "
        f"{seconds(column('strip'))} | {seconds(column('scored')) if args.ready else '—'} |"
    )


if __name__ == "__main__":
    main()
