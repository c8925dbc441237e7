"""The study's short text summary (``summary.md``): what the sweep shows, in a few lines.

It is written from the entries table (:mod:`wavebench.study.entries`), one configuration per
line of thought: per penetration rate the best entry by mean fleet fuel economy with its mpg
change and fuel saved against the baseline, the best entry that kept inflow and speed within
10 % of the baseline (the paper's point is that fuel bought with mobility does not count), each
variant's best v_des, and then every flagged entry. With more than one seed every number comes
with its 95 % interval and a flag whose interval straddles -10 % is called uncertain; with one
seed there are no intervals.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import pandas as pd

from wavebench.study.entries import baseline_entry, has_intervals
from wavebench.study.manifest import Entry


def _run_text(row: pd.Series) -> str:
    return f"{row['variant']} with v_des = {row['v_des_m_per_s']:g} m/s"


def _missing(value) -> bool:
    return value is None or pd.isna(value)


def _ci(row: pd.Series, name: str, fmt: str, unit: str = "") -> str:
    """`` [low, high]`` of ``name``'s interval, or nothing when it has none."""
    low, high = row.get(f"{name}_low"), row.get(f"{name}_high")
    if _missing(low) or _missing(high):
        return ""
    return f" [{low:{fmt}}, {high:{fmt}}]{unit}"


def _mpg(row: pd.Series) -> str:
    return f"{row['fleet_mpg']:.2f} mpg" + _ci(row, "fleet_mpg", ".2f")


def _pct(row: pd.Series, name: str) -> str:
    value = row.get(name)
    return "n/a" if _missing(value) else f"{value:+.1f} %" + _ci(row, name, "+.1f")


def _gains(row: pd.Series) -> str:
    return f"mpg change {_pct(row, 'mpg_change_pct')}, fuel saved {_pct(row, 'fuel_saved_pct')}"


def _flags(row: pd.Series) -> str:
    flags = []
    for name, flag in (("inflow drop", "inflow_drop"), ("speed drop", "speed_drop")):
        if row[flag]:
            flags.append(name + (" (uncertain)" if row[f"{flag}_uncertain"] else ""))
    return ", ".join(flags)


def _seeds_text(table: pd.DataFrame, entries: pd.DataFrame) -> str:
    seeds = sorted({int(s) for s in table["seed"]}) if len(table) else []
    text = f"seed{'s' if len(seeds) > 1 else ''} {', '.join(str(s) for s in seeds)}"
    if has_intervals(entries):
        low, high = int(entries["n"].min()), int(entries["n"].max())
        text += f" (n = {low} per configuration)" if low == high else f" (n = {low} to {high} per configuration)"
    return text


