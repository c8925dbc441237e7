"""Results out: a run's result tables as Parquet, CSV or JSON, and a leaderboard as CSV.

``GET /runs/{run_id}/tables/{name}`` serves any table the run page lists (``RunView.tables``),
chosen by ``?format=`` or by the ``Accept`` header. Parquet is the stored object itself, sent in
chunks; CSV and JSON are written one Parquet row group at a time, so no whole table is ever held
as text. ``GET /leaderboard/{scenario_id}/entries.csv`` and ``.../runs.csv`` are the leaderboard's
JSON (:func:`wavebench.web.views.leaderboard`, the same function) flattened to one row per entry
or per ranked run.

A CSV is opened in spreadsheets, which evaluate a cell that starts with ``= + - @``, a tab or a
carriage return as a formula. Text cells here can hold what a submitter typed (controller,
parameters, submitter names, vehicle ids of an uploaded file), so every text cell that starts so
is written with a leading ``'`` (OWASP's "CSV injection" advice); numbers are left as numbers.

The writers (:func:`csv_chunks`, :func:`json_chunks`, :func:`write_table`) are used by
``wavebench kpis --out`` and the Python API too, so a file written locally and one downloaded
are the same bytes.
"""

from __future__ import annotations

import csv
import io
import json
import math
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, Literal

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
from fastapi import APIRouter, Query, Request
from fastapi.responses import StreamingResponse

from wavebench.core.errors import InvalidInput, NotFound, WavebenchError
from wavebench.energy.distributions import DEFAULT_DISTRIBUTION
from wavebench.pipeline import keys
from wavebench.pipeline.service import Pipeline
from wavebench.web import views
from wavebench.web.deps import PipelineDep

Format = Literal["parquet", "csv", "json"]

#: Formats a table is served in, with their media types and file extensions.
MEDIA_TYPES: dict[str, str] = {"parquet": "application/vnd.apache.parquet", "csv": "text/csv; charset=utf-8",
                               "json": "application/json"}
EXTENSIONS: dict[str, str] = {"parquet": "parquet", "csv": "csv", "json": "json"}

#: ``Accept`` media types and the format each asks for (``*/*`` and none: Parquet, the stored form).
_ACCEPTED: dict[str, str] = {"application/vnd.apache.parquet": "parquet", "application/x-parquet": "parquet",
                             "application/octet-stream": "parquet", "text/csv": "csv", "application/json": "json",
                             "*/*": "parquet", "application/*": "parquet", "text/*": "csv"}

#: Leading characters a spreadsheet reads as the start of a formula.
FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r")
_FORMULA_PATTERN = r"^[=+\-@\t\r]"

#: [bytes] chunk of a streamed Parquet object.
CHUNK = 256 * 1024
#: Rows written per CSV / JSON chunk of a row group.
BATCH_ROWS = 16_384


class NotAcceptable(WavebenchError):
    """No format the client accepts (``Accept``) is one the route serves."""

    status, code = 406, "not_acceptable"


# --- neutralising text cells --------------------------------------------------------------------

def neutralise(text: str) -> str:
    """``text`` with a leading ``'`` when a spreadsheet would read it as a formula."""
    return "'" + text if text.startswith(FORMULA_STARTS) else text


def neutralise_batch(batch: pa.RecordBatch) -> pa.RecordBatch:
    """Every text column of ``batch`` with :func:`neutralise` applied, vectorised."""
    columns = []
    for field, column in zip(batch.schema, batch.columns, strict=True):
        if pa.types.is_dictionary(field.type):
            column = column.cast(field.type.value_type)
        if pa.types.is_string(column.type) or pa.types.is_large_string(column.type):
            risky = pc.fill_null(pc.match_substring_regex(column, _FORMULA_PATTERN), False)
            column = pc.if_else(risky, pc.binary_join_element_wise("'", column, ""), column)
        columns.append(column)
    return pa.RecordBatch.from_arrays(columns, names=batch.schema.names)


# --- table writers ------------------------------------------------------------------------------

def _batches(source: pq.ParquetFile | pa.Table) -> Iterator[pa.RecordBatch]:
    if isinstance(source, pa.Table):
        yield from source.to_batches(max_chunksize=BATCH_ROWS)
    else:
        yield from source.iter_batches(batch_size=BATCH_ROWS)


class _Sink(io.RawIOBase):
    """A writable stream that keeps what was written until :meth:`take` hands it out."""

    def __init__(self) -> None:
        self._parts: list[bytes] = []

    def writable(self) -> bool:
        return True

    def write(self, b) -> int:
        self._parts.append(bytes(b))
        return len(b)

    def take(self) -> bytes:
        out, self._parts = b"".join(self._parts), []
        return out


