"""Leaderboard service under load, on loopback.

Builds a store with 1,000 done runs of one scenario in 200 entries of five seeds (a few processed
by the real pipeline, the rest recorded through the same run-state path with varied KPIs), serves it with
``wavebench serve`` in its own process, and loads it with ``wrk`` (Debian package; ``make
system`` installs it), a C load generator in a separate process, so that the generator does not
compete with the server for the interpreter:

- p50 / p99 latency at 50 concurrent connections of ``/healthz`` (a FastAPI route returning a
  constant: what any request through FastAPI costs), the leaderboard JSON (gzip, as browsers
  ask for it; identity; and a revalidation with ``If-None-Match``) and the leaderboard page,
  each with its ratio to ``/healthz`` measured in the same run (the ratio is what carries over
  between machines);
- the gzipped JSON and the page from a second server with the fast path for cached reads off
  (``WAVEBENCH_FAST_READS=false``: every request through the FastAPI routes), the baseline the
  fast path (web/fastpath.py) is compared with in the same run;
- the same for one connection: the server's own time per request, without queueing;
- the bytes a run page of an I-210 run loads (its JSON, one lane's time-space diagram and the
  other plots, plus the same for its baseline), decoded and on the wire.

``--hogs N`` runs N busy-looping processes during the load (background load on the 2 cores);
``--workers N`` serves with ``wavebench serve --workers N``.

Goals: p99 < 50 ms for the JSON at 50 clients; run page data < 2 MB.

Run: ``.venv/bin/python bench/bench_web.py [--runs 1000] [--entries 200] [--clients 50] [--duration 10] [--hogs N]
[--workers N] [--reuse DIR]``
"""

from __future__ import annotations

import argparse
import os
import random
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import httpx

from wavebench.pipeline.records import RunMetadata, new_run_id  # noqa: E402
from wavebench.pipeline.service import create_pipeline  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "web"))  # the synthetic trajectories of the web tests

from trajectories import road_wave, write  # noqa: E402

from wavebench.energy.distributions import DISTRIBUTIONS  # noqa: E402
from wavebench.web.paths import API_PREFIX  # noqa: E402
from wavebench.web.settings import WebSettings  # noqa: E402

SCENARIO = "highway-1lane-v1"
I210 = "i210-5lane-v1"
JSON_P99_GOAL_MS = 50.0
PAGE_DATA_GOAL_BYTES = 2_000_000


def _submit(pipeline, path: Path, scenario: str, **meta) -> str:
    with path.open("rb") as fh:
        return pipeline.submit(fh, RunMetadata(scenario_id=scenario, filename=path.name, **meta)).run_id


