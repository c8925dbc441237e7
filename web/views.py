"""From pipeline records to the API's response models: one function per page and its JSON twin.

A page and its ``/api`` twin call the same function here, so what a browser shows and what an
API user downloads cannot drift apart. Ranking, intervals and flags come from the pipeline
(:meth:`wavebench.pipeline.service.Pipeline.entries`); here they are only shaped, and each entry
gets the count of its runs by reproduction state. The leaderboard also carries the agreement of
its ranking across energy models (:mod:`wavebench.pipeline.agreement`), computed once per catalog
revision and scenario and shared by the leaderboards of every distribution.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Hashable
from typing import Any

from wavebench.core import stats
from wavebench.core.errors import NotFound
from wavebench.core.scenarios import SCENARIOS, get_scenario
from wavebench.energy.distributions import DEFAULT_DISTRIBUTION, DISTRIBUTIONS
from wavebench.energy.families import REGISTRY
from wavebench.pipeline.agreement import REFERENCE, scenario_agreement
from wavebench.pipeline.kpi_columns import COLUMNS
from wavebench.pipeline.leaderboard import DROP_THRESHOLD_PCT
from wavebench.pipeline.records import RunRecord
from wavebench.pipeline.service import Pipeline
from wavebench.sim.controllers import CONTROLLERS
from wavebench.web.cache import RenderCache
from wavebench.web.schemas import (
    FLAG_COLUMNS,
    INTERVAL_COLUMNS,
    Agreement,
    AwaitingRun,
    ColumnView,
    Comparison,
    DistributionView,
    EntryDetail,
    EntryRun,
    EntryView,
    FamilyEntryMpg,
    FamilyFleetMpg,
    Kpi,
    Leaderboard,
    ProblemModel,
    ReproductionSummary,
    ReproductionView,
    RunBrief,
    RunKpiRow,
    RunView,
    ScenarioView,
)

#: The columns an entry shows (intervals and the flags that mark them), as the JSON describes them.
ENTRY_COLUMNS: tuple[ColumnView, ...] = tuple(
    ColumnView(**c.describe()) for c in COLUMNS if c.name in {*INTERVAL_COLUMNS, *FLAG_COLUMNS})

#: The KPI columns of one run the entry page lists per seed: every computed column a leaderboard shows.
RUN_COLUMNS: tuple[ColumnView, ...] = tuple(
    ColumnView(**c.describe()) for c in COLUMNS if c.source == "run_summary" and c.leaderboard in ("rank", "show"))

#: Reproduction state -> field of :class:`ReproductionSummary`; a run without a check counts as not checked.
_REPRODUCTION_FIELDS = {"reproduced": "reproduced", "not reproduced": "not_reproduced",
                        "not checked": "not_checked", "pending": "pending", None: "not_checked"}

#: What the run and entry pages say of a run without a recorded check.
NO_CHECK = "not checked: no re-simulation recorded"

#: Unit suffixes of KPI names (the SQL's naming convention), longest first.
_UNIT_SUFFIXES: tuple[tuple[str, str], ...] = (
    ("_veh_per_hour", "veh/h"),
    ("_per_100_veh", "per 100 veh"),
    ("_m_per_s2", "m/s²"),
    ("_m_per_s", "m/s"),
    ("_mps2", "m/s²"),
    ("_mps", "m/s"),
    ("_mpg", "mpg"),
    ("_pct", "%"),
    ("_gallons", "gal"),
    ("_miles", "mi"),
    ("_kwh", "kWh"),
    ("_g", "g"),
    ("_s", "s"),
    ("_m", "m"),
)


def _finite(value: Any) -> float | None:
    if value is None:
        return None
    try:
        number = float(value)
    except (TypeError, ValueError):
        return None
    return number if math.isfinite(number) else None


def kpi_label(name: str) -> tuple[str, str]:
    """A KPI's display label and unit from its column name (``throughput_veh_per_hour``)."""
    unit = ""
    stem = name
    for suffix, u in _UNIT_SUFFIXES:
        if name.endswith(suffix) and len(name) > len(suffix):
            stem, unit = name[: -len(suffix)], u
            break
    words = stem.replace("__", " · ").replace("_", " ").strip()
    return (words[:1].upper() + words[1:]) if words else name, unit


