"""The study's entries table (``entries.csv``): one row per configuration, summarised over seeds.

A configuration is a run's spec without its seed (controller, parameters, penetration; the
baseline is one too). Each entry gives, from the per-run rows of :mod:`wavebench.study.table`:

- ``n`` and the ``seeds`` behind it;
- the mean fleet mpg, throughput, speed and distance-weighted domain speed, each with its 95 %
  Student-t interval (:func:`wavebench.core.stats.mean_interval`);
- the mpg change ``100 (mpg / base - 1)``, fuel saved ``100 (1 - base / mpg)``, throughput and
  speed change against the baseline, with intervals (:func:`~wavebench.core.stats.percent_change`:
  paired by seed when the baseline ran every seed of the entry, Welch otherwise, the same
  function the leaderboard's entries use), fuel saved from the mpg change
  (:func:`~wavebench.core.stats.saved_from_change`);
- the leaderboard's two flags (inflow or speed change below -10 %), decided on the mean change,
  and marked uncertain when the change's interval contains -10 %.

An interval's ends are ``<column>_low`` and ``<column>_high``, empty with one seed, so a one-seed
study's entries are its runs with the same numbers as ``table.csv``. The interval statistics are
:mod:`wavebench.core.stats`, shared with the leaderboard's entries.
"""

from __future__ import annotations

import math
from typing import Any

import pandas as pd

from wavebench.core.stats import Interval, mean_interval, percent_change, saved_from_change
from wavebench.pipeline.leaderboard import DROP_THRESHOLD_PCT

#: Columns that identify a configuration, as the run table spells them.
CONFIG_COLUMNS: tuple[str, ...] = (
    "variant", "controller", "penetration", "v_des_m_per_s", "gamma_per_s", "engine", "duration_s",
)

#: Run-table columns summarised by a mean with its interval.
MEAN_COLUMNS: tuple[str, ...] = (
    "fleet_mpg", "throughput_veh_per_hour", "avg_speed_m_per_s", "distance_weighted_speed_m_per_s",
)

#: Changes against the baseline: entry column -> the run-table column it compares.
CHANGE_COLUMNS: dict[str, str] = {
    "mpg_change_pct": "fleet_mpg",
    "throughput_change_pct": "throughput_veh_per_hour",
    "speed_change_pct": "avg_speed_m_per_s",
}

#: Flags: flag column -> the change it is decided on.
FLAG_COLUMNS: dict[str, str] = {"inflow_drop": "throughput_change_pct", "speed_drop": "speed_change_pct"}


def _with_bounds(names: tuple[str, ...] | list[str]) -> list[str]:
    return [c for name in names for c in (name, f"{name}_low", f"{name}_high")]


#: Columns of ``entries.csv``, in order.
COLUMNS: tuple[str, ...] = (
    *CONFIG_COLUMNS, "is_baseline", "n", "seeds", "comparison",
    *_with_bounds(["fleet_mpg", "mpg_change_pct", "fuel_saved_pct", "throughput_veh_per_hour",
                   "throughput_change_pct", "avg_speed_m_per_s", "speed_change_pct",
                   "distance_weighted_speed_m_per_s"]),
    "inflow_drop", "inflow_drop_uncertain", "speed_drop", "speed_drop_uncertain",
)


def _finite(value: Any) -> float | None:
    if isinstance(value, bool) or value is None:
        return None
    try:
        x = float(value)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def _by_seed(rows: pd.DataFrame, column: str) -> dict[int, float]:
    """``{seed: value}`` of the rows' finite values of ``column``."""
    values = {}
    for seed, value in zip(rows["seed"], rows[column], strict=True):
        x = _finite(value)
        if x is not None:
            values[int(seed)] = x
    return values


def _put(row: dict[str, Any], name: str, interval: Interval | None) -> None:
    row[name] = None if interval is None else interval.value
    row[f"{name}_low"] = None if interval is None else interval.low
    row[f"{name}_high"] = None if interval is None else interval.high


def _config_key(row: pd.Series) -> tuple:
    return tuple(None if pd.isna(row[c]) else row[c] for c in CONFIG_COLUMNS)


def build_entries(table: pd.DataFrame, drop_threshold_pct: float = DROP_THRESHOLD_PCT) -> pd.DataFrame:
    """One row per configuration of the run table ``table`` (:func:`wavebench.study.table.build_table`).

    Rows keep the run table's order (baseline first). Without a baseline run the changes, fuel
    saved and flags are empty.

    Args:
        table: the per-run table of one scenario and engine.
        drop_threshold_pct: [%] drop of inflow or speed that raises a flag (the leaderboard's 10 %).
    """
    if table.empty:
        return pd.DataFrame(columns=list(COLUMNS))
    is_base = table["is_baseline"].astype(bool)
    base_rows = table[is_base]
    base = {column: _by_seed(base_rows, column) for column in CHANGE_COLUMNS.values()}
    groups: dict[tuple, list[int]] = {}
    for index, row in table.iterrows():
        groups.setdefault(_config_key(row), []).append(index)
    entries = []
    for key, indices in groups.items():
        rows = table.loc[indices]
        baseline = bool(rows["is_baseline"].astype(bool).iloc[0])
        entry: dict[str, Any] = dict(zip(CONFIG_COLUMNS, key, strict=True))
        mpg = _by_seed(rows, "fleet_mpg")
        entry.update(is_baseline=baseline, n=len(mpg),
                     seeds=",".join(str(s) for s in sorted(int(s) for s in rows["seed"])))
        for column in MEAN_COLUMNS:
            values = list(_by_seed(rows, column).values())
            _put(entry, column, mean_interval(values) if values else None)
        changes: dict[str, Interval | None] = {}
        for name, column in CHANGE_COLUMNS.items():
            if baseline:
                # The reference itself: no change, and no interval to show for it.
                values = _by_seed(rows, column)
                changes[name] = Interval(0.0, None, None, len(values), "none") if values else None
            else:
                changes[name] = percent_change(_by_seed(rows, column), base[column])
            _put(entry, name, changes[name])
        mpg_change = changes["mpg_change_pct"]
        _put(entry, "fuel_saved_pct", None if mpg_change is None else saved_from_change(mpg_change))
        entry["comparison"] = "baseline" if baseline else (mpg_change.method if mpg_change else None)
        for flag, name in FLAG_COLUMNS.items():
            change = changes[name]
            entry[flag] = change is not None and change.value < -drop_threshold_pct
            entry[f"{flag}_uncertain"] = change is not None and change.contains(-drop_threshold_pct)
        entries.append(entry)
    return pd.DataFrame(entries, columns=list(COLUMNS))


def baseline_entry(entries: pd.DataFrame) -> pd.Series | None:
    """The baseline's entry, or None."""
    base = entries[entries["is_baseline"].astype(bool)]
    return base.iloc[0] if len(base) else None


def has_intervals(entries: pd.DataFrame) -> bool:
    """Whether any entry has more than one seed (so the outputs show intervals)."""
    return bool(len(entries)) and int(entries["n"].max()) > 1
