"""`wavebench token`: API tokens of the embedded leaderboard."""

from __future__ import annotations

from pathlib import Path

import typer

token_app = typer.Typer(help="Create and list API tokens (stored hashed in the data directory).",
                        no_args_is_help=True)


def _data_dir(data: Path | None) -> Path:
    from wavebench.options import private_files
    from wavebench.pipeline.settings import load_settings

    private_files()
    return load_settings(data_dir=data).data_dir


@token_app.command("create")
def create(
    name: str = typer.Option(..., "--name", help="Who holds the token; recorded as the runs' submitter."),
    admin: bool = typer.Option(False, "--admin", help="May mark baselines, re-process and delete runs."),
    data: Path | None = typer.Option(None, "--data", help="Data directory (default: WAVEBENCH_DATA_DIR)."),
) -> None:
    """Create a token and print it (it is shown only this once)."""
    from wavebench.web.auth import TokenStore

    typer.echo(TokenStore.in_data_dir(_data_dir(data)).create(name, admin=admin))


@token_app.command("list")
def list_tokens(
    data: Path | None = typer.Option(None, "--data", help="Data directory (default: WAVEBENCH_DATA_DIR)."),
) -> None:
    """List token holders (the tokens themselves are not stored)."""
    from wavebench.web.auth import TokenStore

    for p in TokenStore.in_data_dir(_data_dir(data)).names():
        typer.echo(f"{p.name}\t{'admin' if p.admin else 'submitter'}")


def register(app: typer.Typer) -> None:
    app.add_typer(token_app, name="token")
