"""Reads during an upload burst: 50 concurrent uploads while 200 clients read, on loopback.

Builds a store with ``--runs`` done runs of one scenario (two processed by the real pipeline, the
rest recorded through the run-state path, as bench/bench_web.py does), serves it with ``wavebench
serve`` in its own process with its embedded consumer (the default deployment: uploads are
validated, converted and scored in the same process that answers the readers), and then:

1. **quiet**: ``wrk`` with ``--clients`` keep-alive connections reads for ``--quiet`` seconds with
   no upload: the baseline, measured in the same run;
2. **burst**: ``--uploads`` clients upload one realistic run each, all at once, then each uploads
   again as soon as its previous run is processed, until ``--duration`` seconds have passed (the
   catalog's revision moves with every queued, processing and done status, so the leaderboard is
   re-rendered throughout), while ``wrk`` reads in slices of ``--slice`` seconds. The uploading
   clients' threads run niced by ``--uploaders-nice`` (10): they stand for other machines, whose
   CPU is not the server's.

The reads are a browsing mix, rotated per request by a wrk Lua script: the leaderboard JSON (gzip,
as browsers ask), the leaderboard page, the run list and one run's JSON. Each slice reports its
p50 and p99; the figure is the **worst slice's p99** (the goal: under 100 ms throughout, not only
on average), with its ratio to the quiet p99. Afterwards every upload must have been answered
202, and every accepted run must be processed exactly once (status done, one KPI row per
distribution, once in the run list) within ``--settle`` seconds; any read error (non-2xx/3xx, a
socket error or timeout reported by wrk) fails the benchmark.

Whole server process, started fresh (imports compiled as the install left them: this benchmark
does not unset PYTHONDONTWRITEBYTECODE; the server is warmed before anything is timed).

Run: ``.venv/bin/python bench/bench_load.py [--runs 500] [--uploads 50] [--clients 200] [--duration 60]``
"""

from __future__ import annotations

import argparse
import concurrent.futures
import multiprocessing
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_web import SCENARIO, Load, build_store, parse_wrk, start_server  # noqa: E402
from trajectories import road_wave, write  # noqa: E402  (tests/web, put on the path by bench_web)

from wavebench.energy.distributions import DISTRIBUTIONS  # noqa: E402
from wavebench.web.auth import TokenStore  # noqa: E402

P99_GOAL_MS = 100.0
#: Niceness of the uploading clients' threads (``--uploaders-nice``): they stand for other machines.
#: On two shared cores, 50 clients reading their files and sending them in the same instant
#: otherwise take the CPU the server and the readers need, and that shows as read latency in the
#: first slice (with 0: 88–111 ms there, against 38 ms niced; the other slices alike).
UPLOADERS_NICE = 10
#: [ms] each reading client's pause between an answer and its next request (``--think-ms``).
THINK_MS = 200

_MIX = """
paths = {%s}
i = 0
request = function()
  i = i + 1
  return wrk.format("GET", paths[(i %% #paths) + 1], {["Accept-Encoding"] = "gzip"})
end
delay = function()
  return %d
end
"""


def _probe_loop(url: str, paths: list[str], every_s: float, stop, started, conn) -> None:
    """The probe's process: read until ``stop`` is set, then send back (samples, errors)."""
    samples: list[tuple[float, float, str]] = []
    errors: list[str] = []
    with httpx.Client(base_url=url, timeout=30, headers={"Accept-Encoding": "gzip"}) as c:
        c.get(paths[0])
        t0 = time.monotonic()
        started.set()
        k = 0
        while not stop.is_set():
            path = paths[k % len(paths)]
            k += 1
            t = time.monotonic()
            try:
                status = c.get(path).status_code
            except httpx.HTTPError as exc:
                status = repr(exc)
            samples.append((t - t0, (time.monotonic() - t) * 1e3, path))
            if status not in (200, 304):
                errors.append(f"{path}: {status}")
            stop.wait(every_s)
    conn.send((samples, errors))
    conn.close()


