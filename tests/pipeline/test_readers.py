"""Readers: every format onto the contract, derived columns checked by hand and against SUMO."""

from __future__ import annotations

import gzip
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.csv as pcsv
import pyarrow.parquet as pq
import pytest
import sumo

from wavebench.core import trajectory as contract
from wavebench.core.errors import TrajectoryError
from wavebench.pipeline import formats, readers, sources
from wavebench.pipeline.readers import convert_to_parquet, iter_trajectory

DATA = Path(__file__).parent / "data"
DOC = Path(__file__).parents[2] / "docs" / "trajectory-format.md"
SUMO_BIN = Path(sumo.SUMO_HOME) / "bin"

# A 2-lane straight road of two 250 m edges (the downstream one slow), with a human flow and a
# few automated vehicles: short enough that vehicles enter, change lanes, queue and leave.
NODES = '<nodes><node id="a" x="0" y="0"/><node id="b" x="250" y="0"/><node id="c" x="500" y="0"/></nodes>'
EDGES = ('<edges><edge id="up" from="a" to="b" numLanes="2" speed="25"/>'
         '<edge id="down" from="b" to="c" numLanes="2" speed="8"/></edges>')
ROUTES = """<routes>
  <vType id="human" carFollowModel="IDM" accel="1.3" decel="2" length="5" minGap="1"/>
  <vType id="av" carFollowModel="IDM" accel="1.3" decel="2" length="5" minGap="1"/>
  <route id="r" edges="up down"/>
  <flow id="human" type="human" route="r" begin="2" end="40" period="1.5" departLane="random" departSpeed="max"/>
  <flow id="av" type="av" route="r" begin="3" end="40" period="9" departLane="best" departSpeed="max"/>
</routes>"""
STEP = 0.5  # [s]
EXTENDED = "id,x,y,angle,type,speed,pos,lane,slope,acceleration,odometer"


def _run_sumo(work: Path, out: str, *extra: str) -> Path:
    subprocess.run([str(SUMO_BIN / "sumo"), "-n", "net.xml", "-r", "routes.xml", "--step-length", str(STEP),
                    "--end", "90", "--seed", "7", "--no-step-log", "--fcd-output", out, *extra],
                   cwd=work, check=True, capture_output=True, timeout=60)
    return work / out


@pytest.fixture(scope="session")
def sumo_fcd(tmp_path_factory) -> dict[str, Path]:
    """FCD output as SUMO writes it: XML, CSV and Parquet of one run, plus an extended Parquet."""
    work = tmp_path_factory.mktemp("sumo")
    (work / "n.nod.xml").write_text(NODES)
    (work / "n.edg.xml").write_text(EDGES)
    (work / "routes.xml").write_text(ROUTES)
    subprocess.run([str(SUMO_BIN / "netconvert"), "-n", "n.nod.xml", "-e", "n.edg.xml", "-o", "net.xml",
                    "--no-turnarounds"], cwd=work, check=True, capture_output=True, timeout=60)
    return {
        "xml": _run_sumo(work, "fcd.xml"),
        "csv": _run_sumo(work, "fcd.csv"),
        "parquet": _run_sumo(work, "fcd.parquet"),
        "extended": _run_sumo(work, "fcd_ext.parquet", "--fcd-output.attributes", EXTENDED),
    }


def _convert(src: Path, tmp_path: Path, **kw) -> tuple[pa.Table, object]:
    dst = tmp_path / f"{src.name}.out.parquet"
    report = convert_to_parquet(src, dst, **kw)
    table = pq.read_table(dst)
    assert table.schema.equals(contract.SCHEMA)
    return table, report


# -- SUMO FCD ----------------------------------------------------------------------------------