def kpis(summary: dict[str, Any] | None) -> list[Kpi]:
    """The summary's scalar KPIs in the pipeline's order, labelled from their names.

    A mapping (per distribution, or a group such as the measurement window) becomes one KPI per
    entry, named ``outer.inner``.
    """
    out = []
    for name, value in (summary or {}).items():
        if isinstance(value, dict):
            outer_label, outer_unit = kpi_label(name)
            for inner, v in value.items():
                if isinstance(v, dict | list):
                    continue
                inner_label, inner_unit = kpi_label(str(inner))
                if inner_unit:  # a group of different quantities, each with its own unit
                    out.append(Kpi(name=f"{name}.{inner}", label=f"{outer_label} · {inner_label}",
                                   unit=inner_unit, value=_value(v)))
                else:  # one quantity per distribution
                    out.append(Kpi(name=f"{name}.{inner}", label=f"{outer_label} ({inner})",
                                   unit=outer_unit, value=_value(v), group=name, distribution_id=str(inner)))
        elif not isinstance(value, list):
            label, unit = kpi_label(name)
            out.append(Kpi(name=name, label=label, unit=unit, value=_value(value)))
    return out


def _value(value: Any) -> float | str | None:
    return value if isinstance(value, str) else _finite(value)


def brief(record: RunRecord) -> RunBrief:
    """A run for lists: who, what, status and its fleet mpg (default distribution) when done."""
    m = record.metadata
    mpg_by_distribution = (record.summary or {}).get("fuel_economy_mpg") or {}
    mpg = _finite(mpg_by_distribution.get(DEFAULT_DISTRIBUTION)) if isinstance(mpg_by_distribution, dict) else None
    return RunBrief(run_id=record.run_id, entry_id=m.entry_id, seed=m.seed, scenario_id=m.scenario_id,
                    controller=m.controller, params=m.params, penetration=m.penetration, submitter=m.submitter,
                    status=record.status, stale=record.stale, is_baseline=record.is_baseline, fuel_economy_mpg=mpg,
                    submitted_at=m.submitted_at)


def run(pipeline: Pipeline, run_id: str) -> RunView:
    """Everything the run page shows except the plots; raises NotFound."""
    record = pipeline.get_run(run_id)
    scenario = SCENARIOS.get(record.metadata.scenario_id)
    baseline = pipeline.baseline(record.metadata.scenario_id)
    tables = pipeline.table_names(run_id) if record.status == "done" else []
    return RunView(
        run_id=record.run_id, entry_id=record.metadata.entry_id, status=record.status,
        reasons=[ProblemModel(**{k: r.get(k) for k in ("message", "file", "row", "column")})
                 for r in record.reasons],
        metadata=record.metadata, kpis=kpis(record.summary), summary=record.summary,
        energy_version=record.energy_version, query_version=record.query_version, stale=record.stale,
        is_baseline=record.is_baseline, created_at=record.created_at, updated_at=record.updated_at,
        baseline_run_id=baseline.run_id if baseline else None,
        measured_penetration=_finite((record.summary or {}).get("measured_penetration")),
        reproduction=reproduction(record.reproduction), by_family=family_mpg(record, baseline),
        lanes=list(range(scenario.lanes)) if scenario else [0], tables=tables,
    )


def mpg_change_pct(mpg: float | None, base: float | None) -> float | None:
    """100 (mpg / base - 1) [%], the leaderboard query's mpg change of one run; None without both."""
    return None if mpg is None or not base else 100.0 * (mpg / base - 1.0)


def family_mpg(record: RunRecord, baseline: RunRecord | None) -> list[FamilyFleetMpg]:
    """A done run's fleet mpg under each family's fleet mix, with the scenario baseline run's under the
    same distribution and the change against it (empty before the run is done)."""
    if record.status != "done":
        return []
    out = []
    for family in REGISTRY.families.values():
        dist = family.fleet_distribution.id
        mpg = _per_distribution(record.summary, "fuel_economy_mpg", dist)
        base = _per_distribution(baseline.summary, "fuel_economy_mpg", dist) if baseline else None
        out.append(FamilyFleetMpg(family_id=family.id, family_title=family.title, distribution_id=dist,
                                  fuel_economy_mpg=mpg, baseline_mpg=base, mpg_change_pct=mpg_change_pct(mpg, base)))
    return out


def scenarios(pipeline: Pipeline) -> list[ScenarioView]:
    """The standard scenarios with baseline and run counts (home page and ``/api/v1/scenarios``)."""
    out = []
    for row in pipeline.scenarios_overview():
        s = get_scenario(row["id"])
        base = pipeline.get_run(row["baseline_run_id"]) if row.get("baseline_run_id") else None
        out.append(ScenarioView(
            id=s.id, title=s.title, description=s.description, kind=s.kind, lanes=s.lanes, length=s.length,
            domain=s.domain, warmup=s.warmup, horizon=s.horizon, dt=s.dt, n_runs=row.get("n_runs", 0),
            n_done=row.get("n_done", 0), baseline=brief(base) if base else None,
        ))
    return out


def distributions() -> list[DistributionView]:
    """The registered vehicle distributions."""

    return [DistributionView(id=d.id, title=d.title) for d in DISTRIBUTIONS.values()]


