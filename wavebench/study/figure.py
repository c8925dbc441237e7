"""The study's figure, after the seed paper's Figure 3, as PNG (matplotlib) and HTML (plotly).

One panel per penetration rate; fleet fuel economy against v_des, a line per controller variant,
drawn from the entries table (:mod:`wavebench.study.entries`): a point is a configuration's mean
over its seeds and, when it has more than one, carries an error bar, the 95 % interval of the
mean. A red circle marks an entry whose inflow rate dropped by more than 10 % against the
baseline, a black circle one whose network speed did (the leaderboard's flags, on the mean); a
flag whose interval straddles -10 % is drawn faded. The baseline's fuel economy is a red dashed
horizontal line (with its interval as a band); the true average downstream speed (see
:mod:`wavebench.study.table`) is a green dashed vertical line, since the x axis is a speed too.

The HTML embeds plotly.js from the installed ``plotly`` package: the file works offline.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from wavebench.core.errors import InvalidInput
from wavebench.study.entries import baseline_entry, has_intervals

#: Line colours per variant (colour-blind safe: Okabe-Ito); red and black are kept for the flags
#: and green for the speed line.
VARIANT_COLORS: dict[str, str] = {"FS": "#0072B2", "IDM+R γ=0.5": "#E69F00", "IDM+R γ=1": "#CC79A7"}
_OTHER_COLORS = ("#56B4E9", "#F0E442", "#D55E00", "#999999")
BASELINE_COLOR = "#d62728"
SPEED_COLOR = "#2ca02c"

#: Opacity of a flag circle whose change interval straddles the threshold.
UNCERTAIN_ALPHA = 0.35


def _color(variant: str, index: int) -> str:
    return VARIANT_COLORS.get(variant, _OTHER_COLORS[index % len(_OTHER_COLORS)])


def _points(entries: pd.DataFrame) -> pd.DataFrame:
    points = entries[~entries["is_baseline"].astype(bool) & entries["fleet_mpg"].notna()]
    return points.sort_values(["penetration", "variant", "v_des_m_per_s"])


def _errors(line: pd.DataFrame) -> tuple[list[float], list[float]] | None:
    """(below, above) the mean of each point's interval, or None when no point has one."""
    if not (line["n"] > 1).any():
        return None
    low = line["fleet_mpg_low"].fillna(line["fleet_mpg"])
    high = line["fleet_mpg_high"].fillna(line["fleet_mpg"])
    return list(line["fleet_mpg"] - low), list(high - line["fleet_mpg"])


def _baseline(entries: pd.DataFrame) -> tuple[float | None, tuple[float, float] | None, float | None]:
    """Baseline mpg, its interval (None with one seed), and the true average downstream speed."""
    base = baseline_entry(entries)
    if base is None or pd.isna(base["fleet_mpg"]):
        return None, None, None
    band = None if pd.isna(base["fleet_mpg_low"]) else (float(base["fleet_mpg_low"]), float(base["fleet_mpg_high"]))
    speed = base["distance_weighted_speed_m_per_s"]
    return float(base["fleet_mpg"]), band, None if pd.isna(speed) else float(speed)


def _title(entries: pd.DataFrame, scenario_id: str) -> str:
    duration = entries["duration_s"].iloc[0] if len(entries) else 0.0
    engine = entries["engine"].iloc[0] if len(entries) else "numpy"
    title = f"Fleet fuel economy against v_des, {scenario_id} ({duration:g} s simulated, {engine})"
    if has_intervals(entries):
        title += f", mean of {int(entries['n'].max())} seeds ± 95 % CI"
    return title


