"""The ``contactlab`` command line.

Every command takes ``--data-dir`` and ``--json``. Bad input exits 2 with a one-line reason on
stderr (mapped here, in ``ContactlabGroup``), other failures exit 1.
"""

from __future__ import annotations

import functools
import json
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import click
import pyarrow.parquet as pq
from tqdm import tqdm

from dataset import DatasetError, WindowSpec
from ingest import IngestError, RunIngest
from labeling import LabelingError, create_token, import_labels, list_runs, require_run

from .services.ingest import ingest_path, run_summary
from .settings import Settings
from .workspace import Workspace

BAD_INPUT: tuple[type[Exception], ...] = (
    IngestError,
    DatasetError,
    LabelingError,
    click.BadParameter,
)


def _bad_input() -> tuple[type[Exception], ...]:
    """Domain errors that mean "your input": the trainer's only once it is importable."""
    try:
        from trainer.errors import TrainerError
    except ImportError:  # torch is an optional extra
        return BAD_INPUT
    return (*BAD_INPUT, TrainerError)


class ContactlabGroup(click.Group):
    """Maps domain errors to exit codes in one place."""

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except _bad_input() as err:
            click.echo(f"contactlab: error: {_one_line(err)}", err=True)
            sys.exit(2)
        except (click.exceptions.Exit, click.exceptions.Abort, click.ClickException):
            raise
        except Exception as err:
            click.echo(f"contactlab: failed: {type(err).__name__}: {_one_line(err)}", err=True)
            sys.exit(1)


def _one_line(err: BaseException) -> str:
    text = str(err.message if isinstance(err, click.BadParameter) else err)
    return " ".join(text.split()) or type(err).__name__


class Output:
    """``--json``: one JSON object per line on stdout and nothing else; otherwise prose."""

    def __init__(self, as_json: bool) -> None:
        self.as_json = as_json

    def emit(self, obj: dict[str, Any], text: str) -> None:
        click.echo(json.dumps(obj, default=str) if self.as_json else text)


def common(func: Callable[..., Any]) -> Callable[..., Any]:
    """--data-dir and --json on every command; passes ``settings`` and ``output``."""

    @click.option(
        "--data-dir",
        type=click.Path(path_type=Path),
        envvar="CONTACTLAB_DATA_DIR",
        default=Path("./contactlab-data"),
        show_default=True,
        help="Data directory.",
    )
    @click.option("--json", "as_json", is_flag=True, help="One JSON object per line on stdout.")
    @functools.wraps(func)
    def wrapper(data_dir: Path, as_json: bool, **kwargs: Any) -> Any:
        return func(settings=Settings(data_dir=data_dir), output=Output(as_json), **kwargs)

    return wrapper


def progress_bar(job: RunIngest) -> Callable[[int], None] | None:
    """A tqdm bar on stderr when it is a terminal; nothing otherwise."""
    if not sys.stderr.isatty():
        return None
    bar = tqdm(
        total=job.info.messages_expected,
        unit="msg",
        unit_scale=True,
        desc=job.info.topic,
        file=sys.stderr,
        leave=False,
    )
    return bar.update


@contextmanager
def fraction_bar(desc: str) -> Iterator[Callable[[float, str], None]]:
    """A 0-100 % bar on stderr (when it is a terminal) fed by (fraction, what) callbacks."""
    bar = tqdm(
        total=100,
        unit="%",
        desc=desc,
        file=sys.stderr,
        disable=not sys.stderr.isatty(),
        leave=False,
    )

    def update(fraction: float, what: str) -> None:
        bar.n = round(100 * fraction)
        bar.set_postfix_str(what)
        bar.refresh()

    try:
        yield update
    finally:
        bar.close()


@click.group(cls=ContactlabGroup)
@click.version_option(package_name="contactlab")
def main() -> None:
    """Panda robot logs to labelled contact windows and contact-detection models."""


