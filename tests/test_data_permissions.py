"""The data directory holds token digests, uploads and results: only its owner may read it.

The commands that write it (``token``, ``serve``, ``worker``, ``reprocess``) create files 0600 and
directories 0700, whatever the caller's umask; the directory itself is made 0700 when the parts
are built."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _cli(*args: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if not k.startswith("WAVEBENCH_")}
    # A permissive umask in the caller: the commands must not inherit it.
    return subprocess.run(["/bin/sh", "-c", 'umask 022 && exec "$@"', "sh", sys.executable, "-m", "wavebench.cli", *args],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)


def test_the_data_directory_is_the_owners_only(tmp_path: Path) -> None:
    data = tmp_path / "data"
    for args in (("token", "create", "--name", "alice", "--data", str(data)),
                 ("reprocess", "--all", "--data", str(data))):
        done = _cli(*args)
        assert done.returncode == 0, done.stderr
    paths = [data, *data.rglob("*")]
    assert len(paths) > 3  # tokens, catalog, queue, store
    loose = [f"{p.relative_to(tmp_path)} {stat.filemode(p.stat().st_mode)}" for p in paths
             if p.stat().st_mode & 0o077]
    assert loose == []
    assert stat.S_IMODE(data.stat().st_mode) == 0o700
