"""The demo's code path end to end: simulate three seeds of each run in worker processes, submit
them over HTTP to the embedded service, process, rank; and a second demo that reuses everything."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from wavebench.core import provenance
from wavebench.demo import DEMO_RUNS, DEMO_SEEDS
from wavebench.pipeline.service import create_pipeline
from wavebench.pipeline.settings import PipelineSettings

# A shortened horizon on the ring keeps this under a minute; the code path is the I-210 one's.
SCENARIO = "ring-22-v1"
DURATION = "420"
#: Every run of the demo: each configuration with each seed.
RUNS = len(DEMO_RUNS) * len(DEMO_SEEDS)


def _demo(data: Path) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "wavebench.cli", "demo", "--scenario", SCENARIO, "--duration", DURATION,
           "--data", str(data), "--port", "0", "--no-serve", "--workers", "2"]
    env = {**os.environ, "COLUMNS": "200"}
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env)


def test_demo_ranks_its_runs_and_a_second_demo_reuses_them(tmp_path: Path) -> None:
    data = tmp_path / "demo"
    first = _demo(data)
    assert first.returncode == 0, first.stdout + first.stderr
    assert "Leaderboard:" in first.stdout and "http://127.0.0.1:" in first.stdout

    assert first.stdout.count("submitted as run") == RUNS
    files = sorted((data / "simulations").glob("*.parquet"))
    assert len(files) == RUNS
    assert sorted(provenance.read(f)["seed"] for f in files) == sorted(list(DEMO_SEEDS) * len(DEMO_RUNS))

    pipeline = create_pipeline(PipelineSettings(data_dir=data))
    try:
        runs = pipeline.list_runs(scenario_id=SCENARIO)
        assert len(runs) == RUNS
        assert all(r.status == "done" for r in runs)
        seeds = {(r.metadata.notes.split(":")[1], r.metadata.seed) for r in runs}
        assert seeds == {(run.name, s) for run in DEMO_RUNS for s in DEMO_SEEDS}
        # one reference: the baseline of the first seed, whichever run was processed first
        assert sum(r.metadata.is_baseline for r in runs) == 1
        baseline_run = next(r for r in runs if r.metadata.is_baseline)
        assert baseline_run.metadata.seed == DEMO_SEEDS[0]
        assert pipeline.baseline(SCENARIO).run_id == baseline_run.run_id
        rows = pipeline.leaderboard(SCENARIO)
        assert {r["controller"] for r in rows} >= {run.controller for run in DEMO_RUNS if run.controller}
        assert sum(bool(r["is_baseline"]) for r in rows) == 1
        mpg = [r["fuel_economy_mpg"] for r in rows]
        assert mpg == sorted(mpg, reverse=True), "leaderboard is ranked by fleet mpg"
        assert [r["rank"] for r in rows] == list(range(1, len(rows) + 1))
        baseline = next(r for r in rows if r["is_baseline"])
        assert abs(baseline["fuel_saved_pct"]) < 1e-9
        # the seeds of one configuration form one entry, as the printed table shows
        entries = pipeline.entries(SCENARIO)["entries"]
        assert len(entries) == len(DEMO_RUNS)
        assert all(e["n"] == len(DEMO_SEEDS) and sorted(e["seeds"]) == sorted(DEMO_SEEDS) for e in entries)
        assert sum(e["is_baseline"] for e in entries) == 1
    finally:
        pipeline.close()
    assert "means over seeds" in first.stdout

    second = _demo(data)
    assert second.returncode == 0, second.stdout + second.stderr
    assert second.stdout.count("reusing") == RUNS
    assert second.stdout.count("already on the leaderboard") == RUNS
    assert "submitted as run" not in second.stdout
    pipeline = create_pipeline(PipelineSettings(data_dir=data))
    try:
        assert len(pipeline.list_runs(scenario_id=SCENARIO)) == RUNS
    finally:
        pipeline.close()
