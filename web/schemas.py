"""Response models of the JSON API: what the OpenAPI schema documents and the pages read.

The pipeline's records are mapped onto these in :mod:`wavebench.web.views`. The leaderboard's
models are generated from the KPI column registry: a run's KPI row has one field per stored
column, and an entry one interval field per column the pipeline summarises over seeds
(:mod:`wavebench.pipeline.entries`), each under the column's own name.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, Field, create_model

from wavebench.core.stats import LEVEL
from wavebench.pipeline.entries import CHANGES, FLAGS, MEANS
from wavebench.pipeline.kpi_columns import BY_NAME, COLUMNS, RUN_KPI_COLUMNS
from wavebench.pipeline.records import RunMetadata, RunStatus

#: The columns an entry holds an interval for, in the registry's order: the per-run figures it
#: averages over seeds and its changes against the baseline entry.
INTERVAL_COLUMNS: tuple[str, ...] = tuple(
    c.name for c in COLUMNS if c.name in {*MEANS, *(name for name, _ in CHANGES), "fuel_saved_pct"})

#: The drop flags of an entry, each with ``<flag>_uncertain``.
FLAG_COLUMNS: tuple[str, ...] = tuple(flag for flag, _ in FLAGS)

#: Words that mark a run computed with an older energy model or query version.
AWAITING = "awaiting re-processing"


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


ReproductionState = Literal["reproduced", "not reproduced", "not checked", "pending"]


class ReproductionView(BaseModel):
    """The server's re-simulation check of a run (:mod:`wavebench.pipeline.reproduce`)."""

    state: ReproductionState
    message: str = Field(description="e.g. 'reproduced', 'not reproduced (fleet mpg 19.42 submitted, "
                                     "21.03 re-simulated)', 'not checked: ...'")
    submitted_mpg: float | None = Field(default=None, description="[mpg] fleet mpg of the submitted file")
    resimulated_mpg: float | None = Field(default=None, description="[mpg] fleet mpg of the re-simulation")
    tolerance: float | None = Field(default=None, description="relative agreement required")
    checked_at: str | None = Field(default=None, description="UTC time of the check (ISO 8601)")


class ReproductionSummary(BaseModel):
    """How many runs of an entry the server reproduced, did not reproduce, did not check, or has queued."""

    reproduced: int = 0
    not_reproduced: int = 0
    not_checked: int = Field(0, description="including runs without a recorded check")
    pending: int = 0


class RunView(BaseModel):
    """A run: status, metadata, KPIs and what the run page can plot."""

    run_id: str
    entry_id: str = Field(description="the entry (configuration) the run is a seed of")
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
    measured_penetration: float | None = Field(
        default=None, description="automated vehicles among the vehicles counted, 0..1 (metadata.penetration "
                                  "is the share requested)")
    reproduction: ReproductionView | None = Field(default=None, description="the re-simulation check; null before one")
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
    entry_id: str
    seed: int | None = None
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


def _run_kpi_row_model() -> type[BaseModel]:
    """``RunKpiRow``: one field per stored KPI column of a run, with the column's own name."""
    fields: dict[str, Any] = {
        c.name: (_PYTHON_TYPES[c.type] | None, Field(default=None, description=f"{c.header}: {c.doc}"))
        for c in RUN_KPI_COLUMNS
    }
    fields["params"] = (dict[str, float | str], Field(default_factory=dict, description="controller parameters"))
    fields["stale"] = (bool, Field(default=False, description="computed with an older energy model or query version"))
    fields["reproduction"] = (ReproductionView | None, Field(default=None, description="the re-simulation check"))
    return create_model("RunKpiRow", __doc__="One run's stored KPI row under one vehicle distribution.", **fields)


RunKpiRow = _run_kpi_row_model()


class IntervalView(BaseModel):
    """An estimate with its two-sided 95 % Student-t interval (:class:`wavebench.core.stats.Interval`)."""

    value: float | None = Field(description="the mean, or the change of the means")
    low: float | None = Field(default=None, description="lower end; null without an interval (one seed)")
    high: float | None = Field(default=None, description="upper end; null without an interval")
    n: int = Field(description="seeds behind the estimate")
    method: Literal["t", "paired", "welch", "none"] = Field(
        description="'t' (a mean), 'paired' (by seed against the baseline), 'welch', 'none' (no interval)")


