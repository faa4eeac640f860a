"""The run view in a browser: open time and redraw time after zoom and pan, on long runs.

For each run length (default 10, 30 and 60 minutes) this simulates a log, ingests it, imports
its ground-truth labels (so the label regions and the region list hold what a labelled run
holds), and, once, trains a small champion so that the prediction strip is drawn too. Then
``contactlab serve`` runs on 127.0.0.1 and Debian's chromium (headless, Playwright) measures,
for the current UI and for the UI of commit 208c8af (the baseline: its ``app.js`` served in
place of today's through Playwright's routing, against the same server, in the same run):

  * open: a click on the run's row → the four plots drawn with the server's detail for the
    whole run (the old UI also waits for its prediction rectangles; the new one draws the strip
    when it arrives, reported as "strip");
  * +, →, wheel, reset: the input → the plot redrawn with detail fetched for the new range
    (the view differs from the one before the input, and the first and last points drawn lie
    within 2 % of its ends).

Where the server answers /predictions with segments (issue 13), which the old UI cannot draw,
the old UI is measured without a champion ("no strip"). Times are taken inside the page
(performance.now() at the input event, then every animation frame until the condition holds),
medians of --repeats tries; "never" means not within --timeout seconds (120 s for open and
strip). Logs are simulated at 200 Hz: ingest resamples every log to 200 Hz, so the windows,
signals and predictions are those of a 1 kHz log of the same length (a fifth of the file).

    python benchmarks/ui_browser.py [--minutes 10,30,60] [--repeats 3] [--workdir DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import httpx

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).parent.resolve()]

ROOT = Path(__file__).resolve().parent.parent
BASELINE_COMMIT = "208c8af"
CHROMIUM = "/usr/bin/chromium"
OPEN_TIMEOUT_S = 120.0
FLAGS = ["--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-background-networking"]

# The plot shows the detail of its visible range: first and last points near its ends.
DETAIL = """([since, timeout]) => new Promise((resolve) => {
  const done = () => {
    const gd = document.getElementById('plot');
    if (!gd?._fullLayout?.xaxis || !gd.data || gd.data.length < 28) return false;
    const [a, b] = gd._fullLayout.xaxis.range, xs = gd.data[0].x, w = b - a;
    const near = (x, end) => Math.abs(x - end) <= 0.02 * w;
    const before = window.rangeAt;
    const moved = !before || Math.abs(before[0] - a) + Math.abs(before[1] - b) > 1e-3 * w;
    return moved && xs.length > 0 && near(xs[0], a) && near(xs[xs.length - 1], b);
  };
  const check = () => {
    const now = performance.now(), t0 = window[since];
    if (t0 !== undefined && done()) resolve(now - t0);
    else if (t0 !== undefined && now - t0 > timeout) resolve(null);
    else requestAnimationFrame(check);
  };
  requestAnimationFrame(check);
})"""
STRIP = """([since, timeout]) => new Promise((resolve) => {
  const check = () => {
    const gd = document.getElementById('plot'), now = performance.now();
    if (gd?.data?.some((t) => t.type === 'heatmap' && t.x.length)) resolve(now - window[since]);
    else if (now - window[since] > timeout) resolve(null);
    else requestAnimationFrame(check);
  };
  requestAnimationFrame(check);
})"""
# The middle of the top plot, where the wheel zooms (the old UI has gaps between its plots).
MIDDLE = """() => { const gd = document.getElementById('plot'), s = gd._fullLayout._size;
  const r = gd.getBoundingClientRect(), ya = gd._fullLayout.yaxis;
  return {x: r.left + s.l + s.w / 2, y: r.top + ya._offset + ya._length / 2}; }"""
# The time of the latest input, from capture listeners that run before the UI's own.
INPUTS = """for (const kind of ['click', 'keydown', 'wheel']) {
  document.addEventListener(kind, () => {
    window.inputAt = performance.now();
    const xa = document.getElementById('plot')?._fullLayout?.xaxis;
    window.rangeAt = xa ? xa.range.slice() : null;  // the view before the input
  }, true);
}"""


def contactlab(*args: str, env: dict) -> str:
    done = subprocess.run(
        [sys.executable, "-m", "api", *args], env=env, capture_output=True, text=True
    )
    if done.returncode:
        raise SystemExit(f"contactlab {' '.join(args)} failed: {done.stderr.strip()}")
    return done.stdout


def prepare(work: Path, minutes: list[float], env: dict) -> dict[float, str]:
    """Simulated, ingested and labelled runs (kept in --workdir for the next time)."""
    data = work / "data"
    known_file = work / "runs.json"
    known = json.loads(known_file.read_text()) if known_file.exists() else {}
    for m in minutes:
        if str(m) in known:
            continue
        log = work / f"run-{m:g}min.mcap"
        t = time.perf_counter()
        contactlab(
            "simulate",
            str(log),
            "--format",
            "mcap",
            "--duration",
            str(m * 60),
            "--rate",
            "200",
            "--seed",
            str(int(m)),
            env=env,
        )
        out = json.loads(contactlab("ingest", str(log), "--data-dir", str(data), "--json", env=env))
        contactlab(
            "label", "import", out["run_id"], f"{log}.truth.json", "--data-dir", str(data), env=env
        )
        print(
            f"prepared {m:g} min: run {out['run_id']}, {out['windows']} windows "
            f"({time.perf_counter() - t:.0f} s)",
            flush=True,
        )
        known[str(m)] = out["run_id"]
        known_file.write_text(json.dumps(known))
    if not (work / "champion").exists():  # a small model on a short run, only for the strip
        log = work / "train.mcap"
        contactlab(
            "simulate", str(log), "--format", "mcap", "--duration", "60", "--rate", "200", env=env
        )
        out = json.loads(contactlab("ingest", str(log), "--data-dir", str(data), "--json", env=env))
        contactlab(
            "label", "import", out["run_id"], f"{log}.truth.json", "--data-dir", str(data), env=env
        )
        contactlab(
            "dataset",
            "build",
            "strip",
            "--runs",
            out["run_id"],
            "--split",
            "random",
            "--data-dir",
            str(data),
            env=env,
        )
        contactlab("train", "--dataset", "strip", "--epochs", "1", "--data-dir", str(data), env=env)
        (work / "champion").write_text("contact-3class\n")
        print("trained the champion for the strip", flush=True)
    return {m: known[str(m)] for m in minutes}


def serve(data: Path, env: dict) -> tuple[subprocess.Popen, str, str]:
    """``contactlab serve`` on a free port, as benchmarks/api.py starts it, and a token."""
    import importlib.util

    token = json.loads(
        contactlab(
            "token",
            "create",
            "--role",
            "labeler",
            "--name",
            "bench",
            "--data-dir",
            str(data),
            "--json",
            env=env,
        )
    )["token"]
    spec = importlib.util.spec_from_file_location("bench_api", Path(__file__).with_name("api.py"))
    assert spec is not None and spec.loader is not None
    bench_api = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench_api)
    proc, api = bench_api.serve(data, env)
    return proc, api.removesuffix("/api/v1"), token


def measure(
    page, base: str, run_id: str, repeats: int, timeout_s: float, strip: bool
) -> dict[str, list]:
    wait = lambda fn, limit=timeout_s: page.evaluate(fn, ["inputAt", limit * 1000])  # noqa: E731
    figures: dict[str, list] = {k: [] for k in ("open", "strip", "+", "→", "wheel", "reset")}
    for _ in range(repeats):
        page.goto(f"{base}/#/runs")
        page.wait_for_selector(f"tr[data-run='{run_id}']")
        page.evaluate("() => { delete window.inputAt; }")
        page.click(f"tr[data-run='{run_id}']")
        figures["open"].append(wait(DETAIL, OPEN_TIMEOUT_S))
        figures["strip"].append(wait(STRIP, OPEN_TIMEOUT_S) if strip else "n/a")
        box = page.evaluate(MIDDLE)
        page.mouse.move(box["x"], box["y"])
        for name, act in (
            ("+", lambda: page.keyboard.press("+")),
            ("→", lambda: page.keyboard.press("ArrowRight")),
            ("wheel", lambda: page.mouse.wheel(0, -300)),
            ("reset", lambda: page.click("[data-title^='Reset axes']")),
        ):
            page.wait_for_timeout(300)  # let the previous redraw settle
            act()
            figures[name].append(wait(DETAIL))
    return figures


def warm_up(page, base: str, run_id: str) -> None:
    """One untimed open: the server's first requests load the registry and the model."""
    page.goto(f"{base}/#/run/{run_id}")
    page.wait_for_function(
        "() => document.getElementById('plot')?.data?.length >= 28", timeout=300_000
    )
    page.wait_for_timeout(OPEN_TIMEOUT_S * 1000 / 10)  # the strip's request, too


