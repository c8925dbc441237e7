"""Running a study's runs: simulate in parallel, submit each as it finishes, wait for the KPIs.

The manifest (:mod:`wavebench.study.manifest`) is updated after every step, so an interrupted or
repeated study picks up where it stopped: processed runs are reused (their KPI summary re-read
from the target, which may have reprocessed them), submitted ones are only waited for, kept
trajectories are only submitted, and only the rest is simulated.
"""

from __future__ import annotations

import time
import traceback
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from wavebench.core.errors import WavebenchError
from wavebench.sim import sumo
from wavebench.sim.run import simulate
from wavebench.study.executors import Executor
from wavebench.study.manifest import Entry, Manifest
from wavebench.study.plan import RunSpec
from wavebench.study.targets import FINAL, RunRefused, Target

#: [s] default longest wait for one run's processing.
DEFAULT_TIMEOUT_S = 3600.0

#: Stages a :class:`Reporter` hears about.
STAGES = ("simulate", "submit", "process")


class StudyError(WavebenchError):
    """A study could not finish every run; the message lists the runs and why."""

    status, code = 500, "study_failed"


class Reporter(Protocol):
    """Progress of a sweep: a total per stage, then one ``advance`` per finished item."""

    def start(self, stage: str, total: int) -> None: ...

    def advance(self, stage: str, detail: str = "") -> None: ...

    def note(self, message: str) -> None: ...


class SilentReporter:
    """A reporter that reports nothing (library use, tests)."""

    def start(self, stage: str, total: int) -> None:
        pass

    def advance(self, stage: str, detail: str = "") -> None:
        pass

    def note(self, message: str) -> None:
        pass


@dataclass
class SweepResult:
    """What a sweep did.

    Attributes:
        done: processed runs, in plan order.
        failed: runs that did not simulate or that the pipeline rejected or failed, in plan order.
        simulated: simulations run by this invocation.
        submitted: submissions made by this invocation.
        reused: runs taken from the manifest as they were.
        wall_s: [s] wall-clock time of the sweep.
    """

    done: list[Entry] = field(default_factory=list)
    failed: list[Entry] = field(default_factory=list)
    simulated: int = 0
    submitted: int = 0
    reused: int = 0
    wall_s: float = 0.0


