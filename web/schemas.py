"""Response models of the JSON API: what the OpenAPI schema documents and the pages read.

The pipeline's records are mapped onto these in :mod:`wavebench.web.views`. The leaderboard's
models are generated from the KPI column registry: a run's KPI row has one field per stored
column, and an entry one interval field per column the pipeline summarises over seeds
(:mod:`wavebench.pipeline.entries`), each under the column's own name.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, Field, create_model, model_validator

from wavebench.core.stats import LEVEL
from wavebench.pipeline.agreement import MIN_ENTRIES as AGREEMENT_MIN_ENTRIES
from wavebench.pipeline.entries import CHANGES, FLAGS, MEANS
from wavebench.pipeline.kpi_columns import BY_NAME, COLUMNS, RUN_KPI_COLUMNS
from wavebench.pipeline.records import RunMetadata, RunStatus
from wavebench.web.paths import API_PREFIX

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


class FamilyFleetMpg(BaseModel):
    """A run's fleet mpg under one energy-model family's fleet mix, against the scenario baseline's."""

    family_id: str = Field(description="the energy-model family, e.g. 'pfm-v1'")
    family_title: str
    distribution_id: str = Field(description="the family's fleet mix (its first distribution)")
    fuel_economy_mpg: float | None = Field(default=None, description="[mpg] the run's fleet fuel economy under it")
    baseline_mpg: float | None = Field(default=None, description="[mpg] the scenario baseline run's, same "
                                                                 "distribution; null without a baseline")
    mpg_change_pct: float | None = Field(default=None, description="[%] 100 (mpg / baseline mpg - 1), as the "
                                                                   "leaderboard's rows; null without a baseline")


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
    by_family: list[FamilyFleetMpg] = Field(
        default_factory=list, description="fleet mpg under each energy-model family's fleet mix, families in "
                                          "registry order; empty until done")
    lanes: list[int] = Field(default_factory=list, description="lane indices with a time-space diagram")
    tables: list[str] = Field(default_factory=list, description="KPI result tables of the run")
    table_urls: dict[str, str] = Field(
        default_factory=dict, description="each of `tables` -> its URL (GET it as Parquet, CSV or JSON: "
                                          "?format=parquet|csv|json or the Accept header)")

    @model_validator(mode="after")
    def _link_tables(self) -> RunView:
        # Derived from `tables`, so every view of a run (its page, compare, re-process answers) links them.
        self.table_urls = {name: f"{API_PREFIX}/runs/{self.run_id}/tables/{name}" for name in self.tables}
        return self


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


class AgreementRow(BaseModel):
    """How the order of the entries under one distribution agrees with their order under the reference."""

    distribution_id: str
    family_id: str = Field(description="the energy-model family that defines the distribution")
    title: str
    is_fleet_mix: bool = Field(description="the family's fleet mix (its first distribution); otherwise a "
                                           "per-class one, every vehicle (CAVs included) of one class, which "
                                           "measures only the driving's effect on that vehicle type")
    tau: float | None = Field(description="Kendall's tau-b of the two orders by mean fleet mpg: 1 = the same "
                                          "order, -1 = reversed, about 0 = unrelated; null (see reason) for "
                                          f"fewer than {AGREEMENT_MIN_ENTRIES} entries or when every entry ties")
    p_value: float | None = Field(default=None, description="two-sided p-value of tau (scipy.stats.kendalltau)")
    n_entries: int = Field(description="entries compared: those with a mean fleet mpg under both distributions")
    top_entry_id: str | None = Field(default=None, description="the best of them under this distribution")
    same_top: bool | None = Field(default=None, description="it is also their best under the reference; null "
                                                            "when no entry is compared")
    reason: str | None = Field(default=None, description="why tau is null")


