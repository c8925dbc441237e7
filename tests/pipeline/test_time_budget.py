"""A run that takes longer than ``max_run_s`` is stopped where it is and rejected with a reason
naming the limit; nothing of it is stored, and the consumer goes on with the next run.

Two files that are valid up to just inside the other limits used to hold both of a server's
consumers for as long as they took (a 49 M-row file: 71 s each)."""

from __future__ import annotations

import time

import duckdb
import pytest

from wavebench.core.errors import TrajectoryError
from wavebench.pipeline import keys
from wavebench.pipeline.formats import ReadLimits
from wavebench.pipeline.handlers import _time_budget
from wavebench.pipeline.records import RunMetadata
from wavebench.pipeline.service import create_pipeline
from wavebench.pipeline.settings import PipelineSettings


def test_a_run_past_its_budget_is_rejected_naming_the_limit_and_the_next_one_is_done(tmp_path, ring_csv) -> None:
    # A budget of a microsecond is spent before the reader takes its first chunk.
    tight = create_pipeline(PipelineSettings(data_dir=tmp_path / "data", reproduce=False, max_run_s=1e-6))
    try:
        with ring_csv.open("rb") as fh:
            run_id = tight.submit(fh, RunMetadata(scenario_id="ring-22-v1", controller="idm",
                                                  filename="my-run.csv")).run_id
        tight.process_pending(timeout_s=120)
        run = tight.get_run(run_id)
        assert run.status == "rejected", run
        message = run.reasons[0]["message"]
        assert "max_run_s = 1e-06 s" in message and run.reasons[0]["file"] == "my-run.csv", run.reasons
        assert [o.key for o in tight.store.list(keys.RESULTS) if f"run={run_id}" in o.key] == []
    finally:
        tight.close()
    # The same file within the default budget is done.
    roomy = create_pipeline(PipelineSettings(data_dir=tmp_path / "data", reproduce=False))
    try:
        with ring_csv.open("rb") as fh:
            again = roomy.submit(fh, RunMetadata(scenario_id="ring-22-v1", controller="idm", seed=1,
                                                 filename="my-run.csv")).run_id
        roomy.process_pending(timeout_s=120)
        assert roomy.get_run(again).status == "done"
    finally:
        roomy.close()


def test_queries_still_running_when_the_budget_is_spent_are_interrupted() -> None:
    con = duckdb.connect()
    limits = ReadLimits(max_run_s=0.3)
    try:
        started = time.monotonic()
        with pytest.raises(TrajectoryError, match=r"max_run_s = 0\.3 s") as caught, \
                _time_budget(con, started + limits.max_run_s, "big.csv", limits):
            # Minutes of work: the budget stops it.
            con.execute("SELECT count(*) FROM range(100000000000) a, range(10) b WHERE a.range % 7 = b.range").fetchall()
        assert caught.value.problems[0].file == "big.csv"
        # A query finished within the budget is not disturbed, nor is the connection afterwards.
        with _time_budget(con, time.monotonic() + 60, "small.csv", limits):
            assert con.execute("SELECT 41 + 1").fetchone() == (42,)
        assert con.execute("SELECT 1").fetchone() == (1,)
    finally:
        con.close()