@main.command()
@click.argument("out", type=click.Path(path_type=Path))
@click.option("--format", "fmt", type=click.Choice(["rosbag1", "rosbag2", "mcap"]), required=True)
@click.option(
    "--duration",
    type=click.FloatRange(min=0.5),
    default=60.0,
    show_default=True,
    help="Seconds of robot time.",
)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option(
    "--robot", type=click.Choice(["source", "target"]), default="source", show_default=True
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
    from ingest.simulate import simulate_run, write_log, write_truth

    path: Path = opts["out"]
    if path.exists():
        raise click.BadParameter(f"{path} exists already; not overwriting")
    run = simulate_run(
        opts["duration"], seed=opts["seed"], robot=opts["robot"], rate_hz=opts["rate"]
    )
    messages = write_log(
        run,
        path,
        opts["fmt"],
        storage=opts["storage"],
        encoding=opts["encoding"],
        compression=opts["compression"],
        msgtype=opts["msgtype"],
    )
    truth = path.with_name(path.name + ".truth.json")
    write_truth(run, truth)
    output.emit(
        {"path": str(path), "truth": str(truth), "messages": messages, "events": len(run.events)},
        f"wrote {path} ({messages} messages, {len(run.events)} contacts) and {truth}",
    )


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
@common
def ingest(
    settings: Settings,
    output: Output,
    paths: tuple[Path, ...],
    robot: str,
    topic: str | None,
    stride: int,
) -> None:
    """Ingest Panda logs (ROS1 bags, rosbag2 folders, MCAP files) into the windows table."""
    ws = Workspace(settings)
    if settings.ray_address and len(paths) > 1:
        from .services.ingest import ingest_many_on_ray

        try:
            for summary in ingest_many_on_ray(
                ws, list(paths), topic=topic, robot=robot, stride=stride
            ):
                output.emit(
                    summary,
                    f"ingested run {summary['run_id']} ({summary['topic']}, "
                    f"{summary['windows']} windows) on Ray",
                )
        finally:
            ws.close()
        return
    try:
        for path in paths:
            for outcome in ingest_path(
                ws,
                path,
                topic=topic,
                robot=robot,
                spec=WindowSpec(stride=stride),
                progress=progress_bar,
            ):
                summary = run_summary(outcome.run) | {"created": outcome.created}
                verb = "ingested" if outcome.created else "already ingested"
                output.emit(
                    summary,
                    f"{verb} {path}: run {outcome.run.run_id} "
                    f"({outcome.run.topic}, {outcome.run.windows} windows)",
                )
    finally:
        ws.close()


@main.command()
@common
def runs(settings: Settings, output: Output) -> None:
    """List ingested runs."""
    ws = Workspace(settings)
    with ws.session() as session:
        rows = list_runs(session)
    for run in rows:
        seconds = (run.t_end_ns - run.t_start_ns) / 1e9
        output.emit(
            run_summary(run),
            f"{run.run_id}  {run.robot:8s} {seconds:8.1f} s "
            f"{run.windows:7d} windows  {run.topic}  {run.source}",
        )
    ws.close()


@main.command()
@click.argument("run_id")
@click.option(
    "--out",
    "out_path",
    type=click.Path(path_type=Path),
    required=True,
    help="Parquet file to write.",
)
@common
def windows(settings: Settings, output: Output, run_id: str, out_path: Path) -> None:
    """Export one run's windows as a Parquet file."""
    ws = Workspace(settings)
    with ws.session() as session:
        require_run(session, run_id)
    table = ws.windows.read_run(run_id)
    tmp = out_path.with_name(f".{out_path.name}.partial")
    pq.write_table(table, tmp)
    tmp.replace(out_path)  # never leave a half-written file under the asked-for name
    output.emit(
        {"run_id": run_id, "path": str(out_path), "windows": table.num_rows},
        f"wrote {table.num_rows} windows of run {run_id} to {out_path}",
    )
    ws.close()


@main.command()
@click.option("--epochs", type=click.IntRange(min=1), default=15, show_default=True)
@common
def demo(settings: Settings, output: Output, epochs: int) -> None:
    """The main job on the embedded default: simulate source- and target-robot logs, ingest
    and label them, build datasets, train Conv1DNet + triplet, evaluate source → target."""
    from dataset.versions import BuildRequest
    from ingest.simulate import simulate_run, write_log, write_truth
    from trainer.train import TrainConfig

    from .services.datasets import build_dataset, manifest_summary
    from .services.training import evaluate_model, registry_for, train_model

    logs = settings.data_dir / "demo-logs"
    logs.mkdir(parents=True, exist_ok=True)
    ws = Workspace(settings)
    try:
        for robot, fmt, seeds in (("source", "rosbag1", (1, 2, 3)), ("target", "mcap", (4,))):
            run_ids = []
            for seed in seeds:
                path = logs / f"{robot}-{seed}.{'bag' if fmt == 'rosbag1' else 'mcap'}"
                truth = path.with_name(path.name + ".truth.json")
                if not path.exists():
                    run = simulate_run(120.0, seed=seed, robot=robot)
                    write_log(run, path, fmt)
                    write_truth(run, truth)
                for outcome in ingest_path(ws, path, robot=robot, progress=progress_bar):
                    row = outcome.run
                    with ws.session() as session:
                        added = import_labels(
                            session, row.run_id, json.loads(truth.read_text()), "demo"
                        )
                    q = row.quality
                    output.emit(
                        run_summary(row) | {"labels_added": len(added)},
                        f"{robot:6s} {path.name:14s} run {row.run_id}: {row.windows} windows, "
                        f"{q['source_rate_hz']:.0f} Hz, jitter {q['jitter_us']:.0f} µs, "
                        f"{q['dropouts']} dropped, {len(added)} labels imported",
                    )
                    run_ids.append(row.run_id)
            manifest, _ = build_dataset(ws, BuildRequest(f"demo-{robot}", tuple(run_ids)))
            summary = manifest_summary(manifest)
            output.emit(
                summary,
                f"dataset demo-{robot} v{summary['version']}: {summary['windows']} "
                f"windows {summary['splits']}, {summary['excluded_ambiguous']} ambiguous; "
                f"counts {summary['counts']}",
            )

        config = TrainConfig(arch="conv1d", loss="triplet", target="3class", epochs=epochs)
        with fraction_bar("training conv1d + triplet") as progress:
            trained = train_model(ws, "demo-source", None, config, progress)
        target = evaluate_model(
            ws, f"{trained['model']}@{trained['version']}", "demo-target", None, split="all"
        )
        registry = registry_for(settings)
        champion = registry.champion(trained["model"])
        run_id = registry.client.get_model_version(trained["model"], str(trained["version"])).run_id
        artifacts = registry.client.get_run(run_id).info.artifact_uri
        for label, result in (
            ("source test split", trained),
            ("target robot, all windows", target),
        ):
            m = result["metrics"]
            output.emit(
                result,
                f"{trained['model']} v{trained['version']} on {label}: accuracy "
                f"{m['accuracy']:.4f}, contact accuracy {m['contact_accuracy']:.4f}\n"
                + _confusion_text(m),
            )
        if not output.as_json:
            click.echo(f"champion: {trained['model']} v{champion} ({trained['champion_reason']})")
            click.echo(f"plots and artifact: {artifacts}/plots, {artifacts}/deploy/model.pt")
            click.echo(f"open the service: contactlab serve --data-dir {settings.data_dir}")
    finally:
        ws.close()


def _confusion_text(metrics: dict) -> str:
    classes = metrics["classes"]
    lines = ["    true \\ predicted " + " ".join(f"{c[:11]:>11s}" for c in classes)]
    for name, row in zip(classes, metrics["confusion_matrix"], strict=True):
        lines.append(f"    {name[:18]:18s} " + " ".join(f"{v:11d}" for v in row))
    return "\n".join(lines)


@main.group()
def label() -> None:
    """Label intervals."""


@label.command("import")
@click.argument("run_id")
@click.argument("file", type=click.Path(path_type=Path, exists=True, dir_okay=False))
@click.option("--annotator", default="import", show_default=True)
@common
def label_import(
    settings: Settings, output: Output, run_id: str, file: Path, annotator: str
) -> None:
    """Add the intervals of a truth/label JSON file to a run (all or none)."""
    try:
        intervals = json.loads(file.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise click.BadParameter(f"{file.name}: not a JSON file: {err}") from err
    if not isinstance(intervals, list):
        raise click.BadParameter(f"{file.name}: expected a JSON list of intervals")
    ws = Workspace(settings)
    try:
        with ws.session() as session:
            require_run(session, run_id)
            added = import_labels(session, run_id, intervals, annotator)
    finally:
        ws.close()
    output.emit(
        {"run_id": run_id, "added": len(added)}, f"added {len(added)} intervals to run {run_id}"
    )


@main.group()
def dataset() -> None:
    """Dataset versions."""


@dataset.command("build")
@click.argument("name")
@click.option("--runs", default=None, help="Comma-separated run ids (default: all runs).")
@click.option(
    "--policy", type=click.Choice(["majority", "causal"]), default="majority", show_default=True
)
@click.option(
    "--split",
    "split_method",
    type=click.Choice(["run", "random"]),
    default="run",
    show_default=True,
    help="Split whole runs, or random windows as in the paper.",
)
@click.option("--test-fraction", type=float, default=0.2, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@common
def dataset_build(
    settings: Settings,
    output: Output,
    name: str,
    runs: str | None,
    policy: str,
    split_method: str,
    test_fraction: float,
    seed: int,
) -> None:
    """Build the next version of dataset NAME from all (or the given) runs."""
    from dataset.versions import BuildRequest

    from .services.datasets import build_dataset, manifest_summary

    run_ids = tuple(r for r in runs.split(",") if r) if runs else None
    request = BuildRequest(name, run_ids, policy, split_method, test_fraction, seed)
    ws = Workspace(settings)
    try:
        manifest, created = build_dataset(ws, request)
    finally:
        ws.close()
    summary = manifest_summary(manifest)
    verb = "built" if created else "unchanged inputs, existing"
    output.emit(
        summary | {"created": created},
        f"{verb} {name} v{manifest['version']}: {manifest['windows']} windows "
        f"{manifest['splits']} {manifest['counts']}, "
        f"{manifest['excluded_ambiguous']} ambiguous excluded",
    )


@main.group()
def token() -> None:
    """API tokens."""


@token.command("create")
@click.option("--role", type=click.Choice(["admin", "labeler", "viewer"]), required=True)
@click.option("--name", default="", help="Who or what the token is for.")
@common
def token_create(settings: Settings, output: Output, role: str, name: str) -> None:
    """Create an API token (shown once; only its hash is stored)."""
    ws = Workspace(settings)
    try:
        with ws.session() as session:
            secret = create_token(session, role, name)
    finally:
        ws.close()
    output.emit({"token": secret, "role": role}, secret)


@main.command()
@click.option("--host", default="127.0.0.1", show_default=True)
@click.option("--port", type=int, default=8000, show_default=True)
@click.option(
    "--worker/--no-worker",
    default=True,
    show_default=True,
    help="Run the background worker in this process (--no-worker: `contactlab worker`"
    " runs it elsewhere).",
)
@common
def serve(settings: Settings, output: Output, host: str, port: int, worker: bool) -> None:
    """Run the HTTP API, the web UI and (by default) the background worker."""
    import uvicorn

    from labeling import token_count

    from .app import create_app

    ws = Workspace(settings)
    with ws.session() as session:
        first = token_count(session) == 0
        secret = create_token(session, "admin", "first-login") if first else None
    ws.close()
    if secret:
        click.echo(f"No tokens yet: created an admin token (shown once): {secret}", err=True)
    uvicorn.run(create_app(settings, run_worker=worker), host=host, port=port, log_level="info")


@main.command("worker")
@common
def worker_command(settings: Settings, output: Output) -> None:
    """Run only the background worker: jobs and automatic retraining, no HTTP."""
    import signal
    import threading

    from . import jobs
    from .uploads import remove_partial_uploads
    from .worker import Worker

    ws = Workspace(settings)
    with ws.session() as session:
        jobs.fail_interrupted(session)
    remove_partial_uploads(settings.layout.logs_dir)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    worker = Worker(ws)
    worker.start()
    click.echo(f"worker {worker.name} running on {settings.data_dir}; Ctrl-C stops it", err=True)
    try:
        stop.wait()
    except KeyboardInterrupt:
        pass
    finally:
        worker.stop()
        ws.close()


def _dataset_ref(text: str) -> tuple[str, int | None]:
    name, _, version = text.partition("@")
    if version and not version.isdigit():
        raise click.BadParameter(f"bad dataset version in {text!r}; use NAME or NAME@VERSION")
    return name, int(version) if version else None


@main.command()
@click.option("--dataset", "dataset_ref", required=True, help="NAME or NAME@VERSION.")
@click.option(
    "--arch",
    type=click.Choice(["conv1d", "conv2d", "facenet"]),
    default="conv1d",
    show_default=True,
)
@click.option(
    "--loss",
    type=click.Choice(["triplet", "pairwise", "magnet", "ce"]),
    default="triplet",
    show_default=True,
)
@click.option(
    "--target", type=click.Choice(["3class", "5class"]), default="3class", show_default=True
)
@click.option("--epochs", type=click.IntRange(min=1), default=30, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option(
    "--head",
    type=click.Choice(["frozen", "finetune"]),
    default="finetune",
    show_default=True,
    help="DML: classifier on frozen embeddings, or then fine-tuned jointly.",
)
@common
def train(
    settings: Settings,
    output: Output,
    dataset_ref: str,
    arch: str,
    loss: str,
    target: str,
    epochs: int,
    seed: int,
    head: str,
) -> None:
    """Train on a dataset version, evaluate on its test split, register the model."""
    from trainer.train import TrainConfig

    from .services.training import train_model

    name, version = _dataset_ref(dataset_ref)
    config = TrainConfig(arch=arch, loss=loss, target=target, epochs=epochs, seed=seed, head=head)
    ws = Workspace(settings)
    try:
        with fraction_bar(f"training {arch} + {loss}") as progress:
            result = train_model(ws, name, version, config, progress)
    finally:
        ws.close()
    m = result["metrics"]
    output.emit(
        result,
        f"registered {result['model']} v{result['version']} "
        f"(champion: {result['champion']}; {result['champion_reason']}): accuracy "
        f"{m['accuracy']:.4f}, contact accuracy {m['contact_accuracy']:.4f}, "
        f"confusion {m['confusion_matrix']}",
    )


@main.command()
@click.option("--model", "model_ref", required=True, help="NAME, NAME@VERSION or NAME@champion.")
@click.option("--dataset", "dataset_ref", required=True, help="NAME or NAME@VERSION.")
@click.option("--split", type=click.Choice(["test", "all"]), default="test", show_default=True)
@common
def evaluate(
    settings: Settings, output: Output, model_ref: str, dataset_ref: str, split: str
) -> None:
    """Score a registered model on a dataset version without retraining."""
    from .services.training import evaluate_model

    name, version = _dataset_ref(dataset_ref)
    ws = Workspace(settings)
    try:
        result = evaluate_model(ws, model_ref, name, version, split)
    finally:
        ws.close()
    m = result["metrics"]
    output.emit(
        result,
        f"{result['model']} v{result['version']} on {name}@{result['dataset_version']} "
        f"({split}): accuracy {m['accuracy']:.4f}, contact accuracy "
        f"{m['contact_accuracy']:.4f}, confusion {m['confusion_matrix']}",
    )


@main.command()
@click.option("--dataset", "dataset_ref", required=True, help="NAME or NAME@VERSION.")
@click.option("--arch", "archs", default="conv1d,conv2d,facenet", show_default=True)
@click.option("--loss", "losses", default="triplet,pairwise,magnet,ce", show_default=True)
@click.option("--seeds", type=click.IntRange(min=1), default=3, show_default=True)
@click.option(
    "--target", type=click.Choice(["3class", "5class"]), default="3class", show_default=True
)
@click.option("--epochs", type=click.IntRange(min=1), default=30, show_default=True)
@common
def sweep(
    settings: Settings,
    output: Output,
    dataset_ref: str,
    archs: str,
    losses: str,
    seeds: int,
    target: str,
    epochs: int,
) -> None:
    """Train the grid of architectures × objectives × seeds (on Ray when configured)."""
    from .services.sweep import grid, run_sweep

    name, version = _dataset_ref(dataset_ref)
    configs = grid(archs.split(","), losses.split(","), seeds, target, epochs)
    ws = Workspace(settings)
    bar = tqdm(
        total=len(configs),
        unit="model",
        file=sys.stderr,
        disable=not sys.stderr.isatty(),
        leave=False,
    )

    def show(result: dict) -> None:
        bar.update(1)
        r = result["recipe"]
        output.emit(
            result,
            f"{r['arch']:8s} {r['loss']:9s} seed {r['seed']}: v{result['version']} "
            f"accuracy {result['metrics']['accuracy']:.4f} ({result['train_seconds']:.0f} s)",
        )

    try:
        _, table = run_sweep(ws, name, version, configs, show)
    finally:
        bar.close()
        ws.close()
    if output.as_json:
        output.emit({"table": table}, "")
        return
    click.echo(f"{'':18s} {'accuracy (mean ± std)':>24s} {'contact':>8s} {'train s':>8s}")
    for row in table:
        click.echo(
            f"{row['arch']:8s} {row['loss']:9s} {row['accuracy_mean']:15.4f} ± "
            f"{row['accuracy_std']:.4f} {row['contact_accuracy_mean']:8.4f} "
            f"{row['train_seconds_mean']:8.1f}"
        )
