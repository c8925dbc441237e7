"""A small client of the leaderboard's HTTP API: upload a run, read it, wait for it, download it.

`wavebench submit`, `wavebench download`, the demo, the parameter studies and notebooks
(``wavebench.Client``, docs/python.md) all talk to a server through this one client, so uploads
and downloads are streamed and errors are read from the API's one error shape in one place.
pandas and pyarrow are imported by the methods that return tables, not by ``import``.
"""

from __future__ import annotations

import os
import tempfile
import time
import zlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import httpx

from wavebench.web.paths import API_PREFIX

if TYPE_CHECKING:
    import pandas as pd

#: Run statuses after which a run changes no more.
FINAL = ("done", "rejected", "failed")

#: [bytes] upload chunk: large enough for throughput, small enough for a smooth progress bar.
CHUNK = 256 * 1024

#: Formats a result table can be downloaded in, and their file extensions.
TABLE_FORMATS = ("parquet", "csv", "json")

#: The distribution leaderboards are ranked under by default (``wavebench.energy.distributions``;
#: named here so that the client need not import the energy models).
DEFAULT_DISTRIBUTION = "fleet-mix-v1"


class ApiError(RuntimeError):
    """The server answered with an error; ``str()`` is the API's message with its problems."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status


def error_text(response: httpx.Response) -> str:
    """The API's error shape as text: status, code, message and one line per problem."""
    try:
        err = response.json()["error"]
    except (ValueError, KeyError, TypeError):
        return f"HTTP {response.status_code}: {response.text[:300]}"
    lines = [f"HTTP {response.status_code} {err['code']}: {err['message']}"]
    for p in err.get("problems", []):
        where = ", ".join(str(v) for v in (p.get("file"), p.get("row") and f"row {p['row']}",
                                            p.get("column") and f"column {p['column']!r}") if v)
        lines.append(f"  - {where + ': ' if where else ''}{p['message']}")
    return "\n".join(lines)


