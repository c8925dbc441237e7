"""Running the layered queries of ``sql/``: one relation per file, parameters bound, never formatted.

Every file under ``sql/<layer>/<relation>.sql`` holds one ``SELECT`` whose result is the relation of
the same name. A :class:`Step` says which file runs, in which layer, and whether its relation is a
view (recomputed by each reader; no parameters allowed, which DuckDB enforces) or a table
(computed once). The only thing spliced into SQL text is the relation name of a step, which comes
from the fixed run order in code, never from input; values always travel as bound ``$name``
parameters.
"""

from __future__ import annotations

import hashlib
import re
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import duckdb
import pyarrow as pa

from wavebench.sql import SQL_DIR, read

LAYERS = ("staging", "kpi", "leaderboard", "export")
KINDS = ("view", "table")

# Comments and string literals are removed before looking for parameters, so "$5" in a comment or
# a literal never becomes one.
_COMMENT_OR_STRING = re.compile(r"--[^\n]*|'(?:[^']|'')*'")
_PARAMETER = re.compile(r"\$([A-Za-z_][A-Za-z0-9_]*)")
_RELATION_NAME = re.compile(r"^[a-z][a-z0-9_]*$")


@dataclass(frozen=True)
class Step:
    """One relation of the run order.

    Attributes:
        layer: ``staging``, ``kpi`` or ``leaderboard``.
        relation: relation name, equal to the file name without ``.sql``.
        kind: ``view`` or ``table``.
    """

    layer: str
    relation: str
    kind: str = "table"

    def __post_init__(self) -> None:
        if self.layer not in LAYERS:
            raise ValueError(f"Step.layer must be one of {LAYERS}, got {self.layer!r}")
        if self.kind not in KINDS:
            raise ValueError(f"Step.kind must be one of {KINDS}, got {self.kind!r}")
        if not _RELATION_NAME.match(self.relation):
            raise ValueError(f"Step.relation must be a lower-case SQL identifier, got {self.relation!r}")

    @property
    def path(self) -> str:
        """Path of the file relative to the ``sql/`` folder."""
        return f"{self.layer}/{self.relation}.sql"


@dataclass(frozen=True)
class SqlFile:
    """The text of one step's file.

    Attributes:
        step: the step it belongs to.
        text: the ``SELECT`` statement, header comment included.
    """

    step: Step
    text: str

    @cached_property
    def parameters(self) -> tuple[str, ...]:
        """Names of the ``$parameters`` the statement uses, in order of first use."""
        return parameters(self.text)

    def bind(self, values: Mapping[str, Any]) -> dict[str, Any]:
        """The values of exactly this file's parameters.

        Raises:
            KeyError: a parameter the file uses has no value; the message names file and parameter.
        """
        missing = [p for p in self.parameters if p not in values]
        if missing:
            raise KeyError(f"{self.step.path}: no value for parameter(s) {', '.join('$' + p for p in missing)}")
        return {p: values[p] for p in self.parameters}

    @property
    def body(self) -> str:
        """The statement without a trailing semicolon, ready to wrap in ``CREATE ... AS``."""
        return self.text.rstrip().rstrip(";")


def parameters(sql: str) -> tuple[str, ...]:
    """Names of the ``$name`` parameters in ``sql``, ignoring comments and string literals."""
    stripped = _COMMENT_OR_STRING.sub(" ", sql)
    return tuple(dict.fromkeys(_PARAMETER.findall(stripped)))


def load(step: Step, sql_dir: Path = SQL_DIR) -> SqlFile:
    """Read the file of ``step`` from ``sql_dir``.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: a view's file uses parameters (DuckDB cannot store them in a view).
    """
    sql = SqlFile(step, read(step.path, sql_dir))
    if step.kind == "view" and sql.parameters:
        raise ValueError(f"{step.path}: a view cannot take parameters, found {sql.parameters}")
    return sql


def create(con: duckdb.DuckDBPyConnection, sql: SqlFile, values: Mapping[str, Any]) -> float:
    """Create (or replace) the temporary relation of ``sql`` on ``con`` with ``values`` bound.

    Returns:
        The wall time [s] the statement took (a view's is only its definition: its readers pay).

    Raises:
        duckdb.Error: the statement does not bind or fails; the message is prefixed with the file.
    """
    statement = f"CREATE OR REPLACE TEMP {sql.step.kind.upper()} {sql.step.relation} AS\n{sql.body}"
    start = time.perf_counter()
    try:
        con.execute(statement, sql.bind(values) or None)
    except duckdb.Error as exc:
        raise type(exc)(f"{sql.step.path}: {exc}") from exc
    return time.perf_counter() - start


def explain(con: duckdb.DuckDBPyConnection, sql: SqlFile, values: Mapping[str, Any]) -> str:
    """The physical plan of ``sql`` with ``values`` bound; binding errors (unknown columns) raise."""
    try:
        rows = con.execute(f"EXPLAIN {sql.body}", sql.bind(values) or None).fetchall()
    except duckdb.Error as exc:
        raise type(exc)(f"{sql.step.path}: {exc}") from exc
    return "\n".join(str(r[-1]) for r in rows)


def select(con: duckdb.DuckDBPyConnection, sql: SqlFile, values: Mapping[str, Any]) -> pa.Table:
    """Run ``sql`` as a query and return its rows as a pyarrow table."""
    try:
        return con.sql(sql.body, params=sql.bind(values) or None).to_arrow_table()
    except duckdb.Error as exc:
        raise type(exc)(f"{sql.step.path}: {exc}") from exc


def run(con: duckdb.DuckDBPyConnection, steps: Iterable[Step], values: Mapping[str, Any],
        sql_dir: Path = SQL_DIR) -> None:
    """Create every step's relation on ``con`` in order."""
    for step in steps:
        create(con, load(step, sql_dir), values)


def fingerprint(steps: Iterable[Step], sql_dir: Path = SQL_DIR) -> str:
    """First 12 hex digits of the SHA-256 over the steps' paths, kinds and file contents, in order.

    Any edit to a query, or a change of order or kind, gives a new fingerprint, so results computed
    by different queries are never mistaken for each other.
    """
    digest = hashlib.sha256()
    for step in steps:
        digest.update(f"{step.path}\0{step.kind}\0".encode())
        digest.update((Path(sql_dir) / step.path).read_bytes())
        digest.update(b"\0")
    return digest.hexdigest()[:12]
