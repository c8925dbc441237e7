"""`wavebench serve` runs its consumers in processes of their own (two by default, one of them doing
the housekeeping), below the server's priority, and never lets them outlive the server (not even
a server killed with SIGKILL)."""

from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path

import psutil
from processes import serve_process

WAVEBENCH = Path(sys.executable).with_name("wavebench")


def _consumers_of(server: psutil.Process, n: int, deadline_s: float = 60.0) -> list[psutil.Process]:
    deadline = time.monotonic() + deadline_s
    while time.monotonic() < deadline:
        found = [child for child in server.children() if "--server-consumer" in child.cmdline()]
        if len(found) >= n:
            return found
        time.sleep(0.05)
    raise AssertionError(f"the server started fewer than {n} consumers")


def test_the_consumers_run_beside_the_server_at_lower_priority_and_die_with_it(tmp_path, pick_port) -> None:
    env = {k: v for k, v in os.environ.items() if not k.startswith("WAVEBENCH_")} | {"WAVEBENCH_REPRODUCE": "false"}
    with serve_process([str(WAVEBENCH), "serve", "--data", str(tmp_path / "data")], port=pick_port(), cwd=tmp_path,
                       env=env, log=tmp_path / "serve.log") as _url:
        (server,) = [p for p in psutil.process_iter(["cmdline"])
                     if p.info["cmdline"] and "serve" in p.info["cmdline"] and str(tmp_path / "data") in p.info["cmdline"]]
        consumers = _consumers_of(server, 2)
        assert len(consumers) == 2
        assert sorted("--housekeeping" in c.cmdline() for c in consumers) == [False, True]
        # Each consumer lowers its own priority as its command starts: wait for that, boundedly.
        deadline = time.monotonic() + 60
        lowered = min(19, server.nice() + 10)  # nice(2) stops at 19
        while any(c.nice() != lowered for c in consumers) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert [c.nice() for c in consumers] == [lowered] * 2
        os.kill(server.pid, signal.SIGKILL)
        server.wait(30)
        for consumer in consumers:
            assert consumer.wait(30) is not None or not consumer.is_running()


def test_spool_files_a_killed_server_left_are_removed_when_the_next_one_starts(tmp_path, pick_port) -> None:
    spool = tmp_path / "data" / "spool"
    spool.mkdir(parents=True)
    (spool / "upload-left-by-a-killed-server").write_bytes(b"x" * 1024)
    env = {k: v for k, v in os.environ.items() if not k.startswith("WAVEBENCH_")} | {"WAVEBENCH_REPRODUCE": "false"}
    with serve_process([str(WAVEBENCH), "serve", "--data", str(tmp_path / "data"), "--no-consumer"],
                       port=pick_port(), cwd=tmp_path, env=env, log=tmp_path / "serve.log"):
        assert list(spool.glob("upload-*")) == []