class Client:
    """One server, one token.

    Args:
        url: the server's base URL, e.g. ``http://127.0.0.1:8000``.
        token: an API token (``wavebench token create``); reading needs none.
        timeout_s: [s] timeout of one HTTP request (an upload is one request).
    """

    def __init__(self, url: str, token: str | None = None, timeout_s: float = 600.0) -> None:
        if not url.startswith(("http://", "https://")):
            raise ValueError(f"URL {url!r} must start with http:// or https://")
        self.url = url.rstrip("/")
        headers = {"Accept": "application/json"}
        if token:
            headers["Authorization"] = f"Bearer {token}"
        self._http = httpx.Client(base_url=self.url, timeout=timeout_s, headers=headers)

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._http.close()

    def _json(self, response: httpx.Response):
        if response.status_code >= 400:
            raise ApiError(response.status_code, error_text(response))
        return response.json()

    def get(self, path: str, **params):
        """``GET path`` (from the server's root, e.g. ``f"{API_PREFIX}/scenarios"``) as JSON; raises
        :class:`ApiError` on an error answer."""
        return self._json(self._http.get(path, params=params or None))

    def upload(self, path: Path, query: list[tuple[str, str]],
               on_chunk: Callable[[int], None] | None = None, compress: bool | None = None) -> dict:
        """Stream ``path`` as the body of ``POST /api/v1/runs``; returns the 202 answer.

        Args:
            path: the trajectory file.
            query: metadata fields (``scenario_id``, ``controller``, ``param`` ...), repeatable.
            on_chunk: called with each chunk's size in bytes (of the file, before compression),
                e.g. to advance a progress bar.
            compress: gzip the body on the way (the server reads ``.gz`` files as they are, so
                nothing is decompressed before it is read) and add ``.gz`` to the ``filename``
                field. None (the default): for text files (CSV, XML), which shrink several times;
                Parquet and files already compressed go as they are.
        """
        if compress is None:
            compress = should_compress(path)

        def body() -> Iterator[bytes]:
            packer = zlib.compressobj(WIRE_GZIP_LEVEL, zlib.DEFLATED, 16 + zlib.MAX_WBITS) if compress else None
            with path.open("rb") as fh:
                while chunk := fh.read(CHUNK):
                    if on_chunk is not None:
                        on_chunk(len(chunk))
                    if packer is None:
                        yield chunk
                    elif packed := packer.compress(chunk):
                        yield packed
            if packer is not None:
                yield packer.flush()

        headers = {"Content-Type": "application/octet-stream"}
        if compress:  # the compressed length is known only at the end: a chunked body
            query = [(k, f"{v}.gz" if k == "filename" else v) for k, v in query]
        else:
            headers["Content-Length"] = str(path.stat().st_size)
        response = self._http.post(f"{API_PREFIX}/runs", params=query, content=body(), headers=headers)
        if response.status_code != 202:
            raise ApiError(response.status_code, error_text(response))
        return response.json()

    def run(self, run_id: str) -> dict | None:
        """The run's status and KPIs, or None when the server has no such run."""
        response = self._http.get(f"{API_PREFIX}/runs/{run_id}")
        return None if response.status_code == 404 else self._json(response)

    def wait(self, run_id: str, timeout_s: float = 600.0, poll_s: float = 0.5) -> dict:
        """Poll the run until its status is final or ``timeout_s`` [s] passed; returns the run."""
        deadline = time.monotonic() + timeout_s
        while True:
            run = self.get(f"{API_PREFIX}/runs/{run_id}")
            if run.get("status") in FINAL or time.monotonic() >= deadline:
                return run
            time.sleep(min(poll_s, max(0.0, deadline - time.monotonic())))  # polling is the API's protocol

    # --- the notebook side: submit, status, tables, leaderboard -------------------------------

    def submit(self, path: str | Path, *, scenario: str | None = None, controller: str | None = None,
               params: Mapping[str, Any] | None = None, penetration: float | None = None, seed: int | None = None,
               engine: str | None = None, notes: str | None = None, baseline: bool = False,
               wait: bool = False, timeout_s: float = 600.0) -> dict:
        """Upload one trajectory file; returns the 202 answer (``run_id``, ``status``, ``status_url``),
        or with ``wait=True`` the run once its status is final (:meth:`wait`).

        A file written by wavebench carries its provenance, so the metadata may be left out; a value
        given must agree with the file.

        Raises:
            ApiError: the server refused the upload (message in the API's error shape).
        """
        path = Path(path)
        query = [("filename", path.name)]
        query += [(name, str(value)) for name, value in (("scenario_id", scenario), ("controller", controller),
                                                         ("engine", engine), ("notes", notes)) if value]
        if penetration is not None:
            query.append(("penetration", repr(float(penetration))))
        if seed is not None:
            query.append(("seed", str(int(seed))))
        query += [("param", f"{k}={v}") for k, v in (params or {}).items()]
        if baseline:
            query.append(("is_baseline", "true"))
        accepted = self.upload(path, query)
        return self.wait(accepted["run_id"], timeout_s) if wait else accepted

    def status(self, run_id: str) -> str:
        """The run's status: queued, processing, done, rejected or failed.

        Raises:
            ApiError: 404 for a run the server does not know.
        """
        return self.get(f"{API_PREFIX}/runs/{run_id}")["status"]

    def tables(self, run_id: str) -> list[str]:
        """Names of a done run's result tables (empty before it is done)."""
        return list(self.get(f"{API_PREFIX}/runs/{run_id}").get("tables", []))

    def table(self, run_id: str, name: str) -> pd.DataFrame:
        """One result table of a done run as a pandas DataFrame (fetched as Parquet).

        Raises:
            ApiError: 404 naming the table when the run has no such table.
        """
        import io

        import pyarrow.parquet as pq

        response = self._http.get(f"{API_PREFIX}/runs/{run_id}/tables/{name}", params={"format": "parquet"})
        if response.status_code != 200:
            raise ApiError(response.status_code, error_text(response))
        return pq.read_table(io.BytesIO(response.content)).to_pandas()

    def download_table(self, run_id: str, name: str, dest: str | Path, format: str = "parquet") -> Path:  # noqa: A002
        """Stream one result table to ``dest`` (a file; written whole or not at all); returns it.

        Raises:
            ApiError: no such run or table, or the run is not done.
            ValueError: an unknown format.
        """
        if format not in TABLE_FORMATS:
            raise ValueError(f"unknown format {format!r}; use one of {', '.join(TABLE_FORMATS)}")
        dest = Path(dest)
        with self._http.stream("GET", f"{API_PREFIX}/runs/{run_id}/tables/{name}",
                               params={"format": format}) as response:
            if response.status_code != 200:
                response.read()
                raise ApiError(response.status_code, error_text(response))
            fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", dir=dest.parent)
            try:
                with os.fdopen(fd, "wb") as fh:
                    for chunk in response.iter_bytes(CHUNK):
                        fh.write(chunk)
                os.replace(tmp, dest)
            except BaseException:
                Path(tmp).unlink(missing_ok=True)
                raise
        return dest

    def download(self, run_id: str, tables: Sequence[str] | None = None, *, out: str | Path | None = None,
                 format: str = "parquet") -> dict:  # noqa: A002
        """A done run's result tables: every one, or those named in ``tables``.

        Args:
            run_id: the run.
            tables: table names (``RunView.tables``); all of the run's when None.
            out: a directory to write ``<table>.<format>`` files into (created if missing); without it
                the tables are returned as DataFrames.
            format: parquet, csv or json (files only; DataFrames are always fetched as Parquet).

        Returns:
            Table name -> DataFrame, or table name -> the file written.

        Raises:
            ApiError: an unknown run or table, or a run that is not done (404 naming its status).
        """
        run = self.get(f"{API_PREFIX}/runs/{run_id}")
        if run.get("status") != "done":
            raise ApiError(404, f"run {run_id!r} has no results (status {run.get('status')})")
        known = list(run.get("tables", []))
        wanted = list(tables) if tables is not None else known
        unknown = [t for t in wanted if t not in known]
        if unknown:
            raise ApiError(404, f"run {run_id!r} has no table {', '.join(map(repr, unknown))}; its tables: "
                                f"{', '.join(known)}")
        if out is None:
            return {name: self.table(run_id, name) for name in wanted}
        directory = Path(out)
        directory.mkdir(parents=True, exist_ok=True)
        return {name: self.download_table(run_id, name, directory / f"{name}.{format}", format) for name in wanted}

    def leaderboard(self, scenario: str, distribution: str = DEFAULT_DISTRIBUTION, *,
                    rows: str = "entries") -> pd.DataFrame:
        """A scenario's leaderboard as a DataFrame, best first.

        Args:
            scenario: scenario id.
            distribution: vehicle distribution id it is ranked under.
            rows: ``"entries"`` (one row per configuration; an interval ``x`` is the columns ``x.value``,
                ``x.low``, ``x.high``, ``x.n``) or ``"runs"`` (the ranked runs' KPI rows).
        """
        import pandas as pd

        if rows not in ("entries", "runs"):
            raise ValueError(f"rows must be 'entries' or 'runs', got {rows!r}")
        # no-cache: the ranking of the catalog as it is now, with a run that just finished, not the
        # body a re-render in progress replaces (what a burst of readers is given meanwhile)
        board = self._json(self._http.get(f"{API_PREFIX}/leaderboard/{scenario}", params={"distribution": distribution},
                                          headers={"Cache-Control": "no-cache"}))
        return pd.json_normalize(board["entries"] if rows == "entries" else board["rows"])


