"""A sound file that measures nothing is rejected with the scenario's window, not ranked with null KPIs.

A ring run of 300 s is exactly the ring's warm-up (docs/simulation.md suggests such short runs to
try things out): nothing is measured, so every fuel-economy KPI would be null. It used to end
"done" with no reason and be ranked with nulls.
"""

from __future__ import annotations

from wavebench.core.scenarios import get_scenario
from wavebench.pipeline.records import RunMetadata
from wavebench.pipeline.service import create_pipeline
from wavebench.pipeline.settings import PipelineSettings
from wavebench.sim.run import simulate


def test_a_run_of_only_the_warm_up_is_rejected_naming_warm_up_horizon_and_what_the_file_covers(tmp_path) -> None:
    ring = get_scenario("ring-22-v1")
    short, full = tmp_path / "warmup-only.parquet", tmp_path / "full.parquet"
    simulate(ring.id, duration=ring.warmup, out=short)
    simulate(ring.id, duration=ring.warmup + 30.0, out=full)  # 30 s measured: enough to count vehicles
    pipeline = create_pipeline(PipelineSettings(data_dir=tmp_path / "data", reproduce=False))
    try:
        ids = {}
        for path in (short, full):
            with path.open("rb") as fh:
                ids[path.name] = pipeline.submit(fh, RunMetadata(scenario_id=ring.id, filename=path.name,
                                                                 controller="idm")).run_id
        pipeline.process_pending(timeout_s=120)
        rejected = pipeline.get_run(ids[short.name])
        assert rejected.status == "rejected"
        (reason,) = rejected.reasons
        assert reason["file"] == short.name and reason["column"] == "time_step"
        message = reason["message"]
        assert "measures nothing" in message
        assert f"warm-up of {ring.warmup:g} s" in message and f"horizon of {ring.horizon:g} s" in message
        assert f"the file covers t in [0, {ring.warmup:g}] s" in message
        # Nothing of it is ranked or stored as a result; the run that measures something is done.
        assert pipeline.get_run(ids[full.name]).status == "done"
        ranked = {row["run_id"] for row in pipeline.catalog.kpi_rows(ring.id, "fleet-mix-v1")}
        assert ranked == {ids[full.name]}
        results = [o.key for o in pipeline.store.list("results/")]
        assert any(ids[full.name] in key for key in results)
        assert not any(ids[short.name] in key for key in results)
        # The upload itself stays with its reasons (docs/trajectory-format.md, "Validation").
        raw = [o.key for o in pipeline.store.list("raw/") if ids[short.name] in o.key]
        assert sorted(k.rsplit("/", 1)[1] for k in raw) == ["metadata.json", "trajectory.parquet"]
    finally:
        pipeline.close()
