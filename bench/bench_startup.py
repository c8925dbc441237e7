"""Start-up of whole commands, as processes: what a user waits for before anything happens.

Times, over ``--repeat`` runs each (the median is the figure):

- ``python -c pass``: the interpreter alone, the baseline every ratio is against;
- ``wavebench --help``;
- ``wavebench simulate ring-22-v1 --duration 60 --out FILE``: a short simulation, mostly start-up.

and lists what ``simulate`` imports that it does not need (the web, DuckDB, pandas, plotting
stacks must stay out: ``python -X importtime``).

Bytecode: the environment's as installed (``make setup`` compiles it at install, so
``PYTHONDONTWRITEBYTECODE=1`` costs nothing); ``--no-bytecode`` runs each command with a fresh,
empty ``PYTHONPYCACHEPREFIX`` instead, which is what an install that did not compile bytecode pays
on every start under ``PYTHONDONTWRITEBYTECODE=1``.

Run: ``.venv/bin/python bench/bench_startup.py [--repeat 7] [--no-bytecode]``
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

WAVEBENCH = [sys.executable, "-m", "wavebench.cli"]
#: Packages `simulate` must not import.
HEAVY = ("duckdb", "pandas", "fastapi", "starlette", "plotly", "matplotlib", "wavebench.web", "wavebench.pipeline")


def timed(cmd: list[str], env: dict[str, str], repeat: int, fresh_cache: bool) -> float:
    """Median wall time [s] of ``cmd`` as a process."""
    times = []
    for _ in range(repeat):
        run_env = dict(env)
        with tempfile.TemporaryDirectory(prefix="pycache-") as cache:
            if fresh_cache:
                run_env["PYTHONPYCACHEPREFIX"] = cache
                run_env.pop("PYTHONDONTWRITEBYTECODE", None)  # write into the empty prefix: nothing is reused
            t0 = time.perf_counter()
            subprocess.run(cmd, env=run_env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                           timeout=300)
            times.append(time.perf_counter() - t0)
    return statistics.median(times)


def heavy_imports(cmd: list[str], env: dict[str, str]) -> list[str]:
    done = subprocess.run([sys.executable, "-X", "importtime", *cmd[1:]], env=env, capture_output=True, text=True,
                          timeout=300, check=True)
    names = {line.rsplit("|", 1)[-1].strip() for line in done.stderr.splitlines() if "|" in line}
    return sorted(n for n in names if any(n == h or n.startswith(h + ".") for h in HEAVY))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--no-bytecode", action="store_true", help="every run compiles its imports afresh")
    args = parser.parse_args()
    env = {**os.environ, "LIBSUMO_AS_TRACI": "quiet"}
    with tempfile.TemporaryDirectory(prefix="wavebench-startup-") as tmp:
        out = Path(tmp) / "ring.parquet"
        cases = {
            "python -c pass": [sys.executable, "-c", "pass"],
            "wavebench --help": [*WAVEBENCH, "--help"],
            "wavebench simulate ring-22-v1 --duration 60": [*WAVEBENCH, "simulate", "ring-22-v1", "--duration", "60",
                                                           "--out", str(out)],
        }
        base = timed(cases["python -c pass"], env, args.repeat, args.no_bytecode)
        mode = "imports compiled afresh each run" if args.no_bytecode else "bytecode as installed"
        print(f"start-up, median of {args.repeat} ({mode}):")
        for name, cmd in cases.items():
            t = base if name == "python -c pass" else timed(cmd, env, args.repeat, args.no_bytecode)
            print(f"  {name:48s} {t * 1e3:7.0f} ms   {t / base:5.1f}x python -c pass")
        heavy = heavy_imports(cases["wavebench simulate ring-22-v1 --duration 60"], env)
        print(f"simulate imports {len(heavy)} module(s) it does not need" + (f": {', '.join(heavy[:12])}"
                                                                            if heavy else ""))


if __name__ == "__main__":
    main()