class Agreement(BaseModel):
    """Does the ranking hold under other energy models? The scenario's order of entries under the reference
    distribution against its order under every other one (the same whatever ``distribution_id`` is shown)."""

    reference: str = Field(description="the distribution every row is compared with: 'fleet-mix-v1'")
    reference_top_entry_id: str | None = Field(default=None, description="the best entry under the reference")
    min_entries: int = Field(AGREEMENT_MIN_ENTRIES, description="fewest entries tau is computed for")
    rows: list[AgreementRow] = Field(description="each family's fleet mix first (families in registry order), "
                                                 "then the per-class distributions; the reference left out")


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
    agreement: Agreement = Field(description="how the ranking under fleet-mix-v1 agrees with the ranking under "
                                             "each other distribution (Kendall's tau-b)")
    baseline: RunKpiRow | None = Field(default=None, description="the baseline run's KPI row")  # type: ignore[valid-type]
    rows: list[RunKpiRow] = Field(  # type: ignore[valid-type]
        description="the ranked entries' runs, each its stored KPI row: in the entries' order, then by seed")


class FamilyEntryMpg(BaseModel):
    """An entry's mean fleet mpg under one energy-model family's fleet mix."""

    family_id: str
    family_title: str
    distribution_id: str = Field(description="the family's fleet mix")
    fuel_economy_mpg: IntervalView | None = Field(
        default=None, description="[mpg] mean over the entry's ranked runs with its 95 % interval; null while "
                                  "none is ranked")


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
    by_family: list[FamilyEntryMpg] = Field(default_factory=list,
                                            description="mean fleet mpg under each family's fleet mix")


class Comparison(BaseModel):
    """Several runs side by side: the union of their KPIs, in display order."""

    distribution_id: str = Field(description="distribution of the per-distribution KPI rows")
    kpis: list[Kpi]
    runs: list[RunView]


# --- re-processing jobs ------------------------------------------------------------------------

JobStatus = Literal["queued", "running", "done", "failed", "dry-run"]
JobRunStatus = Literal["queued", "processing", "retrying", "done", "rejected", "failed"]


class ReprocessRequest(BaseModel):
    """What to re-process: exactly one of ``all``, ``scenario_id`` and ``run_id``."""

    model_config = {"extra": "forbid"}

    all: bool = Field(False, description="every run that is stale (older energy or query version), failed or "
                                         "without results; rejections stand")
    scenario_id: str | None = Field(default=None, description="the same, among one scenario's runs")
    run_id: str | None = Field(default=None, description="this run, whatever its versions")
    dry_run: bool = Field(False, description="only list what would be re-processed and why; queue nothing")


class RunVersions(BaseModel):
    """A run's status and the versions of its results at one moment."""

    status: RunStatus
    energy_version: str | None = None
    query_version: str | None = None


class JobRun(BaseModel):
    """One run of a re-processing job: why it was selected, its state then and now."""

    run_id: str
    scenario_id: str
    why: Literal["named", "stale", "failed", "missing"] = Field(
        description="named (re-processed whatever its versions), stale, failed, or missing (no results yet)")
    reason: str = Field(description="the same in words, e.g. 'stale: energy pfm-v0, current pfm-v1'")
    status: JobRunStatus = Field(description="within this job: queued, processing, retrying (failed, will be "
                                             "offered again), done, rejected, failed")
    before: RunVersions
    after: RunVersions | None = Field(default=None, description="once its turn came")
    reasons: list[ProblemModel] = Field(default_factory=list)
    attempts: int = Field(0, description="receives of the run's message so far")
    detail: str | None = Field(default=None, description="what the handler answered: done, current (already "
                                                         "current when its turn came), rejected, or the error")
    updated_at: datetime | None = None


class JobView(BaseModel):
    """A re-processing job and its progress: one queue message per run, done by the queue's consumers."""

    job_id: str | None = Field(description="null for a dry run")
    kind: Literal["reprocess"] = "reprocess"
    status: JobStatus = Field(description="queued (no run started), running, done (every run finished), failed "
                                          "(every run finished, some failed), or dry-run (nothing queued)")
    job_url: str | None = Field(default=None, description="GET this to follow the job")
    selection: dict[str, str | bool] = Field(description="what was asked for")
    versions: dict[str, str] = Field(description="energy_version and query_version the runs are brought to")
    total: int
    queued: int = 0
    processing: int = Field(0, description="including runs waiting to be retried")
    done: int = 0
    rejected: int = 0
    failed: int = 0
    runs: list[JobRun]
    created_at: datetime
    finished_at: datetime | None = None


class ReprocessAccepted(RunView):
    """Answer to re-processing one run: the run as it is now, and the job that re-processes it."""

    job_id: str
    job_url: str = Field(description="GET this to follow the job")
