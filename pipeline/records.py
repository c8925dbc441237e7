"""What the pipeline records of a run: the submitter's metadata and the catalog's view of the run.

A leaf of the pipeline: the catalog, the handler, the service and the web models all use these
models, and this module imports none of them.
"""

from __future__ import annotations

import functools
import math
import uuid
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, Field, ValidationError, computed_field, field_validator

from wavebench.core import provenance
from wavebench.core.scenarios import UnknownScenario, get_scenario

RunStatus = Literal["queued", "processing", "done", "rejected", "failed"]



@functools.lru_cache(maxsize=256)
def _scenario_hash(scenario_id: str) -> str:
    """The content hash of a standard scenario (fixed for the process: a run list computes it
    for every run's entry id)."""
    return provenance.scenario_hash(get_scenario(scenario_id))

class RunMetadata(BaseModel):
    """What a submitter tells us about a run; stored next to the raw trajectory as metadata.json.

    Attributes:
        scenario_id: one of :data:`wavebench.core.scenarios.SCENARIOS`.
        controller: strategy name, e.g. ``"idm"`` (no control) or ``"follower-stopper"``.
        params: controller parameters, e.g. ``{"v_des": 5.0}`` [SI units].
        penetration: share of automated vehicles, 0..1.
        engine: simulator that produced the run (``"numpy"``, ``"sumo"``, ...).
        engine_version: its version string.
        seed: random seed of the run, when there was one.
        submitter: who submitted it.
        is_baseline: whether this is the scenario's uncontrolled baseline.
        submitted_at: UTC time of submission.
        filename: the uploaded file's name (its extension tells the format when ``format`` is None).
        format: explicit input format (``"csv"``, ``"parquet"``, ``"fcd-xml"``, ...) or None to detect.
        notes: free text.
        provenance: the file's ``wavebench.run`` record (:mod:`wavebench.core.provenance`) as read
            at submission, or None for a file without one.
    """

    scenario_id: str
    controller: str = Field(min_length=1, max_length=100)
    params: dict[str, float | str] = Field(default_factory=dict)
    penetration: float = Field(default=0.0, ge=0.0, le=1.0)
    engine: str = "unknown"
    engine_version: str = ""
    seed: int | None = None
    submitter: str = "anonymous"
    is_baseline: bool = False
    submitted_at: datetime = Field(default_factory=lambda: datetime.now(UTC))
    filename: str = "trajectory.csv"
    format: str | None = None
    notes: str = ""
    provenance: dict[str, Any] | None = None

    @property
    def configuration(self) -> dict[str, Any]:
        """What makes two runs the same experiment (their seeds aside): see :attr:`entry_id`.

        Scenario id and the hash of its definition, controller, canonical controller parameters,
        requested penetration, engine, the other model settings and the simulated duration (a
        shortened run measures less of the horizon). From the provenance record
        when the file has one; otherwise from the declared fields (the scenario as defined here).
        """
        record = self.provenance or {}
        return {
            "scenario_id": self.scenario_id,
            "scenario_hash": record.get("scenario_hash") or _scenario_hash(self.scenario_id),
            "controller": self.controller,
            "params": self.params,
            "penetration": round(float(self.penetration), 9),
            "engine": self.engine,
            "settings": record.get("settings"),
            "duration": record.get("duration"),
        }

    @computed_field  # stored with the metadata, so the catalog can find an entry's runs
    @property
    def entry_id(self) -> str:
        """The entry the run is a seed of: a content hash of :attr:`configuration` (12 hex digits).

        Energy and query versions are not part of it: an entry ranks only its runs computed with
        the current versions, so the id stays when results are re-processed.
        """
        return "e" + provenance.content_hash(self.configuration, 12)

    @field_validator("scenario_id")
    @classmethod
    def _known_scenario(cls, value: str) -> str:
        try:
            return get_scenario(value).id
        except UnknownScenario as exc:
            raise ValueError(exc.message) from None

    @field_validator("submitted_at")
    @classmethod
    def _utc(cls, value: datetime) -> datetime:
        return value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)

    @field_validator("filename")
    @classmethod
    def _plain_name(cls, value: str) -> str:
        name = Path(value.replace("\\", "/")).name
        if not name or name in (".", ".."):
            raise ValueError(f"filename {value!r} has no file name")
        return name

    @classmethod
    def lenient(cls, raw: dict, scenario_id: str) -> RunMetadata:
        """The valid part of metadata that failed validation (for showing a rejected run).

        Fields that do not validate on their own fall back to their defaults; the scenario is
        the one of the run's key.
        """
        good: dict[str, Any] = {"scenario_id": scenario_id, "controller": "unknown"}
        for name in cls.model_fields:
            if name in raw and name != "scenario_id":
                try:
                    cls.model_validate(good | {name: raw[name]})
                except ValidationError:
                    continue
                good[name] = raw[name]
        return cls.model_validate(good)

    @field_validator("params")
    @classmethod
    def _finite(cls, value: dict[str, float | str]) -> dict[str, float | str]:
        for name, v in value.items():
            if isinstance(v, float) and not math.isfinite(v):
                raise ValueError(f"params[{name!r}] must be finite, got {v}")
        return value


class RunRecord(BaseModel):
    """A run as the catalog knows it.

    Attributes:
        run_id: id given at submission.
        metadata: what the submitter said.
        status: ``queued`` → ``processing`` → ``done`` | ``rejected`` (bad input, with reasons) |
            ``failed`` (an error on our side; retried, then dead-lettered).
        reasons: problems as dicts ``{message, file, row, column}``.
        summary: the KPI summary (``wavebench.pipeline.kpis.KpiResult.summary``) once done.
        energy_version: energy-model version the results were made with.
        query_version: KPI query version the results were made with.
        stale: results exist but were made with older versions than the current ones.
        created_at: UTC time the run was recorded.
        updated_at: UTC time of the last status change.
        attempts: how many times processing started.
        is_baseline: whether it is the scenario's current baseline.
        reproduction: the server's re-simulation check (:mod:`wavebench.pipeline.reproduce`):
            ``{"state": "reproduced" | "not reproduced" | "not checked" | "pending", "message",
            "submitted_mpg", "resimulated_mpg", "tolerance", "checked_at"}``, or None before one.
    """

    run_id: str
    metadata: RunMetadata
    status: RunStatus
    reasons: list[dict[str, Any]] = Field(default_factory=list)
    summary: dict[str, Any] | None = None
    energy_version: str | None = None
    query_version: str | None = None
    stale: bool = False
    created_at: datetime
    updated_at: datetime
    attempts: int = 0
    is_baseline: bool = False
    reproduction: dict[str, Any] | None = None


def new_run_id() -> str:
    """A fresh run id: sortable by time, safe in S3 keys and URLs (``r20261212T003000-1a2b3c4d``)."""
    return f"r{datetime.now(UTC):%Y%m%dT%H%M%S}-{uuid.uuid4().hex[:8]}"