def revision(pipeline: Pipeline, scenario_id: str) -> int:
    """The revision of what a scenario's leaderboard ranks: changes with its done runs, their KPI
    rows and its baseline, not with queued or processing runs (microseconds to read)."""
    return pipeline.revision(scenario_id)


def reproduction(raw: dict[str, Any] | None) -> ReproductionView | None:
    """A stored re-simulation outcome as the API shows it (None before one)."""
    return ReproductionView.model_validate(raw) if raw else None


def reproduction_message(raw: dict[str, Any] | None) -> str:
    """The outcome's message, or :data:`NO_CHECK`."""
    return str(raw.get("message") or raw.get("state")) if raw else NO_CHECK


def reproduction_summary(outcomes: list[dict[str, Any] | None]) -> ReproductionSummary:
    """How many of the outcomes are in each reproduction state."""
    counts = dict.fromkeys(ReproductionSummary.model_fields, 0)
    for raw in outcomes:
        counts[_REPRODUCTION_FIELDS.get((raw or {}).get("state"), "not_checked")] += 1
    return ReproductionSummary(**counts)


def _distributions(distribution_id: str) -> list[DistributionView]:
    """The known distributions; raises NotFound when ``distribution_id`` is not one of them."""
    known = distributions()
    if distribution_id not in {d.id for d in known}:
        raise NotFound(f"unknown distribution {distribution_id!r}; known: {', '.join(d.id for d in known)}")
    return known


def changed_params(controller: str, params: dict[str, Any]) -> dict[str, Any]:
    """The parameters of a run that differ from its controller's defaults (its provenance lists
    every parameter; a reader wants the ones that were set). All of them for an unknown controller
    or a partial set typed by a submitter."""
    cls = CONTROLLERS.get(controller)
    if cls is None or not dataclasses.is_dataclass(cls.Params):
        return dict(params)
    defaults = {f.name: getattr(cls.Params(), f.name) for f in dataclasses.fields(cls.Params)}
    if not set(defaults) <= set(params):
        return dict(params)  # declared by hand (no provenance): what the submitter typed is what there is
    out = {}
    for name, value in params.items():
        default = defaults.get(name)
        if isinstance(value, (int, float)) and isinstance(default, (int, float)):
            if math.isclose(float(value), float(default), rel_tol=1e-12, abs_tol=0.0):
                continue
        elif name in defaults and value == default:
            continue
        out[name] = value
    return out


def agreement(pipeline: Pipeline, scenario_id: str) -> Agreement:
    """How the scenario's ranking under ``fleet-mix-v1`` agrees with its ranking under each other
    distribution (:func:`wavebench.pipeline.agreement.scenario_agreement`: a catalog read per distribution)."""
    return Agreement(**scenario_agreement(pipeline.catalog, scenario_id))


def _agreement_key(scenario_id: str) -> tuple[str, str, str]:
    # Three parts: never one of the leaderboard's (scenario, distribution) keys the fast path looks up.
    return "agreement", scenario_id, REFERENCE


def shared_agreement(pipeline: Pipeline, scenario_id: str, cache: RenderCache, revision: Hashable) -> Agreement:
    """:func:`agreement`, kept in the leaderboard cache under the catalog's revision: it is the same for
    every distribution's leaderboard, so the fifteen or so of a scenario compute it once between changes.
    Always that of ``revision`` (never the body a render in progress replaces): it goes into a body
    cached under ``revision``."""
    rendered = cache.get(_agreement_key(scenario_id), revision,
                         lambda: agreement(pipeline, scenario_id).model_dump_json().encode(), wait_s=None)
    return Agreement.model_validate_json(rendered.body)


def leaderboard(pipeline: Pipeline, scenario_id: str, distribution_id: str, cache: RenderCache | None = None,
                revision: Hashable = None) -> Leaderboard:
    """The pipeline's ranked entries as the API answers them; raises NotFound.

    Each entry carries the reproduction summary of its runs, from the catalog's KPI rows the
    entries were ranked from; ``rows`` are those rows for the ranked runs, in the entries' order.
    ``agreement`` comes from ``cache`` when one is given (:func:`shared_agreement`, valid for
    ``revision``), else it is computed here.
    """
    scenario = get_scenario(scenario_id)
    known = _distributions(distribution_id)
    agreed = agreement(pipeline, scenario_id) if cache is None else shared_agreement(pipeline, scenario_id, cache,
                                                                                       revision)
    ranked = pipeline.entries(scenario_id, distribution_id)
    stored = ranked["rows"]
    entries, rows = [], []
    for entry in ranked["entries"]:
        mine = [stored[rid] for rid in entry["run_ids"] if rid in stored]
        entries.append(EntryView(**entry, params_changed=changed_params(entry["controller"], entry["params"]),
                                 reproduction=reproduction_summary([r.get("reproduction") for r in mine])))
        rows.extend(RunKpiRow(**r) for r in mine)
    base = next((r for r in rows if r.is_baseline), None)
    awaiting = [AwaitingRun(**{k: r.get(k) for k in AwaitingRun.model_fields if k != "note"})
                for r in ranked["awaiting"]]
    return Leaderboard(scenario_id=scenario_id, scenario_title=scenario.title, distribution_id=distribution_id,
                       distributions=known, drop_threshold_pct=DROP_THRESHOLD_PCT, columns=list(ENTRY_COLUMNS),
                       baseline_entry_id=ranked["baseline_entry_id"], entries=entries, awaiting=awaiting,
                       agreement=agreed, baseline=base, rows=rows)


