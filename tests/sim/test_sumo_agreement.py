"""Both engines on one scenario agree on mean speed and throughput (docs/sumo.md, "Agreement").

The numpy engine and the SUMO backend share the human model, noise, fail-safe, anticipation of
speed limits, inflow schedule and ring start, but not the random draws per vehicle (SUMO's
vehicle order differs) nor insertion and lane-change logic, so their trajectories differ in detail
while their macroscopic figures must match. Measured here without CAVs: within 4 % on mean speed
and throughput; the test allows :data:`TOLERANCE`. With CAVs on the I-210 the engines' insertion
tests differ enough to need wider tolerances (see :func:`test_engines_agree_with_cavs_on_the_i210`).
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


# ---------------------------------------------------------------- CAVs on the five-lane I-210
#: [s] simulated time of the I-210 runs: the scenario's 720 s warm-up, then 180 s measured
#: (the full 1200 s horizon would take a SUMO run from ~45 s to ~2 min on this machine).
I210_DURATION = 900.0
#: Controller runs compared on ``i210-5lane-v1``: (controller, ``--param`` overrides, penetration).
#: Each controller at one of the two penetrations (crosswise: both controllers and both shares are
#: covered with half the SUMO runs).
I210_CASES = [("follower-stopper", {"v_des": 5.0}, 0.05), ("idm-relaxation", {}, 0.1)]
#: Relative tolerances between the engines on the I-210 with CAVs, from the runs of docs/sumo.md
#: ("Agreement with CAVs"): measured differences up to 11 % (mpg), 27 % (mean speed), 31 % (inflow).
MPG_TOLERANCE = 0.15
SPEED_TOLERANCE = 0.35
INFLOW_TOLERANCE = 0.40
#: [-] the share of CAVs among the vehicles ever inside the measured domain may fall short of the
#: requested share by this much: CAVs that entered last have not reached the domain yet.
DOMAIN_SHARE_SLACK = 0.01


def _i210_run(engine: str, controller: str, params: dict, penetration: float, out: Path) -> dict:
    """Run one engine on ``i210-5lane-v1`` and return its penetration figures and KPIs."""
    from wavebench.pipeline.kpis import KpiParams, compute_kpis

    scenario = get_scenario("i210-5lane-v1")
    if engine == "sumo":
        info = sumo.run(scenario, controller=controller, penetration=penetration, params=params, seed=0,
                        duration=I210_DURATION, out=out)
        collisions = info.collisions
    else:
        simulate(scenario, controller, penetration, params, seed=0, duration=I210_DURATION, out=out)
        collisions = 0
    d = pd.read_parquet(out, columns=["time_step", "id", "x", "lane_id", "vehicle_type"])
    first = d.sort_values("time_step", kind="stable").groupby("id").first()
    cav = first.vehicle_type == "av"
    lo, hi = scenario.domain
    in_domain = d[(d.x >= lo) & (d.x <= hi)].groupby("id").vehicle_type.first()
    kpis = compute_kpis(out, scenario, params=KpiParams.for_scenario(scenario, t_max_s=I210_DURATION)).summary
    return {
        "entered": len(first), "cavs": int(cav.sum()),
        "cavs_per_lane": [int(((first.lane_id == k) & cav).sum()) for k in range(scenario.lanes)],
        "domain_share": float((in_domain == "av").mean()),
        "mpg": kpis["fuel_economy_mpg"]["fleet-mix-v1"], "inflow": kpis["throughput_veh_per_hour"],
        "speed": kpis["avg_speed_m_per_s"], "collisions": collisions,
    }


@pytest.fixture(scope="module")
def i210_runs(tmp_path_factory) -> dict:
    """Every I-210 case on both engines, two runs at a time (SUMO's first: they take longest)."""
    from concurrent.futures import ProcessPoolExecutor

    work = tmp_path_factory.mktemp("i210")
    jobs = {(engine, ctrl, p): (engine, ctrl, params, p, work / f"{engine}-{ctrl}-{p}.parquet")
            for engine in ("sumo", "numpy") for ctrl, params, p in I210_CASES}
    with ProcessPoolExecutor(max_workers=2) as pool:
        futures = {key: pool.submit(_i210_run, *args) for key, args in jobs.items()}
        return {key: f.result() for key, f in futures.items()}


@pytest.mark.parametrize(("controller", "params", "penetration"), I210_CASES,
                         ids=[f"{c}-{p:.0%}" for c, _, p in I210_CASES])
def test_engines_agree_with_cavs_on_the_i210(i210_runs: dict, controller: str, params: dict,
                                             penetration: float) -> None:
    """Both engines deliver the requested penetration, spread over all five lanes, and agree on KPIs.

    Penetration is exact by construction in both (the ``n``-th vehicle to enter is a CAV as
    :func:`wavebench.sim.penetration.cav_mask` says): at most one vehicle off ``n p``. The CAVs per
    lane scatter as the lanes' entry order does (measured 13-24 per lane at 5 %, 21-37 at 10 %);
    each lane must hold between a third and twice its equal share. The KPIs agree less closely
    than without CAVs (5 %): a CAV at 5 m/s just past the entrance holds its lane's insertions
    back, and SUMO's insertion test (its IDM must not brake at all) waits for a 189 m gap behind
    it where the numpy engine's (fail-safe, braking up to 2 m/s^2) takes 133 m, so SUMO admits
    fewer vehicles (18-31 % lower inflow), and the rest of the traffic follows from there.
    """
    numpy_run = i210_runs[("numpy", controller, penetration)]
    sumo_run = i210_runs[("sumo", controller, penetration)]
    assert sumo_run["collisions"] == 0
    for run in (numpy_run, sumo_run):
        assert abs(run["cavs"] - penetration * run["entered"]) <= 1.0
        share = run["cavs"] / len(run["cavs_per_lane"])
        assert all(share / 3 <= k <= 2 * share for k in run["cavs_per_lane"]), run["cavs_per_lane"]
        assert penetration - DOMAIN_SHARE_SLACK <= run["domain_share"] <= penetration + 0.002
    assert sumo_run["mpg"] == pytest.approx(numpy_run["mpg"], rel=MPG_TOLERANCE)
    assert sumo_run["speed"] == pytest.approx(numpy_run["speed"], rel=SPEED_TOLERANCE)
    assert sumo_run["inflow"] == pytest.approx(numpy_run["inflow"], rel=INFLOW_TOLERANCE)
