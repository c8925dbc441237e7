"""The `wavebench` command line.

Each sub-command lives in its own module under ``wavebench/commands/`` and adds itself with
``register(app)``; heavy imports happen inside the commands so that ``--help`` stays instant.
"""

from __future__ import annotations

import importlib

import typer

from wavebench import __version__, exit_codes
from wavebench.core.errors import WavebenchError

#: Sub-command modules in the order ``--help`` lists them.
COMMANDS = (
    "simulate",
    "stability",
    "kpis",
    "submit",
    "runs",
    "status",
    "download",
    "serve",
    "worker",
    "reprocess",
    "energy",
    "token",
    "study",
    "demo",
)

app = typer.Typer(
    name="wavebench",
    help=(
        "Simulate stop-and-go traffic waves, smooth them with sparse automated vehicles, and rank "
        "the controllers by fleet fuel economy.\n\n"
        "Typical first steps:\n\n"
        "  wavebench simulate ring-22-v1 --out ring.parquet\n\n"
        "  wavebench kpis ring.parquet --scenario ring-22-v1\n\n"
        "  wavebench demo --quick"
    ),
    no_args_is_help=True,
    add_completion=False,
    rich_markup_mode=None,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"wavebench {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version."),
) -> None:
    """wavebench command line."""


for _name in COMMANDS:
    try:
        _module = importlib.import_module(f"wavebench.commands.{_name}")
    except ModuleNotFoundError as exc:  # a command whose module is not written yet
        if exc.name != f"wavebench.commands.{_name}":
            raise
        continue
    _module.register(app)


def main() -> None:
    """Console entry point: a :class:`~wavebench.core.errors.WavebenchError` no command handled
    (a bad energy-model family file, say) is one line on stderr and exit status 1, not a traceback."""
    try:
        app()
    except WavebenchError as exc:
        typer.echo(f"error: {exc.message}", err=True)
        raise SystemExit(exit_codes.FAILED) from None


if __name__ == "__main__":
    main()
