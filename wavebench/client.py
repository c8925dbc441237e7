"""A small client of the leaderboard's HTTP API: upload a run, read it, wait for it.

`wavebench submit`, the demo and the parameter studies all talk to a server through this one
client, so uploads are streamed and errors are read from the API's one error shape in one place.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from pathlib import Path

import httpx

from wavebench.web.paths import API_PREFIX

#: Run statuses after which a run changes no more.
FINAL = ("done", "rejected", "failed")

#: [bytes] upload chunk: large enough for throughput, small enough for a smooth progress bar.
CHUNK = 256 * 1024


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
               on_chunk: Callable[[int], None] | None = None) -> dict:
        """Stream ``path`` as the body of ``POST /api/v1/runs``; returns the 202 answer.

        Args:
            path: the trajectory file.
            query: metadata fields (``scenario_id``, ``controller``, ``param`` ...), repeatable.
            on_chunk: called with each chunk's size in bytes, e.g. to advance a progress bar.
        """

        def body() -> Iterator[bytes]:
            with path.open("rb") as fh:
                while chunk := fh.read(CHUNK):
                    if on_chunk is not None:
                        on_chunk(len(chunk))
                    yield chunk

        response = self._http.post(f"{API_PREFIX}/runs", params=query, content=body(),
                                   headers={"Content-Type": "application/octet-stream",
                                            "Content-Length": str(path.stat().st_size)})
        if response.status_code != 202:
            raise ApiError(response.status_code, error_text(response))
        return response.json()

    def run(self, run_id: str) -> dict | None:
        """The run's status and KPIs, or None when the server has no such run."""
        response = self._http.get(f"{API_PREFIX}/runs/{run_id}")
        return None if response.status_code == 404 else self._json(response)

    def wait(self, run_id: str, timeout_s: float, poll_s: float = 0.5) -> dict:
        """Poll the run until its status is final or ``timeout_s`` [s] passed; returns the run."""
        deadline = time.monotonic() + timeout_s
        while True:
            run = self.get(f"{API_PREFIX}/runs/{run_id}")
            if run.get("status") in FINAL or time.monotonic() >= deadline:
                return run
            time.sleep(poll_s)  # the API has no push channel; polling is its protocol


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