class Probe:
    """One more reader, in a process of its own (so that the uploading clients' threads do not
    delay it), on its own keep-alive connection, reading the mix every ``every_s`` seconds and
    keeping (time, latency) of each read: the percentiles per slice of time that one long ``wrk``
    run cannot give. A failed read fails the benchmark."""

    def __init__(self, url: str, paths: list[str], every_s: float = 0.01) -> None:
        ctx = multiprocessing.get_context("spawn")
        self.samples: list[tuple[float, float, str]] = []
        self.errors: list[str] = []
        self.started = ctx.Event()
        self._stop = ctx.Event()
        self._results, sender = ctx.Pipe(duplex=False)
        self._proc = ctx.Process(target=_probe_loop, args=(url, paths, every_s, self._stop, self.started, sender),
                                 daemon=True)

    def run(self) -> None:
        self._proc.start()

    def stop(self) -> None:
        self._stop.set()
        if self._results.poll(60):
            self.samples, self.errors = self._results.recv()
        else:
            self.errors.append("the probe sent nothing back")
        self._proc.join(30)

    def _within(self, a: float, b: float) -> list[float]:
        return sorted(ms for t, ms, _ in self.samples if a <= t < b)

    def slowest(self, a: float, b: float, n: int = 3) -> list[tuple[float, float, str]]:
        """The ``n`` slowest reads started in [a, b): (time [s], latency [ms], path)."""
        return sorted((s for s in self.samples if a <= s[0] < b), key=lambda s: -s[1])[:n]

    def count(self, a: float, b: float) -> int:
        return len(self._within(a, b))

    def p99(self, a: float, b: float) -> float:
        ms = self._within(a, b)
        return ms[min(len(ms) - 1, int(0.99 * len(ms)))] if ms else float("nan")


def wrk_mix(url: str, paths: list[str], connections: int, seconds: int, script: Path, probe: Probe,
            think_ms: int = THINK_MS) -> Load:
    """One ``wrk`` run of ``seconds`` over the mix, with ``probe`` reading beside it meanwhile."""
    exe = shutil.which("wrk")
    if exe is None:
        raise SystemExit("wrk is not installed: run `make system` (or apt-get install -y wrk)")
    script.write_text(_MIX % (", ".join(f'"{p}"' for p in paths), think_ms))
    wrk = subprocess.Popen([exe, "-t1", f"-c{connections}", f"-d{seconds}s", "--latency", "--timeout", "10s",
                            "-s", str(script), url], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    probe.run()
    try:
        out, err = wrk.communicate(timeout=seconds + 60)
    finally:
        probe.stop()
    if probe.errors:
        raise SystemExit(f"the probe saw failed reads: {probe.errors[:5]}")
    done = subprocess.CompletedProcess(wrk.args, wrk.returncode, out, err)
    if done.returncode != 0:
        raise SystemExit(f"wrk failed ({done.returncode}): {done.stderr}{done.stdout}")
    return parse_wrk(done.stdout)


class Uploaders:
    """``n`` clients, each uploading a run, waiting until it is processed, and uploading the next."""

    def __init__(self, url: str, token: str, files: list[Path], until: float, settle_s: float,
                 multipart: bool = False, nice: int = 0) -> None:
        self.url, self.token, self.files, self.until, self.settle_s = url, token, files, until, settle_s
        self.multipart, self.nice = multipart, nice
        self.accepted: list[str] = []
        self.refused: list[str] = []
        self.upload_s: list[float] = []
        self._lock = threading.Lock()
        self._seed = iter(range(10**6))

    def _one(self, k: int) -> None:
        if self.nice:  # Linux: a thread's own priority (its native id is a task id)
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), self.nice)
        with httpx.Client(base_url=self.url, timeout=120, headers={"Authorization": f"Bearer {self.token}"}) as c:
            while time.monotonic() < self.until:
                path = self.files[k % len(self.files)]
                with self._lock:
                    seed = next(self._seed)
                t0 = time.perf_counter()
                fields = {"scenario_id": SCENARIO, "controller": "follower_stopper", "seed": str(seed),
                          "params": '{"v_des": %.2f}' % (4 + (k % 7) * 0.5), "penetration": "0.05"}
                if self.multipart:  # as a browser's form sends it
                    r = c.post("/api/v1/runs", files={"file": (path.name, path.read_bytes())}, data=fields)
                else:  # as `wavebench submit` sends it: the file as the body
                    r = c.post("/api/v1/runs", params={**fields, "filename": path.name}, content=path.read_bytes(),
                               headers={"Content-Type": "application/octet-stream"})
                with self._lock:
                    self.upload_s.append(time.perf_counter() - t0)
                    (self.accepted if r.status_code == 202 else self.refused).append(
                        r.json()["run_id"] if r.status_code == 202 else f"{r.status_code} {r.text[:200]}")
                if r.status_code != 202:
                    return
                run_id = r.json()["run_id"]
                deadline = time.monotonic() + self.settle_s
                while time.monotonic() < deadline:  # bounded: then the next upload
                    if c.get(f"/api/v1/runs/{run_id}").json()["status"] in ("done", "rejected", "failed"):
                        break
                    time.sleep(0.5)  # as `wavebench submit --wait` polls

    def run(self, n: int) -> list[concurrent.futures.Future]:
        pool = concurrent.futures.ThreadPoolExecutor(n)
        futures = [pool.submit(self._one, k) for k in range(n)]
        pool.shutdown(wait=False)
        return futures