def build_store(data_dir: Path, n_runs: int, n_entries: int = 200) -> tuple[str, str]:
    """Process the seed runs, clone the rest; returns (an I-210 run id, its baseline's id)."""
    pipeline = create_pipeline(WebSettings(data_dir=data_dir))
    files = data_dir.parent / "trajectories"
    files.mkdir(exist_ok=True)
    t0 = time.perf_counter()
    base = _submit(pipeline, write(road_wave(SCENARIO, amplitude=5.0, spacing=60.0), files / "b.parquet"),
                   SCENARIO, controller="idm", is_baseline=True)
    seed = _submit(pipeline, write(road_wave(SCENARIO, amplitude=1.0, spacing=60.0), files / "s.parquet"),
                   SCENARIO, controller="follower_stopper", params={"v_des": 5.0}, penetration=0.05)
    i210_base = _submit(pipeline, write(road_wave(I210, amplitude=6.0), files / "i210b.parquet"), I210,
                        controller="idm", is_baseline=True)
    i210 = _submit(pipeline, write(road_wave(I210, amplitude=2.0), files / "i210.parquet"), I210,
                   controller="follower_stopper", params={"v_des": 5.0}, penetration=0.05)
    pipeline.process_pending(timeout_s=600)
    for run_id in (base, seed, i210_base, i210):
        record = pipeline.get_run(run_id)
        if record.status != "done":
            raise SystemExit(f"seed run {run_id} is {record.status}: {record.reasons}")
    print(f"processed 4 seed runs in {time.perf_counter() - t0:.1f} s")

    # The other runs go through the run-state path the handler uses when it finishes a run, with
    # the seed run's summary and KPI rows scaled so that the ranking has something to sort.
    t0 = time.perf_counter()
    template = pipeline.get_run(seed)
    dist_rows = {d: next(r for r in pipeline.catalog.kpi_rows(SCENARIO, d) if r["run_id"] == seed)
                 for d in DISTRIBUTIONS}
    states = pipeline.deps.states
    rng = random.Random(7)
    # n_entries configurations, each run as seeds 0, 1, ...: 1,000 runs in 200 entries of 5 seeds.
    configs = [(rng.choice(["follower_stopper", "idm_relaxation", "pi_saturation"]), round(rng.uniform(3, 7), 2),
                rng.choice([0.05, 0.075, 0.1]), rng.uniform(0.8, 1.25)) for _ in range(n_entries)]
    for k in range(n_runs - 2):
        run_id = new_run_id()
        controller, v_des, penetration, level = configs[k % n_entries]
        meta = template.metadata.model_copy(update={
            "controller": controller, "params": {"v_des": v_des}, "seed": k // n_entries,
            "penetration": penetration, "submitter": f"lab-{k % 17}", "is_baseline": False, "provenance": None})
        factor = level * rng.uniform(0.98, 1.02)
        kpi_rows = []
        for row in dist_rows.values():
            kpi_rows.append(dict(row, run_id=run_id, controller=controller, penetration=meta.penetration,
                                 submitter=meta.submitter, is_baseline=False, entry_id=meta.entry_id,
                                 seed=meta.seed, fuel_economy_mpg=row["fuel_economy_mpg"] * factor,
                                 avg_speed_m_per_s=row["avg_speed_m_per_s"] * rng.uniform(0.85, 1.05)))
        meta_json = meta.model_dump(mode="json")
        doc = states.claim(None, run_id, SCENARIO, meta_json)
        states.done(doc, meta_json, summary=template.summary, kpi_rows=kpi_rows,
                    energy_version=template.energy_version, query_version=template.query_version,
                    tables=[])
    print(f"recorded {n_runs - 2} more runs in {time.perf_counter() - t0:.1f} s")
    pipeline.close()
    return i210, i210_base


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(data_dir: Path, fast_reads: bool = True, workers: int = 1,
                 consumer: bool = False) -> tuple[subprocess.Popen, str]:
    """``wavebench serve`` on a free loopback port; ``fast_reads=False`` turns off web/fastpath.py,
    ``consumer`` runs the queue consumer beside it (re-simulation checks off)."""
    port = _free_port()
    exe = Path(sys.executable).with_name("wavebench")
    env = {**os.environ, "LIBSUMO_AS_TRACI": "quiet", "WAVEBENCH_FAST_READS": str(fast_reads).lower(),
           "WAVEBENCH_REPRODUCE": "false"}
    proc = subprocess.Popen([str(exe), "serve", "--port", str(port), "--data", str(data_dir),
                             "--consumer" if consumer else "--no-consumer", "--workers", str(workers),
                             "--log-level", "warning"], stderr=subprocess.PIPE, stdout=subprocess.PIPE,
                            text=True, env=env)
    line = proc.stdout.readline()  # printed just before uvicorn binds
    if "leaderboard on" not in line:
        proc.kill()
        raise SystemExit(f"server did not start: {line}{proc.stderr.read()}")
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:  # bounded wait for the socket to accept
        try:
            httpx.get(f"{url}/healthz", timeout=2).raise_for_status()
            return proc, url
        except httpx.TransportError:
            time.sleep(0.1)
    proc.kill()
    raise SystemExit("server did not answer within 60 s")


_UNITS_MS = {"us": 1e-3, "ms": 1.0, "s": 1e3, "m": 60e3, "h": 3600e3}
_PERCENTILE = re.compile(r"^\s*(50|99)(?:\.0+)?%\s+([\d.]+)(us|ms|s|m|h)\s*$", re.MULTILINE)


@dataclass(frozen=True)
class Load:
    """One wrk run's figures."""

    p50_ms: float  # [ms] median latency
    p99_ms: float  # [ms] 99th-percentile latency
    requests: int  # completed requests
    rate: float  # [1/s] requests per second


def parse_wrk(text: str) -> Load:
    """Figures from ``wrk --latency`` output; raises SystemExit on errors or non-2xx/3xx answers."""
    found = {int(p): float(v) * _UNITS_MS[u] for p, v, u in _PERCENTILE.findall(text)}
    requests = re.search(r"^\s*(\d+) requests in", text, re.MULTILINE)
    rate = re.search(r"^Requests/sec:\s+([\d.]+)", text, re.MULTILINE)
    if set(found) != {50, 99} or requests is None or rate is None:
        raise SystemExit(f"unexpected wrk output:\n{text}")
    bad = re.search(r"Non-2xx or 3xx responses: (\d+)", text)
    errors = re.search(r"Socket errors: connect (\d+), read (\d+), write (\d+), timeout (\d+)", text)
    if bad or (errors and any(int(n) for n in errors.groups())):
        raise SystemExit(f"wrk saw failed requests:\n{text}")
    return Load(found[50], found[99], int(requests.group(1)), float(rate.group(1)))


