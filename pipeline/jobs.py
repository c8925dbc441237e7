"""Jobs the pipeline queues for itself, beside S3's ObjectCreated events, on the same queue.

A job is a JSON message ``{"wavebench": KIND, "scenario_id": ..., "run_id": ...}``, optionally
with ``"job_id"`` and ``"force"``:

- ``reprocess``: process a run again (its results are stale: older energy or query version, or
  it failed). With ``job_id`` the message is one run of a batch job (``POST /api/v1/reprocess``,
  :mod:`wavebench.pipeline.jobstate`): the handler records the run's outcome under that job.
  With ``force`` the run is recomputed whatever its versions;
- ``reproduce``: re-simulate a done run from its provenance and compare (:mod:`wavebench.pipeline.reproduce`).

The pipeline's own jobs are low priority: the local queue hands out every ObjectCreated event
before them (:data:`LOW_PRIORITY`); SQS has no priorities, so on AWS they are sent with a delay
instead (``reproduce_delay_s``), which lets fresh uploads that arrive meanwhile go first. Runs of a
batch job someone asked for go before re-simulations (:data:`BATCH_PRIORITY`) and are sent
without a delay.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

REPROCESS = "reprocess"
REPRODUCE = "reproduce"
KINDS = (REPROCESS, REPRODUCE)

#: Priority of jobs on the local queue (events have 0; higher numbers are received later).
LOW_PRIORITY = 10

#: Priority of the runs of a batch job on the local queue: after uploads, before re-simulations.
BATCH_PRIORITY = 5


@dataclass(frozen=True)
class Job:
    """One job message.

    Attributes:
        kind: :data:`REPROCESS` or :data:`REPRODUCE`.
        scenario_id: the run's scenario.
        run_id: the run.
        job_id: the batch job this message is one run of (:mod:`wavebench.pipeline.jobstate`), or None.
        force: recompute the run whatever its versions (a batch job that named the run).
    """

    kind: str
    scenario_id: str
    run_id: str
    job_id: str | None = None
    force: bool = False

    def body(self) -> str:
        doc: dict = {"wavebench": self.kind, "scenario_id": self.scenario_id, "run_id": self.run_id}
        if self.job_id is not None:
            doc["job_id"] = self.job_id
        if self.force:
            doc["force"] = True
        return json.dumps(doc)


def parse(body: dict) -> Job | None:
    """The job a message body holds, or None when it is not one of ours (an S3 event)."""
    kind = body.get("wavebench") if isinstance(body, dict) else None
    if kind not in KINDS:
        return None
    scenario_id, run_id = body.get("scenario_id"), body.get("run_id")
    if not isinstance(scenario_id, str) or not isinstance(run_id, str):
        raise ValueError(f"job {kind!r} lacks scenario_id or run_id: {body!r}")
    job_id = body.get("job_id")
    if job_id is not None and not isinstance(job_id, str):
        raise ValueError(f"job {kind!r} has a job_id that is not a string: {body!r}")
    return Job(kind, scenario_id, run_id, job_id=job_id, force=body.get("force") is True)


def send(queue, job: Job, delay_s: float = 0.0, *, priority: int = LOW_PRIORITY) -> None:
    """Queue a job at ``priority`` on the local queue, or after ``delay_s`` [s] where the queue
    has no priorities (SQS)."""
    if getattr(queue, "remote", False):
        queue.send(job.body(), delay_s=delay_s)
    else:
        queue.send(job.body(), delay_s=0.0, priority=priority)
