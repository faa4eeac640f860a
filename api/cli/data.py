"""Logs and windows: ``simulate``, ``ingest``, ``runs``, ``windows``."""

from __future__ import annotations

from pathlib import Path
from typing import Any, cast

import click
import pyarrow.parquet as pq

from dataset import WindowSpec
from dataset.schema import CONTACT_LABELS
from labeling import list_runs, require_run

from ..services.ingest import ingest_path, run_summary
from ..services.settings import Settings
from ..services.workspace import Workspace
from .main import Output, common, main, with_workspace

# As ingest.simulate names them (not imported: numpy and scipy would load for every command);
# a test keeps them equal.
FORMATS = ("rosbag1", "rosbag2", "mcap")
ROBOTS = ("source", "target", "random")


@main.command()
@click.argument("out", type=click.Path(path_type=Path))
@click.option("--format", "fmt", type=click.Choice(FORMATS), required=True)
@click.option(
    "--duration",
    type=click.FloatRange(min=0.5),
    default=60.0,
    show_default=True,
    help="Seconds of robot time.",
)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option(
    "--robot",
    type=click.Choice(ROBOTS),
    default="source",
    show_default=True,
    help="random: an arm drawn from --seed (see the README's Randomised robots).",
)
@click.option(
    "--rate",
    type=click.FloatRange(min=50, max=5000),
    default=1000.0,
    show_default=True,
    help="Message rate in Hz.",
)
@click.option(
    "--storage",
    type=click.Choice(["sqlite3", "mcap"]),
    default="sqlite3",
    show_default=True,
    help="rosbag2 storage plugin.",
)
@click.option(
    "--encoding",
    type=click.Choice(["cdr", "ros1"]),
    default="cdr",
    show_default=True,
    help="Message encoding of an MCAP file.",
)
@click.option(
    "--compression",
    type=click.Choice(["zstd", "lz4", "none"]),
    default="zstd",
    show_default=True,
    help="MCAP chunk compression ('none': unchunked).",
)
@click.option(
    "--msgtype",
    type=click.Choice(["franka", "frankapy"]),
    default="franka",
    show_default=True,
    help="ROS1 message shape: franka_ros FrankaState or frankapy RobotState.",
)
@common
def simulate(settings: Settings, output: Output, **opts: Any) -> None:
    """Write a simulated Panda log at OUT and its ground truth at OUT.truth.json."""
    from ingest.simulate import plan_run, write_log, write_truth

    path: Path = opts["out"]
    if path.exists():
        raise click.BadParameter(f"{path} exists already; not overwriting")
    # Planned, then generated and written chunk by chunk: memory stays flat in the duration.
    run = plan_run(opts["duration"], seed=opts["seed"], robot=opts["robot"], rate_hz=opts["rate"])
    with output.count_bar(run.samples, "msg", f"simulating {path.name}") as progress:
        messages = write_log(
            run,
            path,
            opts["fmt"],
            storage=opts["storage"],
            encoding=opts["encoding"],
            compression=opts["compression"],
            msgtype=opts["msgtype"],
            progress=progress,
        )
    truth = path.with_name(path.name + ".truth.json")
    write_truth(run, truth)
    output.emit(
        {"path": str(path), "truth": str(truth), "messages": messages, "events": len(run.events)},
        f"wrote {path} ({messages} messages, {len(run.events)} contacts) and {truth}",
    )


