"""Lane-change cadence and chunked recording: the choices that keep the engine's step cheap."""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq
import pytest

from wavebench.sim.lanechange import MobilParams
from wavebench.sim.run import build_engine, simulate


def _change_steps(params: dict, steps: int) -> tuple[set[int], int]:
    """Step indices at which some vehicle changed lane, and the total count of changes."""
    engine = build_engine("i210-5lane-v1", params=params, seed=1)
    at = set()
    for _ in range(steps):
        before = engine.lane_change_count
        k = engine.step_index
        engine.step()
        if engine.lane_change_count > before:
            at.add(k)
    return at, engine.lane_change_count


def test_lane_changes_are_decided_every_interval_only():
    at, count = _change_steps({}, 375)
    assert count > 0
    every = round(MobilParams().interval / 0.4)
    assert every == 3
    assert all(k % every == 0 for k in at)
    # Decisions alternate direction, so both left and right decision steps produced changes.
    assert {(k // every) % 2 for k in at} == {0, 1}


def test_a_one_step_interval_decides_at_every_step():
    at, count = _change_steps({"lc.interval": 0.4}, 375)
    assert count > 0
    assert any(k % 3 != 0 for k in at)


def test_negative_interval_is_rejected_naming_the_field():
    with pytest.raises(ValueError, match="MobilParams.interval"):
        MobilParams(interval=-1.0)


@pytest.mark.parametrize("chunk_rows", [1, 777])
def test_recorder_chunking_does_not_change_the_file(tmp_path, chunk_rows):
    ref = simulate("i210-5lane-v1", duration=40.0, out=tmp_path / "ref.parquet", seed=2)
    other = simulate("i210-5lane-v1", duration=40.0, out=tmp_path / "c.parquet", seed=2, chunk_rows=chunk_rows)
    assert other.rows == ref.rows > 0
    a, b = pq.read_table(tmp_path / "ref.parquet"), pq.read_table(tmp_path / "c.parquet")
    assert a.equals(b)
    ids = np.asarray(a["id"].to_pylist())
    assert ids[0].startswith("human_")


def test_time_and_position_statistics_are_written(tmp_path):
    simulate("i210-5lane-v1", duration=20.0, out=tmp_path / "s.parquet", seed=0)
    meta = pq.ParquetFile(tmp_path / "s.parquet").metadata
    col = {meta.row_group(0).column(i).path_in_schema: meta.row_group(0).column(i) for i in range(meta.num_columns)}
    assert col["time_step"].statistics.max == pytest.approx(20.0)
    assert col["x"].statistics.min >= 0.0
    assert col["time_step"].compression == "SNAPPY"
