"""Done runs with known KPIs, recorded without a trajectory, for the API and browser tests.

:func:`record_run` writes a run's summary and KPI rows through the run-state path the handler
takes when it finishes a run, so the leaderboard, entry and run JSON show exactly the numbers
given. :func:`record_agreement_case` records the entries whose rankings under the energy models
are known by construction (:data:`AGREEMENT`).
"""

from __future__ import annotations

from dataclasses import dataclass

from wavebench.energy.distributions import DISTRIBUTIONS
from wavebench.pipeline.records import RunMetadata, new_run_id

#: The other distributions' fleet mpg, as a share of the fleet mix's (so the selector changes figures).
OTHER_DISTRIBUTIONS = 0.8


def record_run(pipeline, scenario_id: str, controller: str, seed: int | None, mpg: float, *,
               params: dict | None = None, penetration: float = 0.0, measured: float | None = None,
               throughput: float = 2000.0, speed: float = 10.0, baseline: bool = False,
               reproduction: dict | None = None, energy_version: str | None = None,
               mpgs: dict[str, float | None] | None = None) -> str:
    """Record a done run with known KPIs (fleet mpg [mpg] under fleet-mix-v1, throughput [veh/h],
    speed [m/s]) as the handler does when it finishes one, without a trajectory; returns its id.

    Under the other distributions the fleet mpg is ``OTHER_DISTRIBUTIONS`` times ``mpg``, except
    where ``mpgs`` says otherwise; a distribution ``mpgs`` maps to None gets no KPI row (the run
    has no value under it).
    """
    meta = RunMetadata(scenario_id=scenario_id, controller=controller, params=params or {},
                       penetration=penetration, engine="numpy", seed=seed, submitter="lab-fixed",
                       is_baseline=baseline)
    meta_json = meta.model_dump(mode="json")
    run_id = new_run_id()
    measured = penetration if measured is None else measured
    versions = {"energy_version": energy_version or pipeline.catalog.energy_version,
                "query_version": pipeline.catalog.query_version}
    by_distribution = {d: mpg if d == "fleet-mix-v1" else mpg * OTHER_DISTRIBUTIONS for d in DISTRIBUTIONS}
    by_distribution.update(mpgs or {})
    by_distribution = {d: v for d, v in by_distribution.items() if v is not None}
    rows = [{"run_id": run_id, "scenario_id": scenario_id, "distribution_id": d, "entry_id": meta.entry_id,
             "controller": controller, "seed": seed, "engine": "numpy", "submitter": meta.submitter,
             "penetration": penetration, "measured_penetration": measured, "fuel_economy_mpg": v,
             "throughput_veh_per_hour": throughput, "avg_speed_m_per_s": speed, "lane_changes_per_100_veh": 0.0,
             "safety_rate_pct": 100.0, "submitted_at": meta_json["submitted_at"], **versions}
            for d, v in by_distribution.items()]
    summary = {"fuel_economy_mpg": by_distribution, "measured_penetration": measured,
               "throughput_veh_per_hour": throughput, "avg_speed_m_per_s": speed}
    states = pipeline.deps.states
    doc = states.claim(None, run_id, scenario_id, meta_json)
    states.done(doc, meta_json, summary=summary, kpi_rows=rows, tables=[], reproduction=reproduction, **versions)
    if baseline:
        states.mark_baseline(scenario_id, run_id)
    return run_id


#: The agreement case's scenario: no other web test ranks runs on it.
AGREEMENT_SCENARIO = "hill-1lane-v1"

#: Four entries, their controller and mean fleet mpg under fleet-mix-v1 (best first); ``d`` is the baseline.
AGREEMENT = {"a": ("follower-stopper", 24.0), "b": ("pi_saturation", 23.0), "c": ("idm_relaxation", 22.0),
             "d": ("idm", 21.0)}

#: Mean fleet mpg of each entry under the distributions that order them otherwise (None: no KPI row).
AGREEMENT_OTHERS: dict[str, dict[str, float | None]] = {
    "fleet-mix@pfm-v2": {"a": 26.0, "b": 25.0, "c": 24.5, "d": 20.0},  # the same order: tau = 1
    "all-rav4-2019": {"a": 21.0, "b": 22.0, "c": 23.0, "d": 24.0},  # reversed: tau = -1
    "all-compact-sedan": {"a": 24.0, "b": 22.0, "c": 23.0, "d": 21.0},  # b and c swapped: tau = 2/3
    "all-class8-tractor-trailer@pfm-v2": {"a": 30.0, "b": 31.0, "c": None, "d": None},  # 2 entries: no tau
}

#: [mpg] each seed's fleet mpg is the entry's mean plus this (seeds 1 and 2), under every distribution.
SEED_OFFSETS = {1: 0.2, 2: -0.2}

#: Fleet mpg under every distribution not named above, as a share of fleet-mix-v1's (the same order).
AGREEMENT_SHARE = 0.9


@dataclass(frozen=True)
class AgreementCase:
    """The recorded entries: their ids and run ids (by seed) under the names of :data:`AGREEMENT`."""

    entries: dict[str, str]
    runs: dict[str, dict[int, str]]


def agreement_mpgs(name: str, seed: int) -> tuple[float, dict[str, float | None]]:
    """Fleet mpg of an agreement entry's run under fleet-mix-v1, and under every other distribution."""
    offset = SEED_OFFSETS[seed]
    mpg = AGREEMENT[name][1] + offset
    others: dict[str, float | None] = {d: AGREEMENT_SHARE * mpg for d in DISTRIBUTIONS if d != "fleet-mix-v1"}
    for dist, means in AGREEMENT_OTHERS.items():
        others[dist] = None if means[name] is None else means[name] + offset
    return mpg, others


def record_agreement_case(pipeline) -> AgreementCase:
    """Record the :data:`AGREEMENT` entries on :data:`AGREEMENT_SCENARIO`, two seeds each, ``d`` the baseline."""
    runs: dict[str, dict[int, str]] = {}
    for name, (controller, _) in AGREEMENT.items():
        runs[name] = {}
        for seed in SEED_OFFSETS:
            mpg, others = agreement_mpgs(name, seed)
            runs[name][seed] = record_run(pipeline, AGREEMENT_SCENARIO, controller, seed, mpg, penetration=0.05,
                                          baseline=(name == "d" and seed == 1), mpgs=others)
    entries = {name: pipeline.get_run(by_seed[1]).metadata.entry_id for name, by_seed in runs.items()}
    return AgreementCase(entries=entries, runs=runs)
