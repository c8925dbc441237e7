"""`wavebench token`: API tokens of the embedded leaderboard: create (optionally expiring), list, revoke."""

from __future__ import annotations

from pathlib import Path

import typer

from wavebench import exit_codes
from wavebench.options import DATA_HELP, JSON_HELP, print_json, token_expiry

token_app = typer.Typer(
    help=("Create, list and revoke API tokens (stored hashed in the data directory; the server reads "
          "them on every request, so a revoked or expired token stops working at once).\n\n"
          "Example:\n\n"
          "  wavebench token create --name alice --expires-in 30d"),
    no_args_is_help=True,
)

_DATA = typer.Option(None, "--data", help=DATA_HELP)
_JSON = typer.Option(False, "--json", help=JSON_HELP)


def _store(data: Path | None):
    from wavebench.options import private_files
    from wavebench.pipeline.settings import load_settings
    from wavebench.web.auth import TokenStore

    private_files()
    return TokenStore.in_data_dir(load_settings(data_dir=data).data_dir)


@token_app.command("create")
def create(
    name: str = typer.Option(..., "--name", help="Who holds the token; recorded as the runs' submitter."),
    admin: bool = typer.Option(False, "--admin", help="May mark baselines, re-process and delete runs."),
    expires_in: str | None = typer.Option(None, "--expires-in",
                                          help="Stop working after this long: 30d, 12h, 90m, 2w (default: never)."),
    expires: str | None = typer.Option(None, "--expires",
                                       help="Stop working at this UTC date or time: 2027-01-01 (its midnight) or "
                                            "2027-01-01T12:00:00Z (default: never)."),
    data: Path | None = _DATA,
    as_json: bool = _JSON,
) -> None:
    """Create a token and print it (it is shown only this once).

    Examples:

      TOKEN=$(wavebench token create --name alice)

      wavebench token create --name ci --expires-in 30d --json

      wavebench token create --name admin --admin --expires 2027-01-01
    """
    from wavebench.core.errors import InvalidInput

    expiry = token_expiry(expires_in, expires)
    try:
        token = _store(data).create(name, admin=admin, expires_at=expiry)
    except InvalidInput as exc:
        raise typer.BadParameter(exc.message, param_hint="--name") from None
    if as_json:
        print_json({"name": name.strip(), "admin": admin, "token": token,
                    "expires_at": expiry.isoformat() if expiry else None})
    else:
        typer.echo(token)


@token_app.command("list")
def list_tokens(
    all_: bool = typer.Option(False, "--all", help="Also list revoked and expired tokens."),
    data: Path | None = _DATA,
    as_json: bool = _JSON,
) -> None:
    """List the token holders, one per line: name, role, state, expiry (the tokens themselves are not stored).

    Examples:

      wavebench token list

      wavebench token list --all --json
    """
    tokens = [t for t in _store(data).tokens() if all_ or t.state() == "active"]
    if as_json:
        print_json([t.to_dict() for t in tokens])
        return
    for t in tokens:
        expiry = f"expires {t.expires_at.isoformat()}" if t.expires_at else "no expiry"
        typer.echo(f"{t.name}\t{'admin' if t.admin else 'submitter'}\t{t.state()}\t{expiry}")


@token_app.command("revoke")
def revoke(
    name: str = typer.Argument(..., help="The holder whose tokens stop working (every token of that name)."),
    data: Path | None = _DATA,
    as_json: bool = _JSON,
) -> None:
    """Revoke every token of NAME; the server answers 401 "revoked" to them from the next request on.

    Exit status 1 when NAME holds no token that is not revoked already.

    Example:

      wavebench token revoke alice
    """
    count = _store(data).revoke(name)
    if as_json:
        print_json({"name": name, "revoked": count})
    elif count:
        typer.echo(f"revoked {count} token(s) of {name}")
    if not count:
        typer.echo(f"error: {name!r} holds no token that is not revoked already (`wavebench token list --all`)",
                   err=True)
        raise typer.Exit(exit_codes.FAILED)


def register(app: typer.Typer) -> None:
    app.add_typer(token_app, name="token")
