"""`wavebench reprocess` as a real subprocess over a data directory with processed, failed and
rejected runs: the selection and its reasons, ``--dry-run``, ``--workers 2`` against the serial
result, ``--json``, and a run that fails in a worker.

The runs are processed in the test process with the packaged energy-model families. The
subprocesses see a new energy version the way an operator makes one: a family file in the
directory named by ``WAVEBENCH_ENERGY_MODELS``, which makes every done run stale. One run is
stale the other way a data directory gets stale runs: processed by an older release, whose
results carry an older query version (real KPIs, labelled so in the test process).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from wavebench.energy.families import ENV_VAR, REGISTRY, load_registry, packaged_family_files
from wavebench.pipeline import keys
from wavebench.pipeline.records import RunMetadata
from wavebench.pipeline.service import create_pipeline
from wavebench.pipeline.settings import PipelineSettings
from wavebench.pipeline.worker import Worker

sys.path.insert(0, str(Path(__file__).parents[1] / "web"))

from trajectories import ring_wave, road_wave, write  # noqa: E402

WAVEBENCH = Path(sys.executable).with_name("wavebench")

#: The query version of "the older release".
OLD_QUERY = "q-old"

#: The energy version the runs are processed with (the packaged families).
PACKAGED = REGISTRY.version

#: A family a lab adds: pfm-v2's compact sedan with its cruising terms scaled.
LAB = "lab-test"


def lab_family() -> dict:
    v2 = next(json.loads(t.read_text()) for origin, t in packaged_family_files() if origin.endswith("pfm-v2.json"))
    cls = v2["classes"]["compact-sedan"]
    for key in ("c0", "c1", "c2", "c3"):
        cls["coefficients"][key] *= 1.25
    return {"family": LAB, "title": "A lab's sedan", "form": "pfm-v2", "source": "a test",
            "classes": {"sedan": cls},
            "distributions": [{"id": f"fleet-mix@{LAB}", "title": "Every vehicle the lab's sedan",
                               "human": {"sedan": 1.0}, "av": "sedan", "truck": "sedan"}]}


def _labelled(real_compute, *, query: str):
    """The real KPI computation, its results labelled with an older release's query version."""
    def compute(path, scenario, **kw):
        result = real_compute(path, scenario, **kw)
        return dataclasses.replace(result, query_version=query, summary=result.summary | {"query_version": query})
    return compute


def _outage(*_a, **_k):
    raise RuntimeError("energy service unavailable")


@dataclasses.dataclass(frozen=True)
class Seeded:
    data: Path
    families: Path  # WAVEBENCH_ENERGY_MODELS of the new version
    new_version: str
    processed: tuple[str, ...]  # with the packaged families: two ring runs and a highway run
    query_stale: str
    failed: str
    rejected: str
    highway: str


@pytest.fixture(scope="module")
def seeded(tmp_path_factory) -> Seeded:
    files = tmp_path_factory.mktemp("files")
    families = tmp_path_factory.mktemp("families")
    (families / f"{LAB}.json").write_text(json.dumps(lab_family(), indent=1))
    data = tmp_path_factory.mktemp("reprocess") / "data"
    settings = PipelineSettings(data_dir=data, max_receives=2, visibility_timeout_s=2, retry_delay_s=0,
                                wait_time_s=1, poll_interval_s=0.1, reproduce=False)
    pipeline = create_pipeline(settings)
    real = pipeline.deps.compute

    def run(path: Path, scenario_id: str, compute) -> str:
        pipeline.deps.compute = compute
        with path.open("rb") as fh:
            record = pipeline.submit(fh, RunMetadata(scenario_id=scenario_id, controller="idm", filename=path.name,
                                                     engine="numpy"))
        pipeline.process_pending(120)
        return record.run_id

    try:
        processed = (run(write(ring_wave(4.0), files / "a.parquet"), "ring-22-v1", real),
                     run(write(ring_wave(2.0, n_av=1), files / "b.parquet"), "ring-22-v1", real))
        highway = run(write(road_wave("highway-1lane-v1", amplitude=3.0, spacing=60.0), files / "h.parquet"),
                      "highway-1lane-v1", real)
        query_stale = run(write(ring_wave(3.0), files / "q.parquet"), "ring-22-v1", _labelled(real, query=OLD_QUERY))
        failed = run(write(ring_wave(1.0), files / "f.parquet"), "ring-22-v1", _outage)
        bad = files / "bad.csv"
        bad.write_text("time,id,x,speed\n0.0,human_0,0.0,5.0\n0.4,human_0,2.0,fast\n")
        rejected = run(bad, "ring-22-v1", real)
        states = {r: pipeline.get_run(r).status for r in (*processed, highway, query_stale, failed, rejected)}
    finally:
        pipeline.close()
    assert states == {**dict.fromkeys((*processed, highway, query_stale), "done"), failed: "failed",
                      rejected: "rejected"}
    new_version = load_registry(families).version
    assert new_version.startswith(PACKAGED + f"_{LAB}.")
    return Seeded(data, families, new_version, (*processed, highway), query_stale, failed, rejected, highway)


