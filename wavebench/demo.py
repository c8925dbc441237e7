"""The main job: simulate a baseline and two controllers on I-210 with three seeds each, submit
them over HTTP to the embedded leaderboard, wait for the pipeline, and serve the result.

Simulations run in worker processes and each trajectory is submitted as soon as it is written,
so the pipeline processes runs while others are still simulating.

Everything is kept in one data directory, so a second demo reuses what the first one made:
simulated trajectories are not re-simulated and runs already on the leaderboard are not
re-submitted (each demo run carries a key in its ``notes``).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from wavebench.client import Client, upload_with_progress
from wavebench.core.scenarios import get_scenario
from wavebench.pipeline.worker import Worker
from wavebench.sim.run import simulate
from wavebench.web.auth import TokenStore

#: [s] measured time after the warm-up in the quick variant (the full demo uses the scenario's).
QUICK_HORIZON_S = 180.0

#: Share of CAVs in the controlled demo runs (the paper studies 5 % and 10 %).
DEMO_PENETRATION = 0.05

#: Seeds of every demo run: three, so the leaderboard shows how much a result varies by seed.
DEMO_SEEDS: tuple[int, ...] = (0, 1, 2)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DemoRun:
    """One run of the demo.

    Attributes:
        name: short label, also the trajectory's file stem.
        controller: registered controller, or None for the uncontrolled baseline.
        params: controller parameters [SI units].
        penetration: [-] share of CAVs.
    """

    name: str
    controller: str | None
    params: dict[str, float] = field(default_factory=dict)
    penetration: float = 0.0

    @property
    def is_baseline(self) -> bool:
        return self.controller is None

    def key(self, duration_s: float, seed: int) -> str:
        """Identity of this run's result: same key, same trajectory."""
        ps = ",".join(f"{k}={v:g}" for k, v in sorted(self.params.items()))
        return f"demo:{self.name}:{self.controller or 'none'}:{ps}:p={self.penetration:g}:T={duration_s:g}:seed={seed}"


DEMO_RUNS: tuple[DemoRun, ...] = (
    DemoRun("baseline", None),
    DemoRun("follower-stopper", "follower-stopper", {"v_des": 5.0}, DEMO_PENETRATION),
    DemoRun("idm-relaxation", "idm-relaxation", {"gamma": 1.0, "v_des": 5.0}, DEMO_PENETRATION),
)


def demo_duration(scenario_id: str, quick: bool, duration: float | None = None) -> float:
    """[s] simulated time: warm-up plus horizon, or warm-up plus a short horizon with ``quick``."""
    sc = get_scenario(scenario_id)
    if duration is not None:
        return duration
    return sc.warmup + QUICK_HORIZON_S if quick else sc.duration


class BackgroundServer:
    """uvicorn serving an app in a thread, on 127.0.0.1 unless told otherwise."""

    def __init__(self, app, host: str, port: int) -> None:
        # uvicorn (and its event loop) only once a server starts.
        import uvicorn

        self.server = uvicorn.Server(uvicorn.Config(app, host=host, port=port, log_level="warning",
                                                    lifespan="on"))
        self.thread = threading.Thread(target=self.server.run, name="wavebench-http", daemon=True)

    def start(self, timeout_s: float = 60.0) -> str:
        """Start serving; returns the base URL. Raises RuntimeError if it did not come up."""
        self.thread.start()
        started = threading.Event()

        def watch() -> None:  # uvicorn flips `started` once the socket listens
            while not self.server.started and self.thread.is_alive():
                started.wait(0.05)
            started.set()

        watcher = threading.Thread(target=watch, daemon=True)
        watcher.start()
        started.wait(timeout_s)
        if not self.server.started:
            raise RuntimeError("the web service did not start (is the port already in use?)")
        sock = self.server.servers[0].sockets[0]
        host, port = sock.getsockname()[:2]
        return f"http://{host}:{port}"

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=30)


def demo_token(data_dir: Path) -> str:
    """An admin token for the demo, kept (owner-readable only) in the data dir and reused."""

    path = data_dir / "demo-token"
    tokens = TokenStore.in_data_dir(data_dir)
    if path.exists():
        token = path.read_text().strip()
        if tokens.lookup(token) is not None:
            return token
    token = tokens.create("demo", admin=True)
    path.write_text(token + "\n")
    path.chmod(0o600)
    return token


class Consumers:
    """``n`` consumers of the pipeline's queue, in threads, each taking one run at a time.

    The embedded consumer takes a batch of messages and processes them in turn; the demo submits
    its runs while they are being simulated, so it processes them with its own consumers, side by
    side (processing is mostly Arrow and DuckDB, which release the GIL). They keep consuming while
    the demo serves, for runs submitted to it by hand.
    """

    def __init__(self, pipeline, n: int) -> None:
        self._worker = Worker(pipeline.queue, pipeline.deps, pipeline.settings)
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._loop, name=f"wavebench-demo-consumer-{i}", daemon=True)
                         for i in range(max(1, n))]

    def start(self) -> None:
        for t in self._threads:
            t.start()

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                self._worker.poll_once(wait_s=1.0, max_messages=1)  # short waits keep stop() responsive
            except Exception:
                log.exception("demo consumer: receiving or processing failed")
                self._stop.wait(2.0)

    def stop(self, timeout_s: float = 30.0) -> None:
        self._stop.set()
        for t in self._threads:
            if t.is_alive():
                t.join(timeout_s)


@dataclass(frozen=True)
class Trajectory:
    """One demo run's trajectory file: a run of :data:`DEMO_RUNS` with one seed."""

    run: DemoRun
    seed: int
    path: Path

    @property
    def label(self) -> str:
        return f"{self.run.name} seed {self.seed}"


