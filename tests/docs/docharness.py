"""Running a doc block: bash (``set -euo pipefail``) or Python, in its own directory and process group.

The visible substitutions of :func:`localize` are the only changes made to a block's text.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from docblocks import ROOT, Block

VENV_BIN = Path(sys.executable).parent
#: The runner of ``python`` blocks: every block of one doc in one interpreter and one namespace.
PYTHON_RUNNER = Path(__file__).with_name("run_python.py")

#: The docs' addresses, and what a block gets instead (ports the test picked, free on 127.0.0.1):
#: ``http://127.0.0.1:8000`` (the leaderboard) becomes the test's server, ``wavebench serve`` without
#: ``--port`` gets ``--port`` of that server, and moto's ``5000`` becomes the test's moto port.
SERVER_URL = "http://127.0.0.1:8000"
MOTO_HOST_PORT = "127.0.0.1:5000"


def localize(text: str, *, port: int | None = None, moto_port: int | None = None) -> str:
    """``text`` with the docs' ports replaced by the test's (the mapping above); nothing else changes."""
    if port is not None:
        text = text.replace(SERVER_URL, f"http://127.0.0.1:{port}")
        text = "\n".join(re.sub(r"\bwavebench serve\b", f"wavebench serve --port {port}", line)
                         if "wavebench serve" in line and "--port" not in line else line
                         for line in text.split("\n"))
    if moto_port is not None:
        text = text.replace(MOTO_HOST_PORT, f"127.0.0.1:{moto_port}").replace("-p 5000", f"-p {moto_port}")
    return text


def base_env(home: Path) -> dict[str, str]:
    """What a block runs with: this environment without ``WAVEBENCH_*``, ``AWS_*`` and ``PYTEST_*``
    variables, the venv's bin first on PATH, a HOME of its own (no ~/.aws of the machine's), moto's fake
    credentials, no display (matplotlib's Agg backend, libsumo without its TraCI banner) and
    COLUMNS=200 (rich's tables unwrapped)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("WAVEBENCH_", "AWS_", "PYTEST_"))}
    env.update(PATH=f"{VENV_BIN}{os.pathsep}{env.get('PATH', '')}", HOME=str(home), COLUMNS="200",
               AWS_ACCESS_KEY_ID="testing", AWS_SECRET_ACCESS_KEY="testing", AWS_DEFAULT_REGION="us-east-1",
               AWS_EC2_METADATA_DISABLED="true", LIBSUMO_AS_TRACI="quiet", PYTHONUNBUFFERED="1",
               MPLBACKEND="Agg")
    return env


@dataclass
class Outcome:
    """What a run left: exit status, output, its directory, wall time."""

    label: str
    returncode: int | None  # None: killed at the timeout
    stdout: str
    stderr: str
    cwd: Path
    wall_s: float
    script: str
    extra: dict = field(default_factory=dict)

    def explain(self) -> str:
        status = "timed out" if self.returncode is None else f"exit status {self.returncode}"
        return (f"{self.label}: {status} after {self.wall_s:.1f} s in {self.cwd}\n--- script\n{self.script}"
                f"\n--- stdout (end)\n{self.stdout[-4000:]}\n--- stderr (end)\n{self.stderr[-6000:]}")


def stop_group(pgid: int, deadline_s: float = 20.0) -> None:
    """SIGTERM the process group, SIGKILL what is left after ``deadline_s``; return once it is empty."""
    for sig, wait_s in ((signal.SIGTERM, deadline_s), (signal.SIGKILL, 10.0)):
        try:
            os.killpg(pgid, sig)
        except ProcessLookupError:
            return
        end = time.monotonic() + wait_s
        while time.monotonic() < end:
            try:
                os.killpg(pgid, 0)
            except ProcessLookupError:
                return
            time.sleep(0.05)
    raise AssertionError(f"process group {pgid} did not stop")


def run_process(label: str, argv: list[str], *, cwd: Path, env: dict[str, str], timeout_s: float,
                script: str) -> Outcome:
    """Run ``argv`` in a new session (its own process group), output to files (a background job of
    the block may hold its stdout open); stop the whole group when it ends or at the timeout."""
    out_path, err_path = cwd / f".{label}.stdout", cwd / f".{label}.stderr"
    start = time.monotonic()
    with out_path.open("w") as out, err_path.open("w") as err:
        proc = subprocess.Popen(argv, cwd=cwd, env=env, stdout=out, stderr=err, stdin=subprocess.DEVNULL,
                                start_new_session=True)
        try:
            code: int | None = proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            code = None
        finally:
            stop_group(proc.pid)  # the block's background jobs (servers, workers) with it
            proc.wait(timeout=10)
    wall = time.monotonic() - start
    return Outcome(label, code, out_path.read_text(errors="replace"), err_path.read_text(errors="replace"), cwd,
                   wall, script)


def run_shell(label: str, blocks: list[Block], *, cwd: Path, env: dict[str, str], timeout_s: float,
              port: int | None = None, moto_port: int | None = None) -> Outcome:
    """The blocks' text, localized, one after the other in one ``bash`` with ``set -euo pipefail``."""
    parts = [f"# --- {b.where}\n{localize(b.text, port=port, moto_port=moto_port)}" for b in blocks]
    script = "set -euo pipefail\n" + "\n".join(parts)
    path = cwd / f".{label}.sh"
    path.write_text(script)
    return run_process(label, ["bash", str(path)], cwd=cwd, env=env, timeout_s=timeout_s, script=script)


def run_python(label: str, blocks: list[Block], *, cwd: Path, env: dict[str, str], timeout_s: float) -> Outcome:
    """The blocks in one interpreter, one namespace, in order (tests/docs/run_python.py)."""
    spec = cwd / f".{label}.json"
    spec.write_text(json.dumps([{"where": b.where, "text": b.text} for b in blocks]))
    script = "\n".join(f"# --- {b.where}\n{b.text}" for b in blocks)
    return run_process(label, [sys.executable, str(PYTHON_RUNNER), str(spec)], cwd=cwd, env=env,
                       timeout_s=timeout_s, script=script)


def link_checkout(cwd: Path) -> None:
    """The docs name the checkout's venv as ``.venv/bin/...``: the block's directory gets a ``.venv``
    link to it (and nothing else of the checkout)."""
    (cwd / ".venv").symlink_to(ROOT / ".venv")