def segments_served(base: str) -> bool:
    """Whether /predictions answers segments (an object), which the old UI cannot draw."""
    spec = httpx.get(f"{base}/openapi.json").json()
    answer = spec["paths"]["/api/v1/runs/{run_id}/predictions"]["get"]["responses"]["200"]
    return answer["content"]["application/json"]["schema"].get("type") != "array"


def no_champion(route) -> None:
    route.fulfill(status=404, content_type="application/json", body='{"detail": "hidden"}')


def serving(script: str):
    """A Playwright route handler that answers with the baseline's app.js."""
    return lambda route: route.fulfill(status=200, content_type="text/javascript", body=script)


def show(values: list) -> str:
    if "n/a" in values:
        return "—"
    got = [v for v in values if v is not None]
    if not got:
        return "never"
    text = f"{statistics.median(got) / 1000:.2f} s"
    return text if len(got) == len(values) else f"{text} ({len(values) - len(got)} never)"


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--minutes", default="10,30,60")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--timeout", type=float, default=10.0, help="seconds before a redraw is 'never'"
    )
    parser.add_argument("--workdir", type=Path, default=Path("/tmp/contactlab-ui-bench"))
    parser.add_argument("--no-baseline", action="store_true", help="skip the UI of 208c8af")
    args = parser.parse_args()
    from playwright.sync_api import sync_playwright

    minutes = [float(m) for m in args.minutes.split(",")]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "CONTACTLAB_RETRAIN_ENABLED": "false"}
    args.workdir.mkdir(parents=True, exist_ok=True)
    runs = prepare(args.workdir, minutes, env)
    old_js = None
    if not args.no_baseline:
        shown = subprocess.run(
            ["git", "-C", str(ROOT), "show", f"{BASELINE_COMMIT}:api/http/ui/static/app.js"],
            capture_output=True,
            text=True,
        )
        old_js = shown.stdout if shown.returncode == 0 else None
    proc, base, token = serve(args.workdir / "data", env)
    rows = []
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
            for ui, script in (("new", None), (f"old ({BASELINE_COMMIT})", old_js)):
                if ui != "new" and script is None:
                    continue
                page = browser.new_page(viewport={"width": 1600, "height": 1100})
                page.add_init_script(
                    f"sessionStorage.setItem('contactlab-token', {json.dumps(token)});"
                )
                page.add_init_script(INPUTS)
                if script is not None:
                    page.route("**/static/app.js", serving(script))
                    if segments_served(base):  # the old UI reads only a list of windows
                        page.route("**/models/contact-3class/champion", no_champion)
                        ui += ", no strip"
                warm_up(page, base, runs[minutes[0]])
                for m in minutes:
                    figures = measure(
                        page, base, runs[m], args.repeats, args.timeout, strip=script is None
                    )
                    rows.append((ui, m, figures))
                    print(
                        f"{ui:>14} {m:>4g} min  "
                        + "  ".join(f"{k} {show(v)}" for k, v in figures.items()),
                        flush=True,
                    )
                page.close()
            browser.close()
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    print("\n| UI | run | open | strip | + | → | wheel | reset |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for ui, m, figures in rows:
        print(f"| {ui} | {m:g} min | " + " | ".join(show(v) for v in figures.values()) + " |")


if __name__ == "__main__":
    main()
