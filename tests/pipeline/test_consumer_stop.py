"""Consumers started beside a server or a study stop when asked (SIGINT: finish the run, then exit),
even when their parent was itself started with SIGINT ignored, as a shell starts a background job
(``wavebench serve ... &``): they used to inherit the ignored signal, sit out the 20 s stop deadline
and be killed, which added 20 s to the end of every study run that way."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

from wavebench.pipeline.consumers import ConsumerProcesses


def _wait_for_lines(log: Path, text: str, n: int, deadline_s: float = 60.0) -> None:
    deadline = time.monotonic() + deadline_s
    while time.monotonic() < deadline:
        if log.exists() and log.read_text().count(text) >= n:
            return
        time.sleep(0.05)
    raise AssertionError(f"fewer than {n} lines with {text!r} in {log}: {log.read_text() if log.exists() else ''}")


def test_consumers_started_with_sigint_ignored_still_stop_on_it(tmp_path) -> None:
    log = tmp_path / "consumers.log"
    env = {k: v for k, v in os.environ.items() if not k.startswith("WAVEBENCH_")} | {"WAVEBENCH_REPRODUCE": "false"}
    consumers = ConsumerProcesses(tmp_path / "data", 2, env, log=log)
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)  # inherited by the children, as from a shell's `&`
    try:
        consumers.start()
    finally:
        signal.signal(signal.SIGINT, previous)
    procs = list(consumers.procs)
    try:
        _wait_for_lines(log, "consuming", 2)  # each has set up its handler and is in its loop
    finally:
        consumers.stop(timeout_s=30)
    # Each exited by itself (0), none was killed at the deadline (-SIGKILL).
    assert [p.returncode for p in procs] == [0, 0], log.read_text()
