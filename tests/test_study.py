"""`wavebench study paper` end to end: simulate -> submit over HTTP -> processed -> figure files.

The server is real uvicorn on 127.0.0.1 with the real pipeline and its consumer; simulations run
in a real process pool and, in the last test, on a real Dask LocalCluster. The horizon is cut to
60 s after the warm-up of the 22-vehicle ring so a run simulates in about a second.
"""

from __future__ import annotations

import json
import socket
import threading
from pathlib import Path

import httpx
import pandas as pd
import pytest
import uvicorn
from typer.testing import CliRunner

from wavebench.cli import app
from wavebench.study.manifest import Manifest
from wavebench.study.plan import RunSpec, paper_plan, resolve_duration
from wavebench.study.table import VOLATILE_COLUMNS
from wavebench.web.paths import API_PREFIX

SCENARIO = "ring-22-v1"
DURATION = 360.0  # [s] warm-up 300 s + 60 s measured
SWEEP = ["--scenario", SCENARIO, "--duration", f"{DURATION:g}", "--penetrations", "0.1", "--v-des", "4,6",
         "--gammas", "1.0", "--workers", "2", "--seed", "3"]


def _cli(*args: str):
    return CliRunner().invoke(app, ["study", "paper", *args], catch_exceptions=False)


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

    # The server ranks the same runs; the study's baseline became the fresh server's baseline, so
    # the leaderboard's improvements are the study table's.
    board = httpx.get(f"{url}{API_PREFIX}/leaderboard/{SCENARIO}", timeout=30).json()
    ranked = {row["run_id"]: row for row in board["rows"]}
    assert set(table["run_id"]) <= set(ranked) | {board["baseline"]["run_id"]}
    assert board["baseline"]["run_id"] == table.loc[table["is_baseline"], "run_id"].item()
    mpgs = [row["fuel_economy_mpg"] for row in board["rows"]]
    assert mpgs == sorted(mpgs, reverse=True)
    for _, row in table[~table["is_baseline"]].iterrows():
        assert ranked[row["run_id"]]["fuel_saved_pct"] == pytest.approx(row["fuel_saved_pct"], rel=1e-9)
        assert bool(ranked[row["run_id"]]["inflow_drop"]) == row["inflow_drop"]  # null: no throughput on a ring
        assert bool(ranked[row["run_id"]]["speed_drop"]) == row["speed_drop"]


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

    # A run recorded as simulated (its trajectory kept) is submitted again, not re-simulated.
    manifest = Manifest.load(out)
    fs = next(e for e in manifest.entries.values() if not e.spec.is_baseline)
    fs.state, fs.run_id, fs.target, fs.summary = "simulated", None, None, None
    manifest.put(fs)
    result = _cli(*args, *embedded)
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert (report["simulated"], report["submitted"], report["reused"], report["done"]) == (0, 1, 1, 2)
    assert Manifest.load(out).get(fs.spec.key).state == "done"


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
])
def test_bad_options_fail_with_a_clear_message(args, needle, tmp_path):
    target = [] if "--url" in args else ["--data", str(tmp_path / "d")]
    result = CliRunner().invoke(app, ["study", "paper", "--scenario", SCENARIO, "--out", str(tmp_path / "o"),
                                      *target, *args])
    assert result.exit_code != 0
    assert needle in result.output
