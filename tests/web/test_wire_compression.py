"""`Client.upload` (and so `wavebench submit`) gzips text files on the way: the server stores and
reads the gzip as it came, and the run's KPIs are those of the uncompressed upload."""

from __future__ import annotations

import gzip

from conftest import SCENARIO
from trajectories import road_wave, write

from wavebench.client import Client, should_compress
from wavebench.pipeline import keys


def _raw_object(pipeline, scenario_id: str, run_id: str):
    layout = keys.RunKeys(scenario_id, run_id)
    (obj,) = [o for o in pipeline.store.list(layout.raw_prefix) if keys.is_trajectory_name(o.key.rsplit("/", 1)[-1])]
    return obj


def test_a_csv_goes_gzipped_and_scores_as_the_plain_upload(server, pipeline, tmp_path) -> None:
    csv = write(road_wave(SCENARIO, amplitude=2.5, spacing=60.0), tmp_path / "wire.csv")
    assert should_compress(csv)
    query = [("filename", csv.name), ("scenario_id", SCENARIO), ("controller", "idm")]
    with Client(server.url, server.submit_token) as client:
        zipped = client.upload(csv, query + [("seed", "901")])
        plain = client.upload(csv, query + [("seed", "902")], compress=False)
        zipped, plain = client.wait(zipped["run_id"], 300), client.wait(plain["run_id"], 300)
    assert zipped["status"] == plain["status"] == "done", (zipped, plain)
    assert zipped["metadata"]["filename"] == "wire.csv.gz" and plain["metadata"]["filename"] == "wire.csv"
    stored = _raw_object(pipeline, SCENARIO, zipped["run_id"])
    assert stored.key.endswith(".csv.gz")
    assert stored.size < csv.stat().st_size / 3  # what went over the wire is what is stored
    assert gzip.decompress(pipeline.store.get_bytes(stored.key)) == csv.read_bytes()
    assert _raw_object(pipeline, SCENARIO, plain["run_id"]).size == csv.stat().st_size
    for name in ("fuel_economy_mpg", "throughput_veh_per_hour", "avg_speed_m_per_s", "vehicles_counted"):
        assert zipped["summary"][name] == plain["summary"][name], name


def test_parquet_and_gzip_files_go_as_they_are(tmp_path) -> None:
    parquet = write(road_wave(SCENARIO, amplitude=2.5, spacing=60.0), tmp_path / "run.parquet")
    csv = write(road_wave(SCENARIO, amplitude=2.5, spacing=60.0), tmp_path / "run.csv")
    (tmp_path / "run.csv.gz").write_bytes(gzip.compress(csv.read_bytes()))
    assert not should_compress(parquet) and not should_compress(tmp_path / "run.csv.gz")