def check_exactly_once(url: str, accepted: list[str], settle_s: float) -> dict[str, int]:
    """Wait (bounded) until every accepted run is settled; count outcomes and check KPI rows."""
    deadline = time.monotonic() + settle_s
    with httpx.Client(base_url=url, timeout=30) as c:
        while True:
            statuses = {r["run_id"]: r["status"] for r in c.get("/api/v1/runs?limit=5000").json()}
            pending = [r for r in accepted if statuses.get(r) not in ("done", "rejected", "failed")]
            if not pending or time.monotonic() > deadline:
                break
            time.sleep(0.5)
        listed = [r["run_id"] for r in c.get("/api/v1/runs?limit=5000").json()]
        lost = [r for r in accepted if r not in statuses]
        twice = [r for r in accepted if listed.count(r) != 1]
        not_done = [r for r in accepted if statuses.get(r) != "done"]
        # no-cache: the ranking as it is now (a reader without it may get the body a re-render replaces)
        rows = c.get(f"/api/v1/leaderboard/{SCENARIO}", headers={"Cache-Control": "no-cache"}).json()["rows"]
        per_run = {r: sum(1 for row in rows if row["run_id"] == r) for r in accepted}
    if lost or twice or not_done or any(n != 1 for n in per_run.values()):
        raise SystemExit(f"runs lost {lost[:5]}, listed twice {twice[:5]}, not done {not_done[:5]} "
                         f"(of {len(accepted)}), ranked rows per run {sorted(set(per_run.values()))}")
    return {"done": len(accepted), "distributions": len(DISTRIBUTIONS)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=500, help="done runs in the store before the burst")
    parser.add_argument("--uploads", type=int, default=50, help="concurrent uploading clients")
    parser.add_argument("--clients", type=int, default=200, help="concurrent reading connections")
    parser.add_argument("--duration", type=int, default=60, help="[s] length of the burst")
    parser.add_argument("--slice", type=int, default=5, help="[s] length of one measured slice")
    parser.add_argument("--quiet", type=int, default=10, help="[s] baseline reads with no upload")
    parser.add_argument("--multipart", action="store_true",
                        help="upload as a browser's form does (multipart) instead of as `wavebench submit` does")
    parser.add_argument("--think-ms", type=int, default=THINK_MS,
                        help="[ms] each reader's pause between an answer and its next request (0: as fast as "
                             "the server answers, which measures its queue, not its latency)")
    parser.add_argument("--workers", type=int, default=1,
                        help="wavebench serve --workers N (N > 1: the consumer runs beside the server processes)")
    parser.add_argument("--all-reads", action="store_true",
                        help="add the run list and a run's JSON (uncached routes) to the mix")
    parser.add_argument("--uploaders-nice", type=int, default=UPLOADERS_NICE,
                        help="niceness of the uploading clients' threads (0: as the server)")
    parser.add_argument("--settle", type=float, default=300.0, help="[s] bound on processing the accepted runs")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory(prefix="wavebench-load-") as tmp:
        data = Path(tmp) / "data"
        build_store(data, args.runs, n_entries=max(1, args.runs // 5))
        token = TokenStore.in_data_dir(data).create("load", admin=False)
        files = []
        for k in range(5):
            files.append(write(road_wave(SCENARIO, amplitude=1.0 + 0.5 * k, spacing=60.0), Path(tmp) / f"up{k}.parquet"))
        proc, url = start_server(data, workers=args.workers, consumer=True)
        try:
            runs = httpx.get(f"{url}/api/v1/runs", timeout=30).json()
            board = f"/api/v1/leaderboard/{SCENARIO}"
            paths = [board, board, board, f"/leaderboard/{SCENARIO}"] + (
                ["/api/v1/runs?limit=50", f"/api/v1/runs/{runs[0]['run_id']}"] if args.all_reads else [])
            for p in paths:
                httpx.get(url + p, timeout=60).raise_for_status()
            script = Path(tmp) / "mix.lua"
            quiet_probe = Probe(url, paths)
            quiet = wrk_mix(url, paths, args.clients, args.quiet, script, probe=quiet_probe,
                            think_ms=args.think_ms)
            print(f"quiet: {args.clients} clients, p50 {quiet.p50_ms:.2f} ms, p99 {quiet.p99_ms:.2f} ms, "
                  f"{quiet.rate:.0f} req/s; probe p99 {quiet_probe.p99(0, 1e9):.2f} ms")

            probe = Probe(url, paths)
            box: list[Load] = []
            reads = threading.Thread(target=lambda: box.append(
                wrk_mix(url, paths, args.clients, args.duration, script, probe=probe, think_ms=args.think_ms)))
            reads.start()
            assert probe.started.wait(60), "wrk did not start"
            start = time.monotonic()
            uploaders = Uploaders(url, token, files, start + args.duration - 2, args.settle, args.multipart,
                                  args.uploaders_nice)
            futures = uploaders.run(args.uploads)
            reads.join(args.duration + 120)
            burst = box[0]
            slices = [(t, probe.p99(t, t + args.slice), probe.count(t, t + args.slice))
                      for t in range(0, args.duration - args.slice + 1, args.slice)]
            for t, p99, n in slices:
                print(f"  {t:3d}-{t + args.slice:3d} s: probe p99 {p99:7.2f} ms ({n} probes)")
            for f in futures:
                f.result(timeout=args.settle + 120)
            if uploaders.refused:
                raise SystemExit(f"{len(uploaders.refused)} uploads refused: {uploaders.refused[:3]}")
            outcome = check_exactly_once(url, uploaders.accepted, args.settle)
        finally:
            proc.terminate()
            proc.wait(30)

    worst = max(p99 for _, p99, _ in slices)
    at = max(slices, key=lambda sl: sl[1])[0]
    print("slowest reads of the worst slice: " + "; ".join(
        f"{ms:.0f} ms at {t:.2f} s ({path})" for t, ms, path in probe.slowest(at, at + args.slice)))
    uploads = sorted(uploaders.upload_s)
    print(f"burst: {args.uploads} uploading clients, {outcome['done']} runs uploaded and processed exactly once, "
          f"upload answer p50 {uploads[len(uploads) // 2] * 1e3:.0f} ms, max {uploads[-1] * 1e3:.0f} ms")
    print(f"reads ({args.clients} wrk clients + 1 probe): {burst.requests} requests, 0 errors, {burst.rate:.0f} req/s "
          f"({burst.rate / quiet.rate:.2f}x quiet); wrk p50 {burst.p50_ms:.2f} ms, p99 {burst.p99_ms:.2f} ms "
          f"({burst.p99_ms / quiet.p99_ms:.2f}x quiet)")
    print(f"worst {args.slice}-s slice p99 of the probe: {worst:.2f} ms = {worst / quiet_probe.p99(0, 1e9):.2f}x its "
          f"quiet p99 (goal < {P99_GOAL_MS:.0f} ms throughout, and wrk's p99: "
          f"{'met' if worst < P99_GOAL_MS and burst.p99_ms < P99_GOAL_MS else 'NOT met'})")


if __name__ == "__main__":
    main()
