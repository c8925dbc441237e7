"""Provenance over the real server: fields read from the file, contradictions and misfits refused,
duplicate seeds refused, and the server reproducing (or not) what it ranks through its queue.

A server of its own (uvicorn on loopback, embedded consumer) so its entries do not mix with the
other web tests' runs.
"""

from __future__ import annotations

import time

import httpx
import pyarrow.parquet as pq
import pytest
from conftest import serving

from wavebench.core import provenance
from wavebench.core.scenarios import get_scenario
from wavebench.pipeline import jobs, reproduce
from wavebench.pipeline.records import RunMetadata
from wavebench.pipeline.service import create_pipeline
from wavebench.sim import sumo
from wavebench.sim.controllers import CONTROLLERS, load_plugin
from wavebench.sim.run import simulate
from wavebench.web.app import create_app
from wavebench.web.auth import TokenStore
from wavebench.web.paths import API_PREFIX
from wavebench.web.settings import WebSettings

RING = "ring-22-v1"
#: [s] warm-up (300 s) plus a minute measured: a fraction of a second to simulate.
DURATION = 360.0


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("provenance-runs")
    for seed in (1, 2):
        simulate(RING, "follower-stopper", 0.05, {"v_des": 5.0}, seed=seed, duration=DURATION,
                 out=d / f"fs-seed{seed}.parquet")
    simulate(RING, "follower-stopper", 0.05, {"v_des": 5.0}, seed=3, duration=DURATION, out=d / "fs-seed3.csv")
    sumo.run(RING, controller="follower-stopper", penetration=0.05, params={"v_des": 5.0}, seed=4,
             duration=DURATION, out=d / "sumo-seed4.parquet")
    # Edited after simulation: every speed 5 % higher, provenance kept.
    table = pq.read_table(d / "fs-seed2.parquet")
    speed = table.column("speed").to_numpy() * 1.05
    edited = table.set_column(table.schema.get_field_index("speed"), "speed", [speed])
    pq.write_table(edited.replace_schema_metadata(table.schema.metadata), d / "edited-seed2.parquet")
    # Simulated on another definition of the scenario: its record's scenario_hash differs.
    record = dict(provenance.read(d / "fs-seed2.parquet"), scenario_hash="0123456789abcdef")
    pq.write_table(table.replace_schema_metadata(provenance.parquet_metadata(record)), d / "other-def.parquet")
    # Records a server must not run as they say: a year of simulated time, a setting no engine has.
    base = provenance.read(d / "fs-seed2.parquet")
    for name, change in (("long", {"duration": 3.2e7, "seed": 21}),
                         ("unknown-setting", {"settings": {**base["settings"], "engine": {"warp": 9}}, "seed": 22})):
        pq.write_table(table.replace_schema_metadata(provenance.parquet_metadata(dict(base, **change))),
                       d / f"{name}.parquet")
    # Provenance stripped: only the declared fields tell what it is.
    pq.write_table(table.replace_schema_metadata(None), d / "bare.parquet")
    return d


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    data = tmp_path_factory.mktemp("provenance-data")
    settings = WebSettings(data_dir=data, poll_interval_s=0.05)
    pipe = create_pipeline(settings)
    tokens = TokenStore.in_data_dir(data)
    token = tokens.create("lab-p")
    with serving(create_app(settings, pipeline=pipe)) as url, httpx.Client(base_url=url, timeout=60.0) as c:
        c.headers["Authorization"] = f"Bearer {token}"
        yield c, pipe
    pipe.close()


def _upload(client, path, **fields):
    with path.open("rb") as fh:
        return client.post(f"{API_PREFIX}/runs", data={k: str(v) for k, v in fields.items()},
                           files={"file": (path.name, fh, "application/octet-stream")})


def _reproduction(pipe, run_id, timeout_s=120.0):
    """The run's reproduction outcome once its job has run (bounded wait on state changes)."""
    deadline = time.monotonic() + timeout_s
    while True:
        record = pipe.get_run(run_id)
        state = (record.reproduction or {}).get("state")
        if record.status in ("rejected", "failed") or state not in (None, "pending"):
            return record
        assert time.monotonic() < deadline, f"run {run_id} still {record.status}, reproduction {state}"
        pipe.deps.states.wait_for_change(0.2)


