"""`wavebench serve` in a process of its own, for the tests that need a server outside pytest's."""

from __future__ import annotations

import subprocess
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import httpx


@contextmanager
def serve_process(argv: Sequence[str], *, port: int, cwd: Path, env: dict[str, str], log: Path,
                  deadline_s: float = 120.0) -> Iterator[str]:
    """Run ``argv`` (a command line ending in ``serve``'s options, without ``--host``/``--port``) on
    127.0.0.1:``port``; yield its URL once ``/healthz`` answers, stop it afterwards.

    Its output goes to ``log``, which a failed start shows.
    """
    with log.open("w") as out:
        server = subprocess.Popen([*argv, "--host", "127.0.0.1", "--port", str(port)], cwd=cwd, env=env,
                                  stdout=out, stderr=subprocess.STDOUT)
        url = f"http://127.0.0.1:{port}"
        try:
            deadline = time.monotonic() + deadline_s
            while True:
                assert server.poll() is None, log.read_text()
                try:
                    if httpx.get(f"{url}/healthz", timeout=2).status_code == 200:
                        break
                except httpx.TransportError:
                    pass
                assert time.monotonic() < deadline, "the server did not answer /healthz"
                time.sleep(0.1)
            yield url
        finally:
            server.terminate()
            try:
                server.wait(timeout=30)
            except subprocess.TimeoutExpired:
                server.kill()
                server.wait(timeout=30)
