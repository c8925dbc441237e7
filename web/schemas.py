"""Response models of the JSON API: what the OpenAPI schema documents and the pages read.

The pipeline's records and KPI rows are mapped onto these in :mod:`wavebench.web.views`, so the public
shapes stay stable when the pipeline adds a column.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

from pydantic import BaseModel, Field

from wavebench.pipeline.records import RunMetadata, RunStatus


class ProblemModel(BaseModel):
    """One thing wrong with an input, located by file, row and column when known."""

    message: str
    file: str | None = None
    row: int | None = None
    column: str | None = None


class ErrorBody(BaseModel):
    code: str = Field(description="machine-readable error code, e.g. 'not_found'")
    message: str
    problems: list[ProblemModel] = Field(default_factory=list)


class ErrorResponse(BaseModel):
    """The one JSON error shape of every failing request."""

    error: ErrorBody


class Kpi(BaseModel):
    """One KPI of a run's summary."""

    name: str
    label: str
    unit: str = ""
    value: float | int | str | None = None
    group: str | None = Field(default=None, description="for a per-distribution figure: the figure's name")
    distribution_id: str | None = Field(default=None, description="for a per-distribution figure: the distribution")


class RunView(BaseModel):
    """A run: status, metadata, KPIs and what the run page can plot."""

    run_id: str
    status: RunStatus
    reasons: list[ProblemModel] = Field(default_factory=list)
    metadata: RunMetadata
    kpis: list[Kpi] = Field(default_factory=list, description="KPI summary once done, in display order")
    summary: dict[str, Any] | None = Field(default=None, description="the raw KPI summary")
    energy_version: str | None = None
    query_version: str | None = None
    stale: bool = False
    is_baseline: bool = False
    created_at: datetime
    updated_at: datetime
    baseline_run_id: str | None = Field(default=None, description="the scenario's current baseline")
    lanes: list[int] = Field(default_factory=list, description="lane indices with a time-space diagram")
    tables: list[str] = Field(default_factory=list, description="KPI result tables of the run")


class Accepted(BaseModel):
    """Answer to an upload: the run is stored and queued."""

    run_id: str
    status: RunStatus
    status_url: str = Field(description="GET this to follow the run's status")
    run_url: str = Field(description="the run's page")


class RunBrief(BaseModel):
    """A run in a list."""

    run_id: str
    scenario_id: str
    controller: str
    params: dict[str, float | str] = Field(default_factory=dict)
    penetration: float | None = None
    submitter: str
    status: RunStatus
    stale: bool = False
    is_baseline: bool = False
    fleet_mpg: float | None = None
    submitted_at: datetime


class ScenarioView(BaseModel):
    """A standard scenario with its baseline and how many runs it has."""

    id: str
    title: str
    description: str
    kind: str
    lanes: int
    length: float = Field(description="[m] road length (circumference of a ring)")
    domain: tuple[float, float] = Field(description="[m] measured domain along the road")
    warmup: float = Field(description="[s] simulated before measuring")
    horizon: float = Field(description="[s] measured time")
    dt: float = Field(description="[s] simulation step")
    n_runs: int
    n_done: int
    baseline: RunBrief | None = None


class DistributionView(BaseModel):
    """A vehicle distribution: which energy model each vehicle type is given."""

    id: str
    title: str


class LeaderboardRow(BaseModel):
    """One ranked run. Changes are against the scenario's baseline, in percent."""

    rank: int
    run_id: str
    controller: str
    params: dict[str, float | str] = Field(default_factory=dict)
    submitter: str
    penetration: float | None = Field(default=None, description="share of automated vehicles, 0..1")
    fleet_mpg: float | None = Field(default=None, description="[mpg] network fuel economy")
    improvement_pct: float | None = Field(default=None, description="[%] 100 (1 - baseline mpg / mpg)")
    throughput_veh_h: float | None = Field(default=None, description="[veh/h] inflow rate")
    throughput_change_pct: float | None = None
    speed_mps: float | None = Field(default=None, description="[m/s] network speed")
    speed_change_pct: float | None = None
    throughput_flag: bool = Field(default=False, description="inflow dropped by > 10 % (red)")
    speed_flag: bool = Field(default=False, description="network speed dropped by > 10 % (black)")
    lane_changes_per_100: float | None = Field(default=None, description="lane changes per 100 vehicles")
    safety_rate_pct: float | None = Field(default=None, description="[%] samples with a positive safety margin")
    submitted_at: datetime | None = None
    stale: bool = False
    is_baseline: bool = False


class Leaderboard(BaseModel):
    """The ranked runs of one scenario under one vehicle distribution."""

    scenario_id: str
    scenario_title: str
    distribution_id: str
    distributions: list[DistributionView]
    baseline: LeaderboardRow | None = None
    rows: list[LeaderboardRow]


class Comparison(BaseModel):
    """Several runs side by side: the union of their KPIs, in display order."""

    distribution_id: str = Field(description="distribution of the per-distribution KPI rows")
    kpis: list[Kpi]
    runs: list[RunView]
