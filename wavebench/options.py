"""Option parsing shared by the sub-commands."""

from __future__ import annotations

import os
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