@pytest.fixture
def data_copy(seeded, tmp_path) -> Path:
    """A copy of the seeded data directory for one test (every test may change its own)."""
    return Path(shutil.copytree(seeded.data, tmp_path / "data"))


def _env(families: Path | None) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("WAVEBENCH_")}
    if families is not None:
        env[ENV_VAR] = str(families)
    return env


def cli(data: Path, *args: str, check: int | None = 0, families: Path | None = None) -> subprocess.CompletedProcess:
    """``wavebench reprocess ARGS --data DATA``, with ``WAVEBENCH_ENERGY_MODELS=families`` when given."""
    proc = subprocess.run([str(WAVEBENCH), "reprocess", *args, "--data", str(data)], env=_env(families),
                          capture_output=True, text=True, timeout=600)
    if check is not None:
        assert proc.returncode == check, proc.stdout + proc.stderr
    return proc


def snapshot(data: Path) -> dict:
    """Everything a re-processing could change: store objects (with times) and catalog and queue rows."""
    store = {str(p.relative_to(data)): (p.stat().st_size, p.stat().st_mtime_ns)
             for p in sorted((data / "store").rglob("*")) if p.is_file()}
    rows = {}
    for db, table in (("catalog.sqlite", "runs"), ("catalog.sqlite", "run_kpis"), ("queue.sqlite", "messages")):
        with sqlite3.connect(data / db) as con:
            rows[f"{db}:{table}"] = sorted(map(tuple, con.execute(f"SELECT * FROM {table}")))  # noqa: S608
    return {"store": store, "rows": rows}


def run_state(data: Path) -> dict[str, dict]:
    """Per run: status, versions, summary and KPI rows, read back with a pipeline."""
    pipeline = create_pipeline(PipelineSettings(data_dir=data, reproduce=False))
    try:
        out = {}
        for r in pipeline.list_runs():
            rows = sorted(pipeline.catalog.kpi_rows(r.metadata.scenario_id, "fleet-mix-v1"),
                          key=lambda row: row["run_id"])
            out[r.run_id] = {"status": r.status, "energy_version": r.energy_version, "query_version": r.query_version,
                             "stale": r.stale, "summary": r.summary,
                             # every KPI of the row; not the time the re-simulation was queued at
                             "kpis": [{k: v for k, v in row.items() if k != "reproduction"}
                                      for row in rows if row["run_id"] == r.run_id]}
        return out
    finally:
        pipeline.close()