def test_fields_come_from_the_file_and_the_run_is_reproduced(site, files):
    client, pipe = site
    r = _upload(client, files / "fs-seed1.parquet")
    assert r.status_code == 202, r.text
    run = _reproduction(pipe, r.json()["run_id"])
    assert run.status == "done", run.reasons
    meta = run.metadata
    assert (meta.scenario_id, meta.controller, meta.penetration, meta.seed, meta.engine) == (
        RING, "follower-stopper", 0.05, 1, "numpy")
    assert meta.params["v_des"] == 5.0 and meta.params["dx10"] == 4.5  # canonical: defaults included
    assert run.summary["measured_penetration"] == pytest.approx(1 / 22)
    assert run.reproduction["state"] == "reproduced", run.reproduction
    assert run.reproduction["resimulated_mpg"] == pytest.approx(run.reproduction["submitted_mpg"], rel=1e-9)
    entry = client.get(f"{API_PREFIX}/entries/{meta.entry_id}").json()
    # The provenance lists every parameter; the page names those set away from the defaults.
    assert entry["params"]["dx10"] == 4.5 and entry["params_changed"] == {}


def test_csv_provenance_line_is_read(site, files):
    client, pipe = site
    r = _upload(client, files / "fs-seed3.csv")
    assert r.status_code == 202, r.text
    run = _reproduction(pipe, r.json()["run_id"])
    assert run.status == "done" and run.metadata.seed == 3 and run.reproduction["state"] == "reproduced"


def test_a_sumo_run_is_reproduced_by_the_sumo_backend(site, files):
    client, pipe = site
    r = _upload(client, files / "sumo-seed4.parquet")
    assert r.status_code == 202, r.text
    run = _reproduction(pipe, r.json()["run_id"])
    assert run.status == "done", run.reasons
    assert run.metadata.engine == "sumo" and run.metadata.engine_version == provenance.read(
        files / "sumo-seed4.parquet")["engine_version"]
    assert run.reproduction["state"] == "reproduced", run.reproduction
    assert run.reproduction["tolerance"] == 1e-6


def test_an_edited_trajectory_is_not_reproduced(site, files):
    client, pipe = site
    r = _upload(client, files / "edited-seed2.parquet")
    assert r.status_code == 202, r.text
    run = _reproduction(pipe, r.json()["run_id"])
    assert run.status == "done", run.reasons
    message = run.reproduction["message"]
    assert run.reproduction["state"] == "not reproduced"
    assert message.startswith("not reproduced (fleet mpg ") and "submitted" in message and "re-simulated" in message
    assert run.reproduction["submitted_mpg"] != pytest.approx(run.reproduction["resimulated_mpg"], rel=1e-6)


@pytest.mark.parametrize(("field", "value", "recorded"), [
    ("controller", "idm-relaxation", "follower-stopper"),
    ("penetration", 0.1, 0.05),
    ("seed", 7, 1),
    ("scenario_id", "i210-5lane-v1", RING),
])
def test_a_declared_value_contradicting_the_file_is_refused_naming_both(site, files, field, value, recorded):
    client, _ = site
    r = _upload(client, files / "fs-seed1.parquet", **{field: value})
    assert r.status_code == 400, r.text
    problems = r.json()["error"]["problems"]
    mine = [p for p in problems if p["column"] == field]
    assert mine, problems
    assert repr(value) in mine[0]["message"] and repr(recorded) in mine[0]["message"]
    assert mine[0]["file"] == "fs-seed1.parquet"


def test_a_run_of_another_scenario_definition_is_refused(site, files):
    client, _ = site
    r = _upload(client, files / "other-def.parquet")
    assert r.status_code == 400, r.text
    problem = next(p for p in r.json()["error"]["problems"] if p["column"] == "scenario_hash")
    assert "0123456789abcdef" in problem["message"] and provenance.scenario_hash(get_scenario(RING)) in problem["message"]


@pytest.mark.parametrize(("name", "why"), [
    ("long", "is not within the scenario's 0..900 s"),
    ("unknown-setting", "cannot be simulated here"),
])
def test_a_record_the_server_cannot_run_is_not_checked_and_does_not_hold_the_queue(site, files, name, why):
    client, pipe = site
    r = _upload(client, files / f"{name}.parquet")
    assert r.status_code == 202, r.text
    run = _reproduction(pipe, r.json()["run_id"], timeout_s=60)
    assert run.status == "done", run.reasons
    assert run.reproduction["state"] == "not checked" and why in run.reproduction["message"], run.reproduction


def test_a_broken_provenance_line_is_refused_naming_it(site, files, tmp_path):
    client, _ = site
    text = (files / "fs-seed3.csv").read_text().split("\n", 1)[1]
    broken = tmp_path / "broken.csv"
    broken.write_text('#wavebench.run {"format": 1, "scenario_id": \n' + text)
    r = _upload(client, broken, scenario_id=RING, controller="follower-stopper")
    assert r.status_code == 400, r.text
    problem = r.json()["error"]["problems"][0]
    assert problem["file"] == "broken.csv" and problem["column"] == "wavebench.run" and "not JSON" in problem["message"]


