"""The study's figure, after the seed paper's Figure 3, as PNG (matplotlib) and HTML (plotly).

One panel per penetration rate; fleet fuel economy against v_des, a line per controller variant.
A red circle marks a run whose inflow rate dropped by more than 10 % against the baseline, a
black circle one whose network speed did (the leaderboard's flags). The baseline's fuel economy
is a red dashed horizontal line; the true average downstream speed (see
:mod:`wavebench.study.table`) is a green dashed vertical line, since the x axis is a speed too.

The HTML embeds plotly.js from the installed ``plotly`` package: the file works offline.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from wavebench.study.table import baseline_row, true_average_speed

#: Line colours per variant (colour-blind safe: Okabe-Ito); red and black are kept for the flags
#: and green for the speed line.
VARIANT_COLORS: dict[str, str] = {"FS": "#0072B2", "IDM+R γ=0.5": "#E69F00", "IDM+R γ=1": "#CC79A7"}
_OTHER_COLORS = ("#56B4E9", "#F0E442", "#D55E00", "#999999")
BASELINE_COLOR = "#d62728"
SPEED_COLOR = "#2ca02c"


def _color(variant: str, index: int) -> str:
    return VARIANT_COLORS.get(variant, _OTHER_COLORS[index % len(_OTHER_COLORS)])


def _runs(table: pd.DataFrame) -> pd.DataFrame:
    runs = table[~table["is_baseline"] & table["fleet_mpg"].notna()]
    return runs.sort_values(["penetration", "variant", "v_des_m_per_s"])


def _title(table: pd.DataFrame, scenario_id: str) -> str:
    duration = table["duration_s"].iloc[0] if len(table) else 0.0
    return f"Fleet fuel economy against v_des, {scenario_id} ({duration:g} s simulated)"


def write_png(table: pd.DataFrame, path: Path, scenario_id: str) -> Path:
    """Draw the figure with matplotlib into ``path`` (PNG, 150 dpi)."""
    # matplotlib takes ~0.5 s to import; only figure writing needs it.
    import matplotlib

    matplotlib.use("Agg")  # files only; never open a window
    # pyplot after the backend is chosen
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    runs = _runs(table)
    penetrations = sorted(runs["penetration"].unique()) or [None]
    base = baseline_row(table)
    v_true = true_average_speed(table)
    fig, axes = plt.subplots(1, len(penetrations), figsize=(max(8.0, 5.0 * len(penetrations)), 4.8), sharex=True, sharey=True,
                             squeeze=False)
    variants = list(dict.fromkeys(runs["variant"]))
    for ax, p in zip(axes[0], penetrations, strict=True):
        panel = runs[runs["penetration"] == p]
        for i, variant in enumerate(variants):
            line = panel[panel["variant"] == variant]
            ax.plot(line["v_des_m_per_s"], line["fleet_mpg"], "o-", color=_color(variant, i), label=variant,
                    markersize=5, linewidth=1.6)
        inflow = panel[panel["inflow_drop"]]
        speed = panel[panel["speed_drop"]]
        ax.scatter(inflow["v_des_m_per_s"], inflow["fleet_mpg"], s=190, facecolors="none",
                   edgecolors="red", linewidths=1.8, zorder=3)
        ax.scatter(speed["v_des_m_per_s"], speed["fleet_mpg"], s=110, facecolors="none",
                   edgecolors="black", linewidths=1.5, zorder=4)
        if base is not None and pd.notna(base["fleet_mpg"]):
            ax.axhline(base["fleet_mpg"], color=BASELINE_COLOR, linestyle="--", linewidth=1.3)
        if v_true is not None:
            ax.axvline(v_true, color=SPEED_COLOR, linestyle="--", linewidth=1.3)
        ax.set_title(f"{100 * p:g} % CAVs" if p is not None else "no controller runs")
        ax.set_xlabel("v_des [m/s]")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("fleet fuel economy [mpg] (fleet-mix-v1)")
    handles, labels = axes[0][0].get_legend_handles_labels()
    handles += [
        Line2D([], [], color=BASELINE_COLOR, linestyle="--",
               label=f"baseline {base['fleet_mpg']:.2f} mpg" if base is not None else "baseline"),
        Line2D([], [], color=SPEED_COLOR, linestyle="--",
               label=f"true avg. downstream speed {v_true:.2f} m/s" if v_true is not None else "true avg. speed"),
        Line2D([], [], marker="o", linestyle="", markerfacecolor="none", markeredgecolor="red", markersize=10,
               label="inflow drop > 10 %"),
        Line2D([], [], marker="o", linestyle="", markerfacecolor="none", markeredgecolor="black", markersize=8,
               label="speed drop > 10 %"),
    ]
    fig.legend(handles=handles, loc="lower center", ncol=3, fontsize=8, frameon=False)
    fig.suptitle(_title(table, scenario_id), fontsize=11)
    fig.tight_layout(rect=(0, 0.16, 1, 0.95))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=150)
    plt.close(fig)
    return path


def build_plotly(table: pd.DataFrame, scenario_id: str):
    """The interactive figure (a ``plotly.graph_objects.Figure``)."""
    # plotly figures are built only when an HTML figure is written.
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    runs = _runs(table)
    penetrations = sorted(runs["penetration"].unique()) or [None]
    base = baseline_row(table)
    v_true = true_average_speed(table)
    fig = make_subplots(rows=1, cols=len(penetrations), shared_yaxes=True,
                        subplot_titles=[f"{100 * p:g} % CAVs" if p is not None else "" for p in penetrations])
    variants = list(dict.fromkeys(runs["variant"]))
    for col, p in enumerate(penetrations, start=1):
        panel = runs[runs["penetration"] == p]
        for i, variant in enumerate(variants):
            line = panel[panel["variant"] == variant]
            fig.add_trace(go.Scatter(
                x=line["v_des_m_per_s"], y=line["fleet_mpg"], mode="lines+markers", name=variant,
                legendgroup=variant, showlegend=col == 1, line={"color": _color(variant, i)},
                customdata=line[["fuel_saved_pct", "throughput_change_pct", "speed_change_pct", "run_id"]],
                hovertemplate=(f"{variant}<br>v_des %{{x}} m/s<br>%{{y:.2f}} mpg<br>improvement "
                               "%{customdata[0]:.1f} %<br>inflow %{customdata[1]:+.1f} %<br>speed "
                               "%{customdata[2]:+.1f} %<br>run %{customdata[3]}<extra></extra>"),
            ), row=1, col=col)
        for flag, color, size, name in (("inflow_drop", "red", 20, "inflow drop > 10 %"),
                                        ("speed_drop", "black", 14, "speed drop > 10 %")):
            marked = panel[panel[flag]]
            fig.add_trace(go.Scatter(
                x=marked["v_des_m_per_s"], y=marked["fleet_mpg"], mode="markers", name=name, legendgroup=flag,
                showlegend=col == 1, hoverinfo="skip",
                marker={"size": size, "color": "rgba(0,0,0,0)", "line": {"color": color, "width": 2}},
            ), row=1, col=col)
        if base is not None and pd.notna(base["fleet_mpg"]):
            fig.add_hline(y=float(base["fleet_mpg"]), line={"color": BASELINE_COLOR, "dash": "dash"}, row=1,
                          col=col, annotation_text=f"baseline {base['fleet_mpg']:.2f} mpg" if col == 1 else None)
        if v_true is not None:
            fig.add_vline(x=v_true, line={"color": SPEED_COLOR, "dash": "dash"}, row=1, col=col,
                          annotation_text=f"true avg. downstream speed {v_true:.2f} m/s" if col == 1 else None)
        fig.update_xaxes(title_text="v_des [m/s]", row=1, col=col)
    fig.update_yaxes(title_text="fleet fuel economy [mpg] (fleet-mix-v1)", row=1, col=1)
    fig.update_layout(title=_title(table, scenario_id), template="plotly_white", height=480,
                      width=max(640, 520 * len(penetrations)))
    return fig


def write_html(table: pd.DataFrame, path: Path, scenario_id: str) -> Path:
    """Write the interactive figure as a self-contained HTML file (plotly.js embedded)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    build_plotly(table, scenario_id).write_html(path, include_plotlyjs=True, full_html=True)
    return path
