"""Response models of the JSON API: what the OpenAPI schema documents and the pages read.

The pipeline's records are mapped onto these in :mod:`wavebench.web.views`; the leaderboard's row
model is generated from the KPI column registry, so a registered column reaches the JSON under
its own name.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

from pydantic import BaseModel, Field, create_model

from wavebench.pipeline.kpi_columns import COLUMNS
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
    fuel_economy_mpg: float | None = Field(default=None, description="[mpg] fleet fuel economy under the default distribution")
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


_PYTHON_TYPES: dict[str, type] = {"string": str, "float64": float, "int64": int, "bool": bool}


def _leaderboard_row_model() -> type[BaseModel]:
    """``LeaderboardRow``: one field per registered KPI column, with the column's own name."""
    fields: dict[str, Any] = {
        c.name: (_PYTHON_TYPES[c.type] | None, Field(default=None, description=f"{c.header}: {c.doc}"))
        for c in COLUMNS
    }
    fields["params"] = (dict[str, float | str], Field(default_factory=dict, description="controller parameters"))
    fields["stale"] = (bool, Field(default=False, description="computed with an older energy model or query version"))
    return create_model("LeaderboardRow", __doc__="One ranked run; changes are against the scenario's baseline.",
                        **fields)


LeaderboardRow = _leaderboard_row_model()


class ColumnView(BaseModel):
    """How to show one KPI column (from the registry, ``wavebench.pipeline.kpi_columns``)."""

    name: str
    type: str
    unit: str
    label: str
    header: str = Field(description="label with its unit, as the page's column header")
    better: str | None = Field(default=None, description="'higher' or 'lower' when one direction is better")
    role: str = Field(description="'rank', 'show' or 'flag'")
    flags: str | None = Field(default=None, description="for a flag: the column it marks")
    doc: str = ""
    decimals: int = Field(2, description="digits shown after the decimal point")
    scale: float = Field(1.0, description="the page shows value * scale in unit")
    signed: bool = Field(False, description="shown with a sign (a change against the baseline)")


class Leaderboard(BaseModel):
    """The ranked runs of one scenario under one vehicle distribution."""

    scenario_id: str
    scenario_title: str
    distribution_id: str
    distributions: list[DistributionView]
    drop_threshold_pct: float = Field(description="[%] a drop of inflow or speed beyond this sets a flag")
    columns: list[ColumnView] = Field(description="the columns a leaderboard table shows, in order")
    baseline: LeaderboardRow | None = None  # type: ignore[valid-type]
    rows: list[LeaderboardRow]  # type: ignore[valid-type]


class Comparison(BaseModel):
    """Several runs side by side: the union of their KPIs, in display order."""

    distribution_id: str = Field(description="distribution of the per-distribution KPI rows")
    kpis: list[Kpi]
    runs: list[RunView]