def _per_distribution(summary: dict[str, Any] | None, name: str, distribution_id: str) -> float | None:
    value = (summary or {}).get(name)
    return _finite(value.get(distribution_id) if isinstance(value, dict) else value)


def entry(pipeline: Pipeline, entry_id: str, distribution_id: str = DEFAULT_DISTRIBUTION) -> EntryDetail:
    """An entry's runs (any status) and its intervals as ranked (the entry page and its twin); raises NotFound."""
    known = _distributions(distribution_id)
    found = pipeline.entry(entry_id, distribution_id)
    records: list[RunRecord] = found["runs"]
    by_id = {r.run_id: r for r in records}
    ranked = found["ranked"]
    ranked_view = None
    if ranked is not None:
        outcomes = [by_id[rid].reproduction for rid in ranked["run_ids"] if rid in by_id]
        ranked_view = EntryView(**ranked, params_changed=changed_params(ranked["controller"], ranked["params"]),
                                reproduction=reproduction_summary(outcomes))
    first = records[0].metadata
    runs = [EntryRun(run_id=r.run_id, seed=r.metadata.seed, status=r.status, stale=r.stale, is_baseline=r.is_baseline,
                     fuel_economy_mpg=_per_distribution(r.summary, "fuel_economy_mpg", distribution_id),
                     measured_penetration=_per_distribution(r.summary, "measured_penetration", distribution_id),
                     reproduction=reproduction(r.reproduction), reproduction_message=reproduction_message(r.reproduction),
                     kpis={c.name: _per_distribution(r.summary, c.name, distribution_id) for c in RUN_COLUMNS},
                     submitted_at=r.metadata.submitted_at)
            for r in sorted(records, key=lambda r: (r.metadata.seed is None, r.metadata.seed or 0, r.run_id))]
    return EntryDetail(
        entry_id=entry_id, scenario_id=found["scenario_id"], scenario_title=get_scenario(found["scenario_id"]).title,
        distribution_id=distribution_id, distributions=known, drop_threshold_pct=DROP_THRESHOLD_PCT,
        columns=list(ENTRY_COLUMNS), controller=first.controller, params=first.params,
        params_changed=changed_params(first.controller, first.params), penetration=first.penetration,
        engine=first.engine, baseline_entry_id=found["baseline_entry_id"], n_entries=found["n_entries"],
        ranked=ranked_view, reproduction=reproduction_summary([r.reproduction for r in records]),
        run_columns=list(RUN_COLUMNS), runs=runs,
        by_family=entry_family_mpg([by_id[rid] for rid in ranked["run_ids"] if rid in by_id] if ranked else []))


def entry_family_mpg(ranked_runs: list[RunRecord]) -> list[FamilyEntryMpg]:
    """An entry's mean fleet mpg (and 95 % interval) under each family's fleet mix, over its ranked runs."""
    out = []
    for family in REGISTRY.families.values():
        dist = family.fleet_distribution.id
        values = [v for r in ranked_runs if (v := _per_distribution(r.summary, "fuel_economy_mpg", dist)) is not None]
        out.append(FamilyEntryMpg(family_id=family.id, family_title=family.title, distribution_id=dist,
                                  fuel_economy_mpg=stats.mean_interval(values).to_dict() if values else None))
    return out


def comparison(pipeline: Pipeline, run_ids: list[str], distribution_id: str = DEFAULT_DISTRIBUTION) -> Comparison:
    """Runs side by side; the KPI rows are the union of their scalar KPIs and their figures for
    ``distribution_id``, in first-seen order. Raises NotFound for an unknown run."""
    runs = [run(pipeline, r) for r in run_ids]
    names: dict[str, Kpi] = {}
    for r in runs:
        for k in r.kpis:
            if k.group is None or k.distribution_id == distribution_id:
                names.setdefault(k.name, k.model_copy(update={"value": None}))
    return Comparison(distribution_id=distribution_id, kpis=list(names.values()), runs=runs)