def render_summary(table: pd.DataFrame, entries: pd.DataFrame, scenario_id: str,
                   failed: Sequence[Entry] = ()) -> str:
    """The summary as Markdown, from the run table and its entries table."""
    lines = [f"# Controller study on {scenario_id}", ""]
    base = baseline_entry(entries)
    runs = table[~table["is_baseline"].astype(bool) & table["fleet_mpg"].notna()] if len(table) else table
    points = entries[~entries["is_baseline"].astype(bool) & entries["fleet_mpg"].notna()]
    duration = table["duration_s"].iloc[0] if len(table) else float("nan")
    engine = table["engine"].iloc[0] if len(table) else "numpy"
    lines.append(f"{len(table)} processed runs ({len(runs)} controlled, {len(points)} controlled configurations), "
                 f"{duration:g} s simulated each on the {engine} engine, {_seeds_text(table, entries)}; fuel "
                 "economy under the fleet-mix-v1 distribution.")
    if has_intervals(entries):
        lines.append("Numbers are means over seeds with their 95 % Student-t interval in brackets; changes "
                     "against the baseline are paired by seed where the baseline ran the same seeds (Welch "
                     "otherwise). Flags are decided on the mean change and called uncertain when its interval "
                     "contains -10 %.")
    lines.append("")
    if base is None or _missing(base["fleet_mpg"]):
        lines += ["The baseline run is missing, so no change can be computed.", ""]
    else:
        speed = base["distance_weighted_speed_m_per_s"]
        speed_text = "n/a" if _missing(speed) else (f"{speed:.2f} m/s"
                                                     + _ci(base, "distance_weighted_speed_m_per_s", ".2f"))
        lines += [f"- Baseline (no CAVs): {_mpg(base)}; true average downstream speed {speed_text}.", ""]
    for p in sorted(points["penetration"].unique()):
        panel = points[points["penetration"] == p]
        best = panel.loc[panel["fleet_mpg"].idxmax()]
        lines.append(f"## {100 * p:g} % CAVs")
        lines.append("")
        lines.append(f"- Best: {_run_text(best)}: {_mpg(best)}, {_gains(best)}"
                     + (f" (flagged: {_flags(best)})" if _flags(best) else "") + ".")
        clean = panel[~panel["inflow_drop"].astype(bool) & ~panel["speed_drop"].astype(bool)]
        if len(clean) and clean.index[clean["fleet_mpg"].argmax()] != best.name:
            good = clean.loc[clean["fleet_mpg"].idxmax()]
            lines.append(f"- Best without a >10 % inflow or speed drop: {_run_text(good)}: {_mpg(good)}, "
                         f"{_gains(good)}.")
        elif not len(clean):
            lines.append("- Every entry at this penetration dropped inflow or speed by more than 10 %.")
        for variant in dict.fromkeys(panel["variant"]):
            line = panel[panel["variant"] == variant]
            top = line.loc[line["fleet_mpg"].idxmax()]
            lines.append(f"- {variant}: best at v_des = {top['v_des_m_per_s']:g} m/s "
                         f"({_mpg(top)}, fuel saved {_pct(top, 'fuel_saved_pct')}).")
        lines.append("")
    flagged = points[points["inflow_drop"].astype(bool) | points["speed_drop"].astype(bool)]
    lines.append("## Flagged entries (> 10 % drop against the baseline)")
    lines.append("")
    if len(flagged):
        for _, row in flagged.iterrows():
            lines.append(f"- {_run_text(row)} at {100 * row['penetration']:g} %: {_flags(row)} (inflow "
                         f"{_pct(row, 'throughput_change_pct')}, speed {_pct(row, 'speed_change_pct')}).")
    else:
        lines.append("- none")
    lines.append("")
    near = points[(points["inflow_drop_uncertain"].astype(bool) & ~points["inflow_drop"].astype(bool))
                  | (points["speed_drop_uncertain"].astype(bool) & ~points["speed_drop"].astype(bool))]
    if len(near):
        lines += ["## Not flagged, but the interval reaches below -10 %", ""]
        for _, row in near.iterrows():
            lines.append(f"- {_run_text(row)} at {100 * row['penetration']:g} %: inflow "
                         f"{_pct(row, 'throughput_change_pct')}, speed {_pct(row, 'speed_change_pct')}.")
        lines.append("")
    versions = table[["energy_version", "query_version"]].drop_duplicates() if len(table) else table
    if len(versions) > 1:
        lines += ["## Mixed versions", "",
                  f"- The runs were processed with {len(versions)} different energy/query versions; "
                  "`wavebench reprocess --all` recomputes the stale ones and a second study "
                  "invocation re-reads them.", ""]
    if failed:
        lines += ["## Runs that did not finish", ""]
        for e in failed:
            reason = e.reasons[0]["message"] if e.reasons else e.state
            lines.append(f"- {e.spec.seed_label}: {reason}")
        lines.append("")
    return "\n".join(lines)


def write_summary(table: pd.DataFrame, entries: pd.DataFrame, path: Path, scenario_id: str,
                  failed: Sequence[Entry] = ()) -> Path:
    """Write :func:`render_summary` to ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(render_summary(table, entries, scenario_id, failed))
    return path