def test_sumo_formats_give_the_same_trajectory(sumo_fcd, tmp_path):
    tables = {}
    for fmt in ("xml", "csv", "parquet"):
        tables[fmt], report = _convert(sumo_fcd[fmt], tmp_path)
        assert report.format == f"sumo-fcd-{fmt}"
        assert report.step == STEP
        assert {"realized_accel", "distance", "headway", "leader_id", "edge_id", "lane_id"} <= set(
            report.columns_derived)
    raw = pq.read_table(sumo_fcd["parquet"]).filter(pa.compute.is_valid(pa.compute.field("vehicle_id")))
    assert tables["xml"].num_rows == raw.num_rows > 500
    ref = tables["parquet"]
    for fmt in ("xml", "csv"):
        t = tables[fmt]
        for name in ("time_step", "id", "edge_id", "lane_id", "vehicle_type"):
            assert t[name].to_pylist() == ref[name].to_pylist(), (fmt, name)
        # XML and CSV carry SUMO's 2 decimals; derived accelerations inherit that rounding.
        for name, tol in (("x", 0.006), ("y", 0.006), ("speed", 0.006), ("relative_position", 0.006),
                          ("realized_accel", 0.03), ("distance", 0.05)):
            np.testing.assert_allclose(t[name].to_numpy(), ref[name].to_numpy(), atol=tol, err_msg=f"{fmt} {name}")
        leaders = np.array(t["leader_id"].to_pylist(), dtype=object)
        ref_leaders = np.array(ref["leader_id"].to_pylist(), dtype=object)
        assert (leaders == ref_leaders).mean() > 0.99


def test_sumo_columns_map_onto_the_contract(sumo_fcd, tmp_path):
    table, _ = _convert(sumo_fcd["parquet"], tmp_path)
    raw = pq.read_table(sumo_fcd["parquet"]).to_pandas().dropna(subset=["vehicle_id"]).reset_index(drop=True)
    out = table.to_pandas()
    np.testing.assert_allclose(out["x"], raw["vehicle_x"])
    np.testing.assert_allclose(out["relative_position"], raw["vehicle_pos"])
    lanes = raw["vehicle_lane"]
    assert list(out["edge_id"]) == [lane.rsplit("_", 1)[0] for lane in lanes]
    assert list(out["lane_id"]) == [int(lane.rsplit("_", 1)[1]) for lane in lanes]
    assert set(out["lane_id"]) == {0, 1}
    assert {"up", "down"} <= set(out["edge_id"])
    assert list(out["vehicle_type"]) == list(raw["vehicle_type"])  # vType ids are human / av
    assert (out["road_grade"] == 0).all()


def test_derived_accel_and_odometer_match_sumo_own(sumo_fcd, tmp_path):
    derived, _ = _convert(sumo_fcd["parquet"], tmp_path)
    own, report = _convert(sumo_fcd["extended"], tmp_path)
    assert "realized_accel" in report.columns_read and "distance" in report.columns_read
    assert derived["id"].to_pylist() == own["id"].to_pylist()
    np.testing.assert_allclose(derived["realized_accel"].to_numpy(), own["realized_accel"].to_numpy(), atol=1e-4)
    # SUMO's odometer follows lane lengths; through the junction its internal lane is ~0.1 m longer
    # than the straight-line advance in x. Before the junction the two agree to float precision.
    d, o = derived["distance"].to_numpy(), own["distance"].to_numpy()
    np.testing.assert_allclose(d, o, atol=0.15)
    upstream = np.array([lane == "up" for lane in own["edge_id"].to_pylist()])
    np.testing.assert_allclose(d[upstream], o[upstream], atol=1e-3)


def test_derived_leaders_match_a_queue_built_by_hand(sumo_fcd, tmp_path):
    table, _ = _convert(sumo_fcd["parquet"], tmp_path)
    df = table.to_pandas()
    checked = 0
    busy = df[(df["time_step"] * 2).round() % 7 == 0]  # every 7th step keeps the check quick
    for (_, _, _), queue in busy.groupby(["time_step", "edge_id", "lane_id"]):
        queue = queue.sort_values("relative_position")
        ids, pos, v = list(queue["id"]), list(queue["relative_position"]), list(queue["speed"])
        for k, (_, row) in enumerate(queue.iterrows()):
            if k + 1 < len(ids):
                assert row["leader_id"] == ids[k + 1]
                assert row["headway"] == pytest.approx(pos[k + 1] - pos[k] - 5.0)
                assert row["leader_rel_speed"] == pytest.approx(v[k + 1] - v[k])
                checked += 1
            else:
                assert pd.isna(row["leader_id"]) and np.isnan(row["headway"])
            if k:
                assert row["follower_id"] == ids[k - 1]
            else:
                assert pd.isna(row["follower_id"])
    assert checked > 50
    assert (df["headway"].dropna() > 0).all()  # SUMO keeps its minGap: no overlaps


