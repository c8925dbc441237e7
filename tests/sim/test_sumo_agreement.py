"""Both engines on one scenario agree on mean speed and throughput (docs/sumo.md, "Agreement").

The numpy engine and the SUMO backend share the human model, noise, fail-safe, anticipation of
speed limits, inflow schedule and ring start, but not the random draws per vehicle (SUMO's
vehicle order differs) nor insertion and lane-change logic, so their trajectories differ in detail
while their macroscopic figures must match. Measured here: within 3 % on mean speed and 2 % on
throughput; the test allows :data:`TOLERANCE`.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from wavebench.core.scenarios import Scenario, get_scenario
from wavebench.sim import sumo
from wavebench.sim.run import simulate

pytestmark = pytest.mark.sumo

#: Relative tolerance on mean speed and throughput between the engines.
TOLERANCE = 0.05


def _figures(path: Path, scenario: Scenario, t0: float) -> tuple[float, float]:
    """Mean speed [m/s] in the measured domain and throughput [veh/h] after ``t0`` [s].

    Throughput on a road: vehicles crossing the domain's upstream end; on a ring: passages of
    the reference point x = 0, per hour.
    """
    d = pd.read_parquet(path, columns=["time_step", "id", "x", "speed"])
    d = d[d.time_step >= t0].sort_values(["id", "time_step"])
    lo, hi = scenario.domain
    speed = d[(d.x >= lo) & (d.x <= hi)].speed.mean()
    span = d.time_step.max() - t0
    if scenario.kind == "ring":
        passages = int((d.groupby("id").x.diff() < -scenario.length / 2).sum())
    else:
        entered = d[d.x >= lo].groupby("id").time_step.min()
        passages = int((entered > t0).sum())
    return float(speed), passages * 3600.0 / span


@pytest.mark.parametrize(("scenario_id", "duration", "t0"), [("highway-1lane-v1", 400.0, 150.0),
                                                              ("ring-22-v1", 300.0, 100.0)])
def test_engines_agree_on_mean_speed_and_throughput(scenario_id: str, duration: float, t0: float,
                                                    tmp_path: Path) -> None:
    scenario = get_scenario(scenario_id)
    numpy_file = tmp_path / "numpy.parquet"
    simulate(scenario, duration=duration, seed=0, out=numpy_file)
    sumo_file = tmp_path / "sumo.parquet"
    info = sumo.run(scenario, duration=duration, seed=0, out=sumo_file)
    assert info.collisions == 0
    v_np, q_np = _figures(numpy_file, scenario, t0)
    v_su, q_su = _figures(sumo_file, scenario, t0)
    assert q_np > 0 and v_np > 0
    assert v_su == pytest.approx(v_np, rel=TOLERANCE)
    assert q_su == pytest.approx(q_np, rel=TOLERANCE)