def write_png(entries: pd.DataFrame, path: Path, scenario_id: str) -> Path:
    """Draw the figure of the entries table with matplotlib into ``path`` (PNG, 150 dpi)."""
    # matplotlib takes ~0.5 s to import; only figure writing needs it.
    try:
        import matplotlib  # ~0.5 s to import; figure writing only
    except ModuleNotFoundError:
        raise InvalidInput("the study's figure needs matplotlib: pip install 'wavebench[study]'") from None

    matplotlib.use("Agg")  # files only; never open a window
    # pyplot after the backend is chosen
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    runs = _points(entries)
    penetrations = sorted(runs["penetration"].unique()) or [None]
    base_mpg, base_band, v_true = _baseline(entries)
    fig, axes = plt.subplots(1, len(penetrations), figsize=(max(8.0, 5.0 * len(penetrations)), 4.8), sharex=True, sharey=True,
                             squeeze=False)
    variants = list(dict.fromkeys(runs["variant"]))
    for ax, p in zip(axes[0], penetrations, strict=True):
        panel = runs[runs["penetration"] == p]
        for i, variant in enumerate(variants):
            line = panel[panel["variant"] == variant]
            errors = _errors(line)
            if errors is None:
                ax.plot(line["v_des_m_per_s"], line["fleet_mpg"], "o-", color=_color(variant, i), label=variant,
                        markersize=5, linewidth=1.6)
            else:
                ax.errorbar(line["v_des_m_per_s"], line["fleet_mpg"], yerr=errors, fmt="o-",
                            color=_color(variant, i), label=variant, markersize=5, linewidth=1.6, capsize=3,
                            elinewidth=1.1)
        for flag, color, size, width, z in (("inflow_drop", "red", 190, 1.8, 3),
                                            ("speed_drop", "black", 110, 1.5, 4)):
            for uncertain, alpha in ((False, 1.0), (True, UNCERTAIN_ALPHA)):
                marked = panel[panel[flag].astype(bool) & (panel[f"{flag}_uncertain"].astype(bool) == uncertain)]
                ax.scatter(marked["v_des_m_per_s"], marked["fleet_mpg"], s=size, facecolors="none",
                           edgecolors=color, linewidths=width, zorder=z, alpha=alpha)
        if base_mpg is not None:
            ax.axhline(base_mpg, color=BASELINE_COLOR, linestyle="--", linewidth=1.3)
            if base_band is not None:
                ax.axhspan(*base_band, color=BASELINE_COLOR, alpha=0.12, linewidth=0)
        if v_true is not None:
            ax.axvline(v_true, color=SPEED_COLOR, linestyle="--", linewidth=1.3)
        ax.set_title(f"{100 * p:g} % CAVs" if p is not None else "no controller runs")
        ax.set_xlabel("v_des [m/s]")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("fleet fuel economy [mpg] (fleet-mix-v1)")
    handles, labels = axes[0][0].get_legend_handles_labels()
    handles += [
        Line2D([], [], color=BASELINE_COLOR, linestyle="--",
               label=f"baseline {base_mpg:.2f} mpg" if base_mpg is not None else "baseline"),
        Line2D([], [], color=SPEED_COLOR, linestyle="--",
               label=f"true avg. downstream speed {v_true:.2f} m/s" if v_true is not None else "true avg. speed"),
        Line2D([], [], marker="o", linestyle="", markerfacecolor="none", markeredgecolor="red", markersize=10,
               label="inflow drop > 10 %"),
        Line2D([], [], marker="o", linestyle="", markerfacecolor="none", markeredgecolor="black", markersize=8,
               label="speed drop > 10 %"),
    ]
    if has_intervals(entries):
        handles.append(Line2D([], [], marker="o", linestyle="", markerfacecolor="none", markeredgecolor="black",
                              alpha=UNCERTAIN_ALPHA, markersize=8, label="flag uncertain (CI spans -10 %)"))
    fig.legend(handles=handles, loc="lower center", ncol=3, fontsize=8, frameon=False)
    fig.suptitle(_title(entries, scenario_id), fontsize=11)
    fig.tight_layout(rect=(0, 0.16, 1, 0.95))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=150)
    plt.close(fig)
    return path


