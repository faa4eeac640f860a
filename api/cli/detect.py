"""``contactlab detect``: a log (or a WebSocket) through the streaming detector."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from ..services.detect import Detector, Event, load_model
from ..services.workspace import Workspace
from .main import Output, main, with_workspace


def event_text(event: Event) -> str:
    return (
        f"{event.label:12s} onset {event.start_ns} detected {event.first_detected_ns} "
        f"(+{(event.first_detected_ns - event.start_ns) / 1e6:.0f} ms) end {event.end_ns} "
        f"p={event.probability:.3f}"
    )


def summary_text(summary: dict[str, Any]) -> str:
    latency = summary["step_latency_ms"]
    counts = ", ".join(f"{k} {n}" for k, n in summary["events"].items())
    text = (
        f"{summary['steps']} steps, step p50 {latency['p50']} ms p99 {latency['p99']} ms; {counts}"
    )
    if "scores" in summary:
        s = summary["scores"]
        per_class = "; ".join(
            f"{name}: {c['failures']}/{c['events']} missed, delay p95 {c['delay_ms']['p95']} ms"
            for name, c in s["classes"].items()
        )
        text += f"\n{per_class}; {s['alarm_episodes']} false alarms"
        text += f" ({s['alarms_per_minute']:.2f}/min)"
    return text


@main.command()
@click.argument("log", required=False, type=click.Path(exists=True, path_type=Path))
@click.option("--model", "model_ref", help="NAME@VERSION or NAME@champion.")
@click.option("--url", help="A server's ws://HOST/api/v1/models/NAME/detect[?version=V] instead.")
@click.option("--token", envvar="CONTACTLAB_TOKEN", help="An API token (viewer), for --url.")
@click.option("--realtime", is_flag=True, help="Pace the samples by the log's clock.")
@click.option("--topic", help="The Panda state topic, where the log has several.")
@click.option("--policy", help="argmax or debounce:K (default: the version's recorded one).")
@click.option(
    "--labels",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="A truth/label file for the log (default: the label store's, if it was ingested).",
)
@with_workspace
def detect(
    ws: Workspace,
    output: Output,
    log: Path | None,
    model_ref: str | None,
    url: str | None,
    token: str | None,
    realtime: bool,
    topic: str | None,
    policy: str | None,
    labels: Path | None,
) -> None:
    """Stream a log through a model at stride 1: each event as it ends, then a summary."""
    if log is None:
        raise click.BadParameter("give the LOG to replay")
    if url is not None:
        return over_websocket(output, url, token, log, topic, realtime, policy)
    if model_ref is None:
        raise click.BadParameter("give --model NAME@VERSION or NAME@champion (or --url)")
    import torch

    from trainer.decision import Policy

    from ..services import replay as rp
    from ..services.label_files import read_labels

    torch.set_num_threads(1)  # one stream: a window at a time gains nothing from threads
    model = load_model(ws, model_ref, Policy.parse(policy) if policy else None)
    detector = Detector(model, keep_trace=True)
    samples = rp.LogSamples(log, topic)
    result = rp.replay(
        detector,
        samples,
        realtime=realtime,
        on_event=lambda e: output.emit(e.as_dict(), event_text(e)),
    )
    run_id = samples.run_id or ""
    if labels is not None:
        intervals = rp.file_labels(
            read_labels(labels.read_text(), labels.name), run_id, labels.name
        )
    else:
        intervals = rp.stored_labels(ws, run_id)
    summary = {
        "model": model.name,
        "version": model.version,
        "policy": str(model.policy),
        "run_id": run_id,
        **rp.summary(result, model.classes),
    }
    if intervals:
        summary["scores"] = rp.scores(detector, run_id, intervals)
    output.emit(summary, summary_text(summary))


def over_websocket(
    output: Output,
    url: str,
    token: str | None,
    log: Path,
    topic: str | None,
    realtime: bool,
    policy: str | None,
) -> None:
    """The same replay, decided by a server: latency is end to end, frame sent to decision."""
    import numpy as np

    from ..services.detect_client import detect_url, stream
    from ..services.replay import LogSamples

    run = stream(
        detect_url(url, policy),
        token,
        LogSamples(log, topic),
        realtime=realtime,
        on_event=lambda e: output.emit(e, event_text(Event(**e))),
    )
    p50, p99 = np.percentile(run.latency_s, [50, 99]) * 1e3 if run.latency_s else (None, None)
    summary = {
        "model": run.ready["model"],
        "version": run.ready["version"],
        "policy": run.ready["policy"],
        "steps": run.windows,
        "step_latency_ms": {
            "p50": None if p50 is None else round(float(p50), 4),
            "p99": None if p99 is None else round(float(p99), 4),
        },
        "events": run.summary.get("events", {}),
        "dropped_samples": run.summary.get("dropped_samples", 0),
    }
    output.emit(summary, summary_text(summary))