def test_dry_run_lists_what_and_why_and_changes_nothing(seeded, data_copy) -> None:
    before = snapshot(data_copy)
    # With the packaged families only the older release's run and the failed one need it.
    doc = json.loads(cli(data_copy, "--all", "--dry-run", "--json").stdout)
    assert [r["run_id"] for r in doc["runs"]] == [seeded.query_stale, seeded.failed]
    query = doc["versions"]["query_version"]
    assert doc["versions"]["energy_version"] == PACKAGED
    assert doc["runs"][0]["reason"] == f"stale: query {OLD_QUERY}, current {query}"
    assert doc["runs"][1]["why"] == "failed"
    assert doc["runs"][1]["reason"] == "failed: RuntimeError: energy service unavailable"
    assert doc["runs"][1]["before"]["status"] == "failed"

    # A new family makes every done run stale; rejections stand.
    doc = json.loads(cli(data_copy, "--all", "--dry-run", "--json", families=seeded.families).stdout)
    runs = {r["run_id"]: r for r in doc["runs"]}
    assert list(runs) == [*seeded.processed, seeded.query_stale, seeded.failed]  # oldest first
    assert doc["dry_run"] is True and doc["total"] == 5 and doc["counts"] == {"stale": 4, "failed": 1}
    assert doc["versions"] == {"energy_version": seeded.new_version, "query_version": query}
    for run_id in seeded.processed:
        assert runs[run_id]["why"] == "stale"
        assert runs[run_id]["reason"] == f"stale: energy {PACKAGED}, current {seeded.new_version}"
        assert runs[run_id]["before"] == {"status": "done", "energy_version": PACKAGED, "query_version": query}
    assert runs[seeded.query_stale]["reason"] == (f"stale: energy {PACKAGED}, current {seeded.new_version}; "
                                                  f"query {OLD_QUERY}, current {query}")

    text = cli(data_copy, "--scenario", "highway-1lane-v1", "--dry-run", families=seeded.families)
    assert text.stdout.splitlines() == [
        f"{seeded.highway}\thighway-1lane-v1\tstale: energy {PACKAGED}, current {seeded.new_version}"]
    assert "would re-process 1 run(s)" in text.stderr and "nothing changed" in text.stderr
    assert snapshot(data_copy) == before


def test_workers_2_processes_every_run_as_the_serial_run_does(seeded, data_copy, tmp_path) -> None:
    serial_data = Path(shutil.copytree(data_copy, tmp_path / "serial"))
    layout = keys.RunKeys("ring-22-v1", seeded.processed[0])

    parallel = json.loads(cli(data_copy, "--all", "--workers", "2", "--json", families=seeded.families).stdout)
    serial = json.loads(cli(serial_data, "--all", "--workers", "1", "--json", families=seeded.families).stdout)

    for doc, workers in ((parallel, 2), (serial, 1)):
        assert doc["workers"] == workers and doc["total"] == 5
        assert doc["counts"] == {"done": 5, "rejected": 0, "failed": 0}
        assert doc["wall_s"] > 0 and doc["runs_per_min"] > 0
        assert doc["versions"]["energy_version"] == seeded.new_version
        assert [r["run_id"] for r in doc["runs"]] == [*seeded.processed, seeded.query_stale, seeded.failed]
        for r in doc["runs"]:
            assert r["outcome"] == "done" and r["detail"] == "done"
            assert r["after"] == {"status": "done", **doc["versions"]}
    before = {r["run_id"]: r["before"] for r in parallel["runs"]}
    assert before[seeded.failed]["status"] == "failed" and before[seeded.processed[0]]["energy_version"] == PACKAGED

    got, want = run_state(data_copy), run_state(serial_data)
    assert got == want  # the same results, whichever process computed each run
    assert {s["energy_version"] for s in got.values() if s["status"] == "done"} == {seeded.new_version}
    assert got[seeded.rejected]["status"] == "rejected"  # rejections stand
    assert got[seeded.failed]["status"] == "done"
    assert f"fleet-mix@{LAB}" in got[seeded.processed[0]]["summary"]["fuel_economy_mpg"]
    # The packaged families' results stay where they were; the new ones are written beside them.
    store = data_copy / "store" / "wavebench"
    for version in (PACKAGED, seeded.new_version):
        assert (store / layout.result("time_space", version, parallel["versions"]["query_version"])).is_file()

    again = cli(data_copy, "--all", families=seeded.families)  # nothing left to do
    assert again.stdout == "" and "re-processed 0 run(s)" in again.stderr


