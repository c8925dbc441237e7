"""Stop-and-go waves on the Sugiyama ring: they form, travel upstream, and a CAV smooths them."""

from __future__ import annotations

import numpy as np
import pytest

from wavebench.core.scenarios import get_scenario
from wavebench.sim.batch import simulate_batch
from wavebench.sim.car_following import IDMParams
from wavebench.sim.controllers import make_controller
from wavebench.sim.engine import Engine
from wavebench.sim.stability import analyze

SEEDS = range(4)
DURATION = 500.0  # [s]
LAST = 400  # steps (160 s) over which the settled state is measured


@pytest.fixture(scope="module")
def baseline():
    return simulate_batch("ring-22-v1", seeds=SEEDS, duration=DURATION, record=True)


def test_paper_idm_is_unstable_at_the_ring_density():
    report = analyze("idm", IDMParams())
    lo, hi = report.unstable_speed_range_m_per_s
    ring = get_scenario("ring-22-v1")
    assert lo < 3.8 < hi and ring.n_vehicles == 22


def test_paper_idm_makes_stop_and_go_waves(baseline):
    spread = baseline.std_speed[-LAST:].mean(axis=0)
    mean = baseline.mean_speed[-LAST:].mean(axis=0)
    assert (spread > 1.2).all()  # vehicles far from uniform speed on every ring
    assert (baseline.min_speed[-LAST:].min(axis=0) < 0.35 * mean).all()  # the slowest nearly stop
    assert (baseline.std_speed[0] == 0).all() and (baseline.std_speed[5] < 0.3).all()  # from a uniform start
    assert (baseline.min_gap > 0.5).all()


def test_waves_travel_upstream(baseline):
    ring = get_scenario("ring-22-v1").length
    step = 10  # samples every 4 s
    for r in range(len(SEEDS)):
        speeds = baseline.speeds[-LAST::step, r]
        pos = baseline.positions[-LAST::step, r]
        slowest = pos[np.arange(len(pos)), speeds.argmin(axis=1)]
        moves = (np.diff(slowest) + ring / 2) % ring - ring / 2
        wave_speed = moves.sum() / (len(moves) * step * 0.4)
        assert wave_speed < -1.0, f"ring {r}: the jam moved at {wave_speed:.2f} m/s"
    # Cross-correlation: a follower sees its leader's speed pattern later (positive lag).
    v = baseline.speeds[-LAST:, 0]
    lags = []
    for i in range(21):
        lead, foll = v[:, i + 1] - v[:, i + 1].mean(), v[:, i] - v[:, i].mean()
        xc = np.correlate(foll, lead, mode="full")[len(lead) - 1:len(lead) + 50]
        lags.append(int(np.argmax(xc)))
    assert np.median(lags) > 0


def test_a_string_stable_parameter_set_stays_smooth():
    p = IDMParams(T=2.0)
    assert analyze("idm", p).unstable_speed_range_m_per_s == []
    smooth = simulate_batch("ring-22-v1", seeds=SEEDS, human_params=[p], duration=DURATION)
    assert (smooth.std_speed[-LAST:].mean(axis=0) < 0.3).all()
    assert (smooth.min_speed[-LAST:].min(axis=0) > 0.5 * smooth.mean_speed[-1]).all()


def test_follower_stopper_reduces_the_speed_spread(baseline):
    fs = make_controller("follower-stopper", {"v_des": 4.0})
    smoothed = simulate_batch("ring-22-v1", seeds=SEEDS, controller=fs, penetration=0.05, duration=DURATION)
    before = baseline.std_speed[-LAST:].mean(axis=0)
    after = smoothed.std_speed[-LAST:].mean(axis=0)
    assert (after < 0.3 * before).all()
    assert (smoothed.mean_speed[-1] > 3.0).all()  # smoothing, not stopping the ring


def test_batch_ring_reproduces_the_single_engine():
    params = [IDMParams(), IDMParams(T=1.2)]
    batch = simulate_batch("ring-22-v1", seeds=[11, 12], human_params=params, duration=40.0, record=True)
    for r, (seed, p) in enumerate(zip((11, 12), params, strict=True)):
        eng = Engine(get_scenario("ring-22-v1"), human_params=p, seed=seed)
        for _ in range(100):
            eng.step()
        np.testing.assert_array_equal(batch.speeds[-1, r], eng.v)
        np.testing.assert_array_equal(batch.positions[-1, r], eng.x)
    assert not np.array_equal(batch.speeds[-1, 0], batch.speeds[-1, 1])
