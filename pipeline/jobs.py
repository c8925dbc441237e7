"""Jobs the pipeline queues for itself, beside S3's ObjectCreated events, on the same queue.

A job is a JSON message ``{"wavebench": KIND, "scenario_id": ..., "run_id": ...}``:

- ``reprocess``: process a run again (its results are stale: older energy or query version);
- ``reproduce``: re-simulate a done run from its provenance and compare (:mod:`wavebench.pipeline.reproduce`).

Both are low priority: the local queue hands out every ObjectCreated event before them
(:data:`LOW_PRIORITY`); SQS has no priorities, so on AWS they are sent with a delay instead
(``reproduce_delay_s``), which lets fresh uploads that arrive meanwhile go first.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

REPROCESS = "reprocess"
REPRODUCE = "reproduce"
KINDS = (REPROCESS, REPRODUCE)

#: Priority of jobs on the local queue (events have 0; higher numbers are received later).
LOW_PRIORITY = 10


@dataclass(frozen=True)
class Job:
    kind: str
    scenario_id: str
    run_id: str

    def body(self) -> str:
        return json.dumps({"wavebench": self.kind, "scenario_id": self.scenario_id, "run_id": self.run_id})


def parse(body: dict) -> Job | None:
    """The job a message body holds, or None when it is not one of ours (an S3 event)."""
    kind = body.get("wavebench") if isinstance(body, dict) else None
    if kind not in KINDS:
        return None
    scenario_id, run_id = body.get("scenario_id"), body.get("run_id")
    if not isinstance(scenario_id, str) or not isinstance(run_id, str):
        raise ValueError(f"job {kind!r} lacks scenario_id or run_id: {body!r}")
    return Job(kind, scenario_id, run_id)


def send(queue, job: Job, delay_s: float = 0.0) -> None:
    """Queue a job at low priority (a delay where the queue has no priorities)."""
    if getattr(queue, "remote", False):
        queue.send(job.body(), delay_s=delay_s)
    else:
        queue.send(job.body(), delay_s=0.0, priority=LOW_PRIORITY)
