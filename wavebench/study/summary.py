"""The study's short text summary (``summary.md``): what the sweep shows, in a few lines.

Per penetration rate it names the best run by fleet fuel economy and its improvement over the
baseline, the best run that kept inflow and speed within 10 % of the baseline (the paper's
point is that fuel bought with mobility does not count), and then lists every flagged run.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import pandas as pd

from wavebench.study.manifest import Entry
from wavebench.study.table import baseline_row, true_average_speed


def _run_text(row: pd.Series) -> str:
    return f"{row['variant']} with v_des = {row['v_des_m_per_s']:g} m/s"


def _pct(value) -> str:
    return "n/a" if value is None or pd.isna(value) else f"{value:+.1f} %"


def _flags(row: pd.Series) -> str:
    flags = [name for name, on in (("inflow drop", row["inflow_drop"]), ("speed drop", row["speed_drop"])) if on]
    return ", ".join(flags)


def render_summary(table: pd.DataFrame, scenario_id: str, failed: Sequence[Entry] = ()) -> str:
    """The summary as Markdown."""
    lines = [f"# Controller study on {scenario_id}", ""]
    base = baseline_row(table)
    runs = table[~table["is_baseline"] & table["fleet_mpg"].notna()]
    duration = table["duration_s"].iloc[0] if len(table) else float("nan")
    seeds = sorted(set(table["seed"])) if len(table) else []
    lines.append(f"{len(table)} processed runs ({len(runs)} controlled), {duration:g} s simulated each, "
                 f"seed {', '.join(str(s) for s in seeds)}; fuel economy under the fleet-mix-v1 distribution.")
    lines.append("")
    if base is None or pd.isna(base["fleet_mpg"]):
        lines += ["The baseline run is missing, so no improvement can be computed.", ""]
    else:
        v_true = true_average_speed(table)
        speed = f"{v_true:.2f} m/s" if v_true is not None else "n/a"
        lines += [f"- Baseline (no CAVs): {base['fleet_mpg']:.2f} mpg; true average downstream speed {speed}.",
                  ""]
    for p in sorted(runs["penetration"].unique()):
        panel = runs[runs["penetration"] == p]
        best = panel.loc[panel["fleet_mpg"].idxmax()]
        lines.append(f"## {100 * p:g} % CAVs")
        lines.append("")
        lines.append(f"- Best: {_run_text(best)}: {best['fleet_mpg']:.2f} mpg, improvement "
                     f"{_pct(best['fuel_saved_pct'])}" + (f" (flagged: {_flags(best)})" if _flags(best) else "")
                     + ".")
        clean = panel[~panel["inflow_drop"] & ~panel["speed_drop"]]
        if len(clean) and clean.index[clean["fleet_mpg"].argmax()] != best.name:
            good = clean.loc[clean["fleet_mpg"].idxmax()]
            lines.append(f"- Best without a >10 % inflow or speed drop: {_run_text(good)}: "
                         f"{good['fleet_mpg']:.2f} mpg, improvement {_pct(good['fuel_saved_pct'])}.")
        elif not len(clean):
            lines.append("- Every run at this penetration dropped inflow or speed by more than 10 %.")
        for variant in dict.fromkeys(panel["variant"]):
            line = panel[panel["variant"] == variant]
            top = line.loc[line["fleet_mpg"].idxmax()]
            lines.append(f"- {variant}: best at v_des = {top['v_des_m_per_s']:g} m/s "
                         f"({top['fleet_mpg']:.2f} mpg, {_pct(top['fuel_saved_pct'])}).")
        lines.append("")
    flagged = runs[runs["inflow_drop"] | runs["speed_drop"]]
    lines.append("## Flagged runs (> 10 % drop against the baseline)")
    lines.append("")
    if len(flagged):
        for _, row in flagged.iterrows():
            lines.append(f"- {_run_text(row)} at {100 * row['penetration']:g} %: {_flags(row)} (inflow "
                         f"{_pct(row['throughput_change_pct'])}, speed {_pct(row['speed_change_pct'])}).")
    else:
        lines.append("- none")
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
            lines.append(f"- {e.spec.label}: {reason}")
        lines.append("")
    return "\n".join(lines)


def write_summary(table: pd.DataFrame, path: Path, scenario_id: str, failed: Sequence[Entry] = ()) -> Path:
    """Write :func:`render_summary` to ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(render_summary(table, scenario_id, failed))
    return path