@main.command("simulate-campaign")
@click.argument("out", type=click.Path(path_type=Path))
@click.option(
    "--robot",
    type=click.Choice(ROBOTS),
    required=True,
    help="random: every log its own arm and task, drawn from its seed, in the manifest.",
)
@click.option(
    "--runs",
    type=int,
    default=None,
    help="Logs to write [default: source 10, target 8, random 10].",
)
@click.option("--duration", type=float, default=120.0, show_default=True, help="Seconds per log.")
@click.option("--seed", type=int, default=0, show_default=True, help="Log i gets seed K*10000+i.")
@click.option(
    "--formats", default="rosbag1", show_default=True, help="Comma-separated, used in turn."
)
@click.option("--held/--no-held", default=True, show_default=True, help="Held tau_ext samples.")
@common
def simulate_campaign(settings: Settings, output: Output, **opts: Any) -> None:
    """Write N simulated logs of one robot into OUT with truth files and a manifest.json."""
    from ingest.simulate.campaign import DEFAULT_RUNS, CampaignSpec, write_campaign

    spec = CampaignSpec(
        robot=opts["robot"],
        runs=DEFAULT_RUNS[opts["robot"]] if opts["runs"] is None else opts["runs"],
        duration_s=opts["duration"],
        seed=opts["seed"],
        formats=tuple(f.strip() for f in opts["formats"].split(",") if f.strip()),
        held=opts["held"],
    )
    totals = {"intentional": 0, "incidental": 0}
    messages = spec.runs * spec.duration_s * spec.rate_hz  # before the simulated drops
    with output.count_bar(messages, "msg", f"{spec.runs} logs") as progress:
        for entry in write_campaign(opts["out"], spec, progress):
            events = cast("dict[str, int]", entry["events"])  # the campaign's event counts
            totals = {k: totals[k] + events[k] for k in totals}
            output.emit(
                entry,
                f"wrote {entry['path']} ({entry['format']}, seed {entry['seed']}, "
                f"{events['intentional']} intentional, {events['incidental']} incidental)",
            )
    summary = {"manifest": str(opts["out"] / "manifest.json"), "runs": spec.runs, "events": totals}
    output.emit(summary, f"{spec.runs} logs, events {totals}; manifest {summary['manifest']}")


@main.command()
@click.argument("paths", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option(
    "--robot", default="panda", show_default=True, help="Name of the robot that made the log."
)
@click.option("--topic", default=None, help="Panda state topic (default: found by message type).")
@click.option(
    "--stride",
    type=click.IntRange(min=1),
    default=WindowSpec().stride,
    show_default=True,
    help="Samples between window starts.",
)
@click.option(
    "--contact-label",
    type=click.Choice(CONTACT_LABELS),
    default=None,
    help="The label a 1 in a CSV recording's label column stands for (its 0s: non_contact).",
)
@with_workspace
def ingest(
    ws: Workspace,
    output: Output,
    paths: tuple[Path, ...],
    robot: str,
    topic: str | None,
    stride: int,
    contact_label: str | None,
) -> None:
    """Ingest Panda logs (ROS1 bags, rosbag2 folders, MCAP files, the paper's authors' CSV
    recordings with their labels) into the windows table."""
    if ws.settings.ray_address and len(paths) > 1:
        from ..services.ingest import ingest_many_on_ray

        for summary in ingest_many_on_ray(
            ws, list(paths), topic=topic, robot=robot, stride=stride, contact_label=contact_label
        ):
            output.emit(
                summary,
                f"ingested run {summary['run_id']} ({summary['topic']}, "
                f"{summary['windows']} windows) on Ray",
            )
        return
    for path in paths:
        for outcome in ingest_path(
            ws,
            path,
            topic=topic,
            robot=robot,
            spec=WindowSpec(stride=stride),
            progress=output.ingest_bar,
            contact_label=contact_label,
        ):
            summary = run_summary(outcome.run) | {"created": outcome.created}
            summary |= {"labels_added": outcome.labels_added}
            verb = "ingested" if outcome.created else "already ingested"
            labelled = f", {outcome.labels_added} labels" if outcome.labels_added else ""
            output.emit(
                summary,
                f"{verb} {path}: run {outcome.run.run_id} "
                f"({outcome.run.topic}, {outcome.run.windows} windows{labelled})",
            )


@main.command()
@with_workspace
def runs(ws: Workspace, output: Output) -> None:
    """List ingested runs."""
    with ws.reader() as session:
        rows = list_runs(session)
    for run in rows:
        seconds = (run.t_end_ns - run.t_start_ns) / 1e9
        output.emit(
            run_summary(run),
            f"{run.run_id}  {run.robot:8s} {seconds:8.1f} s "
            f"{run.windows:7d} windows  {run.topic}  {run.source}",
        )


@main.command()
@click.argument("run_id")
@click.option(
    "--out",
    "out_path",
    type=click.Path(path_type=Path),
    required=True,
    help="Parquet file to write.",
)
@with_workspace
def windows(ws: Workspace, output: Output, run_id: str, out_path: Path) -> None:
    """Export one run's windows as a Parquet file."""
    with ws.reader() as session:
        require_run(session, run_id)
    table = ws.windows.read_run(run_id)
    tmp = out_path.with_name(f".{out_path.name}.partial")
    pq.write_table(table, tmp)
    tmp.replace(out_path)  # never leave a half-written file under the asked-for name
    output.emit(
        {"run_id": run_id, "path": str(out_path), "windows": table.num_rows},
        f"wrote {table.num_rows} windows of run {run_id} to {out_path}",
    )
