"""A compact upload that conversion would not change is validated and read as it is, not rewritten:
the run is the same as when it was converted, its stages say so, and its per-sample result
(derived or kept) carries the run's id, not the file's."""

from __future__ import annotations

import json

import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

from wavebench.core import compact
from wavebench.core.scenarios import get_scenario
from wavebench.pipeline import keys
from wavebench.pipeline.kpis import compute_kpis
from wavebench.pipeline.readers import convert_to_parquet
from wavebench.pipeline.records import RunMetadata
from wavebench.pipeline.service import create_pipeline
from wavebench.pipeline.settings import PipelineSettings
from wavebench.sim.run import simulate


@pytest.fixture(scope="module")
def ring_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("reused")
    files = {form: d / f"ring-{form}.parquet" for form in ("compact", "plain")}
    for seed, (form, path) in enumerate(files.items()):
        simulate("ring-22-v1", controller="follower-stopper", penetration=0.1, seed=seed, out=path,
                 compact=form == "compact")
    assert compact.is_compact(pq.read_metadata(files["compact"]).metadata)
    return files


def test_a_compact_upload_is_not_rewritten_and_ranks_as_its_conversion(tmp_path, ring_files) -> None:
    pipeline = create_pipeline(PipelineSettings(data_dir=tmp_path / "data", reproduce=False, store_trajectories=True))
    try:
        ids = {}
        for seed, (form, path) in enumerate(ring_files.items()):
            with path.open("rb") as f:
                ids[form] = pipeline.submit(f, RunMetadata(scenario_id="ring-22-v1", controller="follower-stopper",
                                                           filename=path.name, seed=seed)).run_id
        pipeline.process_pending(120)
        status = {form: json.loads(pipeline.store.get_bytes(keys.status_key(run_id))) for form, run_id in ids.items()}
        assert {s["status"] for s in status.values()} == {"done"}
        assert "validate" in status["compact"]["stages_s"] and "validate+convert" not in status["compact"]["stages_s"]
        assert "validate+convert" in status["plain"]["stages_s"]  # a plain file is converted, as before
        # The run read as it is ranks as its conversion does.
        converted = convert_to_parquet(ring_files["compact"], tmp_path / "converted.parquet", source_id="x",
                                       run_id="x")
        expected = compute_kpis(converted.dst, get_scenario("ring-22-v1")).summary["fuel_economy_mpg"]
        got = pipeline.get_run(ids["compact"]).summary["fuel_economy_mpg"]
        assert got.keys() == expected.keys() and all(got[d] == pytest.approx(expected[d], rel=1e-12) for d in got)
        for form, run_id in ids.items():
            kept = pipeline.read_table(run_id, keys.TRAJECTORIES)
            assert set(pc.unique(kept["run_id"]).to_pylist()) == set(pc.unique(kept["source_id"]).to_pylist()) == {run_id}
            assert kept.num_rows == pq.read_metadata(ring_files[form]).num_rows
            derived = tmp_path / f"derived-{form}.parquet"  # as a download derives it when it was not kept
            assert pipeline.derive_trajectories(run_id, derived) == kept.num_rows
            assert set(pc.unique(pq.read_table(derived, columns=["run_id"])["run_id"]).to_pylist()) == {run_id}
    finally:
        pipeline.close()
