"""Recompute results from the stored raw trajectories after an energy-model or query change.

Nothing is re-uploaded: the handler's processing runs again on the raw objects, writing results
under the new versions' keys (old versions' results stay where they were, untouched).

Three steps, each usable alone:

- :func:`select_targets`: which runs, and why (stale: the versions they have against the current
  ones; failed; no results yet; or named, which recomputes a run whatever its versions);
- :func:`reprocess_target`: one run, in this process, reported rather than raised;
- :func:`run_targets`: many runs, in this process or in a pool of processes that each build their
  own parts from the same settings (``wavebench reprocess --workers N``).

Runs in parallel are safe because each run is handled by exactly one process and everything a
run writes is its own: its status object, its results under version-keyed keys, its catalog rows
(SQLite in WAL mode; every process has its own connection, writes are short ``BEGIN IMMEDIATE``
transactions and wait up to 30 s for each other) and the re-simulation job it queues (the local
queue is the same kind of SQLite file).
"""

from __future__ import annotations

import multiprocessing
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass

from wavebench.core.errors import InvalidInput, NotFound, Problem
from wavebench.core.scenarios import get_scenario
from wavebench.pipeline import keys
from wavebench.pipeline.deps import Deps
from wavebench.pipeline.factories import build_parts
from wavebench.pipeline.handlers import process_run
from wavebench.pipeline.settings import PipelineSettings

#: Why a run is selected: named (recomputed whatever its versions), stale, failed, or without results.
WHY = ("named", "stale", "failed", "missing")

#: What became of a run: ``done`` (results current now), ``rejected`` (its input is bad), ``failed``.
OUTCOMES = ("done", "rejected", "failed")


def needs_reprocessing(doc: dict, deps: Deps) -> bool:
    """Whether a run's results are stale, failed or missing (rejections stand: same input)."""
    if doc["status"] == "rejected":
        return False
    return doc["status"] != "done" or (doc.get("energy_version"), doc.get("query_version")) != (
        deps.energy_version, deps.query_version)


@dataclass(frozen=True)
class Target:
    """A run selected for re-processing, as it was when selected.

    Attributes:
        run_id: the run.
        scenario_id: its scenario.
        status: its status then.
        energy_version: the energy-model version of its results then (None without results).
        query_version: the query version of its results then.
        why: one of :data:`WHY`.
        reason: the same in words, e.g. ``"stale: energy pfm-v0, current pfm-v1"``.
    """

    run_id: str
    scenario_id: str
    status: str
    energy_version: str | None
    query_version: str | None
    why: str
    reason: str

    @property
    def force(self) -> bool:
        """Recompute whatever the versions (a named run)."""
        return self.why == "named"

    def before(self) -> dict:
        return {"status": self.status, "energy_version": self.energy_version, "query_version": self.query_version}

    def to_dict(self) -> dict:
        return {"run_id": self.run_id, "scenario_id": self.scenario_id, "why": self.why, "reason": self.reason,
                "before": self.before()}


@dataclass(frozen=True)
class Outcome:
    """What re-processing one run did.

    Attributes:
        target: the run as selected.
        outcome: one of :data:`OUTCOMES`.
        detail: the handler's answer (``done``, ``rejected``, ``current``: already current when
            its turn came) or, for a failure, the error.
        after: the run's ``status``, ``energy_version`` and ``query_version`` afterwards (None
            when they could not be read).
        reasons: the run's reasons afterwards (a rejection's problems, a failure's error).
        wall_s: [s] time the run took.
    """

    target: Target
    outcome: str
    detail: str
    after: dict | None
    reasons: list[dict]
    wall_s: float

    def to_dict(self) -> dict:
        return {**self.target.to_dict(), "outcome": self.outcome, "detail": self.detail, "after": self.after,
                "reasons": self.reasons, "wall_s": round(self.wall_s, 3)}


def selection(*, run_id: str | None = None, scenario_id: str | None = None, all: bool = False) -> dict:  # noqa: A002
    """The one selection asked for, as a dict (``{"run_id": ...}``, ``{"scenario_id": ...}``, ``{"all": True}``).

    Raises:
        InvalidInput: none or more than one of them given.
    """
    given = {k: v for k, v in (("run_id", run_id), ("scenario_id", scenario_id), ("all", all or None))
             if v is not None}
    if len(given) != 1:
        raise InvalidInput("give exactly one of: a run id, a scenario id, or all")
    return given


def _why(doc: dict, deps: Deps) -> tuple[str, str]:
    status = doc["status"]
    if status == "failed":
        first = (doc.get("reasons") or [{}])[0].get("message")
        return "failed", f"failed: {first}" if first else "failed"
    if status != "done":
        return "missing", f"no results yet (status {status})"
    parts = [f"{what} {have}, current {current}" for what, have, current in (
        ("energy", doc.get("energy_version"), deps.energy_version),
        ("query", doc.get("query_version"), deps.query_version)) if have != current]
    return "stale", "stale: " + "; ".join(parts)