def test_a_named_run_is_recomputed_whatever_its_versions(seeded, data_copy) -> None:
    proc = cli(data_copy, "--run", seeded.highway, "--rebuild-catalog")
    assert "catalog rebuilt: 6 run(s)" in proc.stderr
    assert proc.stdout.splitlines() == [f"{seeded.highway}\tdone\tdone"]
    assert "1 done, 0 rejected, 0 failed" in proc.stderr
    doc = json.loads(cli(data_copy, "--run", seeded.rejected, "--json").stdout)
    (run,) = doc["runs"]
    assert run["why"] == "named" and run["outcome"] == "rejected" and run["reasons"]
    assert doc["selection"] == {"run_id": seeded.rejected}


def test_a_run_that_fails_in_a_worker_is_reported_and_the_others_go_on(seeded, data_copy) -> None:
    store = data_copy / "store" / "wavebench"
    # One raw trajectory is a FIFO now (reading it raises in the worker), another is gone.
    broken = store / keys.RunKeys("ring-22-v1", seeded.processed[0]).trajectory("a.parquet")
    broken.unlink()
    os.mkfifo(broken)
    (store / keys.RunKeys("ring-22-v1", seeded.processed[1]).trajectory("b.parquet")).unlink()

    proc = cli(data_copy, "--all", "--workers", "2", "--json", check=1, families=seeded.families)
    doc = json.loads(proc.stdout)
    assert doc["counts"] == {"done": 3, "rejected": 0, "failed": 2}
    runs = {r["run_id"]: r for r in doc["runs"]}
    fifo, gone = runs[seeded.processed[0]], runs[seeded.processed[1]]
    assert fifo["outcome"] == "failed" and "named pipe" in fifo["detail"] and fifo["after"]["status"] == "failed"
    assert gone["outcome"] == "failed" and "raw objects are missing" in gone["reasons"][0]["message"]
    states = run_state(data_copy)
    others = (seeded.highway, seeded.query_stale, seeded.failed)
    assert {r: states[r]["status"] for r in others} == dict.fromkeys(others, "done")
    assert states[seeded.processed[0]]["status"] == "failed"

    text = cli(data_copy, "--all", "--workers", "2", check=1, families=seeded.families)
    assert f"failed: {seeded.processed[0]}:" in text.stderr and "0 done, 0 rejected, 2 failed" in text.stderr


def _holders(root_pid: int, fifo: Path) -> list[int]:
    """Processes below ``root_pid`` that have ``fifo`` open."""
    children = {int(d.name): int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
                for d in Path("/proc").iterdir() if d.name.isdigit() and (d / "stat").exists()}
    below, frontier = set(), {root_pid}
    while frontier:
        frontier = {pid for pid, parent in children.items() if parent in frontier} - below
        below |= frontier
    held = []
    for pid in below:
        try:
            if any(os.readlink(fd) == str(fifo) for fd in Path(f"/proc/{pid}/fd").iterdir()):
                held.append(pid)
        except OSError:  # gone meanwhile
            continue
    return held


def test_a_worker_process_that_dies_fails_its_runs_and_the_rest_go_on(seeded, data_copy, tmp_path) -> None:
    # The handler's hold hook (WAVEBENCH_HOLD_FIFO) stops each worker right after it claimed a run,
    # until a writer opens and closes the FIFO: the first held worker is killed there.
    fifo = tmp_path / "hold"
    os.mkfifo(fifo)
    env = _env(seeded.families) | {"WAVEBENCH_HOLD_FIFO": str(fifo)}
    proc = subprocess.Popen([str(WAVEBENCH), "reprocess", "--all", "--workers", "2", "--json", "--data",
                             str(data_copy)], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    opened: list = []
    opener = threading.Thread(target=lambda: opened.append(open(fifo, "w")), daemon=True)  # noqa: SIM115
    opener.start()
    opener.join(120)  # returns once a held worker has opened its end
    assert opened, "no worker reached the hold"
    victims = _holders(proc.pid, fifo)
    assert victims
    os.kill(victims[0], signal.SIGKILL)
    opened[0].close()
    done = threading.Event()

    def release() -> None:  # from now on let every held run go at once
        while not done.is_set():
            try:
                os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))  # a reader waits: let it read EOF
            except OSError:  # no reader yet
                done.wait(0.01)

    releaser = threading.Thread(target=release, daemon=True)
    releaser.start()
    try:
        out, err = proc.communicate(timeout=600)
    finally:
        done.set()
        releaser.join(10)
    assert proc.returncode == 1, err
    doc = json.loads(out)
    died = [r for r in doc["runs"] if r["outcome"] == "failed"]
    assert doc["total"] == 5 and died and doc["counts"]["done"] == 5 - len(died)
    assert all("the worker process died" in r["detail"] for r in died), died
    # Run again, the runs that died are re-processed (one may have finished just before its
    # process was stopped: it is current then, and not selected again).
    again = json.loads(cli(data_copy, "--all", "--json", families=seeded.families).stdout)
    assert {r["run_id"] for r in again["runs"]} <= {r["run_id"] for r in died}
    states = run_state(data_copy)
    assert {s["energy_version"] for s in states.values() if s["status"] != "rejected"} == {seeded.new_version}