def simulate_run(spec: RunSpec, path: str) -> dict[str, Any]:
    """Simulate one run into ``path`` on the spec's engine (runs in a worker process).

    The numpy engine runs through :func:`wavebench.sim.run.simulate`, SUMO through
    :func:`wavebench.sim.sumo.run`, each as ``wavebench simulate --engine`` calls it. Errors are
    returned, not raised, so that one broken run does not stop the other workers and the study
    can name it.

    Returns:
        ``wall_s`` [s], ``rows``, ``vehicles``, ``cavs``, ``vehicle_updates`` and ``collisions``;
        or ``error``.
    """

    try:
        if spec.engine == "sumo":
            info = sumo.run(spec.scenario_id, controller=spec.controller, penetration=spec.penetration,
                            params=spec.param_dict, seed=spec.seed, duration=spec.duration, out=Path(path),
                            compact=True)
        else:  # compact: a tenth of the bytes to upload and store (docs/trajectory-format.md)
            info = simulate(spec.scenario_id, spec.controller, spec.penetration, spec.param_dict,
                            seed=spec.seed, duration=spec.duration, out=path, compact=True)
    except Exception as exc:  # reported back by name; the traceback helps whoever reads it
        return {"error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc(limit=5)}
    return {"wall_s": round(info.wall_s, 3), "rows": info.rows, "vehicles": info.vehicles, "cavs": info.cavs,
            "vehicle_updates": info.vehicle_updates, "collisions": info.collisions}


def trajectory_path(out_dir: Path, spec: RunSpec) -> Path:
    """Where a run's trajectory is written until it is processed."""
    return out_dir / "trajectories" / f"{spec.key}.parquet"


class _Sweep:
    """One invocation's state: the manifest, the target, and the baseline decision."""

    def __init__(self, target: Target, manifest: Manifest, out_dir: Path, reporter: Reporter,
                 keep_trajectories: bool) -> None:
        self.target = target
        self.manifest = manifest
        self.out_dir = out_dir
        self.reporter = reporter
        self.keep = keep_trajectories
        self.result = SweepResult()
        self._baseline_free: dict[str, bool] = {}

    def submit(self, spec: RunSpec, sim: dict[str, Any]) -> Entry:
        """Submit the run's trajectory; a run the target refuses is returned as ``failed``."""
        wants_baseline = False
        if spec.is_baseline:
            if spec.scenario_id not in self._baseline_free:
                self._baseline_free[spec.scenario_id] = not self.target.has_baseline(spec.scenario_id)
            wants_baseline = self._baseline_free[spec.scenario_id]
        try:
            run_id, is_baseline = self.target.submit(trajectory_path(self.out_dir, spec), spec, wants_baseline)
        except RunRefused as exc:
            # E.g. the target already has this seed of this configuration (a run of another
            # duration, or a submission this manifest never heard back from): name it, go on.
            entry = Entry(spec=spec, state="failed", target=self.target.id, sim=sim,
                          reasons=[{"message": exc.message}])
            self.manifest.put(entry)
            self.reporter.advance("submit", spec.seed_label)
            self.reporter.advance("process", spec.seed_label)
            return entry
        if wants_baseline and not is_baseline:
            self.reporter.note("the token may not set baselines: the study's baseline was submitted as a plain run")
        entry = Entry(spec=spec, state="submitted", target=self.target.id, run_id=run_id, sim=sim,
                      is_baseline=is_baseline)
        self.manifest.put(entry)
        self.result.submitted += 1
        self.reporter.advance("submit", spec.seed_label)
        return entry

    def wait(self, entry: Entry, timeout_s: float) -> Entry:
        outcome = self.target.wait(entry.run_id, timeout_s)
        entry.state = "done" if outcome.status == "done" and outcome.summary else "failed"
        entry.summary = outcome.summary
        entry.reasons = outcome.reasons or ([] if entry.state == "done" else
                                            [{"message": f"pipeline status {outcome.status}"}])
        self.manifest.put(entry)
        if entry.state == "done" and not self.keep:
            trajectory_path(self.out_dir, entry.spec).unlink(missing_ok=True)
        self.reporter.advance("process", entry.spec.seed_label)
        return entry


def run_sweep(specs: Sequence[RunSpec], *, executor: Executor, target: Target, out_dir: Path,
              reporter: Reporter | None = None, timeout_s: float = DEFAULT_TIMEOUT_S,
              keep_trajectories: bool = False) -> SweepResult:
    """Simulate, submit and process every run of ``specs`` not already finished in ``out_dir``.

    Args:
        specs: the runs (see :func:`wavebench.study.plan.paper_plan`).
        executor: where simulations run.
        target: the pipeline runs are submitted to.
        out_dir: the study's directory (manifest, trajectories until processed).
        reporter: progress; silent when None.
        timeout_s: [s] longest wait for one run's processing.
        keep_trajectories: keep trajectory files after processing (they are in the pipeline's store).

    Returns:
        What was done. Runs that failed are listed in ``failed``; this function does not raise
        for them, so the caller can still write what succeeded.
    """
    started = time.perf_counter()
    reporter = reporter or SilentReporter()
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "trajectories").mkdir(exist_ok=True)
    manifest = Manifest.load(out_dir)
    sweep = _Sweep(target, manifest, out_dir, reporter, keep_trajectories)
    reused, to_wait, to_submit, to_simulate = [], [], [], []
    for spec in dict.fromkeys(specs):
        entry = manifest.get(spec.key)
        here = entry is not None and entry.target == target.id
        if here and entry.state == "done" and entry.summary:
            # Re-read, not redone: the pipeline may have reprocessed the run with newer
            # energy or query versions since, and a deleted run has to be submitted again.
            current = target.fetch(entry.run_id)
            if current is not None and current.status == "done" and current.summary:
                if current.summary != entry.summary:
                    entry.summary = current.summary
                    manifest.put(entry)
                reused.append(entry)
                continue
            if current is not None and current.status not in FINAL:
                to_wait.append(entry)
                continue
            here = False
        if here and entry.state == "submitted":
            to_wait.append(entry)
        elif entry is not None and trajectory_path(out_dir, spec).exists():
            to_submit.append(entry)
        else:
            to_simulate.append(spec)
    sweep.result.reused = len(reused)
    reporter.start("simulate", len(to_simulate))
    reporter.start("submit", len(to_submit) + len(to_simulate))
    reporter.start("process", len(to_wait) + len(to_submit) + len(to_simulate))

    refused: list[Entry] = []

    def submitted(entry: Entry) -> None:
        (to_wait if entry.state == "submitted" else refused).append(entry)

    for entry in to_submit:
        submitted(sweep.submit(entry.spec, entry.sim))
    sim_failed: list[Entry] = []
    jobs = [(spec, str(trajectory_path(out_dir, spec))) for spec in to_simulate]
    for index, info in executor.run(simulate_run, jobs):
        spec = to_simulate[index]
        sweep.result.simulated += 1
        reporter.advance("simulate", spec.seed_label)
        if "error" in info:
            failed = Entry(spec=spec, state="failed", reasons=[{"message": info["error"],
                                                               "traceback": info.get("traceback")}])
            manifest.put(failed)
            sim_failed.append(failed)
            continue
        if not trajectory_path(out_dir, spec).exists():
            raise StudyError(f"{spec.seed_label}: the worker wrote {trajectory_path(out_dir, spec)}, which this "
                             "machine cannot see; --out must be on a filesystem the workers share")
        manifest.put(Entry(spec=spec, state="simulated", sim=info))
        submitted(sweep.submit(spec, info))
    for entry in to_wait:
        sweep.wait(entry, timeout_s)

    by_key = {e.spec.key: e for e in [*reused, *to_wait, *sim_failed, *refused]}
    for spec in dict.fromkeys(specs):
        entry = by_key[spec.key]
        (sweep.result.done if entry.state == "done" else sweep.result.failed).append(entry)
    sweep.result.wall_s = time.perf_counter() - started
    return sweep.result