def _target(doc: dict, why: str, reason: str) -> Target:
    return Target(run_id=doc["run_id"], scenario_id=doc["scenario_id"], status=doc["status"],
                  energy_version=doc.get("energy_version"), query_version=doc.get("query_version"),
                  why=why, reason=reason)


def select_targets(deps: Deps, *, run_id: str | None = None, scenario_id: str | None = None,
                   all: bool = False) -> list[Target]:  # noqa: A002
    """The runs to re-process, oldest first.

    ``run_id``: that run, whatever its versions. ``all``: every run that :func:`needs_reprocessing`;
    ``scenario_id``: the same among one scenario's runs. Run states are read from the store's status
    objects (the truth), the list of runs from the catalog (synchronise it first for a remote store).

    Raises:
        InvalidInput: not exactly one of the three given.
        NotFound: an unknown run or scenario.
    """
    selection(run_id=run_id, scenario_id=scenario_id, all=all)
    catalog = deps.states.catalog
    if run_id is not None:
        record = catalog.get(run_id)
        if record is None:
            raise NotFound(f"no run {run_id!r}")
        doc = deps.states.current(run_id) or {
            "run_id": run_id, "scenario_id": record.metadata.scenario_id, "status": record.status,
            "energy_version": record.energy_version, "query_version": record.query_version}
        return [_target(doc, "named", f"named: re-processed whatever its versions (status {doc['status']})")]
    if scenario_id is not None:
        get_scenario(scenario_id)
    targets = []
    for record in reversed(catalog.list(scenario_id=scenario_id)):
        doc = deps.states.current(record.run_id)
        if doc is None:  # listed, but its status object is gone or junk: recompute it from its raw objects
            doc = {"run_id": record.run_id, "scenario_id": record.metadata.scenario_id, "status": record.status,
                   "energy_version": record.energy_version, "query_version": record.query_version}
            targets.append(_target(doc, "missing", f"no readable status object ({keys.status_key(record.run_id)})"))
        elif needs_reprocessing(doc, deps):
            targets.append(_target(doc, *_why(doc, deps)))
    return targets


def reprocess_target(deps: Deps, target: Target) -> Outcome:
    """Re-process one run in this process; a failure is reported in the outcome, not raised.

    The run's status says ``failed`` with the reason as well (the handler records it).
    """
    started = time.perf_counter()
    try:
        detail = process_run(target.scenario_id, target.run_id, deps, force=target.force)
        error = None
    except Exception as exc:
        detail, error = f"{type(exc).__name__}: {exc}", exc
    doc = deps.states.current(target.run_id)
    after = None if doc is None else {k: doc.get(k) for k in ("status", "energy_version", "query_version")}
    reasons = list(doc.get("reasons") or []) if doc else []
    if error is not None:
        outcome = "failed"
        reasons = reasons or [Problem(detail).to_dict()]
    elif detail == "rejected" or (detail == "current" and after and after["status"] == "rejected"):
        outcome = "rejected"
    elif detail in ("done", "current"):
        outcome = "done"
    elif detail == "failed":  # a raw object is gone: the run's status names it
        outcome = "failed"
    else:  # "waiting", "deleted": the run's raw objects are gone (deleted meanwhile)
        outcome, reasons = "failed", [Problem(f"the run's raw objects are missing ({detail})").to_dict()]
    return Outcome(target, outcome, detail, after, reasons, time.perf_counter() - started)


def reprocess_runs(deps: Deps, run_id: str | None = None) -> list[str]:
    """Recompute one run (whatever its versions) or every run that :func:`needs_reprocessing`, in turn.

    Returns:
        Ids of the runs recomputed (done or rejected now), in the order processed.
    """
    targets = select_targets(deps, run_id=run_id) if run_id is not None else select_targets(deps, all=True)
    outcomes = [reprocess_target(deps, target) for target in targets]
    return [o.target.run_id for o in outcomes if o.outcome in ("done", "rejected")]


# --- in a pool of processes ------------------------------------------------------------------

#: The parts of this pool worker process, built once when it starts (:func:`_start_worker`); a
#: pool's worker runs many runs, and building the parts (SQLite connections, the store) per run
#: would cost more than some runs.
_worker_deps: Deps | None = None


def _start_worker(settings: PipelineSettings) -> None:
    global _worker_deps
    _worker_deps = build_parts(settings)[3]


def _in_worker(target: Target) -> Outcome:
    if _worker_deps is None:
        raise RuntimeError("the pool worker's parts were not built")
    return reprocess_target(_worker_deps, target)