#: zlib level of the gzip a text upload is sent as: level 1 compresses at about 100 MB/s, far above
#: what a network carries, for most of the gain (a trajectory CSV to a quarter or less).
WIRE_GZIP_LEVEL = 1


def should_compress(path: Path) -> bool:
    """Whether :meth:`Client.upload` gzips ``path`` by default: a text file (not Parquet, not
    already gzip)."""
    with Path(path).open("rb") as fh:
        head = fh.read(4)
    return bool(head) and head != b"PAR1" and head[:2] != b"\x1f\x8b"


def upload_with_progress(client: Client, file: Path, query: list[tuple[str, str]], progress: bool = True) -> dict:
    """Stream ``file`` to the server with a progress bar; returns the 202 answer.

    Raises:
        wavebench.client.ApiError: the server refused the upload (message in the API's error shape).
    """
    # rich only when a command shows a bar: notebooks and scripts import the client without it.
    from rich.progress import BarColumn, DownloadColumn, Progress, TransferSpeedColumn

    with Progress("[progress.description]{task.description}", BarColumn(), DownloadColumn(),
                  TransferSpeedColumn(), disable=not progress, transient=True) as bar:
        task = bar.add_task(f"uploading {file.name}", total=file.stat().st_size)
        return client.upload(file, query, on_chunk=lambda n: bar.update(task, advance=n))