def trajectories(scenario_id: str, sim_dir: Path, duration: float, seeds: Sequence[int]) -> list[Trajectory]:
    """Every run of the demo, seed by seed (the fast baseline first, so processing starts early)."""
    return [Trajectory(run, seed, sim_dir / f"{scenario_id}-{run.name}-T{duration:g}-s{seed}.parquet")
            for seed in seeds for run in DEMO_RUNS]


def simulate_runs(scenario_id: str, wanted: Sequence[Trajectory], duration: float, say: Callable[[str], None],
                  executor=None) -> Iterator[Trajectory]:
    """Yield each trajectory once its file is there: reused ones at once, the others as they are simulated.

    Args:
        scenario_id: the scenario.
        wanted: the trajectories (:func:`trajectories`).
        duration: [s] simulated time.
        say: prints a line.
        executor: runs the simulations in worker processes (``run(fn, jobs)`` yielding
            ``(index, result)`` as they finish, as :class:`wavebench.study.executors.LocalExecutor`
            does); None simulates here, one after the other, with a progress bar.
    """
    todo = []
    for item in wanted:
        if item.path.exists():
            say(f"reusing {item.path}")
            yield item
        else:
            item.path.parent.mkdir(parents=True, exist_ok=True)
            todo.append(item)
    if not todo:
        return
    if executor is None:
        yield from _simulate_here(scenario_id, todo, duration, say)
        return
    say(f"simulating {len(todo)} runs, {min(executor.workers, len(todo))} at a time...")
    jobs = [(scenario_id, t.run.controller, t.run.penetration, t.run.params, t.seed, duration, t.path)
            for t in todo]
    for index, info in executor.run(simulate, jobs):
        say(_simulated(todo[index], info))
        yield todo[index]


def _simulated(item: Trajectory, info) -> str:
    return f"{item.label}: {info.vehicles} vehicles, {info.rows} rows simulated in {info.wall_s:.1f} s"


def _simulate_here(scenario_id: str, todo: Sequence[Trajectory], duration: float,
                   say: Callable[[str], None]) -> Iterator[Trajectory]:
    # rich draws the bar; imported when the demo simulates, not when it is imported.
    from rich.progress import BarColumn, Progress, TimeRemainingColumn

    for item in todo:
        run = item.run
        with Progress("[progress.description]{task.description}", BarColumn(),
                      "[progress.percentage]{task.percentage:>3.0f}%", TimeRemainingColumn()) as bar:
            task = bar.add_task(f"simulating {item.label}", total=duration)
            info = simulate(scenario_id, run.controller, penetration=run.penetration, params=run.params,
                            seed=item.seed, duration=duration, out=item.path, compact=True,
                            progress=lambda t, total, task=task: bar.update(task, completed=t))
        say(_simulated(item, info))
        yield item


def submit_runs(scenario_id: str, url: str, token: str, pipeline, ready: Iterable[Trajectory], duration: float,
                say: Callable[[str], None], timeout_s: float, baseline_seed: int) -> list[str]:
    """Submit over HTTP each trajectory the leaderboard does not have yet, as soon as it is ready;
    then wait for all of them.

    A run is known by the key in its notes (:meth:`DemoRun.key`); one already submitted and not
    rejected is waited for, not submitted again. Only the baseline run of ``baseline_seed`` is
    submitted as the scenario's baseline: the leaderboard compares with one run, and the first
    baseline processed would otherwise depend on which consumer finished first.

    Returns:
        The run ids, in the order the trajectories came.

    Raises:
        RuntimeError: a run ended rejected or failed (every run is waited for first; the message names each).
        TimeoutError: a run was still queued or processing after ``timeout_s``.
    """
    existing = {r.metadata.notes: r for r in pipeline.list_runs(scenario_id=scenario_id)
                if r.status in ("queued", "processing", "done")}
    pending: list[tuple[Trajectory, str]] = []
    with Client(url, token) as client:
        for item in ready:
            run = item.run
            key = run.key(duration, item.seed)
            if key in existing:
                known = existing[key]
                where = "on the leaderboard" if known.status == "done" else f"submitted ({known.status})"
                say(f"{item.label}: already {where} as run {known.run_id}")
                pending.append((item, known.run_id))
                continue
            query = [("scenario_id", scenario_id), ("controller", run.controller or "baseline"),
                     ("filename", item.path.name), ("penetration", repr(run.penetration)),
                     ("engine", "numpy"), ("seed", str(item.seed)), ("notes", key)]
            query += [("param", f"{k}={v:g}") for k, v in run.params.items()]
            if run.is_baseline and item.seed == baseline_seed:
                query.append(("is_baseline", "true"))
            accepted = upload_with_progress(client, item.path, query, progress=False)
            say(f"{item.label}: submitted as run {accepted['run_id']}")
            pending.append((item, accepted["run_id"]))
        say(f"waiting for {len(pending)} runs to be processed...")
        failed, unfinished = [], []
        for item, run_id in pending:
            result = client.wait(run_id, timeout_s)
            status = result.get("status")
            if status in ("queued", "processing"):
                unfinished.append(f"{item.label}: run {run_id} still {status} after {timeout_s:g} s")
            elif status != "done":
                reasons = "; ".join(r.get("message", "") for r in result.get("reasons", []))
                failed.append(f"{item.label}: run {run_id} ended {status}: {reasons}")
    if failed:
        raise RuntimeError("\n".join(failed + unfinished))
    if unfinished:
        raise TimeoutError("\n".join(unfinished))
    return [run_id for _, run_id in pending]
