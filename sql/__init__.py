"""The one home of wavebench's SQL, and its one loader.

Layers, one folder each:

- ``staging/``, ``kpi/``: one run's KPIs on DuckDB, one relation per file (``wavebench.pipeline.kpis``);
- ``leaderboard/``: ranking across runs (``wavebench.pipeline.leaderboard``);
- ``export/``: per-sample results written for cross-run queries (``wavebench.pipeline.trajectories``);
- ``store/``: the SQLite catalog and queue, as named statements (``-- name: <statement>``).

Files are read from the installed package, so a wheel carries them. What a stored result depends
on is hashed into the query version (``wavebench.pipeline.kpis.QUERY_VERSION``).
"""

from __future__ import annotations

import re
from functools import cache
from pathlib import Path

#: The folder of the SQL files (``sql/`` in the repository, ``wavebench/sql/`` in a wheel).
SQL_DIR = Path(__file__).resolve().parent

_HEADER = re.compile(r"^--\s*name:\s*(\w+)\s*$", re.MULTILINE)


def read(path: str, sql_dir: Path = SQL_DIR) -> str:
    """The text of ``<sql_dir>/<path>`` (``path`` like ``kpi/throughput.sql``)."""
    return (Path(sql_dir) / path).read_text(encoding="utf-8")


@cache
def statements(path: str) -> dict[str, str]:
    """The named statements of ``<SQL_DIR>/<path>`` (``store/catalog.sql``), by name.

    Text before the first ``-- name:`` header is the file's purpose comment. A ``schema``
    statement, where present, is run with ``executescript``.

    Raises:
        ValueError: the file has no ``-- name: <statement>`` header.
    """
    parts = _HEADER.split(read(path))
    named = {parts[i]: parts[i + 1].strip() for i in range(1, len(parts), 2)}
    if not named:
        raise ValueError(f"{path} has no '-- name: <statement>' header")
    return named