def test_small_chunks_give_the_same_result(sumo_fcd, tmp_path, monkeypatch):
    whole = {fmt: _convert(sumo_fcd[fmt], tmp_path)[0] for fmt in ("xml", "csv", "parquet")}
    monkeypatch.setattr(sources, "CHUNK_ROWS", 61)  # cuts time steps and vehicles' runs apart
    monkeypatch.setattr(sources, "CSV_BLOCK_BYTES", 3000)
    for fmt, expected in whole.items():
        batches = list(iter_trajectory(sumo_fcd[fmt]))
        assert len(batches) > 20, fmt
        assert pa.Table.from_batches(batches).equals(expected), fmt


@pytest.fixture(scope="session")
def sumo_fcd_leaders(sumo_fcd) -> dict[str, Path]:
    """The same run with SUMO's own leaders (``--fcd-output.max-leader-distance``), as XML and CSV.

    SUMO 1.28's Parquet FCD writer aborts on these attributes (it types leaderSpeed from its first
    value, the integer -1), so Parquet is not exercised here.
    """
    work = sumo_fcd["xml"].parent
    leaders = ("--fcd-output.max-leader-distance", "200")
    return {"xml": _run_sumo(work, "fcd_lead.xml", *leaders), "csv": _run_sumo(work, "fcd_lead.csv", *leaders)}


def _raw_fcd_xml(path: Path) -> pd.DataFrame:
    import xml.etree.ElementTree as ET

    rows = []
    for step in ET.parse(path).getroot():
        for v in step:
            rows.append({"time_step": float(step.get("time")), **v.attrib})
    return pd.DataFrame(rows)


def test_sumo_leaders_are_read_as_sumo_gives_them(sumo_fcd_leaders, tmp_path):
    table, report = _convert(sumo_fcd_leaders["xml"], tmp_path)
    assert {"headway", "leader_id"} <= set(report.columns_read)
    assert {"follower_id", "leader_rel_speed"} <= set(report.columns_derived)
    out = table.to_pandas()
    raw = _raw_fcd_xml(sumo_fcd_leaders["xml"])
    assert list(out["id"]) == list(raw["id"])
    has = raw["leaderID"] != ""
    assert 0.5 < has.mean() < 1.0  # some samples have no leader within 200 m: the first ones in
    assert list(out["leader_id"].isna()) == list(~has)
    assert out["headway"].isna().equals(~has) and out["leader_rel_speed"].isna().equals(~has)
    np.testing.assert_allclose(out["headway"][has], raw["leaderGap"][has].astype(float))
    np.testing.assert_allclose(out["leader_rel_speed"][has],
                               raw["leaderSpeed"][has].astype(float) - raw["speed"][has].astype(float), atol=1e-12)
    assert not (out["headway"] == -1).any()


