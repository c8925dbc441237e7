"""Entries: the runs of one configuration over seeds, ranked with intervals against the baseline entry.

A run is one seed of an entry (:attr:`wavebench.pipeline.records.RunMetadata.entry_id`: scenario and
its definition's hash, controller, canonical parameters, requested penetration, engine, other model
settings). The leaderboard ranks entries, not runs (``docs/kpis.md``, "Entries and intervals"):

- **mean fleet mpg** with its 95 % Student-t interval (none for one seed);
- **mpg change** ``100 (mpg / base - 1)`` and **fuel saved** ``100 (1 - base / mpg)`` [%] against
  the baseline entry (the entry of the scenario's baseline run), and the **throughput** and
  **speed changes** ``100 (x - base) / base`` [%], each with an interval: paired by seed when the
  baseline entry has every seed of the entry, Welch otherwise (:mod:`wavebench.core.stats`);
- the **drop flags** (inflow or speed down by more than :data:`DROP_THRESHOLD_PCT`) decided on the
  mean change and marked *uncertain* when the change's interval crosses the threshold;
- **rank bands**: entries in order of mean mpg; an entry whose interval overlaps the one ranked
  just above it shares that entry's band, shown as ``"2–3"`` (an entry without an interval counts
  as its mean).

Only runs computed with the current energy-model and query versions are ranked. Runs made with
older versions are listed apart, as awaiting re-processing, until the background re-processing
replaces their results.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable
from typing import Any

from wavebench.core import stats
from wavebench.pipeline.kpi_columns import RUN_KPI_COLUMNS
from wavebench.pipeline.leaderboard import DROP_THRESHOLD_PCT

#: Per-run figures an entry summarises with a mean and interval: every numeric KPI the leaderboard
#: shows (registry role ``rank`` or ``show``), so a KPI added to the registry gets its interval too.
MEANS: tuple[str, ...] = tuple(
    c.name for c in RUN_KPI_COLUMNS
    if c.source == "run_summary" and c.type in ("float64", "int64") and c.leaderboard in ("rank", "show"))

#: Changes against the baseline entry: (name, per-run figure it compares).
CHANGES: tuple[tuple[str, str], ...] = (
    ("mpg_change_pct", "fuel_economy_mpg"),
    ("throughput_change_pct", "throughput_veh_per_hour"),
    ("speed_change_pct", "avg_speed_m_per_s"),
)

#: Drop flags: (flag, change it is decided on).
FLAGS: tuple[tuple[str, str], ...] = (("inflow_drop", "throughput_change_pct"), ("speed_drop", "speed_change_pct"))


def _finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _seed_key(row: dict[str, Any]) -> object:
    """Seed of a run, or its run id when it has none (then it pairs with nothing)."""
    return row["seed"] if row.get("seed") is not None else ("run", row["run_id"])


def _interval(values: list[float]) -> dict[str, Any] | None:
    return stats.mean_interval(values).to_dict() if values else None


def _change(rows: list[dict], base_rows: list[dict], column: str) -> stats.Interval | None:
    mine = {_seed_key(r): r[column] for r in rows if _finite(r.get(column))}
    base = {_seed_key(r): r[column] for r in base_rows if _finite(r.get(column))}
    return stats.percent_change(mine, base)


def build_entry(entry_id: str, rows: list[dict[str, Any]], base_rows: list[dict[str, Any]] | None,
                drop_threshold_pct: float = DROP_THRESHOLD_PCT) -> dict[str, Any]:
    """One entry from its runs' rows (``run_kpis`` rows with ``params``) and the baseline entry's.

    Returns a dict with the entry's identity (``entry_id``, ``controller``, ``params``,
    ``penetration``, ``engine``, ``is_baseline``), ``n``, ``seeds``, ``run_ids``, an interval dict
    (``value``, ``low``, ``high``, ``n``, ``method``) per :data:`MEANS` and :data:`CHANGES` name and
    for ``fuel_saved_pct``, and per :data:`FLAGS` name the flag and ``<flag>_uncertain``.
    """
    rows = sorted(rows, key=lambda r: (r.get("seed") is None, r.get("seed") or 0, r["run_id"]))
    first = rows[0]
    entry: dict[str, Any] = {
        "entry_id": entry_id,
        "scenario_id": first["scenario_id"],
        "distribution_id": first["distribution_id"],
        "controller": first["controller"],
        "params": first.get("params") or {},
        "penetration": first.get("penetration"),
        "engine": first.get("engine"),
        "is_baseline": any(r.get("is_baseline") for r in rows),
        "n": len(rows),
        "seeds": [r.get("seed") for r in rows],
        "run_ids": [r["run_id"] for r in rows],
        "submitters": sorted({r.get("submitter") or "" for r in rows}),
        "energy_version": first.get("energy_version"),
        "query_version": first.get("query_version"),
    }
    for column in MEANS:
        entry[column] = _interval([float(r[column]) for r in rows if _finite(r.get(column))])
    for name, column in CHANGES:
        change = _change(rows, base_rows, column) if base_rows else None
        entry[name] = change.to_dict() if change is not None else None
        if name == "mpg_change_pct":
            entry["fuel_saved_pct"] = stats.saved_from_change(change).to_dict() if change is not None else None
    for flag, change_name in FLAGS:
        change = entry[change_name]
        if change is None:
            entry[flag], entry[f"{flag}_uncertain"] = None, False
            continue
        entry[flag] = change["value"] < -drop_threshold_pct
        entry[f"{flag}_uncertain"] = (change["low"] is not None
                                      and change["low"] < -drop_threshold_pct < change["high"])
    entry["baseline_entry_id"] = None
    return entry


def _bounds(entry: dict[str, Any]) -> tuple[float, float] | None:
    mpg = entry.get("fuel_economy_mpg")
    if mpg is None:
        return None
    return (mpg["value"], mpg["value"]) if mpg["low"] is None else (mpg["low"], mpg["high"])


def assign_bands(entries: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Order entries by mean fleet mpg (best first) and give each ``rank``, ``band`` and ``band_label``.

    ``rank`` is the position (1 = best); ``band`` is ``[first, last]`` of the run of entries linked
    by overlapping intervals that it belongs to; ``band_label`` is ``"2–3"`` or ``"1"``. Entries
    without a fleet mpg come last, each in a band of its own.
    """
    def order(e: dict[str, Any]) -> tuple:
        mpg = e.get("fuel_economy_mpg")
        return (mpg is None, -(mpg["value"] if mpg else 0.0), e["entry_id"])

    ranked = sorted(entries, key=order)
    groups: list[list[int]] = []
    for i, entry in enumerate(ranked):
        here = _bounds(entry)
        above = _bounds(ranked[i - 1]) if i > 0 else None
        if groups and here is not None and above is not None and here[0] <= above[1] and above[0] <= here[1]:
            groups[-1].append(i)
        else:
            groups.append([i])
    for group in groups:
        lo, hi = group[0] + 1, group[-1] + 1
        for i in group:
            ranked[i]["rank"] = i + 1
            ranked[i]["band"] = [lo, hi]
            ranked[i]["band_label"] = str(lo) if lo == hi else f"{lo}\u2013{hi}"
    return ranked