def _entry_model() -> type[BaseModel]:
    """``EntryView``: identity, rank band, one interval per :data:`INTERVAL_COLUMNS` name, flags."""
    fields: dict[str, Any] = {
        "entry_id": (str, ...),
        "scenario_id": (str, ...),
        "distribution_id": (str, ...),
        "controller": (str, ...),
        "params": (dict[str, float | str], Field(default_factory=dict, description="controller parameters")),
        "params_changed": (dict[str, float | str], Field(
            default_factory=dict, description="the parameters that differ from the controller's defaults on this "
                                              "server (all of them for a controller it does not know)")),
        "penetration": (float | None, Field(default=None, description="share of automated vehicles requested, 0..1")),
        "engine": (str | None, None),
        "is_baseline": (bool, Field(False, description="the entry of the scenario's baseline run")),
        "n": (int, Field(description="seeds (runs) ranked")),
        "seeds": (list[int | None], Field(description="the runs' seeds, in order")),
        "run_ids": (list[str], Field(description="the runs, in the order of seeds")),
        "submitters": (list[str], Field(default_factory=list)),
        "energy_version": (str | None, None),
        "query_version": (str | None, None),
        "rank": (int, Field(description="position by mean fleet mpg, 1 = best")),
        "band": (tuple[int, int], Field(description="first and last rank of the entries it is tied with")),
        "band_label": (str, Field(description="the band as shown: '1' or '2–3'")),
        "baseline_entry_id": (str | None, None),
        "reproduction": (ReproductionSummary, Field(default_factory=ReproductionSummary)),
    }
    for name in INTERVAL_COLUMNS:
        column = BY_NAME[name]
        fields[name] = (IntervalView | None, Field(default=None, description=f"{column.header}: {column.doc}"))
    for flag in FLAG_COLUMNS:
        column = BY_NAME[flag]
        fields[flag] = (bool | None, Field(default=None, description=f"{column.doc} (decided on the mean change)"))
        fields[f"{flag}_uncertain"] = (bool, Field(False, description="the change's interval crosses the threshold"))
    return create_model("EntryView", __doc__="One ranked entry: the runs of one configuration over seeds.",
                        **fields)


EntryView = _entry_model()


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


class AwaitingRun(BaseModel):
    """A done run computed with an older energy model or query version: not ranked until re-processed."""

    run_id: str
    entry_id: str | None = None
    controller: str | None = None
    seed: int | None = None
    energy_version: str | None = None
    query_version: str | None = None
    note: str = Field(AWAITING, description=f"always '{AWAITING}'")


class Leaderboard(BaseModel):
    """The ranked entries of one scenario under one vehicle distribution."""

    scenario_id: str
    scenario_title: str
    distribution_id: str
    distributions: list[DistributionView]
    drop_threshold_pct: float = Field(description="[%] a drop of inflow or speed beyond this sets a flag")
    level: float = Field(LEVEL, description="confidence level of every interval")
    columns: list[ColumnView] = Field(description="the entry columns (intervals and flags) in the registry's order")
    baseline_entry_id: str | None = Field(default=None, description="the entry of the scenario's baseline run")
    entries: list[EntryView] = Field(description="ranked, best mean fleet mpg first")  # type: ignore[valid-type]
    awaiting: list[AwaitingRun] = Field(default_factory=list, description=f"stale runs, {AWAITING}")
    baseline: RunKpiRow | None = Field(default=None, description="the baseline run's KPI row")  # type: ignore[valid-type]
    rows: list[RunKpiRow] = Field(  # type: ignore[valid-type]
        description="the ranked entries' runs, each its stored KPI row: in the entries' order, then by seed")


class EntryRun(BaseModel):
    """One run (seed) of an entry."""

    run_id: str
    seed: int | None = None
    status: RunStatus
    stale: bool = False
    is_baseline: bool = False
    fuel_economy_mpg: float | None = Field(default=None, description="[mpg] fleet fuel economy (the distribution)")
    measured_penetration: float | None = Field(default=None, description="automated vehicles counted, 0..1")
    reproduction: ReproductionView | None = None
    reproduction_message: str = Field(description="the re-simulation check as shown")
    kpis: dict[str, float | None] = Field(default_factory=dict,
                                          description="the run's figure of each of the entry's run_columns")
    submitted_at: datetime


class EntryDetail(BaseModel):
    """An entry with every run of it (any status) and its intervals as ranked among its scenario's."""

    entry_id: str
    scenario_id: str
    scenario_title: str
    distribution_id: str
    distributions: list[DistributionView]
    drop_threshold_pct: float
    level: float = LEVEL
    columns: list[ColumnView]
    controller: str
    params: dict[str, float | str] = Field(default_factory=dict)
    params_changed: dict[str, float | str] = Field(default_factory=dict,
                                                   description="the parameters that differ from the controller's defaults")
    penetration: float | None = Field(default=None, description="share of automated vehicles requested, 0..1")
    engine: str | None = None
    baseline_entry_id: str | None = None
    n_entries: int = Field(description="entries ranked in the scenario")
    ranked: EntryView | None = Field(  # type: ignore[valid-type]
        default=None, description="the entry as ranked; null while none of its runs is done with current versions")
    reproduction: ReproductionSummary
    run_columns: list[ColumnView] = Field(description="the KPI columns of a run the runs table shows, in order")
    runs: list[EntryRun]


class Comparison(BaseModel):
    """Several runs side by side: the union of their KPIs, in display order."""

    distribution_id: str = Field(description="distribution of the per-distribution KPI rows")
    kpis: list[Kpi]
    runs: list[RunView]
