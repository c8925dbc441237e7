"""Lay the sources out as the wheel does, with links: ``VIEW/wavebench/sim -> SOURCE/sim``, ...

pyproject's ``package-dir`` spreads the one ``wavebench`` package over several top-level folders.
Tools that read a package from one directory (import-linter) and a test that serves an edited copy
of the tree (``tests/web/test_adding_a_kpi.py``) both need it in one place: this view.

Usage: ``python tests/import_view.py SOURCE_ROOT VIEW`` (``make lint-imports`` runs it on the
checkout). The view is rebuilt from scratch each time.
"""

from __future__ import annotations

import shutil
import sys
import tomllib
from pathlib import Path


def build(source: Path, view: Path) -> Path:
    """Make ``view`` a tree of links to ``source``'s folders, laid out as the installed package."""
    source, view = source.resolve(), Path(view)
    dirs = tomllib.loads((source / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    shutil.rmtree(view, ignore_errors=True)
    for package, folder in sorted(dirs.items()):
        target = view.joinpath(*package.split("."))
        target.parent.mkdir(parents=True, exist_ok=True)
        if package == "wavebench":  # the folder of the same name holds the top floor's modules
            target.mkdir()
            for child in (source / folder).iterdir():
                (target / child.name).symlink_to(child)
        else:
            target.symlink_to(source / folder)
    return view


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit("usage: python tests/import_view.py SOURCE_ROOT VIEW")
    build(Path(sys.argv[1]), Path(sys.argv[2]))
