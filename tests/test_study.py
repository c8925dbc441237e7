"""`wavebench study paper` end to end: simulate -> submit over HTTP -> processed -> figure files.

The server is real uvicorn on 127.0.0.1 with the real pipeline and its consumer; simulations run
in a real process pool and, in one test, on a real Dask LocalCluster; the SUMO test runs real
SUMO. The horizon is cut to 60 s after the warm-up of the 22-vehicle ring so a run simulates in
about a second. The entries' intervals are checked against a t interval computed here from the
run table with scipy, not through ``wavebench.core.stats``.
"""

from __future__ import annotations

import json
import re
import socket
import threading
from pathlib import Path

import httpx
import numpy as np
import pandas as pd
import pytest
import uvicorn
from scipy import stats
from typer.testing import CliRunner

from wavebench.cli import app
from wavebench.sim import sumo
from wavebench.study.entries import build_entries
from wavebench.study.manifest import Manifest
from wavebench.study.plan import RunSpec, paper_plan, parse_seeds, resolve_duration
from wavebench.study.table import VOLATILE_COLUMNS
from wavebench.web.paths import API_PREFIX

SCENARIO = "ring-22-v1"
DURATION = 360.0  # [s] warm-up 300 s + 60 s measured
SWEEP = ["--scenario", SCENARIO, "--duration", f"{DURATION:g}", "--penetrations", "0.1", "--v-des", "4,6",
         "--gammas", "1.0", "--workers", "2", "--seed", "3"]


def _cli(*args: str):
    return CliRunner().invoke(app, ["study", "paper", *args], catch_exceptions=False)


def _traces(html: str) -> list[dict]:
    """The data traces of figure.html's ``Plotly.newPlot`` call (not the embedded plotly.js)."""
    call = html.rindex("Plotly.newPlot(")
    start = html.index("[", html.index(",", call))
    return json.JSONDecoder().raw_decode(html, start)[0]