def test_sumo_leaders_reach_across_edges(sumo_fcd, sumo_fcd_leaders, tmp_path):
    sumo_own, _ = _convert(sumo_fcd_leaders["xml"], tmp_path)
    derived, _ = _convert(sumo_fcd["xml"], tmp_path)  # the same run: leaders from queues per edge
    own, queue = sumo_own.to_pandas(), derived.to_pandas()
    assert list(own["id"]) == list(queue["id"]) and list(own["time_step"]) == list(queue["time_step"])
    edge_of = dict(zip(zip(own["time_step"], own["id"], strict=True), own["edge_id"], strict=True))
    leader_edge = [edge_of.get((t, lead)) for t, lead in zip(own["time_step"], own["leader_id"], strict=True)]
    across = np.array([pd.notna(lead) and e != le for lead, e, le in
                       zip(own["leader_id"], own["edge_id"], leader_edge, strict=True)])
    # Vehicles near the end of "up" follow one on "down": SUMO sees it, the per-edge queues cannot.
    assert across.sum() > 20
    assert queue["leader_id"][across].isna().all()
    assert set(own["edge_id"][across]) == {"up"}
    assert (own["headway"][across] > 0).all() and (own["headway"][across] < 200).all()
    # Where both have a leader on the same edge they agree (gaps to SUMO's 2 decimals).
    both = own["leader_id"].notna() & queue["leader_id"].notna()
    assert both.sum() > 1000
    assert (own["leader_id"][both] == queue["leader_id"][both]).mean() > 0.99
    same = both & (own["leader_id"] == queue["leader_id"])
    np.testing.assert_allclose(own["headway"][same], queue["headway"][same], atol=0.011)


def test_followers_turn_sumo_leaders_round(sumo_fcd_leaders, tmp_path):
    out = _convert(sumo_fcd_leaders["xml"], tmp_path)[0].to_pandas()
    followers = out[out["leader_id"].notna()].sort_values("headway").groupby(["time_step", "leader_id"])["id"].first()
    expected = [followers.get((t, v)) for t, v in zip(out["time_step"], out["id"], strict=True)]
    got = [None if pd.isna(f) else f for f in out["follower_id"]]
    assert got == expected
    assert sum(f is not None for f in got) > 1000


def test_sumo_leaders_same_from_csv_and_in_small_chunks(sumo_fcd_leaders, tmp_path, monkeypatch):
    xml = _convert(sumo_fcd_leaders["xml"], tmp_path)[0]
    csv = _convert(sumo_fcd_leaders["csv"], tmp_path)[0]
    for name in ("id", "leader_id", "follower_id"):
        assert csv[name].to_pylist() == xml[name].to_pylist(), name
    for name in ("headway", "leader_rel_speed"):
        np.testing.assert_allclose(csv[name].to_numpy(), xml[name].to_numpy(), atol=1e-9, err_msg=name)
    monkeypatch.setattr(sources, "CHUNK_ROWS", 61)  # cuts time steps apart: followers need whole ones
    batches = list(iter_trajectory(sumo_fcd_leaders["xml"]))
    assert len(batches) > 20
    assert pa.Table.from_batches(batches).equals(xml)


# -- our own formats ---------------------------------------------------------------------------


def _full_table() -> pa.Table:
    """Two vehicles, three steps, every column of the contract filled consistently."""
    rows = []
    for k, t in enumerate((0.0, 0.4, 0.8)):
        rows.append(dict(time_step=t, id="av_0", x=100.0 + 8 * k, y=1.6, speed=20.0, headway=None,
                         leader_id=None, follower_id="human_1", leader_rel_speed=None,
                         target_accel_with_noise_with_failsafe=0.1 * k, target_accel_no_noise_no_failsafe=0.2,
                         target_accel_with_noise_no_failsafe=-0.3, target_accel_no_noise_with_failsafe=0.25,
                         realized_accel=0.0, road_grade=0.01, edge_id="main", lane_id=1, distance=8.0 * k,
                         relative_position=10.0 + 8 * k, vehicle_type="av", source_id="sub-1", run_id="r0"))
        rows.append(dict(time_step=t, id="human_1", x=80.5 + 7.5 * k, y=1.6, speed=18.75, headway=14.5 + 0.5 * k,
                         leader_id="av_0", follower_id=None, leader_rel_speed=1.25,
                         target_accel_with_noise_with_failsafe=None, target_accel_no_noise_no_failsafe=None,
                         target_accel_with_noise_no_failsafe=None, target_accel_no_noise_with_failsafe=None,
                         realized_accel=-0.125, road_grade=0.01, edge_id="main", lane_id=1, distance=7.5 * k,
                         relative_position=-9.5 + 7.5 * k, vehicle_type="human", source_id="sub-1", run_id="r0"))
    return pa.Table.from_pylist(rows, schema=contract.SCHEMA)


