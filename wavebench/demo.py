"""The main job: simulate a baseline and two controllers on I-210, submit them over HTTP to the
embedded leaderboard, wait for the pipeline, and serve the result.

Everything is kept in one data directory, so a second demo reuses what the first one made:
simulated trajectories are not re-simulated and runs already on the leaderboard are not
re-submitted (each demo run carries a key in its ``notes``).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from wavebench.client import Client, upload_with_progress
from wavebench.core.scenarios import get_scenario
from wavebench.sim.run import simulate
from wavebench.web.auth import TokenStore

#: [s] measured time after the warm-up in the quick variant (the full demo uses the scenario's).
QUICK_HORIZON_S = 180.0

#: Share of CAVs in the controlled demo runs (the paper studies 5 % and 10 %).
DEMO_PENETRATION = 0.05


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


def simulate_runs(scenario_id: str, sim_dir: Path, duration: float, seed: int,
                  say: Callable[[str], None]) -> dict[str, Path]:
    """Simulate every demo run not simulated yet; returns name -> trajectory file."""
    # rich draws the bar; imported when the demo simulates, not when it is imported.
    from rich.progress import BarColumn, Progress, TimeRemainingColumn


    sim_dir.mkdir(parents=True, exist_ok=True)
    files: dict[str, Path] = {}
    for run in DEMO_RUNS:
        out = sim_dir / f"{scenario_id}-{run.name}-T{duration:g}-s{seed}.parquet"
        files[run.name] = out
        if out.exists():
            say(f"reusing {out}")
            continue
        with Progress("[progress.description]{task.description}", BarColumn(),
                      "[progress.percentage]{task.percentage:>3.0f}%", TimeRemainingColumn()) as bar:
            task = bar.add_task(f"simulating {run.name}", total=duration)
            info = simulate(scenario_id, run.controller, penetration=run.penetration, params=run.params,
                            seed=seed, duration=duration, out=out,
                            progress=lambda t, total, task=task: bar.update(task, completed=t))
        say(f"{run.name}: {info.vehicles} vehicles, {info.rows} rows in {info.wall_s:.1f} s")
    return files


def submit_runs(scenario_id: str, url: str, token: str, pipeline, files: dict[str, Path], duration: float, seed: int,
                say: Callable[[str], None], timeout_s: float) -> list[str]:
    """Submit over HTTP every demo run the leaderboard does not have yet; wait for all of them.

    Returns:
        The run ids of the demo's runs, in :data:`DEMO_RUNS` order.
    """

    existing = {r.metadata.notes: r for r in pipeline.list_runs(scenario_id=scenario_id, status="done")}
    finished = []
    for run in DEMO_RUNS:
        key = run.key(duration, seed)
        if key in existing:
            say(f"{run.name}: already on the leaderboard as run {existing[key].run_id}")
            finished.append(existing[key].run_id)
            continue
        query = [("scenario_id", scenario_id), ("controller", run.controller or "baseline"),
                 ("filename", files[run.name].name), ("penetration", repr(run.penetration)),
                 ("engine", "numpy"), ("seed", str(seed)), ("notes", key)]
        query += [("param", f"{k}={v:g}") for k, v in run.params.items()]
        if run.is_baseline:
            query.append(("is_baseline", "true"))
        with Client(url, token) as client:
            accepted = upload_with_progress(client, files[run.name], query)
            say(f"{run.name}: submitted as run {accepted['run_id']}, processing...")
            result = client.wait(accepted["run_id"], timeout_s)
        if result.get("status") != "done":
            reasons = "; ".join(r.get("message", "") for r in result.get("reasons", []))
            raise RuntimeError(f"{run.name}: run {accepted['run_id']} ended {result.get('status')}: {reasons}")
        finished.append(accepted["run_id"])
    return finished
