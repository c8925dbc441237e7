"""The floor plan's rules that import-linter cannot see (``make lint-imports`` checks the floors).

An import inside a function hides a dependency from a reader and, between our own modules, is the
usual way an import circle is kept open. So only the front doors import our own modules inside
functions: the command line (each command loads what it runs, so ``wavebench --help`` stays fast)
and the notebook API (``import wavebench`` loads nothing heavy until a function is called); and an import of
another package inside a function (a heavy or optional one: libsumo, dask, matplotlib, boto3) says
why in a comment on its line or on the line above its block of imports.
"""

from __future__ import annotations

import ast
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE_DIRS: dict[str, str] = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]

#: Modules whose functions may import our own modules: the commands people run, the options they
#: share, and the notebook API (``wavebench`` itself, whose names come from ``wavebench.api``).
LAZY_OWN_IMPORTS = ("wavebench.cli", "wavebench.commands", "wavebench.options", "wavebench.api")


def _front_door(name: str) -> bool:
    return name == "wavebench" or name.startswith(LAZY_OWN_IMPORTS)


def _modules() -> list[tuple[str, Path]]:
    """(dotted module name, file) for every module of the distribution, as the wheel lays them out."""
    out = []
    for package, folder in PACKAGE_DIRS.items():
        base = ROOT / folder
        for path in sorted(base.rglob("*.py")):
            rel = path.relative_to(base).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            name = ".".join([package, *parts])
            if package == "wavebench" and parts and f"wavebench.{parts[0]}" in PACKAGE_DIRS:
                continue
            out.append((name, path))
    return out


def _function_imports(path: Path):
    """Every import statement inside a function of ``path`` (at any depth)."""
    tree = ast.parse(path.read_text(), str(path))
    seen = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            for stmt in ast.walk(node):
                if isinstance(stmt, ast.Import | ast.ImportFrom) and stmt.lineno not in seen:
                    seen.add(stmt.lineno)
                    yield stmt


def _says_why(lines: list[str], stmt: ast.stmt) -> bool:
    """A comment on the import's line, or above the block of imports it belongs to."""
    if "#" in lines[stmt.lineno - 1]:
        return True
    i = stmt.lineno - 2
    while i >= 0 and (lines[i].strip().startswith(("from ", "import ")) or not lines[i].strip()
                      or lines[i].strip().endswith(",") or lines[i].strip() == ")"):
        i -= 1
    return i >= 0 and lines[i].strip().startswith("#")


def _imported(stmt: ast.Import | ast.ImportFrom) -> str:
    return stmt.module or "" if isinstance(stmt, ast.ImportFrom) else stmt.names[0].name


def test_every_module_is_found() -> None:
    names = {name for name, _ in _modules()}
    assert {"wavebench.core.trajectory", "wavebench.sim.engine", "wavebench.pipeline.handlers",
            "wavebench.web.app", "wavebench.commands.simulate"} <= names


def test_no_own_import_inside_a_function_below_the_command_line() -> None:
    offenders = []
    for name, path in _modules():
        if _front_door(name):
            continue
        for stmt in _function_imports(path):
            if _imported(stmt).split(".")[0] == "wavebench" or (isinstance(stmt, ast.ImportFrom) and stmt.level):
                offenders.append(f"{path.relative_to(ROOT)}:{stmt.lineno} imports {_imported(stmt)}")
    assert not offenders, "import at the top of the module (a circle means a missing floor):\n" + "\n".join(offenders)


def test_a_lazy_import_of_another_package_says_why() -> None:
    offenders = []
    for name, path in _modules():
        if _front_door(name):
            continue
        lines = path.read_text().splitlines()
        for stmt in _function_imports(path):
            if not _says_why(lines, stmt):
                offenders.append(f"{path.relative_to(ROOT)}:{stmt.lineno} imports {_imported(stmt)}")
    assert not offenders, "say in a comment why this import waits for the call:\n" + "\n".join(offenders)


def test_the_ground_floor_imports_nothing_above_it() -> None:
    for name, path in _modules():
        if not name.startswith("wavebench.core"):
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import | ast.ImportFrom) and _imported(node).startswith("wavebench"):
                assert _imported(node).startswith("wavebench.core"), f"{path}: imports {_imported(node)}"