def wrk(url: str, connections: int, duration_s: int, headers: dict[str, str], threads: int = 1) -> Load:
    """Run ``wrk`` against one URL for ``duration_s`` seconds with ``connections`` keep-alive clients."""
    exe = shutil.which("wrk")
    if exe is None:
        raise SystemExit("wrk is not installed: run `make system` (or apt-get install -y wrk)")
    cmd = [exe, f"-t{min(threads, connections)}", f"-c{connections}", f"-d{duration_s}s", "--latency",
           "--timeout", "10s"]
    for name, value in headers.items():
        cmd += ["-H", f"{name}: {value}"]
    done = subprocess.run([*cmd, url], capture_output=True, text=True, timeout=duration_s + 60, check=False)
    if done.returncode != 0:
        raise SystemExit(f"wrk failed ({done.returncode}): {done.stderr}{done.stdout}")
    return parse_wrk(done.stdout)


def page_data_bytes(url: str, run_id: str, baseline_id: str) -> dict[str, tuple[int, int]]:
    """Bytes the run page fetches, decoded and on the wire: for the run and its baseline, the run
    JSON and each plot's data."""
    sizes = {}
    with httpx.Client(base_url=url, timeout=60) as client:
        for who, rid in (("run", run_id), ("baseline", baseline_id)):
            for name in ("", "/plots/timespace?lane=0", "/plots/histograms", "/plots/telemetry", "/plots/flow",
                         "/plots/regions"):
                if who == "baseline" and name in ("", "/plots/histograms"):
                    continue  # the page shows the baseline's diagrams, not its KPI table or histograms
                response = client.get(f"{API_PREFIX}/runs/{rid}{name}")
                response.raise_for_status()
                sizes[f"{who}{name or ' json'}"] = (len(response.content), response.num_bytes_downloaded)
    return sizes


def warm(cases: dict[str, tuple[str, dict[str, str]]], workers: int) -> None:
    """Requests for each case, so that the load below only hits warm caches; fails on a bad status.

    Each request has its own connection; with several workers, several of them, so that the
    kernel hands one to every worker (a cold worker renders on its first read)."""
    for label, (target, headers) in cases.items():
        for _ in range(1 if workers == 1 else 8 * workers):
            status = httpx.get(target, headers=headers, timeout=60).status_code
            if status != (304 if "If-None-Match" in headers else 200):
                raise SystemExit(f"{label}: HTTP {status}")