def csv_chunks(source: pq.ParquetFile | pa.Table) -> Iterator[bytes]:
    """A table as CSV (header, then one line per row), text cells neutralised, a batch at a time."""
    sink = _Sink()
    schema = source.schema_arrow if isinstance(source, pq.ParquetFile) else source.schema
    plain = pa.schema([f.with_type(f.type.value_type) if pa.types.is_dictionary(f.type) else f for f in schema])
    with pacsv.CSVWriter(sink, plain.remove_metadata()) as writer:
        for batch in _batches(source):
            writer.write_batch(neutralise_batch(batch))
            yield sink.take()
    if tail := sink.take():
        yield tail


def _finite_or_null(column: pa.Array) -> pa.Array:
    if pa.types.is_floating(column.type):
        return pc.if_else(pc.is_finite(column), column, pa.scalar(None, column.type))
    return column


def json_chunks(source: pq.ParquetFile | pa.Table) -> Iterator[bytes]:
    """A table as a JSON array of records, a batch at a time; NaN and infinities become null."""
    yield b"["
    first = True
    for batch in _batches(source):
        batch = pa.RecordBatch.from_arrays([_finite_or_null(c) for c in batch.columns], names=batch.schema.names)
        rows = batch.to_pylist()
        if not rows:
            continue
        text = ",".join(json.dumps(r, allow_nan=False, default=str, separators=(",", ":")) for r in rows)
        yield (text if first else "," + text).encode()
        first = False
    yield b"]"


def write_table(table: pa.Table, path: Path, fmt: Format = "parquet") -> Path:
    """Write ``table`` to ``path`` as the server serves it in ``fmt``; returns ``path``."""
    if fmt == "parquet":
        pq.write_table(table, path)
        return path
    chunks = csv_chunks(table) if fmt == "csv" else json_chunks(table)
    with Path(path).open("wb") as fh:
        for chunk in chunks:
            fh.write(chunk)
    return path


def write_json_value(value: Any) -> bytes:
    """A JSON document of ``value`` (a summary); non-finite numbers become null."""
    return json.dumps(_clean(value), indent=2, allow_nan=False).encode()


