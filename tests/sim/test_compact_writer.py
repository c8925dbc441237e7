"""The simulator's compact trajectory files: size, round trip against the plain writer, CLI default."""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from wavebench.cli import app
from wavebench.core import compact, provenance
from wavebench.core.trajectory import DECIMALS, SCHEMA
from wavebench.sim.run import simulate
from wavebench.sim.trajectory import TrajectoryWriter, read_table

#: The issue's goal for the simulator's I-210 run [bytes per vehicle-sample].
MAX_BYTES_PER_SAMPLE = 12.0


@pytest.fixture(scope="module")
def i210(tmp_path_factory) -> dict:
    """A 900 s I-210 run written by the plain and by the compact writer (same seed)."""
    d = tmp_path_factory.mktemp("i210")
    out = {}
    for form in ("plain", "compact"):
        path = d / f"{form}.parquet"
        info = simulate("i210-5lane-v1", controller="follower-stopper", penetration=0.1, duration=900.0, out=path,
                        seed=4, compact=form == "compact")
        out[form] = (path, info)
    return out


def _sorted(table):
    return table.sort_by([("time_step", "ascending"), ("id", "ascending")])


def test_short_i210_run_takes_at_most_12_bytes_per_sample(i210) -> None:
    path, info = i210["compact"]
    plain_path, _ = i210["plain"]
    per_sample = path.stat().st_size / info.rows
    assert info.rows > 1_000_000 and per_sample <= MAX_BYTES_PER_SAMPLE, per_sample
    assert plain_path.stat().st_size / path.stat().st_size > 7  # the plain writer's ~94 B/sample
    meta = pq.read_metadata(path)
    assert compact.is_compact(meta.metadata) and not compact.is_compact(pq.read_metadata(plain_path).metadata)
    assert provenance.read(path) == provenance.read(plain_path)  # the run record is kept


def test_compact_reads_back_as_the_plain_file_within_the_declared_precision(i210) -> None:
    plain = _sorted(read_table(i210["plain"][0]))
    back = read_table(i210["compact"][0])
    assert back.schema.equals(SCHEMA) and back.num_rows == plain.num_rows
    times = back["time_step"].to_numpy()
    assert np.all(np.diff(times) >= 0)  # time order, as the plain file
    back = _sorted(back)
    for name in ("id", "leader_id", "follower_id", "edge_id", "lane_id", "vehicle_type"):
        assert back[name].equals(plain[name]), name
    for name, decimals in DECIMALS.items():
        x, y = (t[name].to_numpy(zero_copy_only=False) for t in (plain, back))
        np.testing.assert_array_equal(np.isnan(x), np.isnan(y), err_msg=name)
        assert np.nanmax(np.abs(x - y), initial=0.0) <= 0.5 * 10.0**-decimals * (1 + 1e-6), name


def test_same_seed_same_compact_file(tmp_path) -> None:
    paths = [tmp_path / f"{k}.parquet" for k in "ab"]
    for path in paths:
        simulate("ring-22-v1", controller="follower-stopper", duration=30.0, out=path, seed=2, compact=True)
    assert paths[0].read_bytes() == paths[1].read_bytes()


def test_cli_writes_compact_by_default_and_plain_on_request(tmp_path) -> None:
    runner = CliRunner()
    for args, expect in (([], True), (["--plain"], False)):
        out = tmp_path / f"ring{len(args)}.parquet"
        result = runner.invoke(app, ["simulate", "ring-22-v1", "--duration", "10", "--out", str(out), *args])
        assert result.exit_code == 0, result.output
        assert compact.is_compact(pq.read_metadata(out).metadata) is expect
        assert read_table(out).num_rows == 22 * 26
    # CSV is always plain text.
    out = tmp_path / "ring.csv"
    assert runner.invoke(app, ["simulate", "ring-22-v1", "--duration", "10", "--out", str(out)]).exit_code == 0
    assert read_table(out).num_rows == 22 * 26


def test_writer_keeps_chunks_and_csv_ignores_compact(tmp_path) -> None:
    out = tmp_path / "t.parquet"
    with TrajectoryWriter(out, chunk_rows=10, compact=True) as w:
        for k in range(3):
            w.write({"time_step": np.full(12, k * 0.4), "id": [f"av_{i}" for i in range(12)], "x": np.arange(12.0),
                     "speed": np.ones(12), "headway": np.where(np.arange(12) > 5, np.nan, 3.0)})
    assert pq.read_metadata(out).num_row_groups >= 2
    t = read_table(out)
    assert t.schema.equals(SCHEMA) and t["headway"].null_count == 18 and t["time_step"].to_pylist()[-1] == 0.8
    assert t["id"].to_pylist()[:12] == [f"av_{i}" for i in range(12)]
    with TrajectoryWriter(tmp_path / "t.csv", compact=True) as w:
        w.write({"time_step": [0.0], "id": ["av_0"], "x": [1.23456789], "speed": [1.0]})
    assert read_table(tmp_path / "t.csv")["x"].to_pylist() == [1.23456789]
