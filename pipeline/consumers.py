"""Consumer processes beside the process that serves or submits: ``wavebench worker
--server-consumer`` on a data directory, started and stopped together.

`wavebench serve` and the paper study (its embedded target) run their consumers this way: each
process handles one run at a time, so runs are processed side by side on as many cores, a slow
or hostile run holds up only its own process, and none of them takes the interpreter from the
server's readers or the study's own loop. The first process also does the housekeeping (stale
runs queued for re-processing, unfinished uploads recovered). Each lowers its own priority
(nice +10) as it starts and, on Linux, stops when the process that started it dies, however it
dies (``wavebench worker --parent``).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Mapping
from pathlib import Path


class ConsumerProcesses:
    """``n`` consumer processes on ``data_dir``, their settings from the environment plus ``env``.

    Args:
        data_dir: the pipeline's data directory.
        n: how many processes.
        env: ``WAVEBENCH_*`` (or other) variables set for them on top of this process's.
        log: a file their output (one line per run) is appended to; this process's stderr when None.
    """

    def __init__(self, data_dir: Path, n: int, env: Mapping[str, str] | None = None,
                 log: Path | None = None) -> None:
        if n < 1:
            raise ValueError(f"need at least one consumer, got {n}")
        self.data_dir, self.n, self.log = Path(data_dir), n, log
        self.env = {**os.environ, **(env or {})}
        self.procs: list[subprocess.Popen] = []

    def start(self) -> ConsumerProcesses:
        """Start them (idempotent: a second call starts none while they run)."""
        if not self.procs:
            self.procs = [self._start(housekeeping=k == 0) for k in range(self.n)]
        return self

    def _start(self, *, housekeeping: bool) -> subprocess.Popen:
        args = [sys.executable, "-m", "wavebench.cli", "worker", "--server-consumer",
                "--housekeeping" if housekeeping else "--no-housekeeping",
                "--parent", str(os.getpid()), "--data", str(self.data_dir)]
        if self.log is None:
            return subprocess.Popen(args, env=self.env)
        self.log.parent.mkdir(parents=True, exist_ok=True)
        with self.log.open("ab") as out:  # the child keeps its own copy of the descriptor
            return subprocess.Popen(args, env=self.env, stdout=out, stderr=subprocess.STDOUT)

    def stop(self, timeout_s: float = 20.0) -> None:
        """Let each finish its run (SIGINT, all at once) for at most ``timeout_s`` [s] in all, then
        kill what is left (a run cut short is claimed again by the next consumer)."""
        procs, self.procs = self.procs, []
        for proc in procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        deadline = time.monotonic() + timeout_s
        for proc in procs:
            try:
                proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(10)

    def __enter__(self) -> ConsumerProcesses:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
