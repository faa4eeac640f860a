"""The ``contactlab`` group and what every command shares: options, output, the workspace.

Every command takes ``--data-dir`` and ``--json``. Bad input exits 2 with a one-line reason on
stderr, other failures exit 1: ``ContactlabGroup`` decides, from the one error table of
``api.services.errors`` that also gives the HTTP statuses.
"""

from __future__ import annotations

import functools
import json
import sys
from collections.abc import Callable, Iterator, Mapping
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

JSON_FLAG = "contactlab.json"  # in click's shared ctx.meta once --json is parsed


class ContactlabGroup(click.Group):
    """Maps domain errors to exit codes in one place; with --json, errors are JSON too."""

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except (click.exceptions.Exit, click.exceptions.Abort):
            raise
        except click.ClickException as err:
            # A bad option, found by click or by the command.
            if isinstance(err, click.BadParameter) or ctx.meta.get(JSON_FLAG):
                fail(ctx, err, 2 if isinstance(err, click.BadParameter) else err.exit_code)
            raise
        except Exception as err:
            fail(ctx, err, exit_code(err))


def fail(ctx: click.Context, err: BaseException, code: int) -> None:
    """The one-line reason on stderr (one JSON object with --json), then exit ``code``."""
    reason = one_line(err)
    if ctx.meta.get(JSON_FLAG):
        click.echo(json.dumps({"error": reason, "kind": type(err).__name__}), err=True)
    else:
        prefix = "error" if code == 2 else f"failed: {type(err).__name__}"
        click.echo(f"contactlab: {prefix}: {reason}", err=True)
    sys.exit(code)


def one_line(err: BaseException) -> str:
    """The error's reason on one line (click's own message for a bad option)."""
    if isinstance(err, click.BadParameter):
        return error_line(click.ClickException(err.message))
    if isinstance(err, click.ClickException):
        return error_line(click.ClickException(err.format_message()))
    return error_line(err)


class Output:
    """``--json``: one JSON object per line on stdout and nothing else; otherwise prose.

    Progress bars go to stderr, only when it is a terminal and never with ``--json``.
    """

    def __init__(self, as_json: bool) -> None:
        self.as_json = as_json

    def emit(self, obj: Mapping[str, Any], text: str) -> None:
        click.echo(json.dumps(obj, default=str) if self.as_json else text)

    @property
    def shows_progress(self) -> bool:
        return not self.as_json and sys.stderr.isatty()

    def bar(self, total: float | None, unit: str, desc: str = "") -> tqdm[Any]:
        """A tqdm bar on stderr, disabled (drawing nothing) where no progress is shown."""
        return tqdm(
            total=total,
            unit=unit,
            unit_scale=True,
            desc=desc,
            file=sys.stderr,
            disable=not self.shows_progress,
            leave=False,
        )

    def ingest_bar(self, job: RunIngest) -> Callable[[int], None] | None:
        """For ``ingest_path(progress=...)``: a bar of the log's messages, or None."""
        if not self.shows_progress:
            return None
        update: Callable[[int], None] = self.bar(
            job.info.messages_expected, "msg", job.info.topic
        ).update
        return update

    @contextmanager
    def fraction_bar(self, desc: str) -> Iterator[Callable[[float, str], None]]:
        """A 0-100 % bar fed by (fraction, what) callbacks."""
        bar = self.bar(100, "%", desc)

        def update(fraction: float, what: str) -> None:
            bar.n = round(100 * fraction)
            bar.set_postfix_str(what)
            bar.refresh()

        try:
            yield update
        finally:
            bar.close()

    @contextmanager
    def count_bar(self, total: float, unit: str, desc: str) -> Iterator[Callable[[int], None]]:
        """A bar of ``total`` things fed by (how many more) callbacks."""
        bar = self.bar(total, unit, desc)
        try:
            yield bar.update
        finally:
            bar.close()


def _json_flag(ctx: click.Context, _param: click.Parameter, value: bool) -> bool:
    ctx.meta[JSON_FLAG] = value  # eager: set before any other option can fail
    return value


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
    @click.option(
        "--json",
        "as_json",
        is_flag=True,
        is_eager=True,
        callback=_json_flag,
        help="One JSON object per line on stdout; errors as one JSON object on stderr.",
    )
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


def dataset_ref(text: str) -> tuple[str, int | None]:
    """``NAME`` or ``NAME@VERSION``."""
    name, _, version = text.partition("@")
    if version and not version.isdigit():
        raise click.BadParameter(f"bad dataset version in {text!r}; use NAME or NAME@VERSION")
    return name, int(version) if version else None


def choice(names: tuple[str, ...]) -> click.Choice[str]:
    """A click choice from one of the vocabularies, so options never drift from them."""
    return click.Choice(list(names))


@click.group(cls=ContactlabGroup)
@click.version_option(package_name="contactlab")
def main() -> None:
    """Panda robot logs to labelled contact windows and contact-detection models."""