def test_a_declared_param_contradicting_the_file_is_refused(site, files):
    client, _ = site
    r = _upload(client, files / "fs-seed1.parquet", params='{"v_des": 7}')
    assert r.status_code == 400, r.text
    assert any("v_des" in p["message"] and "7" in p["message"] and "5" in p["message"]
               for p in r.json()["error"]["problems"])


def test_a_ring_run_submitted_as_i210_is_rejected_saying_what_did_not_fit(site, files):
    client, pipe = site
    r = _upload(client, files / "bare.parquet", scenario_id="i210-5lane-v1", controller="follower-stopper",
                penetration=0.05)
    assert r.status_code == 202, r.text
    run = pipe.wait_until_processed(r.json()["run_id"], timeout_s=120)
    assert run.status == "rejected"
    messages = " | ".join(p["message"] for p in run.reasons)
    assert "edge_id 'ring'" in messages and "i210-5lane-v1" in messages
    assert "measured domain" in messages or "positions" in messages


def test_without_provenance_the_scenario_and_controller_are_required(site, files):
    client, _ = site
    r = _upload(client, files / "bare.parquet")
    assert r.status_code == 400
    columns = {p["column"] for p in r.json()["error"]["problems"]}
    assert {"scenario_id", "controller"} <= columns


def test_a_second_run_with_the_same_seed_is_refused_as_a_duplicate(site, files):
    client, pipe = site
    first = _upload(client, files / "fs-seed1.parquet")
    # The first upload of seed 1 may be this one or the one of an earlier test: either way, now
    # there is a live run of seed 1 in this entry, so this one is refused (or, if it is the first,
    # the next one is).
    second = _upload(client, files / "fs-seed1.parquet")
    assert second.status_code == 409, second.text
    assert "duplicate" in second.json()["error"]["message"] and "seed 1" in second.json()["error"]["message"]
    assert first.status_code in (202, 409)


def test_reproduction_can_be_turned_off(tmp_path, files):
    settings = WebSettings(data_dir=tmp_path, reproduce=False)
    pipe = create_pipeline(settings)
    try:
        with (files / "fs-seed1.parquet").open("rb") as fh:
            record = pipe.submit(fh, _metadata_from(files / "fs-seed1.parquet"))
        pipe.process_pending(timeout_s=60)
        run = pipe.get_run(record.run_id)
        assert run.status == "done"
        assert run.reproduction["state"] == "not checked" and "turned off" in run.reproduction["message"]
    finally:
        pipe.close()


def _metadata_from(path):
    record = provenance.read(path)
    return RunMetadata(scenario_id=record["scenario_id"], controller=record["controller"], filename=path.name)


PLUGIN = '''
from dataclasses import dataclass

import numpy as np

from wavebench.sim.controllers import register_function_controller


@dataclass(frozen=True)
class GentleParams:
    k: float = 0.3  # [1/s] gain on the speed difference


@register_function_controller("gentle-repro", params=GentleParams)
def gentle(obs, params):
    return np.where(obs.has_leader, params.k * obs.dv, 0.0)
'''


def test_a_plugin_controller_is_reproduced_only_with_the_same_source(site, files, tmp_path):
    client, pipe = site
    plugin = tmp_path / "gentle_plugin.py"
    plugin.write_text(PLUGIN)
    load_plugin(str(plugin))
    try:
        out = tmp_path / "gentle-seed5.parquet"
        simulate(RING, "gentle-repro", 0.05, {"k": 0.25}, seed=5, duration=DURATION, out=out)
        assert provenance.read(out)["controller_source_hash"] == provenance.file_hash(plugin)
        r = _upload(client, out)
        assert r.status_code == 202, r.text
        run = _reproduction(pipe, r.json()["run_id"])
        assert run.reproduction["state"] == "reproduced", run.reproduction
        # The server's copy of the controller changes: the same file is no longer checked.
        plugin.write_text(PLUGIN + "# edited\n")
        pipe.deps.states.set_reproduction(run.run_id, reproduce.pending())
        pipe.deps.queue.send(jobs.Job(jobs.REPRODUCE, RING, run.run_id).body())
        again = _reproduction(pipe, run.run_id)
        assert again.reproduction["state"] == "not checked"
        assert "other source code" in again.reproduction["message"]
    finally:
        CONTROLLERS.pop("gentle-repro", None)