def build_plotly(entries: pd.DataFrame, scenario_id: str):
    """The interactive figure of the entries table (a ``plotly.graph_objects.Figure``)."""
    # plotly figures are built only when an HTML figure is written.
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    runs = _points(entries)
    penetrations = sorted(runs["penetration"].unique()) or [None]
    base_mpg, base_band, v_true = _baseline(entries)
    fig = make_subplots(rows=1, cols=len(penetrations), shared_yaxes=True,
                        subplot_titles=[f"{100 * p:g} % CAVs" if p is not None else "" for p in penetrations])
    variants = list(dict.fromkeys(runs["variant"]))
    for col, p in enumerate(penetrations, start=1):
        panel = runs[runs["penetration"] == p]
        for i, variant in enumerate(variants):
            line = panel[panel["variant"] == variant]
            errors = _errors(line)
            error_y = None if errors is None else {"type": "data", "symmetric": False, "array": errors[1],
                                                   "arrayminus": errors[0], "thickness": 1.2, "width": 4}
            fig.add_trace(go.Scatter(
                x=line["v_des_m_per_s"], y=line["fleet_mpg"], mode="lines+markers", name=variant,
                legendgroup=variant, showlegend=col == 1, line={"color": _color(variant, i)}, error_y=error_y,
                customdata=line[["fuel_saved_pct", "mpg_change_pct", "throughput_change_pct", "speed_change_pct",
                                 "n", "seeds"]],
                hovertemplate=(f"{variant}<br>v_des %{{x}} m/s<br>%{{y:.2f}} mpg<br>fuel saved "
                               "%{customdata[0]:.1f} %<br>mpg change %{customdata[1]:+.1f} %<br>inflow "
                               "%{customdata[2]:+.1f} %<br>speed %{customdata[3]:+.1f} %<br>n = %{customdata[4]} "
                               "(seeds %{customdata[5]})<extra></extra>"),
            ), row=1, col=col)
        for flag, color, size, name in (("inflow_drop", "red", 20, "inflow drop > 10 %"),
                                        ("speed_drop", "black", 14, "speed drop > 10 %")):
            for uncertain, alpha in ((False, 1.0), (True, UNCERTAIN_ALPHA)):
                marked = panel[panel[flag].astype(bool) & (panel[f"{flag}_uncertain"].astype(bool) == uncertain)]
                if uncertain and not len(marked):
                    continue
                fig.add_trace(go.Scatter(
                    x=marked["v_des_m_per_s"], y=marked["fleet_mpg"], mode="markers",
                    name=name + (" (uncertain)" if uncertain else ""), legendgroup=flag + "u" * uncertain,
                    showlegend=col == 1, hoverinfo="skip", opacity=alpha,
                    marker={"size": size, "color": "rgba(0,0,0,0)", "line": {"color": color, "width": 2}},
                ), row=1, col=col)
        if base_mpg is not None:
            fig.add_hline(y=base_mpg, line={"color": BASELINE_COLOR, "dash": "dash"}, row=1,
                          col=col, annotation_text=f"baseline {base_mpg:.2f} mpg" if col == 1 else None)
            if base_band is not None:
                fig.add_hrect(y0=base_band[0], y1=base_band[1], fillcolor=BASELINE_COLOR, opacity=0.12,
                              line_width=0, row=1, col=col)
        if v_true is not None:
            fig.add_vline(x=v_true, line={"color": SPEED_COLOR, "dash": "dash"}, row=1, col=col,
                          annotation_text=f"true avg. downstream speed {v_true:.2f} m/s" if col == 1 else None)
        fig.update_xaxes(title_text="v_des [m/s]", row=1, col=col)
    fig.update_yaxes(title_text="fleet fuel economy [mpg] (fleet-mix-v1)", row=1, col=1)
    fig.update_layout(title=_title(entries, scenario_id), template="plotly_white", height=480,
                      width=max(640, 520 * len(penetrations)))
    return fig


def write_html(entries: pd.DataFrame, path: Path, scenario_id: str) -> Path:
    """Write the interactive figure as a self-contained HTML file (plotly.js embedded)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    build_plotly(entries, scenario_id).write_html(path, include_plotlyjs=True, full_html=True)
    return path