def start_hogs(n: int, seconds: float) -> list[subprocess.Popen]:
    """``n`` busy-looping processes (background load), each ending by itself after ``seconds``."""
    loop = f"import time\nend = time.monotonic() + {seconds}\nwhile time.monotonic() < end:\n    pass\n"
    return [subprocess.Popen([sys.executable, "-c", loop]) for _ in range(n)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=1000)
    parser.add_argument("--entries", type=int, default=200, help="configurations the runs are seeds of")
    parser.add_argument("--clients", type=int, default=50)
    parser.add_argument("--duration", type=int, default=10, help="[s] wrk run per endpoint")
    # One wrk thread drives 50 connections easily (epoll); on 2 cores a second one would take
    # the server's core and measure the scheduler instead of the server.
    parser.add_argument("--threads", type=int, default=1, help="wrk threads at many connections")
    parser.add_argument("--hogs", type=int, default=0,
                        help="busy-looping processes to run during the load (background load)")
    parser.add_argument("--workers", type=int, default=1, help="server processes (`wavebench serve --workers`)")
    parser.add_argument("--reuse", type=Path, default=None,
                        help="keep the built store in this directory and reuse it on the next run")
    args = parser.parse_args()
    one_s = max(args.duration // 2, 1)
    with tempfile.TemporaryDirectory(prefix="bench-web-") as tmp:
        data_dir = (args.reuse or Path(tmp)) / "data"
        marker = data_dir.parent / "i210-runs.txt"
        if args.reuse and marker.exists():
            i210, i210_base = marker.read_text().split()
        else:
            i210, i210_base = build_store(data_dir, args.runs, args.entries)
            marker.write_text(f"{i210} {i210_base}")
        gzip = {"Accept-Encoding": "gzip"}
        hogs: list[subprocess.Popen] = []
        proc, url = start_server(data_dir, workers=args.workers)
        try:
            board = f"{url}{API_PREFIX}/leaderboard/{SCENARIO}"
            first = httpx.get(board, headers=gzip, timeout=60)  # renders the leaderboard once
            first.raise_for_status()
            rows = len(first.json()["rows"])
            cases = {
                "healthz": (f"{url}/healthz", {}),
                "JSON gzip": (board, gzip),
                "JSON identity": (board, {}),
                "JSON 304": (board, {**gzip, "If-None-Match": first.headers["etag"]}),
                "page": (f"{url}/leaderboard/{SCENARIO}", gzip),
            }
            warm(cases, args.workers)
            hogs = start_hogs(args.hogs, 8 * args.duration + 4 * one_s + 60)
            load_before = os.getloadavg()[0]
            many = {label: wrk(target, args.clients, args.duration, headers, args.threads)
                    for label, (target, headers) in cases.items()}
            one = {label: wrk(cases[label][0], 1, one_s, cases[label][1]) for label in ("healthz", "JSON gzip", "page")}
            sizes = page_data_bytes(url, i210, i210_base)
        finally:
            proc.terminate()
            proc.communicate(timeout=30)
        # The same requests answered by the FastAPI routes alone (web/fastpath.py off): the
        # baseline the fast path is measured against, in the same run.
        proc, url = start_server(data_dir, fast_reads=False, workers=args.workers)
        try:
            routed = {"JSON gzip, routes": (f"{url}{API_PREFIX}/leaderboard/{SCENARIO}", gzip),
                      "page, routes": (f"{url}/leaderboard/{SCENARIO}", gzip)}
            warm(routed, args.workers)
            for label, (target, headers) in routed.items():
                many[label] = wrk(target, args.clients, args.duration, headers, args.threads)
            one["JSON gzip, routes"] = wrk(routed["JSON gzip, routes"][0], 1, one_s, gzip)
        finally:
            proc.terminate()
            proc.communicate(timeout=30)
            for hog in hogs:
                hog.terminate()
                hog.wait(timeout=30)
    print(f"\n{rows} ranked runs; load average {load_before:.1f} before the load, "
          f"{os.getloadavg()[0]:.1f} after, on {os.cpu_count()} cores; wrk {args.threads} threads, "
          f"{args.duration} s per endpoint; {args.hogs} busy processes beside; "
          f"{args.workers} server process{'es' if args.workers > 1 else ''}")
    for title, results in ((f"{args.clients} concurrent connections", many), ("one connection", one)):
        base = results["healthz"]
        print(f"\n{title}")
        print(f"{'endpoint':<18} {'requests':>9} {'req/s':>8} {'p50 ms':>8} {'p99 ms':>8} "
              f"{'p50/healthz':>12} {'p99/healthz':>12}")
        for label, r in results.items():
            print(f"{label:<18} {r.requests:>9} {r.rate:>8.0f} {r.p50_ms:>8.2f} {r.p99_ms:>8.2f} "
                  f"{r.p50_ms / base.p50_ms:>12.1f} {r.p99_ms / base.p99_ms:>12.1f}")
    fast, slow = many["JSON gzip"], many["JSON gzip, routes"]
    print(f"\nfast path / routes, JSON gzip at {args.clients} connections: throughput "
          f"{fast.rate / slow.rate:.1f}x, p50 {fast.p50_ms / slow.p50_ms:.2f}x, p99 {fast.p99_ms / slow.p99_ms:.2f}x; "
          f"one connection p50 {one['JSON gzip'].p50_ms / one['JSON gzip, routes'].p50_ms:.2f}x")
    total, wire = (sum(v[i] for v in sizes.values()) for i in (0, 1))
    print("\nI-210 run page data:")
    print(f"  {'':<32} {'decoded kB':>10} {'wire kB':>9}")
    for name, (size, sent) in sizes.items():
        print(f"  {name:<32} {size / 1e3:>10.1f} {sent / 1e3:>9.1f}")
    print(f"  {'total':<32} {total / 1e3:>10.1f} {wire / 1e3:>9.1f}  (goal < {PAGE_DATA_GOAL_BYTES / 1e6:.0f} MB)")
    p99_json = many["JSON gzip"].p99_ms
    print(f"\nleaderboard JSON p99 {p99_json:.1f} ms (goal < {JSON_P99_GOAL_MS:.0f} ms): "
          f"{'met' if p99_json < JSON_P99_GOAL_MS else 'NOT met'}; run page data "
          f"{'met' if total < PAGE_DATA_GOAL_BYTES else 'NOT met'}")


if __name__ == "__main__":
    main()