@pytest.mark.parametrize("kind", ["parquet", "csv", "csv.gz"])
def test_our_formats_round_trip(kind, tmp_path):
    table = _full_table()
    src = tmp_path / f"run.{kind}"
    if kind == "parquet":
        pq.write_table(table, src)
    else:
        pcsv.write_csv(table, tmp_path / "run.csv")
        if kind == "csv.gz":
            with open(tmp_path / "run.csv", "rb") as f, gzip.open(src, "wb") as g:
                shutil.copyfileobj(f, g)
    out, report = _convert(src, tmp_path)
    assert out.equals(table), out.to_pandas().compare(table.to_pandas())
    assert report.format == ("parquet" if kind == "parquet" else "csv")
    assert report.compression == ("gzip" if kind == "csv.gz" else None)
    assert (report.rows, report.vehicles, report.time_start, report.time_end, report.step) == (6, 2, 0.0, 0.8, 0.4)
    assert report.columns_derived == ()


def test_named_leaders_give_followers_and_relative_speeds(tmp_path):
    # The leader has moved on to the next edge, where per-edge queues would not find it.
    full = _full_table()
    edges = pa.array(["next" if v == "av_0" else "main" for v in full["id"].to_pylist()])
    full = full.set_column(full.schema.get_field_index("edge_id"), "edge_id", edges)
    src = tmp_path / "leaders_only.csv"
    pcsv.write_csv(full.drop_columns(["follower_id", "leader_rel_speed"]), src)
    out, report = _convert(src, tmp_path)
    assert {"follower_id", "leader_rel_speed"} <= set(report.columns_derived)
    assert out["follower_id"].to_pylist() == full["follower_id"].to_pylist()
    np.testing.assert_allclose(out["leader_rel_speed"].to_numpy(zero_copy_only=False),
                               full["leader_rel_speed"].to_numpy(zero_copy_only=False))


def test_predecessor_emission_csv_is_accepted_as_is(tmp_path):
    src = DATA / "emission_predecessor.csv"
    header = src.read_text().splitlines()[0]
    assert header.startswith("time,id,x,y,speed,headway,leader_id,follower_id,leader_rel_speed,"
                             "target_accel_with_noise_with_failsafe,target_accel_no_noise_no_failsafe,"
                             "target_accel_with_noise_no_failsafe,target_accel_no_noise_with_failsafe,"
                             "realized_accel,road_grade,edge_id,lane_number,distance,relative_position")
    out, report = _convert(src, tmp_path)
    df = out.to_pandas()
    assert report.columns_derived == ("vehicle_type",)
    assert list(df["time_step"]) == [0.0, 0.0, 0.4, 0.4, 0.8, 0.8]
    assert list(df["vehicle_type"]) == ["human", "av"] * 3
    assert list(df["lane_id"]) == [0, 0, 0, 0, 1, 0]
    # headway 1000 with an empty leader means "no leader": null gap, leader and relative speed.
    human = df[df["id"] == "human_0"]
    assert human["headway"].isna().all() and human["leader_rel_speed"].isna().all()
    assert human["leader_id"].isna().all()
    av = df[df["id"] == "av_0"]
    assert list(av["headway"].iloc[:2]) == [20.0, 20.76] and np.isnan(av["headway"].iloc[2])
    assert av["leader_id"].iloc[:2].tolist() == ["human_0", "human_0"] and pd.isna(av["leader_id"].iloc[2])
    assert av["follower_id"].isna().all() and human["follower_id"].tolist() == ["av_0", "av_0", "av_0"]
    assert list(av["target_accel_no_noise_with_failsafe"]) == [0.47] * 3
    assert human["target_accel_no_noise_with_failsafe"].isna().all()
    assert set(df["source_id"]) == {"flow_2021"} and set(df["run_id"]) == {"run_0"}