def _clean(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    return value


# --- choosing the format ------------------------------------------------------------------------

def choose_format(fmt: str | None, accept: str | None) -> str:
    """The format asked for: ``?format=`` first, else the best ``Accept`` type we serve.

    Raises:
        InvalidInput: an unknown ``?format=`` (400).
        NotAcceptable: ``Accept`` admits none of the formats (406).
    """
    if fmt is not None:
        if fmt.lower() not in MEDIA_TYPES:
            raise InvalidInput(f"unknown format {fmt!r}; use one of {', '.join(MEDIA_TYPES)}")
        return fmt.lower()
    if not accept or not accept.strip():
        return "parquet"
    offers = []
    for position, item in enumerate(accept.split(",")):
        media, *params = (p.strip() for p in item.split(";"))
        q = 1.0
        for param in params:
            key, _, value = param.partition("=")
            if key.strip().lower() == "q":
                try:
                    q = float(value)
                except ValueError:
                    q = 0.0
        found = _ACCEPTED.get(media.lower())
        if found is not None and q > 0:
            offers.append((-q, "*" in media, position, found))  # best quality, then specific, then order
    if not offers:
        raise NotAcceptable(f"cannot answer {accept!r}: a table is served as "
                            + ", ".join(v.split(";")[0] for v in MEDIA_TYPES.values())
                            + " (or choose with ?format=parquet|csv|json)")
    return min(offers)[3]


def _disposition(filename: str) -> dict[str, str]:
    safe = "".join(c if c.isalnum() or c in "._-" else "_" for c in filename)
    return {"Content-Disposition": f'attachment; filename="{safe}"'}


# --- a run's tables -----------------------------------------------------------------------------

def table_key(pipeline: Pipeline, run_id: str, name: str) -> str:
    """The store key of a done run's result table; raises NotFound naming the table and the known ones."""
    record = pipeline.get_run(run_id)
    if record.status != "done" or record.energy_version is None:
        raise NotFound(f"run {run_id!r} has no results (status {record.status})")
    known = pipeline.table_names(run_id)
    if name not in known or not keys.is_key_segment(name):
        raise NotFound(f"run {run_id!r} has no table {name!r}; its tables: {', '.join(known)}")
    key = keys.RunKeys(record.metadata.scenario_id, run_id).result(name, record.energy_version,
                                                                   record.query_version)
    if not pipeline.store.exists(key) and name != keys.TRAJECTORIES:  # trajectories may be derived
        raise NotFound(f"run {run_id!r} has no table {name!r} stored")
    return key


class _Opened:
    """A stored table as a local file: the object itself on a local store, a temporary copy otherwise."""

    def __init__(self, pipeline: Pipeline, key: str, run_id: str) -> None:
        store = pipeline.store
        self._tmp: Path | None = None
        if not store.remote and hasattr(store, "root") and store.exists(key):
            self.path = Path(store.root, *key.split("/"))
            return
        spool = Path(pipeline.settings.data_dir) / "spool"
        spool.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(prefix="export-", suffix=".parquet", dir=spool)
        with open(fd, "wb"):
            pass
        self._tmp = self.path = Path(name)
        try:
            if store.exists(key):
                store.download(key, self.path)
            else:  # the per-sample table of a store that keeps KPI tables only (table_key)
                pipeline.derive_trajectories(run_id, self.path)
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        if self._tmp is not None:
            self._tmp.unlink(missing_ok=True)


def _stream(opened: _Opened, fmt: str) -> Iterator[bytes]:
    try:
        if fmt == "parquet":
            with opened.path.open("rb") as fh:
                while chunk := fh.read(CHUNK):
                    yield chunk
            return
        parquet = pq.ParquetFile(opened.path)
        yield from (csv_chunks(parquet) if fmt == "csv" else json_chunks(parquet))
    finally:
        opened.close()


def table_response(pipeline: Pipeline, run_id: str, name: str, fmt: str) -> StreamingResponse:
    """The streamed answer for one table in one format (errors raised before anything is sent)."""
    key = table_key(pipeline, run_id, name)
    opened = _Opened(pipeline, key, run_id)
    try:
        if fmt != "parquet":
            pq.ParquetFile(opened.path)  # a broken object is a 500 now, not a cut-off body
    except BaseException:
        opened.close()
        raise
    headers = {**_disposition(f"{run_id}-{name}.{EXTENSIONS[fmt]}"), "Vary": "Accept"}
    if fmt == "parquet":
        headers["Content-Length"] = str(opened.path.stat().st_size)
    return StreamingResponse(_stream(opened, fmt), media_type=MEDIA_TYPES[fmt], headers=headers)


# --- the leaderboard as CSV ---------------------------------------------------------------------

def _cell(value: Any) -> Any:
    if isinstance(value, str):
        return neutralise(value)
    if isinstance(value, dict | list | tuple):
        return neutralise(json.dumps(value, separators=(",", ":"), sort_keys=True))
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def entry_rows(leaderboard: dict[str, Any]) -> list[dict[str, Any]]:
    """One flat row per ranked entry of a leaderboard's JSON: an interval ``x`` becomes ``x``,
    ``x_low``, ``x_high`` and ``x_n``; the reproduction summary ``reproduction_<state>``; lists and
    mappings (parameters, seeds, run ids, submitters) JSON text. Values as in the JSON."""
    interval_names = {c["name"] for c in leaderboard["columns"] if c["type"] != "bool"}  # flags stay flags
    rows = []
    for entry in leaderboard["entries"]:
        row: dict[str, Any] = {}
        for name, value in entry.items():
            if name in interval_names and (value is None or isinstance(value, dict)):
                value = value or {}
                row.update({name: value.get("value"), f"{name}_low": value.get("low"),
                            f"{name}_high": value.get("high"), f"{name}_n": value.get("n")})
            elif name == "reproduction":
                row.update({f"reproduction_{k}": v for k, v in (value or {}).items()})
            else:
                row[name] = value
        row["distribution_id"] = leaderboard["distribution_id"]
        rows.append(row)
    return rows


def run_rows(leaderboard: dict[str, Any]) -> list[dict[str, Any]]:
    """One flat row per ranked run of a leaderboard's JSON (its stored KPI row), the re-simulation
    check as ``reproduction_state`` and ``reproduction_message``."""
    rows = []
    for raw in leaderboard["rows"]:
        row = {k: v for k, v in raw.items() if k != "reproduction"}
        check = raw.get("reproduction") or {}
        row["reproduction_state"] = check.get("state", "not checked")
        row["reproduction_message"] = check.get("message")
        rows.append(row)
    return rows


def csv_text_chunks(rows: Iterable[dict[str, Any]], columns: list[str]) -> Iterator[bytes]:
    """Rows of plain values as CSV, every text cell neutralised; one chunk per 500 rows."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, extrasaction="ignore", lineterminator="\r\n")
    writer.writeheader()
    for i, row in enumerate(rows, 1):
        writer.writerow({k: _cell(v) for k, v in row.items()})
        if i % 500 == 0:
            yield buf.getvalue().encode()
            buf.seek(0)
            buf.truncate()
    yield buf.getvalue().encode()


def _columns(rows: list[dict[str, Any]], first: Iterable[str] = ()) -> list[str]:
    names = dict.fromkeys(first)
    for row in rows:
        names.update(dict.fromkeys(row))
    return [n for n in names if any(n in r for r in rows)] or list(first)


def leaderboard_csv(pipeline: Pipeline, scenario_id: str, distribution_id: str,
                    what: Literal["entries", "runs"]) -> StreamingResponse:
    """The leaderboard's entries or ranked runs as CSV (raises NotFound as the JSON route does)."""
    board = views.leaderboard(pipeline, scenario_id, distribution_id).model_dump(mode="json")
    if what == "entries":
        rows = entry_rows(board)
        columns = _columns(rows, ("rank", "band_label", "entry_id", "controller", "params", "penetration", "n"))
    else:
        rows = run_rows(board)
        columns = _columns(rows, ("run_id", "entry_id", "controller", "params", "seed"))
    filename = f"leaderboard-{scenario_id}-{distribution_id}-{what}.csv"
    return StreamingResponse(csv_text_chunks(rows, columns), media_type=MEDIA_TYPES["csv"],
                             headers=_disposition(filename))


# --- routes -------------------------------------------------------------------------------------

_TABLE_CONTENT = {"content": {"application/vnd.apache.parquet": {}, "text/csv": {}, "application/json": {}}}
_CSV_CONTENT = {"content": {"text/csv": {}}}


def add_routes(router: APIRouter, responses: dict) -> None:
    """Add ``/runs/{run_id}/tables/{name}`` and the leaderboard CSVs to the API router (API prefix)."""
    errors = {**responses, 404: {**responses.get(404, {}), "description": "no such run or table, or the run is not "
                                                                         "done"},
              400: {"description": "unknown ?format="},
              406: {"description": "the Accept header admits no format served"}}

    @router.get("/runs/{run_id}/tables/{name}", tags=["runs"], response_class=StreamingResponse,
                responses={200: {"description": "the table", **_TABLE_CONTENT}, **errors},
                summary="One result table of a done run, as Parquet, CSV or JSON records",
                description=("Any name of the run's `tables` (its `table_urls`). The format is `?format=` "
                             "(parquet, csv, json) or else the `Accept` header (application/vnd.apache.parquet or "
                             "application/octet-stream, text/csv, application/json); Parquet without either. "
                             "CSV text cells that a spreadsheet would read as a formula start with `'`."))
    def table(request: Request, pipeline: PipelineDep, run_id: str, name: str,
              format: str | None = Query(None, description="parquet, csv or json")) -> StreamingResponse:
        fmt = choose_format(format, request.headers.get("accept"))
        return table_response(pipeline, run_id, name, fmt)

    for what, summary in (("entries", "The ranked entries of a leaderboard as CSV, one row per entry"),
                          ("runs", "The ranked runs of a leaderboard as CSV, one KPI row per run")):
        _add_leaderboard_csv(router, what, summary)


def _add_leaderboard_csv(router: APIRouter, what: Literal["entries", "runs"], summary: str) -> None:
    @router.get(f"/leaderboard/{{scenario_id}}/{what}.csv", tags=["leaderboard"], response_class=StreamingResponse,
                responses={200: {"description": f"the leaderboard's {what}", **_CSV_CONTENT},
                           404: {"description": "unknown scenario or distribution"}},
                summary=summary, name=f"leaderboard_{what}_csv",
                description=("The same leaderboard as `GET /leaderboard/{scenario_id}` (JSON), flattened: an "
                             "interval `x` is the columns `x`, `x_low`, `x_high`, `x_n`; parameters, seeds and "
                             "lists are JSON text. Text cells a spreadsheet would read as a formula (starting "
                             "with = + - @, tab or CR) start with `'`."))
    def leaderboard_export(pipeline: PipelineDep, scenario_id: str,
                           distribution: str = Query(DEFAULT_DISTRIBUTION, description="vehicle distribution id")
                           ) -> StreamingResponse:
        return leaderboard_csv(pipeline, scenario_id, distribution, what)
