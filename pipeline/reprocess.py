"""Recompute results from the stored raw trajectories after an energy-model or query change.

Nothing is re-uploaded: the handler's processing runs again on the raw objects, writing results
under the new versions' keys (old versions' results stay where they were, untouched).
"""

from __future__ import annotations

from wavebench.pipeline.handlers import Deps, process_run


def needs_reprocessing(doc: dict, deps: Deps) -> bool:
    """Whether a run's results are stale, failed or missing (rejections stand: same input)."""
    if doc["status"] == "rejected":
        return False
    return doc["status"] != "done" or (doc.get("energy_version"), doc.get("query_version")) != (
        deps.energy_version, deps.query_version)


def reprocess_runs(deps: Deps, run_id: str | None = None) -> list[str]:
    """Recompute one run (whatever its versions) or every run that :func:`needs_reprocessing`.

    Returns:
        Ids of the runs recomputed (done or rejected now), in the order processed.
    """
    if run_id is not None:
        record = deps.states.catalog.get(run_id)
        targets = [(record.metadata.scenario_id, run_id)] if record else []
        force = True
    else:
        targets = []
        for record in reversed(deps.states.catalog.list()):
            doc = deps.states.current(record.run_id)
            if doc is not None and needs_reprocessing(doc, deps):
                targets.append((record.metadata.scenario_id, record.run_id))
        force = False
    done = []
    for scenario_id, rid in targets:
        if process_run(scenario_id, rid, deps, force=force) in ("done", "rejected"):
            done.append(rid)
    return done
