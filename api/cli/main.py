"""The ``contactlab`` group and what every command shares: options, output, the workspace.

Every command takes ``--data-dir`` and ``--json``. Bad input exits 2 with a one-line reason on
stderr, other failures exit 1: ``ContactlabGroup`` decides, from the one error table of
``api.services.errors`` that also gives the HTTP statuses.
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
from tqdm import tqdm

from ingest import RunIngest

from ..services.errors import exit_code
from ..services.errors import one_line as error_line
from ..services.settings import Settings
from ..services.workspace import Workspace


class ContactlabGroup(click.Group):
    """Maps domain errors to exit codes in one place."""

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except click.BadParameter as err:  # a bad option, found by click or by the command
            click.echo(f"contactlab: error: {one_line(err)}", err=True)
            sys.exit(2)
        except (click.exceptions.Exit, click.exceptions.Abort, click.ClickException):
            raise
        except Exception as err:
            code = exit_code(err)
            prefix = "error" if code == 2 else f"failed: {type(err).__name__}"
            click.echo(f"contactlab: {prefix}: {one_line(err)}", err=True)
            sys.exit(code)


def one_line(err: BaseException) -> str:
    """The error's reason on one line (click's own message for a bad option)."""
    return error_line(
        click.ClickException(err.message) if isinstance(err, click.BadParameter) else err
    )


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


def with_workspace(func: Callable[..., Any]) -> Callable[..., Any]:
    """``common``, and the data dir's Workspace as ``ws``, closed however the command ends."""

    @common
    @functools.wraps(func)
    def wrapper(settings: Settings, output: Output, **kwargs: Any) -> Any:
        ws = Workspace(settings)
        try:
            return func(ws=ws, output=output, **kwargs)
        finally:
            ws.close()

    return wrapper


def progress_bar(job: RunIngest) -> Callable[[int], None] | None:
    """A tqdm bar of messages on stderr when it is a terminal; nothing otherwise."""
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


def dataset_ref(text: str) -> tuple[str, int | None]:
    """``NAME`` or ``NAME@VERSION``."""
    name, _, version = text.partition("@")
    if version and not version.isdigit():
        raise click.BadParameter(f"bad dataset version in {text!r}; use NAME or NAME@VERSION")
    return name, int(version) if version else None


def choice(names: tuple[str, ...]) -> click.Choice:
    """A click choice from one of the vocabularies, so options never drift from them."""
    return click.Choice(list(names))


@click.group(cls=ContactlabGroup)
@click.version_option(package_name="contactlab")
def main() -> None:
    """Panda robot logs to labelled contact windows and contact-detection models."""
