"""The study's run table (``table.csv``): one row per processed run, compared with the baseline.

The comparison (mpg change, fuel saved, throughput and speed change, the >10 % drop flags) is
computed by the leaderboard's own query (``sql/leaderboard/leaderboard.sql`` through
:func:`wavebench.pipeline.leaderboard.rank`) over the study's runs of one seed, with the study's
baseline of that seed as the baseline, so a row flags exactly what the leaderboard would flag
for runs of the same horizon and seed. The entries table (:mod:`wavebench.study.entries`)
summarises these rows over seeds.

"True average downstream speed" is the distance-weighted mean speed (sum of distance over sum
of time, ``distance_weighted_speed_m_per_s``) of all vehicles of the uncontrolled baseline in
the scenario's measured domain after the warm-up. On I-210 that domain is the stretch just
upstream of the 5 m/s bottleneck, downstream of the inflow, where the waves travel: the speed a
CAV there really drives at on average, which v_des is meant to estimate. Over several seeds it is
the mean of the baseline runs' speeds (the baseline entry of :mod:`wavebench.study.entries`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import duckdb
import pandas as pd

from wavebench.energy.distributions import DEFAULT_DISTRIBUTION
from wavebench.pipeline.kpi_columns import rows_to_table
from wavebench.pipeline.leaderboard import rank
from wavebench.study.manifest import Entry

#: Columns of ``table.csv``, in order.
COLUMNS: tuple[str, ...] = (
    "config_hash", "run_id", "variant", "controller", "penetration", "v_des_m_per_s", "gamma_per_s", "seed",
    "engine", "duration_s", "fleet_mpg", "mpg_change_pct", "fuel_saved_pct", "throughput_veh_per_hour", "throughput_change_pct",
    "avg_speed_m_per_s", "speed_change_pct", "distance_weighted_speed_m_per_s", "inflow_drop", "speed_drop",
    "is_baseline", "sim_wall_s", "energy_version", "query_version",
)

#: Columns that differ between two runs of the same sweep with the same seeds (ids, timing).
VOLATILE_COLUMNS: tuple[str, ...] = ("run_id", "sim_wall_s")


def _number(value: Any) -> float | None:
    if isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value):
        return float(value)
    return None


def _run_kpis_rows(entries: Sequence[Entry], distribution_id: str) -> list[dict[str, Any]]:
    rows = []
    for e in entries:
        s = e.summary or {}
        rows.append({
            "run_id": e.run_id, "scenario_id": e.spec.scenario_id, "distribution_id": distribution_id,
            "controller": e.spec.controller or "baseline", "is_baseline": e.spec.is_baseline,
            "fuel_economy_mpg": _number((s.get("fuel_economy_mpg") or {}).get(distribution_id)),
            "throughput_veh_per_hour": _number(s.get("throughput_veh_per_hour")),
            "avg_speed_m_per_s": _number(s.get("avg_speed_m_per_s")),
        })
    return rows


def _compare(entries: Sequence[Entry], scenario_id: str, distribution_id: str) -> dict[str, dict[str, Any]]:
    """The leaderboard's row of each run, ranked among the runs of its seed (baseline of that seed)."""
    by_seed: dict[int, list[Entry]] = {}
    for e in entries:
        by_seed.setdefault(e.spec.seed, []).append(e)
    compared: dict[str, dict[str, Any]] = {}
    con = duckdb.connect()
    try:
        for group in by_seed.values():
            ranked = rank(con, rows_to_table(_run_kpis_rows(group, distribution_id)), scenario_id,
                          distribution_id).to_pylist()
            compared.update({r["run_id"]: r for r in ranked})
    finally:
        con.close()
    return compared


def build_table(entries: Sequence[Entry], distribution_id: str = DEFAULT_DISTRIBUTION) -> pd.DataFrame:
    """One row per processed run (baselines first, then by penetration, variant, v_des and seed).

    Args:
        entries: processed runs of one scenario and engine; at most one baseline per seed. A run
            whose seed has no baseline gets no comparison (null changes, no flags).
        distribution_id: vehicle distribution whose fleet mpg the table reports.

    Raises:
        ValueError: the runs span several scenarios or engines, or a seed has several baselines.
    """

    if not entries:
        return pd.DataFrame(columns=list(COLUMNS))
    scenarios = {e.spec.scenario_id for e in entries}
    if len(scenarios) > 1:
        raise ValueError(f"a study table covers one scenario, got {sorted(scenarios)}")
    engines = {e.spec.engine for e in entries}
    if len(engines) > 1:
        raise ValueError(f"a study table covers one engine, got {sorted(engines)}")
    seeds = [e.spec.seed for e in entries if e.spec.is_baseline]
    if len(seeds) != len(set(seeds)):
        raise ValueError("a study table has at most one baseline run per seed")
    compared = _compare(entries, scenarios.pop(), distribution_id)
    rows = []
    for e in entries:
        r, s = compared[e.run_id], e.summary or {}
        rows.append({
            "config_hash": e.spec.key, "run_id": e.run_id, "variant": e.spec.variant,
            "controller": e.spec.controller or "", "penetration": e.spec.penetration,
            "v_des_m_per_s": e.spec.v_des, "gamma_per_s": e.spec.gamma, "seed": e.spec.seed,
            "engine": e.spec.engine, "duration_s": e.spec.duration, "fleet_mpg": r["fuel_economy_mpg"],
            "mpg_change_pct": r["mpg_change_pct"], "fuel_saved_pct": r["fuel_saved_pct"],
            "throughput_veh_per_hour": r["throughput_veh_per_hour"],
            "throughput_change_pct": r["throughput_change_pct"], "avg_speed_m_per_s": r["avg_speed_m_per_s"],
            "speed_change_pct": r["speed_change_pct"],
            "distance_weighted_speed_m_per_s": _number(s.get("distance_weighted_speed_m_per_s")),
            "inflow_drop": bool(r["inflow_drop"]), "speed_drop": bool(r["speed_drop"]),
            "is_baseline": e.spec.is_baseline, "sim_wall_s": _number(e.sim.get("wall_s")),
            "energy_version": s.get("energy_version"), "query_version": s.get("query_version"),
        })
    table = pd.DataFrame(rows, columns=list(COLUMNS))
    order = table.assign(_b=~table["is_baseline"]).sort_values(
        ["_b", "penetration", "variant", "v_des_m_per_s", "seed"], kind="stable", na_position="first")
    return order.drop(columns="_b").reset_index(drop=True)