def run_targets(targets: Sequence[Target], *, workers: int = 1, settings: PipelineSettings | None = None,
                deps: Deps | None = None) -> Iterator[Outcome]:
    """Re-process runs, yielding each outcome as its run finishes.

    Args:
        targets: from :func:`select_targets`.
        workers: processes side by side; 1 runs them in turn in this process with ``deps``.
            Never more processes than runs.
        settings: the settings every pool worker builds its own parts from (same data directory,
            store and queue as the caller's); needed when ``workers > 1``.
        deps: this process's parts, for ``workers == 1``.

    A run that fails is yielded as ``failed`` and the others go on; a pool worker that dies
    (killed, out of memory) fails the runs it had and the pool is started again for the rest.
    """
    if not targets:
        return
    workers = max(1, min(int(workers), len(targets)))
    if workers == 1:
        if deps is None:
            if settings is None:
                raise ValueError("run_targets needs deps or settings")
            deps = build_parts(settings)[3]
        for target in targets:
            yield reprocess_target(deps, target)
        return
    if settings is None:
        raise ValueError("run_targets with workers > 1 needs the settings the workers build their parts from")
    yield from _pooled(targets, workers, settings)


def _pooled(targets: Sequence[Target], workers: int, settings: PipelineSettings) -> Iterator[Outcome]:
    pending = list(reversed(targets))  # popped from the end: oldest first
    while pending:
        # spawn, not fork: the caller may run threads (a progress bar's refresh, a server), and
        # forking a process with threads is unsafe.
        pool = ProcessPoolExecutor(max_workers=min(workers, len(pending)), initializer=_start_worker,
                                   initargs=(settings,), mp_context=multiprocessing.get_context("spawn"))
        finished_any = False
        try:
            for outcome in _drain(pool, pending, workers):
                finished_any = True
                yield outcome
        except _PoolBroke as broke:
            yield from broke.outcomes
            if not finished_any:  # workers die on start (bad settings): do not try forever
                for target in reversed(pending):
                    yield _failed(target, f"{_DIED}: {broke.cause}")
                pending.clear()
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


_DIED = "the worker process died"


class _PoolBroke(Exception):
    """The pool broke; ``outcomes`` are those of the runs it had (finished ones as they finished)."""

    def __init__(self, cause: BaseException, outcomes: list[Outcome]) -> None:
        super().__init__(str(cause))
        self.cause, self.outcomes = cause, outcomes


def _failed(target: Target, detail: str) -> Outcome:
    return Outcome(target, "failed", detail, None, [Problem(detail).to_dict()], 0.0)


def _broke(exc: BaseException, in_flight: dict[Future, Target]) -> _PoolBroke:
    """The runs a broken pool had: those that finished before the break keep their outcome; the
    others (the one that killed its process among them, but no telling which) fail."""
    outcomes = []
    for fut, target in in_flight.items():
        if fut.done() and not fut.cancelled() and fut.exception() is None:
            outcomes.append(fut.result())
        else:
            outcomes.append(_failed(target, f"{_DIED} while this run was in flight: {exc}"))
    in_flight.clear()
    return _PoolBroke(exc, outcomes)


def _drain(pool: ProcessPoolExecutor, pending: list[Target], workers: int) -> Iterator[Outcome]:
    """Keep ``workers + 1`` runs in flight (one waiting, so a worker never waits on this process)
    until ``pending`` is empty; raises :class:`_PoolBroke` with the runs it had when the pool
    breaks. A broken pool fails every run submitted to it, hence no more in flight than that."""
    in_flight: dict[Future, Target] = {}

    def refill() -> None:
        while pending and len(in_flight) < workers + 1:
            in_flight[pool.submit(_in_worker, pending[-1])] = pending[-1]
            pending.pop()  # only once submitted: a pool that broke keeps it for the next one

    try:
        refill()
        while in_flight:
            done, _ = wait(in_flight, return_when=FIRST_COMPLETED)
            for fut in done:
                if isinstance(fut.exception(), BrokenProcessPool):
                    raise fut.exception()
                target = in_flight.pop(fut)
                try:
                    outcome = fut.result()
                except Exception as exc:  # reprocess_target reports failures; this is the pool's own
                    outcome = _failed(target, f"{type(exc).__name__}: {exc}")
                yield outcome
            refill()
    except BrokenProcessPool as exc:
        raise _broke(exc, in_flight) from None


def counts(outcomes: Sequence[Outcome]) -> dict[str, int]:
    """How many runs ended in each of :data:`OUTCOMES`."""
    out = dict.fromkeys(OUTCOMES, 0)
    for o in outcomes:
        out[o.outcome] += 1
    return out