def test_gzip_csv_in_blocks_shorter_than_a_line(tmp_path, monkeypatch):
    gz = tmp_path / "emission.csv.gz"
    with open(DATA / "emission_predecessor.csv", "rb") as f, gzip.open(gz, "wb") as g:
        shutil.copyfileobj(f, g)
    whole = pa.Table.from_batches(list(iter_trajectory(DATA / "emission_predecessor.csv")))
    monkeypatch.setattr(sources, "CSV_BLOCK_BYTES", 50)  # lines are ~100 bytes: carried over
    assert pa.Table.from_batches(list(iter_trajectory(gz))).equals(whole)


def test_source_and_run_ids_replace_the_files(tmp_path):
    out, report = _convert(DATA / "emission_predecessor.csv", tmp_path, source_id="s-9", run_id="7")
    assert set(out["source_id"].to_pylist()) == {"s-9"} and set(out["run_id"].to_pylist()) == {"7"}
    assert "source_id" in report.columns_derived


def test_minimal_csv_derives_accel_odometer_and_leaders_by_hand(tmp_path):
    # Rows within a step deliberately out of position order; d is alone in lane 1.
    src = tmp_path / "mini.csv"
    src.write_text("time_step,id,x,speed,lane_id\n"
                   "0.0,b,80,8,0\n0.0,a,100,10,0\n0.0,c,50,6,0\n0.0,d,90,9,1\n"
                   "0.4,b,83.2,8.5,0\n0.4,a,104,10.5,0\n0.4,c,52.4,6,0\n0.4,d,93.6,9,1\n"
                   "0.8,b,86.6,9,0\n0.8,a,108.2,11,0\n0.8,c,54.8,6,0\n0.8,d,97.2,9,1\n")
    out, report = _convert(src, tmp_path)
    df = out.to_pandas().set_index(["time_step", "id"])
    assert df.loc[(0.0, "a"), "realized_accel"] == 0.0  # first sample: no previous speed
    assert df.loc[(0.4, "a"), "realized_accel"] == pytest.approx((10.5 - 10) / 0.4)
    assert df.loc[(0.8, "b"), "realized_accel"] == pytest.approx((9 - 8.5) / 0.4)
    assert df.loc[(0.8, "c"), "realized_accel"] == 0.0
    assert df.loc[(0.8, "a"), "distance"] == pytest.approx(8.2)
    assert df.loc[(0.4, "b"), "distance"] == pytest.approx(3.2)
    assert df.loc[(0.8, "c"), "distance"] == pytest.approx(4.8)
    # Queue in lane 0 at t = 0: c (50) -> b (80) -> a (100); gaps minus the 5 m vehicle length.
    assert df.loc[(0.0, "c"), "leader_id"] == "b" and df.loc[(0.0, "c"), "headway"] == pytest.approx(25.0)
    assert df.loc[(0.0, "c"), "leader_rel_speed"] == pytest.approx(2.0)
    assert df.loc[(0.0, "b"), "leader_id"] == "a" and df.loc[(0.0, "b"), "headway"] == pytest.approx(15.0)
    assert df.loc[(0.0, "b"), "follower_id"] == "c"
    assert df.loc[(0.8, "b"), "headway"] == pytest.approx(108.2 - 86.6 - 5.0)
    assert pd.isna(df.loc[(0.0, "a"), "leader_id"]) and df.loc[(0.0, "a"), "follower_id"] == "b"
    assert pd.isna(df.loc[(0.4, "d"), "leader_id"]) and pd.isna(df.loc[(0.4, "d"), "follower_id"])
    assert set(df["y"]) == {0.0} and set(df["road_grade"]) == {0.0} and set(df["edge_id"]) == {""}
    assert (df["relative_position"] == df["x"]).all()
    assert df["target_accel_no_noise_with_failsafe"].isna().all()
    assert set(report.columns_derived) >= {"realized_accel", "distance", "headway", "leader_id", "follower_id",
                                           "leader_rel_speed", "y", "road_grade", "vehicle_type"}
    longer, _ = _convert(src, tmp_path, vehicle_length=4.0)
    assert longer.to_pandas().set_index(["time_step", "id"]).loc[(0.0, "c"), "headway"] == pytest.approx(26.0)