@pytest.mark.parametrize("args, code, message", [
    ([], 2, "give exactly one of --all, --scenario ID or --run ID"),
    (["--all", "--run", "r1"], 2, "give exactly one of"),
    (["--run", "r-none"], 1, "no run 'r-none'"),
    (["--scenario", "nowhere-v1"], 1, "unknown scenario 'nowhere-v1'"),
])
def test_a_bad_selection_is_refused(seeded, args, code, message) -> None:
    proc = cli(seeded.data, *args, check=code)
    assert message in proc.stderr


def test_a_job_run_that_keeps_failing_is_retrying_then_failed(tmp_path) -> None:
    settings = PipelineSettings(data_dir=tmp_path / "data", max_receives=2, visibility_timeout_s=30, retry_delay_s=0,
                                wait_time_s=0, poll_interval_s=0.05, reproduce=False)
    pipeline = create_pipeline(settings)
    try:
        path = write(ring_wave(2.0), tmp_path / "r.parquet")
        with path.open("rb") as fh:
            run_id = pipeline.submit(fh, RunMetadata(scenario_id="ring-22-v1", controller="idm",
                                                     filename=path.name)).run_id
        pipeline.process_pending(60)
        real, pipeline.deps.compute = pipeline.deps.compute, _outage

        job = pipeline.start_reprocess(run_id=run_id)
        assert (job["status"], job["total"], job["runs"][0]["status"]) == ("queued", 1, "queued")
        assert Worker(pipeline.queue, pipeline.deps, settings).poll_once(wait_s=0) == 1  # the first receive
        first = pipeline.job(job["job_id"])
        assert (first["status"], first["processing"], first["failed"]) == ("running", 1, 0)
        assert first["runs"][0]["status"] == "retrying" and first["runs"][0]["attempts"] == 1
        pipeline.process_pending(30)  # the last receive the queue allows
        final = pipeline.job(job["job_id"])
        assert (final["status"], final["failed"], final["done"]) == ("failed", 1, 0) and final["finished_at"]
        (run,) = final["runs"]
        assert run["status"] == "failed" and run["attempts"] == 2 and run["after"]["status"] == "failed"
        assert run["reasons"][0]["message"] == "RuntimeError: energy service unavailable"

        pipeline.deps.compute = real  # the outage is over: a new job recovers the run
        again = pipeline.start_reprocess(all=True)
        assert [r["why"] for r in again["runs"]] == ["failed"]
        pipeline.process_pending(60)
        assert pipeline.job(again["job_id"])["status"] == "done" and pipeline.get_run(run_id).status == "done"
        assert pipeline.job(job["job_id"])["status"] == "failed"  # the old job's record stands

        def queue_down(*_a, **_k):
            raise ConnectionError("queue unreachable")

        pipeline.queue.send = queue_down  # a run that cannot be queued is failed at once, not left waiting
        unsent = pipeline.start_reprocess(run_id=run_id)
        assert (unsent["status"], unsent["failed"]) == ("failed", 1)
        assert pipeline.job(unsent["job_id"])["runs"][0]["reasons"][0]["message"] == (
            "could not be queued: ConnectionError: queue unreachable")
    finally:
        pipeline.close()
