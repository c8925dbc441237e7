"""The road grade reaches the energy models through the KPI queries.

``hill-1lane-v1`` and ``highway-1lane-v1`` drive identically on the numpy engine with the same seed
(grade does not enter the car-following model), so every difference between their KPIs is the
hill's: the 2023 models (pfm-v2) see it, the paper's (pfm-v1) do not.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pyarrow.parquet as pq
import pytest

from wavebench.core.scenarios import get_scenario
from wavebench.energy.fuel_models import get_energy_model
from wavebench.pipeline.kpis import compute_kpis
from wavebench.sim.run import simulate

DURATION_S = 300.0


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("grade")
    out = {}
    for scenario_id in ("highway-1lane-v1", "hill-1lane-v1"):
        path = folder / f"{scenario_id}.parquet"
        simulate(scenario_id, controller="follower-stopper", penetration=0.1, duration=DURATION_S, out=path, seed=3)
        # Measure after a short warm-up: the test is about energy, not about the wave.
        scenario = dataclasses.replace(get_scenario(scenario_id), warmup=60.0, horizon=DURATION_S - 60.0)
        out[scenario_id] = (path, compute_kpis(path, scenario))
    return out


def test_v1_ignores_the_hill_and_v2_sees_it(runs) -> None:
    flat = runs["highway-1lane-v1"][1].summary["fuel_economy_mpg"]
    hill = runs["hill-1lane-v1"][1].summary["fuel_economy_mpg"]
    for dist in ("fleet-mix-v1", "all-compact-sedan", "all-class8-tractor-trailer"):
        assert hill[dist] == pytest.approx(flat[dist], rel=1e-12), dist
    for dist in ("fleet-mix@pfm-v2", "all-compact-sedan@pfm-v2", "all-class8-tractor-trailer@pfm-v2"):
        assert not math.isclose(hill[dist], flat[dist], rel_tol=1e-3), dist


def test_per_sample_fuel_on_the_hill_is_the_model_at_atan_of_the_grade(runs) -> None:
    path, result = runs["hill-1lane-v1"]
    table = pq.read_table(path, columns=["id", "time_step", "x", "speed", "target_accel_no_noise_with_failsafe",
                                         "target_accel_no_noise_no_failsafe", "realized_accel", "road_grade"])
    grades = np.unique(np.round(table["road_grade"].to_numpy(), 6))
    assert set(grades) == {-0.03, 0.0, 0.03}  # the engine wrote the profile
    energy = result.tables["vehicle_energy"].to_pylist()
    row = next(r for r in energy if r["distribution_id"] == "all-compact-sedan@pfm-v2" and r["counted"])
    # The vehicle's fuel: the left Riemann sum of the model's rate over its measured samples.
    scenario = get_scenario("hill-1lane-v1")
    lo, hi = scenario.domain
    t = table.to_pandas()
    mine = t[(t["id"] == row["id"]) & (t["time_step"] >= 60.0) & (t["time_step"] <= DURATION_S)
             & (t["x"] >= lo) & (t["x"] <= hi)].sort_values("time_step")
    model = get_energy_model("pfm-v2/compact-sedan")
    # The acceleration the energy models see: the first present of the denoised commands, then the realised one.
    accel = (mine["target_accel_no_noise_with_failsafe"].fillna(mine["target_accel_no_noise_no_failsafe"])
             .fillna(mine["realized_accel"]))
    rate = model.fuel_rate(mine["speed"], accel, np.arctan(mine["road_grade"]))
    assert row["fuel_g"] == pytest.approx(float(np.sum(rate[:-1]) * scenario.dt), rel=1e-9)
    flat_rate = model.fuel_rate(mine["speed"], accel, 0.0)
    assert not math.isclose(float(np.sum(rate[:-1])), float(np.sum(flat_rate[:-1])), rel_tol=1e-3)