# -- detection ---------------------------------------------------------------------------------


def test_detection_by_content_when_the_name_says_nothing(sumo_fcd, tmp_path):
    for kind, expected in (("xml", "sumo-fcd-xml"), ("csv", "sumo-fcd-csv"), ("parquet", "sumo-fcd-parquet")):
        anonymous = tmp_path / f"upload_{kind}"
        shutil.copy(sumo_fcd[kind], anonymous)
        assert formats.detect(anonymous).fmt == expected
    gz = tmp_path / "upload_gz"
    with open(DATA / "emission_predecessor.csv", "rb") as f, gzip.open(gz, "wb") as g:
        shutil.copyfileobj(f, g)
    spec = formats.detect(gz)
    assert (spec.fmt, spec.compression, spec.delimiter) == ("csv", "gzip", ",")
    assert formats.detect(sumo_fcd["csv"]).delimiter == ";"
    xml_gz = tmp_path / "fcd.xml.gz"
    with open(sumo_fcd["xml"], "rb") as f, gzip.open(xml_gz, "wb") as g:
        shutil.copyfileobj(f, g)
    assert formats.detect(xml_gz).fmt == "sumo-fcd-xml"
    assert convert_to_parquet(xml_gz, tmp_path / "gz.parquet").rows > 500


def test_detection_refuses_what_it_cannot_read(tmp_path):
    liar = tmp_path / "run.parquet"
    shutil.copy(DATA / "emission_predecessor.csv", liar)
    with pytest.raises(TrajectoryError, match="name says parquet"):
        formats.detect(liar)
    assert formats.detect(liar, fmt="csv").fmt == "csv"  # an explicit format wins over the name
    fcd = tmp_path / "fcd.txt"
    fcd.write_text("timestep_time;vehicle_id;vehicle_x;vehicle_speed\n0.00;a;1;2\n")
    assert formats.detect(fcd, fmt="fcd-csv").fmt == "sumo-fcd-csv"
    other = tmp_path / "net.xml"
    other.write_text('<?xml version="1.0"?><net><edge id="e"/></net>')
    with pytest.raises(TrajectoryError, match=re.escape("XML root <net> is not SUMO FCD output")):
        formats.detect(other)
    with pytest.raises(TrajectoryError, match="unknown format"):
        formats.detect(liar, fmt="xlsx")


def test_docs_list_every_column_with_unit_and_requirement():
    rows = {}
    for line in DOC.read_text().splitlines():
        m = re.match(r"\|\s*`(\w+)`\s*\|\s*([^|]*)\|\s*([^|]*)\|\s*(required|optional)\s*\|", line)
        if m:
            rows[m.group(1)] = (m.group(3).strip(), m.group(4))
    for col in contract.COLUMNS:
        assert col.name in rows, col.name
        unit, need = rows[col.name]
        assert unit == (col.unit or "-"), col.name
        assert need == ("required" if col.required else "optional"), col.name


# -- files with every column: passed through, nothing recomputed -------------------------------


@pytest.fixture(scope="session")
def sim_run(tmp_path_factory) -> Path:
    """Our simulator's own Parquet (every column of the contract), several edges, lanes and CAVs."""
    from wavebench.sim.run import simulate

    out = tmp_path_factory.mktemp("sim") / "i210.parquet"
    simulate("i210-5lane-v1", "follower-stopper", penetration=0.1, duration=90, out=out, chunk_rows=4000)
    return out


