"""The per-sample result (``trajectories``) is kept only with ``store_trajectories``; otherwise it is
derived from the raw upload when asked for, and the two are the same table."""

from __future__ import annotations

import pyarrow.compute as pc

from wavebench.pipeline import keys
from wavebench.pipeline.records import RunMetadata
from wavebench.pipeline.service import create_pipeline
from wavebench.pipeline.settings import PipelineSettings


def _process(tmp_path, ring_csv, keep: bool):
    pipeline = create_pipeline(PipelineSettings(data_dir=tmp_path / f"keep-{keep}", reproduce=False,
                                                store_trajectories=keep))
    with ring_csv.open("rb") as f:
        run_id = pipeline.submit(f, RunMetadata(scenario_id="ring-22-v1", controller="idm",
                                                filename=ring_csv.name)).run_id
    pipeline.process_pending(120)
    assert pipeline.get_run(run_id).status == "done"
    return pipeline, run_id


def _stored(pipeline, run_id: str) -> list[str]:
    return [o.key for o in pipeline.store.list(f"{keys.RESULTS}{keys.TRAJECTORIES}/") if f"run={run_id}" in o.key]


def test_trajectories_are_derived_when_not_kept_and_equal_the_kept_ones(tmp_path, ring_csv) -> None:
    derived_pipeline, derived_id = _process(tmp_path, ring_csv, keep=False)
    kept_pipeline, kept_id = _process(tmp_path, ring_csv, keep=True)
    try:
        assert _stored(derived_pipeline, derived_id) == []
        assert len(_stored(kept_pipeline, kept_id)) == 1
        assert keys.TRAJECTORIES in derived_pipeline.table_names(derived_id)
        derived = derived_pipeline.read_table(derived_id, keys.TRAJECTORIES)
        kept = kept_pipeline.read_table(kept_id, keys.TRAJECTORIES)
        assert derived.num_rows == kept.num_rows > 0
        assert derived.schema == kept.schema
        order = [("id", "ascending"), ("time_step", "ascending")]
        derived, kept = derived.sort_by(order), kept.sort_by(order)
        for name in ("time_step", "x", "speed", "model_id", "fuel_rate_gps", "power_w", "infeasible"):
            assert derived[name].equals(kept[name]), name
        # The run ids differ (each pipeline made its own); everything else is the same.
        assert pc.all(pc.equal(derived["run_id"], derived_id)).as_py()
    finally:
        derived_pipeline.close()
        kept_pipeline.close()