def _error_bars(html: str) -> list[dict]:
    return [t["error_y"] for t in _traces(html) if t.get("error_y", {}).get("array") is not None]


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    """A wavebench server (uvicorn, consumer on) on a free loopback port, and an admin token."""
    from wavebench.web.app import create_app
    from wavebench.web.auth import TokenStore
    from wavebench.web.settings import WebSettings

    data = tmp_path_factory.mktemp("server-data")
    settings = WebSettings(data_dir=data, poll_interval_s=0.05, wait_time_s=1)
    token = TokenStore.in_data_dir(data).create("study-lab", admin=True)
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind(("127.0.0.1", 0))
    sock.listen(128)  # bound before the thread starts: clients may connect at once
    uv = uvicorn.Server(uvicorn.Config(create_app(settings), log_level="warning", lifespan="on"))
    thread = threading.Thread(target=uv.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{sock.getsockname()[1]}", token
    uv.should_exit = True
    thread.join(timeout=30)
    sock.close()
    assert not thread.is_alive(), "uvicorn did not stop"


@pytest.fixture(scope="module")
def http_study(server, tmp_path_factory):
    """The study run once over HTTP: (out dir, the command's JSON report)."""
    url, token = server
    out = tmp_path_factory.mktemp("study-http")
    result = _cli(*SWEEP, "--url", url, "--token", token, "--out", str(out), "--json")
    assert result.exit_code == 0, result.output
    return out, json.loads(result.stdout)


def test_study_runs_end_to_end_over_http(server, http_study):
    url, _ = server
    out, report = http_study
    assert (report["runs"], report["done"], report["failed"]) == (5, 5, 0)
    assert (report["simulated"], report["submitted"], report["reused"]) == (5, 5, 0)
    for kind in ("png", "html", "csv", "summary", "manifest"):
        assert (out / Path(report["files"][kind]).name).stat().st_size > 0, kind
    assert (out / "figure.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    html = (out / "figure.html").read_text()
    assert "<script src=" not in html and "Plotly.newPlot" in html  # plotly.js embedded, no CDN
    assert "10 % CAVs" in (out / "summary.md").read_text()

    table = pd.read_csv(out / "table.csv")
    specs = paper_plan(SCENARIO, duration=DURATION, seed=3, penetrations=[0.1], v_des=[4, 6], gammas=[1.0])
    assert sorted(table["config_hash"]) == sorted(s.key for s in specs)
    assert table["fleet_mpg"].notna().all() and (table["fleet_mpg"] > 0).all()
    assert table["is_baseline"].sum() == 1 and table.loc[table["is_baseline"], "fuel_saved_pct"].item() == 0
    base_mpg = table.loc[table["is_baseline"], "fleet_mpg"].item()
    runs = table[~table["is_baseline"]]
    assert np.allclose(runs["mpg_change_pct"], 100 * (runs["fleet_mpg"] / base_mpg - 1))
    assert np.allclose(runs["fuel_saved_pct"], 100 * (1 - base_mpg / runs["fleet_mpg"]))

    # One seed: the entries are the runs, with the same numbers and no interval; no error bars.
    entries = pd.read_csv(out / "entries.csv")
    assert len(entries) == len(table) and (entries["n"] == 1).all()
    merged = entries.merge(table, on=["variant", "v_des_m_per_s"], suffixes=("", "_run"))
    for column in ("fleet_mpg", "mpg_change_pct", "fuel_saved_pct", "speed_change_pct"):
        assert np.allclose(merged[column], merged[f"{column}_run"]), column
    assert entries[[c for c in entries.columns if c.endswith(("_low", "_high"))]].isna().all().all()
    assert len(_traces(html)) >= 2 and not _error_bars(html)
    assert not re.search(r"\[[+-]?\d", (out / "summary.md").read_text())  # no interval in brackets

    # The server ranks the same runs as entries (one seed each); the study's baseline became the
    # fresh server's baseline, so the leaderboard's changes are the study table's.
    board = httpx.get(f"{url}{API_PREFIX}/leaderboard/{SCENARIO}", timeout=30).json()
    assert board["baseline"]["run_id"] == table.loc[table["is_baseline"], "run_id"].item()
    ranked = {entry["run_ids"][0]: entry for entry in board["entries"] if entry["n"] == 1}
    assert set(table["run_id"]) <= set(ranked)
    mpgs = [entry["fuel_economy_mpg"]["value"] for entry in board["entries"]]
    assert mpgs == sorted(mpgs, reverse=True)
    for _, row in table[~table["is_baseline"]].iterrows():
        entry = ranked[row["run_id"]]
        for column in ("fuel_saved_pct", "mpg_change_pct", "speed_change_pct"):
            assert entry[column]["value"] == pytest.approx(row[column], rel=1e-9), column
        assert bool(entry["inflow_drop"]) == row["inflow_drop"]  # null: no throughput on a ring
        assert bool(entry["speed_drop"]) == row["speed_drop"]


def test_second_invocation_redoes_nothing(server, http_study):
    url, token = server
    out, _ = http_study
    before = httpx.get(f"{url}{API_PREFIX}/runs", params={"scenario": SCENARIO}, timeout=30).json()
    first = pd.read_csv(out / "table.csv")
    result = _cli(*SWEEP, "--url", url, "--token", token, "--out", str(out), "--json")
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert (report["simulated"], report["submitted"], report["reused"], report["done"]) == (0, 0, 5, 5)
    after = httpx.get(f"{url}{API_PREFIX}/runs", params={"scenario": SCENARIO}, timeout=30).json()
    assert len(after) == len(before)
    pd.testing.assert_frame_equal(pd.read_csv(out / "table.csv"), first)
    manifest = Manifest.load(out)
    assert {e.state for e in manifest.entries.values()} == {"done"}
    assert not list((out / "trajectories").iterdir())  # processed trajectories are not kept


def test_dask_executor_gives_the_local_table(http_study, tmp_path):
    """Same seeds on a Dask LocalCluster, submitted to an embedded pipeline: the same rows."""
    out_local, _ = http_study
    out = tmp_path / "study-dask"
    args = [a if a != "4,6" else "4" for a in SWEEP]
    args[args.index("--gammas") + 1] = ""
    embedded = ["--data", str(tmp_path / "data"), "--out", str(out), "--json", "--keep-trajectories"]
    result = _cli(*args, "--executor", "dask", *embedded)
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert (report["simulated"], report["done"]) == (2, 2)
    dask_table = pd.read_csv(out / "table.csv").drop(columns=list(VOLATILE_COLUMNS))
    local = pd.read_csv(out_local / "table.csv").drop(columns=list(VOLATILE_COLUMNS))
    local = local[local["config_hash"].isin(dask_table["config_hash"])].reset_index(drop=True)
    assert len(local) == 2
    pd.testing.assert_frame_equal(dask_table, local, rtol=1e-9)

    # Kept trajectories pointed at another data directory are submitted there, not re-simulated.
    moved = [a if a != str(tmp_path / "data") else str(tmp_path / "data2") for a in embedded]
    result = _cli(*args, *moved)
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert (report["simulated"], report["submitted"], report["reused"], report["done"]) == (0, 2, 0, 2)
    assert {e.target for e in Manifest.load(out).entries.values()} == {f"data:{(tmp_path / 'data2').resolve()}"}

    # A run recorded as simulated whose seed the target already has (a submission the manifest
    # never heard back from): the pipeline refuses the duplicate, the study names it and goes on.
    manifest = Manifest.load(out)
    fs = next(e for e in manifest.entries.values() if not e.spec.is_baseline)
    fs.state, fs.run_id, fs.target, fs.summary = "simulated", None, None, None
    manifest.put(fs)
    result = _cli(*args, *moved)
    assert result.exit_code == 1
    report = json.loads(result.stdout)
    assert (report["simulated"], report["reused"], report["done"], report["failed"]) == (0, 1, 1, 1)
    assert "duplicate" in report["failures"][0]["reasons"][0]
    assert "duplicate" in (out / "summary.md").read_text()


def test_run_identity_and_the_paper_grid():
    specs = paper_plan("i210-5lane-v1", duration=1920.0)
    assert len(specs) == 1 + 2 * 5 * (1 + 2) and specs[0].is_baseline
    assert len({s.key for s in specs}) == len(specs)
    again = RunSpec.make("i210-5lane-v1", "idm-relaxation", 0.05, {"v_des": 3, "gamma": 0.5}, 0, 1920)
    assert again.key in {s.key for s in specs} and again.variant == "IDM+R γ=0.5"
    assert RunSpec.from_dict(again.to_dict()) == again
    assert RunSpec.make("i210-5lane-v1", "idm-relaxation", 0.05, {"v_des": 3, "gamma": 0.5}, 1, 1920).key != again.key
    assert resolve_duration("i210-5lane-v1", None, True) == 720.0 + 180.0
    with pytest.raises(ValueError, match="warm-up"):
        resolve_duration("i210-5lane-v1", 600.0, False)


def test_manifest_rejects_an_entry_that_does_not_match_its_hash(tmp_path):
    spec = RunSpec.make(SCENARIO, "follower-stopper", 0.1, {"v_des": 5}, 0, DURATION)
    from wavebench.study.manifest import Entry

    manifest = Manifest.load(tmp_path)
    manifest.put(Entry(spec=spec, state="simulated", sim={"wall_s": 1.0}))
    assert Manifest.load(tmp_path).get(spec.key).sim == {"wall_s": 1.0}
    data = json.loads((tmp_path / "manifest.json").read_text())
    data["runs"][spec.key]["spec"]["seed"] = 9
    (tmp_path / "manifest.json").write_text(json.dumps(data))
    from wavebench.core.errors import InvalidInput

    with pytest.raises(InvalidInput, match="does not match"):
        Manifest.load(tmp_path)


@pytest.mark.parametrize(("args", "needle"), [
    (["--penetrations", "0.1,1.5"], "penetrations"),
    (["--duration", "200"], "warm-up"),
    (["--v-des", "fast"], "v-des"),
    (["--url", "http://127.0.0.1:9"], "--token"),
    (["--executor", "ray"], "unknown executor"),
    (["--seeds", "2-1"], "--seeds"),
    (["--seeds", "0,1", "--seed", "2"], "not both"),
    (["--engine", "flow"], "unknown engine"),
])
def test_bad_options_fail_with_a_clear_message(args, needle, tmp_path):
    target = [] if "--url" in args else ["--data", str(tmp_path / "d")]
    result = CliRunner().invoke(app, ["study", "paper", "--scenario", SCENARIO, "--out", str(tmp_path / "o"),
                                      *target, *args])
    assert result.exit_code != 0
    assert needle in result.output


def _t_interval(values) -> tuple[float, float, float]:
    """Mean and 95 % Student-t interval, computed here independently of wavebench.core.stats."""
    values = np.asarray(values, dtype=float)
    h = stats.t.ppf(0.975, len(values) - 1) * values.std(ddof=1) / np.sqrt(len(values))
    return values.mean(), values.mean() - h, values.mean() + h


def test_seeds_give_a_row_per_run_and_entries_with_t_intervals(tmp_path):
    """--seeds 0-2: every configuration (the baseline too) per seed; entries paired by seed."""
    out = tmp_path / "out"
    args = ["--scenario", SCENARIO, "--duration", f"{DURATION:g}", "--penetrations", "0.1", "--v-des", "4",
            "--gammas", "", "--workers", "2", "--seeds", "0-2", "--data", str(tmp_path / "data"),
            "--out", str(out), "--json"]
    result = _cli(*args)
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert (report["runs"], report["done"], report["seeds"], report["configurations"]) == (6, 6, [0, 1, 2], 2)

    table = pd.read_csv(out / "table.csv")
    assert len(table) == 6 and table["config_hash"].is_unique
    assert sorted(table.loc[table["is_baseline"], "seed"]) == [0, 1, 2]
    assert sorted(table.loc[~table["is_baseline"], "seed"]) == [0, 1, 2]
    base = table[table["is_baseline"]].set_index("seed")
    runs = table[~table["is_baseline"]].set_index("seed")
    # Each run is compared with the baseline of its own seed.
    assert np.allclose(runs["mpg_change_pct"], 100 * (runs["fleet_mpg"] / base["fleet_mpg"] - 1))

    entries = pd.read_csv(out / "entries.csv")
    assert len(entries) == 2 and (entries["n"] == 3).all() and (entries["seeds"] == "0,1,2").all()
    fs = entries[~entries["is_baseline"]].iloc[0]
    be = entries[entries["is_baseline"]].iloc[0]
    assert fs["comparison"] == "paired"
    for column in ("fleet_mpg", "avg_speed_m_per_s"):
        for entry, rows in ((fs, runs), (be, base)):
            mean, low, high = _t_interval(rows[column])
            assert (entry[column], entry[f"{column}_low"], entry[f"{column}_high"]) == pytest.approx(
                (mean, low, high), rel=1e-9), column
    for change, column in (("mpg_change_pct", "fleet_mpg"), ("speed_change_pct", "avg_speed_m_per_s")):
        d = runs[column] - base[column]
        mean, low, high = (100 * x / base[column].mean() for x in _t_interval(d))
        assert (fs[change], fs[f"{change}_low"], fs[f"{change}_high"]) == pytest.approx((mean, low, high),
                                                                                       rel=1e-9), change
    saved = [100 * (1 - 1 / (1 + fs[c] / 100)) for c in ("mpg_change_pct", "mpg_change_pct_low",
                                                          "mpg_change_pct_high")]
    assert (fs["fuel_saved_pct"], fs["fuel_saved_pct_low"], fs["fuel_saved_pct_high"]) == pytest.approx(saved)
    assert fs["speed_drop"] == (fs["speed_change_pct"] < -10)
    assert fs["speed_drop_uncertain"] == (fs["speed_change_pct_low"] < -10 < fs["speed_change_pct_high"])

    bars = _error_bars((out / "figure.html").read_text())
    assert len(bars) == 1  # the FollowerStopper line's one point
    assert (bars[0]["arrayminus"][0], bars[0]["array"][0]) == pytest.approx(
        (fs["fleet_mpg"] - fs["fleet_mpg_low"], fs["fleet_mpg_high"] - fs["fleet_mpg"]))
    summary = (out / "summary.md").read_text()
    assert "seeds 0, 1, 2 (n = 3 per configuration)" in summary
    assert f"{fs['fleet_mpg']:.2f} mpg [{fs['fleet_mpg_low']:.2f}, {fs['fleet_mpg_high']:.2f}]" in summary


def test_entries_welch_throughput_and_uncertain_flags():
    """A baseline on other seeds: Welch; throughput changes and flags on the mean, uncertain near -10 %."""
    def row(seed, baseline, mpg, throughput, speed):
        return {"variant": "baseline" if baseline else "FS", "controller": "" if baseline else "follower-stopper",
                "penetration": 0.0 if baseline else 0.1, "v_des_m_per_s": None if baseline else 4.0,
                "gamma_per_s": None, "engine": "numpy", "duration_s": 900.0, "seed": seed,
                "is_baseline": baseline, "fleet_mpg": mpg, "throughput_veh_per_hour": throughput,
                "avg_speed_m_per_s": speed, "distance_weighted_speed_m_per_s": speed}

    table = pd.DataFrame([row(0, True, 16.0, 6000, 4.0), row(1, True, 17.0, 6100, 4.2),
                          row(2, True, 16.5, 6050, 4.1), row(5, False, 19.0, 5300, 3.4),
                          row(6, False, 20.0, 5600, 3.9), row(7, False, 18.5, 5500, 3.9)])
    entries = build_entries(table)
    fs = entries[~entries["is_baseline"]].iloc[0]
    assert fs["comparison"] == "welch" and fs["n"] == 3
    runs, base = table[~table["is_baseline"]], table[table["is_baseline"]]
    for change, column in (("mpg_change_pct", "fleet_mpg"), ("throughput_change_pct", "throughput_veh_per_hour"),
                           ("speed_change_pct", "avg_speed_m_per_s")):
        a, b = runs[column].to_numpy(float), base[column].to_numpy(float)
        va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
        df = (va + vb) ** 2 / (va**2 / (len(a) - 1) + vb**2 / (len(b) - 1))
        h = stats.t.ppf(0.975, df) * np.sqrt(va + vb)
        diff = a.mean() - b.mean()
        expected = tuple(100 * x / b.mean() for x in (diff, diff - h, diff + h))
        assert (fs[change], fs[f"{change}_low"], fs[f"{change}_high"]) == pytest.approx(expected, rel=1e-9)
    # Inflow: -9.6 % on the mean, its interval well below and above -10 %: not flagged, uncertain.
    assert fs["throughput_change_pct"] > -10 and not fs["inflow_drop"] and fs["inflow_drop_uncertain"]
    # Speed: -8.9 % on the mean, the interval reaching below -10 %: not flagged, uncertain.
    assert not fs["speed_drop"] and fs["speed_drop_uncertain"]
    assert entries.loc[entries["is_baseline"], "mpg_change_pct"].item() == 0


def test_seed_lists_and_ranges():
    assert parse_seeds("0,1,2") == [0, 1, 2]
    assert parse_seeds("0-4") == [0, 1, 2, 3, 4]
    assert parse_seeds("3, 0-1,1") == [3, 0, 1]
    for bad in ("2-1", "a", "", "-1", "1-x"):
        with pytest.raises(ValueError, match="--seeds"):
            parse_seeds(bad)
    specs = paper_plan(SCENARIO, duration=DURATION, seeds=[0, 1], penetrations=[0.1], v_des=[4], gammas=[])
    assert [(s.is_baseline, s.seed) for s in specs] == [(True, 0), (False, 0), (True, 1), (False, 1)]
    assert paper_plan(SCENARIO, duration=DURATION, seed=4, penetrations=[0.1], v_des=[4], gammas=[])[1].seed == 4


@pytest.mark.sumo
@pytest.mark.skipif(not sumo.available(), reason="the SUMO backend is not installed (wavebench[sumo])")
def test_engine_sumo_runs_the_study_on_sumo(tmp_path):
    """--engine sumo on the tiniest plan: the baseline and one FollowerStopper run."""
    out = tmp_path / "out"
    args = ["--scenario", SCENARIO, "--duration", f"{DURATION:g}", "--penetrations", "0.1", "--v-des", "4",
            "--gammas", "", "--workers", "2", "--engine", "sumo", "--data", str(tmp_path / "data"),
            "--out", str(out), "--json"]
    result = _cli(*args)
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert (report["engine"], report["runs"], report["done"]) == ("sumo", 2, 2)
    table = pd.read_csv(out / "table.csv")
    assert (table["engine"] == "sumo").all() and table["fleet_mpg"].notna().all()
    numpy_keys = {s.key for s in paper_plan(SCENARIO, duration=DURATION, penetrations=[0.1], v_des=[4], gammas=[])}
    assert not set(table["config_hash"]) & numpy_keys  # the engine is part of a run's identity
    manifest = Manifest.load(out)
    assert {e.spec.engine for e in manifest.entries.values()} == {"sumo"}
    assert all(e.sim.get("collisions") == 0 for e in manifest.entries.values())
    assert "on the sumo engine" in (out / "summary.md").read_text()
