"""Option parsing shared by the sub-commands."""

from __future__ import annotations

import os
from datetime import UTC, datetime, timedelta
from pathlib import Path

import typer


def parse_param_pairs(pairs: list[str]) -> dict[str, str]:
    """``["v_des=5", "human.T=1.2"]`` -> ``{"v_des": "5", "human.T": "1.2"}``.

    Raises:
        typer.BadParameter: for an item that is not ``K=V``.
    """
    out: dict[str, str] = {}
    for item in pairs:
        key, sep, value = item.partition("=")
        if not sep or not key.strip() or not value.strip():
            raise typer.BadParameter(f"expected K=V, got {item!r}", param_hint="--param")
        out[key.strip()] = value.strip()
    return out


#: ``--energy-models DIR``: the directory of extra energy-model family files of a command that
#: computes or serves results (``WAVEBENCH_ENERGY_MODELS``; docs/energy-models.md, "Family files").
ENERGY_MODELS_HELP = ("Directory of extra energy-model family files (default: WAVEBENCH_ENERGY_MODELS); "
                      "read once, when the command starts.")
ENERGY_MODELS_ENV = "WAVEBENCH_ENERGY_MODELS"


def use_energy_models(directory: Path | None) -> None:
    """Make ``directory`` the family directory of this process and of the processes it starts.

    Must run before anything imports ``wavebench.energy`` (the commands import it lazily): the
    registry reads ``WAVEBENCH_ENERGY_MODELS`` once, at import.

    Raises:
        typer.BadParameter: the directory does not exist.
    """
    if directory is None:
        return
    if not directory.is_dir():
        raise typer.BadParameter(f"{directory} is not a directory", param_hint="--energy-models")
    os.environ[ENERGY_MODELS_ENV] = str(directory.resolve())


def private_files() -> None:
    """Files this process creates are its owner's only (0600, directories 0700): the data
    directory holds token digests, uploads and results."""
    os.umask(0o077)


#: ``--data DIR`` of every command that reads or writes a data directory: one default for all of
#: them, the pipeline settings' (``WAVEBENCH_DATA_DIR``, else ``./wavebench-data``).
DATA_HELP = "Data directory (default: $WAVEBENCH_DATA_DIR, else ./wavebench-data)."

#: ``--json`` of every command that prints results (docs/cli.md lists each shape).
JSON_HELP = "Print one JSON document on stdout instead of text (shapes in docs/cli.md)."

#: Seconds per unit of ``--expires-in``.
_UNITS = {"s": 1, "m": 60, "h": 3600, "d": 86400, "w": 7 * 86400}


def parse_duration(text: str, param_hint: str = "--expires-in") -> timedelta:
    """``"30d"`` -> 30 days; units s, m, h, d, w (a bare number is seconds).

    Raises:
        typer.BadParameter: not a positive number with one of those units.
    """
    value = text.strip().lower()
    unit = value[-1:] if value[-1:] in _UNITS else "s"
    number = value[:-1] if value[-1:] in _UNITS else value
    try:
        seconds = float(number) * _UNITS[unit]
    except ValueError:
        raise typer.BadParameter(f"expected a duration like 30d, 12h, 90m or 3600s, got {text!r}",
                                 param_hint=param_hint) from None
    if not seconds > 0 or seconds == float("inf"):
        raise typer.BadParameter(f"the duration must be positive, got {text!r}", param_hint=param_hint)
    return timedelta(seconds=seconds)


def parse_moment(text: str, param_hint: str = "--expires") -> datetime:
    """An ISO date (``2027-01-01``, its midnight in UTC) or date-time (UTC when no zone is given).

    Raises:
        typer.BadParameter: not an ISO date or date-time.
    """
    try:
        moment = datetime.fromisoformat(text.strip())
    except ValueError:
        raise typer.BadParameter(f"expected an ISO date like 2027-01-01 or 2027-01-01T12:00:00Z, got {text!r}",
                                 param_hint=param_hint) from None
    return moment if moment.tzinfo else moment.replace(tzinfo=UTC)


def token_expiry(expires_in: str | None, expires: str | None, now: datetime | None = None) -> datetime | None:
    """The expiry of a new token from ``--expires-in`` or ``--expires`` (at most one), or None.

    Raises:
        typer.BadParameter: both given, either malformed, or a moment not in the future.
    """
    if expires_in is not None and expires is not None:
        raise typer.BadParameter("give either --expires-in or --expires, not both", param_hint="--expires")
    now = now or datetime.now(UTC)
    if expires_in is not None:
        return now + parse_duration(expires_in)
    if expires is None:
        return None
    moment = parse_moment(expires)
    if moment <= now:
        raise typer.BadParameter(f"{expires!r} is not in the future", param_hint="--expires")
    return moment


def print_json(doc: object) -> None:
    """``doc`` as indented JSON on stdout: the one way ``--json`` output is written."""
    import json

    typer.echo(json.dumps(doc, indent=2, allow_nan=False, default=str))


#: ``--url`` of every command that talks to a leaderboard server.
URL_DEFAULT = "http://127.0.0.1:8000"
URL_HELP = "Leaderboard base URL."
TOKEN_ENV = "WAVEBENCH_TOKEN"


def connect(url: str, token: str | None = None):
    """A :class:`wavebench.client.Client` of ``url``, or a usage error naming ``--url``."""
    from wavebench.client import Client

    try:
        return Client(url, token, timeout_s=60.0)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--url") from None


def table_console():
    """A rich console for a command's table on stdout: as wide as the terminal, or wide enough not
    to wrap ids when stdout is a pipe or a file."""
    import sys

    from rich.console import Console

    return Console(width=None if sys.stdout.isatty() else 200)


def header(text: str) -> str:
    """A table header (or any text) with rich's markup escaped, so that units such as ``[veh/h]`` stay."""
    from rich.markup import escape

    return escape(text)
