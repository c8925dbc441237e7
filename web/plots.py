"""Plot data of a run, shaped for Plotly, from the KPI tables the pipeline computed.

The binning happens in SQL (``sql/kpi/time_space.sql`` and friends); here the long tables are
pivoted into the arrays a chart wants and numbers are rounded to what a plot can show, which is
what keeps an I-210 run page light. One endpoint per plot, so a page loads only what it draws.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import pyarrow as pa
from fastapi import APIRouter, Query
from pydantic import BaseModel, Field

from wavebench.core.errors import NotFound
from wavebench.energy.distributions import DEFAULT_DISTRIBUTION
from wavebench.web.deps import PipelineDep

#: Decimals kept in plot data: 0.01 m/s, 0.01 m/s^2 and 0.1 s / 0.1 m are below what a chart shows.
_DECIMALS = 3


class TimeSpace(BaseModel):
    """Mean speed of one lane over a (time, position) grid; ``speed[i][j]`` at position i, time j."""

    run_id: str
    lane: int
    lanes: list[int] = Field(description="lanes that have data")
    time: list[float] = Field(description="[s] start of each time bin (warm-up included)")
    position: list[float] = Field(description="[m] start of each position bin")
    speed: list[list[float | None]] = Field(description="[m/s] mean speed, null for an empty cell")
    speed_max: float = Field(description="[m/s] top of the colour scale (the same for every lane)")


class Histogram(BaseModel):
    """One histogram: bin starts, widths and counts of what it counts."""

    name: str
    label: str
    unit: str
    counts: Literal["vehicles", "samples"] = Field(
        description="what a bar counts: vehicles (one value per vehicle) or samples (one per vehicle and time step)")
    x: list[float] = Field(description="bin start")
    width: float = Field(description="bin width, in the unit")
    count: list[int]
    share_pct: list[float]


class Histograms(BaseModel):
    run_id: str
    distribution_id: str
    histograms: list[Histogram]


class Series(BaseModel):
    """Mean and standard deviation of one quantity per bin."""

    name: str
    label: str
    unit: str
    mean: list[float | None]
    std: list[float | None]


class Profile(BaseModel):
    """Quantities binned along one axis (time since warm-up, or distance past the domain start)."""

    x_label: str
    x_unit: str
    x: list[float]
    series: list[Series]


class Telemetry(BaseModel):
    run_id: str
    by_time: Profile
    by_distance: Profile


class Flow(BaseModel):
    """Vehicles entering and leaving the measured domain per time bin."""

    run_id: str
    time: list[float] = Field(description="[s] start of each bin")
    inflow: list[float] = Field(description="[veh/h]")
    outflow: list[float] = Field(description="[veh/h]")


class Regions(BaseModel):
    """Share of CAV samples in each region of the FollowerStopper command (Stern et al. 2018)."""

    run_id: str
    labels: list[str]
    percent: list[float | None]
    samples: list[int]


def _round(values: np.ndarray) -> list[float | None]:
    rounded = np.round(values.astype(float), _DECIMALS)
    return [None if not np.isfinite(v) else float(v) for v in rounded]


def _column(table: pa.Table, name: str) -> np.ndarray:
    if name not in table.column_names:
        raise NotFound(f"plot table has no column {name!r}")
    return table.column(name).to_numpy(zero_copy_only=False)


def time_space(run_id: str, table: pa.Table, lane: int) -> TimeSpace:
    """Pivot ``time_space`` rows of one lane into a dense grid (empty cells null).

    The grid spans the bins of all lanes, so lanes of one run line up cell for cell.
    """
    lanes = _column(table, "lane_id").astype(int)
    t = _column(table, "t_start_s").astype(float)
    x = _column(table, "x_start_m").astype(float)
    v = _column(table, "speed_mean_m_per_s").astype(float)
    known = sorted({int(lane_id) for lane_id in np.unique(lanes)})
    if lane not in known:
        raise NotFound(f"run {run_id!r} has no time-space data for lane {lane}; lanes: {known}")
    times, positions = np.unique(t), np.unique(x)
    grid = np.full((positions.size, times.size), np.nan)
    mine = lanes == lane
    grid[np.searchsorted(positions, x[mine]), np.searchsorted(times, t[mine])] = v[mine]
    top = float(np.nanmax(v)) if v.size else 0.0
    return TimeSpace(run_id=run_id, lane=lane, lanes=known, time=_round(times), position=_round(positions),
                     speed=[_round(row) for row in grid], speed_max=round(top, 2))


#: Histogram tables: (table, label, unit, bin-start column, count column). The count column is
#: named for what the SQL counts: ``hist_mpg`` one mpg per counted vehicle, the others one value
#: per measured sample (vehicle and time step).
HISTOGRAMS: tuple[tuple[str, str, str, str, str], ...] = (
    ("hist_mpg", "fuel economy", "mpg", "bin_lo_mpg", "vehicles"),
    ("hist_speed", "speed", "m/s", "bin_lo_m_per_s", "samples"),
    ("hist_space_gap", "space gap", "m", "bin_lo_m", "samples"),
    ("hist_time_gap", "time gap", "s", "bin_lo_s", "samples"),
)


def histogram(name: str, label: str, unit: str, table: pa.Table, lo: str, count: str,
              distribution_id: str) -> Histogram:
    """One histogram; tables with a ``distribution_id`` column are filtered to that distribution."""
    if "distribution_id" in table.column_names:
        mask = _column(table, "distribution_id") == distribution_id
        table = table.filter(pa.array(mask))
    starts = _column(table, lo).astype(float)
    hi_name = lo.replace("_lo_", "_hi_")
    width = float(np.median(_column(table, hi_name) - starts)) if table.num_rows and hi_name in table.column_names else 0.0
    return Histogram(name=name, label=label, unit=unit, counts=count, x=_round(starts), width=round(width, 6),
                     count=[int(c) for c in _column(table, count)],
                     share_pct=[v or 0.0 for v in _round(_column(table, "share_pct"))])


#: Profile series: (column stem, label, unit).
PROFILE_SERIES: tuple[tuple[str, str, str], ...] = (
    ("speed", "speed", "m/s"),
    ("accel", "acceleration", "m/s²"),
    ("cumulative_energy", "cumulative energy", "J"),
)
_SUFFIX = {"speed": "m_per_s", "accel": "m_per_s2", "cumulative_energy": "j"}


def profile(table: pa.Table, x_column: str, x_label: str, x_unit: str) -> Profile:
    """Mean ± std series of ``metrics_by_time`` / ``metrics_by_distance``."""
    series = [
        Series(name=stem, label=label, unit=unit,
               mean=_round(_column(table, f"{stem}_mean_{_SUFFIX[stem]}")),
               std=_round(_column(table, f"{stem}_std_{_SUFFIX[stem]}")))
        for stem, label, unit in PROFILE_SERIES
    ]
    return Profile(x_label=x_label, x_unit=x_unit, x=_round(_column(table, x_column)), series=series)


def flow(run_id: str, table: pa.Table) -> Flow:
    """Inflow and outflow per bin of ``flow_by_minute``."""
    return Flow(run_id=run_id, time=_round(_column(table, "t_start_s")),
                inflow=_round(_column(table, "inflow_veh_per_hour")),
                outflow=_round(_column(table, "outflow_veh_per_hour")))


def regions(run_id: str, table: pa.Table) -> Regions:
    """The four FollowerStopper regions of ``follower_stopper_regions``."""
    return Regions(run_id=run_id, labels=[str(s) for s in _column(table, "label")],
                   percent=_round(_column(table, "share_pct")),
                   samples=[int(s) for s in _column(table, "samples")])


def add_routes(router: APIRouter, responses: dict) -> None:
    """Add ``/runs/{run_id}/plots/*`` to the API router (which carries the API prefix)."""

    @router.get("/runs/{run_id}/plots/timespace", tags=["plots"], response_model=TimeSpace,
                responses=responses, summary="Time-space diagram of speed for one lane")
    def timespace_data(pipeline: PipelineDep, run_id: str, lane: int = Query(0, ge=0, le=63)) -> TimeSpace:
        return time_space(run_id, pipeline.read_table(run_id, "time_space"), lane)

    @router.get("/runs/{run_id}/plots/histograms", tags=["plots"], response_model=Histograms,
                responses=responses, summary="Histograms of vehicle mpg, speed, space gap and time gap")
    def histograms_data(pipeline: PipelineDep, run_id: str,
                        distribution: str = Query(DEFAULT_DISTRIBUTION)) -> Histograms:
        present = set(pipeline.table_names(run_id))
        found = [histogram(name, label, unit, pipeline.read_table(run_id, name), lo, count, distribution)
                 for name, label, unit, lo, count in HISTOGRAMS if name in present]
        return Histograms(run_id=run_id, distribution_id=distribution, histograms=found)

    @router.get("/runs/{run_id}/plots/telemetry", tags=["plots"], response_model=Telemetry,
                responses=responses, summary="Speed, acceleration and energy against time and distance")
    def telemetry_data(pipeline: PipelineDep, run_id: str) -> Telemetry:
        return Telemetry(
            run_id=run_id,
            by_time=profile(pipeline.read_table(run_id, "metrics_by_time"), "t_rel_start_s",
                            "time since warm-up", "s"),
            by_distance=profile(pipeline.read_table(run_id, "metrics_by_distance"), "x_rel_start_m",
                                "distance into the domain", "m"),
        )

    @router.get("/runs/{run_id}/plots/flow", tags=["plots"], response_model=Flow, responses=responses,
                summary="Inflow and outflow of the measured domain over time")
    def flow_data(pipeline: PipelineDep, run_id: str) -> Flow:
        return flow(run_id, pipeline.read_table(run_id, "flow_by_minute"))

    @router.get("/runs/{run_id}/plots/regions", tags=["plots"], response_model=Regions,
                responses=responses, summary="Share of CAV samples per FollowerStopper region")
    def regions_data(pipeline: PipelineDep, run_id: str) -> Regions:
        return regions(run_id, pipeline.read_table(run_id, "follower_stopper_regions"))