def rank_entries(rows: Iterable[dict[str, Any]], *,
                 drop_threshold_pct: float = DROP_THRESHOLD_PCT) -> dict[str, Any]:
    """Entries of one scenario and distribution from the catalog's KPI rows.

    Args:
        rows: ``run_kpis`` rows (:meth:`wavebench.pipeline.catalog.Catalog.kpi_rows`), each with
            ``entry_id``, ``seed``, ``is_baseline``, ``params`` and ``stale``.
        drop_threshold_pct: [%] drop of inflow or speed that sets a flag.

    Returns:
        ``{"entries": [...ranked...], "baseline_entry_id": str | None, "awaiting": [stale rows],
        "rows": {run_id: row}}`` (``rows``: the ranked runs' rows, for their per-run details).
    """
    current: dict[str, list[dict]] = defaultdict(list)
    awaiting = []
    by_run: dict[str, dict] = {}
    for row in rows:
        if row.get("stale"):
            awaiting.append(row)
        else:
            current[row.get("entry_id") or row["run_id"]].append(row)
            by_run[row["run_id"]] = row
    baseline_id = next((eid for eid, rs in current.items() if any(r.get("is_baseline") for r in rs)), None)
    base_rows = current.get(baseline_id) if baseline_id else None
    entries = [build_entry(eid, rs, base_rows, drop_threshold_pct) for eid, rs in current.items()]
    for entry in entries:
        entry["baseline_entry_id"] = baseline_id
    return {"entries": assign_bands(entries), "baseline_entry_id": baseline_id,
            "awaiting": sorted(awaiting, key=lambda r: r["run_id"]), "rows": by_run}