def test_simulator_parquet_passes_through_unchanged(sim_run, tmp_path):
    raw = pq.read_table(sim_run)
    assert raw.schema.equals(contract.SCHEMA) and raw.num_rows > 10_000
    assert {"ghost", "i210"} <= set(raw["edge_id"].to_pylist()) and "av" in raw["vehicle_type"].to_pylist()
    # The simulator leaves the acceleration of a vehicle's first sample empty, once per vehicle.
    vehicles = len(set(raw["id"].to_pylist()))
    assert raw["realized_accel"].null_count == vehicles
    out, report = _convert(sim_run, tmp_path, source_id="sub-7", run_id="3")
    # Built by hand: the file as it is, the ids set, and the contract's 0 for a first sample.
    expected = raw.set_column(raw.schema.get_field_index("realized_accel"), "realized_accel",
                              pa.compute.fill_null(raw["realized_accel"], 0.0))
    for name, value in (("source_id", "sub-7"), ("run_id", "3")):
        expected = expected.set_column(expected.schema.get_field_index(name), name,
                                       pa.array([value] * raw.num_rows, pa.string()))
    assert out.equals(expected)
    assert report.columns_derived == ("source_id", "run_id") and report.vehicles == vehicles


def test_fast_path_equals_the_general_path(tmp_path):
    """A file with every column gives what deriving the missing ones gives on the same data."""
    src = tmp_path / "minimal.csv"
    lines = ["time,id,x,speed,lane_number"]
    for k in range(60):  # three lanes, vehicles entering and leaving, odd positions
        t = round(0.4 * k, 2)
        for j in range(max(0, k // 3 - 8), k // 3 + 1):
            age = k - 3 * j
            lines.append(f"{t},{'av' if j % 4 == 0 else 'human'}_{j},{7.3 * age + 0.01 * j:.3f},"
                         f"{7 + 0.1 * (age % 5):.2f},{j % 3}")
    src.write_text("\n".join(lines) + "\n")
    general, report = _convert(src, tmp_path, source_id="s", run_id="r")
    assert {"realized_accel", "distance", "headway", "leader_id", "follower_id"} <= set(report.columns_derived)
    assert general["leader_id"].null_count < general.num_rows / 2  # queues with leaders exist
    full = tmp_path / "full.parquet"
    pq.write_table(general, full)
    fast, report = _convert(full, tmp_path, source_id="s", run_id="r")
    assert report.columns_derived == ("source_id", "run_id")
    assert fast.equals(general)
    # Drop the derived columns again: the general path on the fast path's input agrees as well.
    derived = ["realized_accel", "distance", "headway", "leader_id", "follower_id", "leader_rel_speed"]
    partial = tmp_path / "partial.parquet"
    pq.write_table(general.drop_columns(derived), partial)
    again, report = _convert(partial, tmp_path, source_id="s", run_id="r")
    assert set(derived) <= set(report.columns_derived)
    assert again.equals(general)


def test_fast_path_in_small_chunks_and_row_groups(sim_run, tmp_path, monkeypatch):
    whole, _ = _convert(sim_run, tmp_path)
    monkeypatch.setattr(sources, "CHUNK_ROWS", 997)  # cuts time steps and vehicles' runs apart
    monkeypatch.setattr(readers, "ROW_GROUP_ROWS", 5000)
    dst = tmp_path / "small.parquet"
    convert_to_parquet(sim_run, dst)
    assert pq.read_table(dst).equals(whole)
    meta = pq.ParquetFile(dst).metadata
    assert meta.num_row_groups == -(-whole.num_rows // 5000)  # batches gathered into full groups
    assert all(meta.row_group(i).num_rows == 5000 for i in range(meta.num_row_groups - 1))


def test_output_encodings(sim_run, tmp_path):
    dst = tmp_path / "out.parquet"
    convert_to_parquet(sim_run, dst)
    group = pq.ParquetFile(dst).metadata.row_group(0)
    for i in range(group.num_columns):
        col = group.column(i)
        field = contract.SCHEMA.field(col.path_in_schema)
        assert col.compression == "SNAPPY", col.path_in_schema
        dictionary = any("DICTIONARY" in e for e in col.encodings)
        assert dictionary == (not pa.types.is_floating(field.type)), (col.path_in_schema, col.encodings)
