"""Physics invariants of the numpy engine: integration, fail-safe, stopping, equilibrium."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from wavebench.core.scenarios import Scenario, Segment, get_scenario
from wavebench.sim.car_following import IDMParams, idm_equilibrium_gap
from wavebench.sim.controllers.base import Controller
from wavebench.sim.engine import Engine, EngineParams
from wavebench.sim.failsafe import SafetyBounds, apply_failsafe, is_safe_pair, safe_accel
from wavebench.sim.kinematics import ballistic_step


class Standstill(Controller):
    """A vehicle that never moves: the standing obstacle of the stopping test."""

    name = "standstill"
    Params = IDMParams  # any frozen dataclass; unused

    def accel(self, obs):
        return np.zeros_like(obs.v)


def test_ballistic_step_is_exact_and_stops_without_reversing():
    v = np.array([10.0, 1.0, 0.0, 5.0])
    a = np.array([1.0, -5.0, -3.0, 0.0])
    dx, v_new = ballistic_step(v, a, 0.4)
    np.testing.assert_allclose(v_new, [10.4, 0.0, 0.0, 5.0])
    # The second car stops after 0.2 s, having travelled v^2 / (2|a|) = 0.1 m, not v dt + a dt^2/2.
    np.testing.assert_allclose(dx, [4.08, 0.1, 0.0, 2.0])


def test_failsafe_keeps_gap_under_adversarial_leaders():
    """Followers that always floor it never get closer than min_gap, whatever their leaders do."""
    rng = np.random.default_rng(1)
    bounds = SafetyBounds()
    dt, n = 0.4, 4000
    v_lead = rng.uniform(0, 30, n)
    v = rng.uniform(0, 30, n)
    # Start every pair exactly as tight as the rule allows (plus a hair), the worst legal start.
    gap = bounds.min_gap + np.maximum(v**2 - v_lead**2, 0) / (2 * bounds.max_decel) + 1e-6
    assert is_safe_pair(gap, v, v_lead, bounds).all()
    worst = np.inf
    for _ in range(300):
        # Leaders: random accelerations including full emergency braking and sudden stops.
        a_lead = np.where(rng.random(n) < 0.3, -bounds.max_decel, rng.uniform(-bounds.max_decel, bounds.max_accel, n))
        a = apply_failsafe(np.full(n, bounds.max_accel), gap, v, v_lead, dt, bounds)
        assert (a >= -bounds.max_decel - 1e-12).all() and (a <= bounds.max_accel + 1e-12).all()
        dx_l, v_lead = ballistic_step(v_lead, a_lead, dt)
        dx, v = ballistic_step(v, a, dt)
        gap = gap + dx_l - dx
        worst = min(worst, gap.min())
        # The fail-safe's invariant (able to stop behind the leader's stopping point) survives the step.
        assert is_safe_pair(gap + 1e-9, v, v_lead, bounds).all()
    assert worst >= bounds.min_gap - 1e-9
    assert worst < bounds.min_gap + 0.5  # the test really pushed the pairs to the limit


def test_safe_accel_is_not_needlessly_conservative():
    bounds = SafetyBounds()
    # A free road and a far leader allow full acceleration.
    a = safe_accel(np.array([np.inf, 500.0]), np.array([20.0, 20.0]), np.array([20.0, 20.0]), 0.4, bounds)
    assert a[0] == np.inf and a[1] > bounds.max_accel


def test_failsafe_caps_speed_at_the_segment_limit():
    bounds = SafetyBounds()
    a = apply_failsafe(np.array([2.0]), np.array([np.inf]), np.array([4.9]), np.array([0.0]), 0.4, bounds, v_cap=5.0)
    assert a[0] == pytest.approx(0.25)


def _road(length: float = 600.0) -> Scenario:
    return Scenario(id="test-road-v0", title="t", description="t", kind="road",
                    segments=(Segment("road", length, 30.0),), lanes=1, dt=0.4, warmup=0.0, horizon=100.0,
                    domain=(0.0, length), inflow_veh_per_hour_per_lane=1.0, entry_speed=20.0)


def test_car_stops_s0_behind_a_standing_one():
    quiet = EngineParams(noise_std=0.0)
    eng = Engine(_road(), controller=Standstill(IDMParams()), penetration=1.0, params=quiet)
    eng.set_state(x=np.array([400.0, 0.0]), v=np.array([0.0, 25.0]), cav=np.array([True, False]))
    p = IDMParams()
    gaps = []
    for _ in range(int(120 / eng.dt)):
        eng.step()
        gaps.append(eng.x[0] - eng.x[1] - eng.length)
    assert eng.x[0] == 400.0
    assert eng.v[1] == pytest.approx(0.0, abs=1e-3)
    assert gaps[-1] == pytest.approx(p.s0, abs=0.05)
    assert min(gaps) >= p.s0 - 0.05  # it never crept closer than s0 on the way


def test_steady_flow_settles_at_the_equilibrium_gap():
    """Vehicles started from rest on a ring speed up to the IDM's equilibrium speed for their gap."""
    ring = get_scenario("ring-22-v1")
    wide = dataclasses.replace(ring, id="ring-test-v0", segments=(Segment("ring", 500.0, 30.0),),
                               domain=(0.0, 500.0))
    p = IDMParams(a=3.0, T=2.0)  # string stable everywhere (sim.stability): perturbations die out
    eng = Engine(wide, human_params=p, params=EngineParams(noise_std=0.0, ring_perturbation=0.0))
    n = wide.n_vehicles
    eng.set_state(x=np.arange(n) * 500.0 / n + 1.0 * np.sin(np.arange(n)), v=np.zeros(n))
    for _ in range(int(400 / eng.dt)):
        eng.step()
    gap = 500.0 / n - eng.length
    v = eng.v.mean()
    assert np.ptp(eng.v) < 0.05
    assert float(idm_equilibrium_gap(np.array(v), p)) == pytest.approx(gap, abs=0.05)
    np.testing.assert_allclose(eng.nb.gap, gap, atol=0.1)
