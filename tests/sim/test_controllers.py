"""CAV controllers: hand-computed formulas, validation, memory, plugins and the registry contract."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest

from wavebench.sim.car_following import IDMParams, idm_accel
from wavebench.sim.controllers import (
    CONTROLLERS,
    FollowerStopperParams,
    IDMRelaxationParams,
    Observation,
    PISaturationParams,
    PluginError,
    load_env_plugins,
    load_plugin,
    make_controller,
    register_function_controller,
)
from wavebench.sim.controllers.follower_stopper import command_speed, region

DOCS = Path(__file__).resolve().parents[2] / "docs" / "controllers.md"


def obs(gap, v, v_lead=None, *, has_leader=None, vid=None, dt=0.4, limit=30.0, t=0.0) -> Observation:
    gap = np.atleast_1d(np.asarray(gap, float))
    n = gap.size
    v = np.broadcast_to(np.asarray(v, float), (n,)).copy()
    has = np.isfinite(gap) if has_leader is None else np.broadcast_to(np.asarray(has_leader, bool), (n,))
    v_lead = v.copy() if v_lead is None else np.broadcast_to(np.asarray(v_lead, float), (n,)).copy()
    v_lead = np.where(has, v_lead, v)
    ids = np.arange(n) if vid is None else np.asarray(vid)
    return Observation(t, dt, ids, gap, v, v_lead, has, np.full(n, float(limit)))


# ------------------------------------------------------------------------------- FollowerStopper


def test_follower_stopper_regions_without_closing_speed():
    # v = v_lead = 5, so dx1, dx2, dx3 = 4.5, 5.25, 6.0 m; v_des = 7, v_tilde = 5.
    p = FollowerStopperParams(v_des=7.0)
    gap = np.array([3.0, 4.5, 4.875, 5.25, 5.625, 6.0, 6.01, 50.0])
    v_cmd = command_speed(gap, np.full(8, 5.0), np.full(8, 5.0), np.ones(8, bool), p)
    # stop, stop (boundary), half of v_tilde, v_tilde, halfway to v_des, v_des, v_des, v_des
    np.testing.assert_allclose(v_cmd, [0.0, 0.0, 2.5, 5.0, 6.0, 7.0, 7.0, 7.0], atol=1e-12)
    np.testing.assert_array_equal(region(gap, np.full(8, 5.0), np.full(8, 5.0), p), [1, 1, 2, 2, 3, 3, 4, 4])


def test_follower_stopper_thresholds_grow_with_closing_speed():
    # v = 6, v_lead = 4: (dv-)^2 = 4, dx = 4.5 + 4/3, 5.25 + 2, 6 + 4 = 5.833, 7.25, 10 m.
    p = FollowerStopperParams(v_des=7.0)
    gap = np.array([5.8, 5.8333333333 + 0.7083333333, 8.625, 10.5])
    v_cmd = command_speed(gap, np.full(4, 6.0), np.full(4, 4.0), np.ones(4, bool), p)
    np.testing.assert_allclose(v_cmd, [0.0, 2.0, 4.0 + 3.0 * 1.375 / 2.75, 7.0], atol=1e-8)
    # Opening gaps (leader faster) use the zero-closing thresholds.
    assert command_speed(np.array([6.5]), np.array([4.0]), np.array([6.0]), np.array([True]), p)[0] == 7.0


def test_follower_stopper_v_tilde_caps_leader_speed_at_v_des():
    p = FollowerStopperParams(v_des=3.0)
    # Region 2 at its top: v_cmd = v_tilde = min(v_lead, v_des) = 3, not the leader's 10.
    got = command_speed(np.array([5.25]), np.array([10.0]), np.array([10.0]), np.array([True]), p)
    assert got[0] == pytest.approx(3.0)


def test_follower_stopper_accel_is_clipped_tracking():
    ctrl = make_controller("follower-stopper", {"v_des": "5.0"})
    # no leader: v_cmd = v_des -> (5 - 4.9) / 0.4 = 0.25
    assert ctrl.accel(obs(np.inf, 4.9))[0] == pytest.approx(0.25)
    # no leader, far below v_des: capped at accel = 1.5
    assert ctrl.accel(obs(np.inf, 0.0))[0] == pytest.approx(1.5)
    # too close: v_cmd = 0 -> -v/dt, capped at decel = 3
    assert ctrl.accel(obs(2.0, 5.0))[0] == pytest.approx(-3.0)
    # v_cmd = 2.5 (see above, v_des 7) from v = 5: (2.5 - 5)/0.4 = -6.25 -> -3; from 2.4: +0.25
    fs7 = make_controller("follower-stopper", {"v_des": 7.0})
    assert fs7.accel(obs(4.875, 2.4, 5.0))[0] == pytest.approx(0.25)


def test_follower_stopper_respects_speed_limit():
    ctrl = make_controller("follower-stopper", {"v_des": 7.0})
    assert ctrl.accel(obs(np.inf, 5.0, limit=5.0))[0] == pytest.approx(0.0)


@pytest.mark.parametrize(("overrides", "field"), [
    ({"v_des": -1.0}, "v_des"), ({"dx20": 7.0}, "dx20"), ({"d2": 2.0}, "d2"),
    ({"decel": 0.0}, "decel"), ({"accel": float("nan")}, "accel"),
])
def test_follower_stopper_validation_names_the_field(overrides, field):
    with pytest.raises(ValueError, match=rf"FollowerStopperParams\.{field}\b"):
        FollowerStopperParams(**overrides)


# --------------------------------------------------------------------------------- IDM relaxation


def test_idm_relaxation_adds_relaxation_to_idm():
    ctrl = make_controller("idm-relaxation", {"gamma": "1.0", "v_des": "6"})
    o = obs([20.0, np.inf], [10.0, 4.0], [8.0, 4.0])
    base = idm_accel(o.gap, o.v, o.dv, IDMParams())
    np.testing.assert_allclose(ctrl.accel(o), base + 1.0 * (6.0 - o.v))
    # by hand: first vehicle 0.322276 (see test_models) + (6 - 10) = -3.677724
    assert ctrl.accel(o)[0] == pytest.approx(0.322276 - 4.0, abs=1e-6)


def test_idm_relaxation_standing_car_does_not_reverse_and_caps_v_des():
    ctrl = make_controller("idm-relaxation", {"v_des": 7.0})
    assert ctrl.accel(obs(0.3, 0.0, 0.0))[0] == 0.0
    # speed limit 5 < v_des 7: the relaxation pulls to 5, so at v = 5 on a free road only IDM's term
    free = 1.3 * (1 - (5.0 / 30.0) ** 4)
    assert ctrl.accel(obs(np.inf, 5.0, limit=5.0))[0] == pytest.approx(free)


@pytest.mark.parametrize(("overrides", "field"), [({"gamma": -0.5}, "gamma"), ({"T": 0.0}, "T"),
                                                  ({"v_des": float("inf")}, "v_des")])
def test_idm_relaxation_validation_names_the_field(overrides, field):
    with pytest.raises(ValueError, match=rf"IDMRelaxationParams\.{field}\b"):
        IDMRelaxationParams(**overrides)


def test_idm_relaxation_params_expose_their_idm():
    assert IDMRelaxationParams(T=1.5).idm == IDMParams(T=1.5)


# ---------------------------------------------------------------------------------- PI saturation


def test_pi_saturation_by_hand_two_steps():
    ctrl = make_controller("pi-saturation")
    # step 1: U = 5; catch = (20-7)/23; v_target = 5 + catch; gap 20 > dx_s = 4 + 2 -> alpha = 1,
    # beta = 0.5; v_cmd = 0.5 v_target + 0.5 * 5 (filter starts at the current speed).
    catch = 13.0 / 23.0
    v_cmd1 = 0.5 * (5.0 + catch) + 0.5 * 5.0
    assert ctrl.accel(obs(20.0, 5.0, 5.0))[0] == pytest.approx((v_cmd1 - 5.0) / 0.4)
    # step 2 at v = 6: U = 5.5, v_cmd = 0.5 (5.5 + catch) + 0.5 v_cmd1; accel = (v_cmd - 6)/0.4
    v_cmd2 = 0.5 * (5.5 + catch) + 0.5 * v_cmd1
    assert ctrl.accel(obs(20.0, 6.0, 6.0))[0] == pytest.approx((v_cmd2 - 6.0) / 0.4)


def test_pi_saturation_follows_leader_inside_safety_distance():
    ctrl = make_controller("pi-saturation")
    # closing at 2 m/s: dx_s = max(2*2, 4) = 4 m; gap 4 -> alpha = 0, beta = 1, v_cmd = v_lead = 4.
    assert ctrl.accel(obs(4.0, 6.0, 4.0))[0] == pytest.approx(-3.0)  # (4-6)/0.4 = -5, clipped
    ctrl.reset()
    # gap 5 -> alpha = 0.5, beta = 0.75: v_cmd = 0.75 (0.5 v_target + 0.5*4) + 0.25*6
    v_target = 6.0 + 0.0  # U = 6, no catch-up below g_l
    v_cmd = 0.75 * (0.5 * v_target + 0.5 * 4.0) + 0.25 * 6.0
    assert ctrl.accel(obs(5.0, 6.0, 4.0))[0] == pytest.approx(max((v_cmd - 6.0) / 0.4, -3.0))


def test_pi_saturation_memory_is_per_vehicle_and_windowed():
    ctrl = make_controller("pi-saturation", {"window": "0.8"})  # 2 samples at dt = 0.4
    far = np.full(2, 1000.0)
    for speeds in ([1.0, 10.0], [2.0, 10.0], [3.0, 10.0]):
        out = ctrl.accel(obs(far, speeds, speeds, vid=[5, 900], limit=100.0))
    # vid 5 averages its last two speeds (2, 3), not all three; vid 900 stayed at 10.
    twin = make_controller("pi-saturation", {"window": "0.8"})
    for s in ([1.0], [2.0], [3.0]):
        ref = twin.accel(obs(1000.0, s, s, vid=[5], limit=100.0))
    assert out[0] == pytest.approx(ref[0])
    # Reversed order of the same vehicles gives the same answers (memory keyed by id, not slot).
    a = make_controller("pi-saturation")
    b = make_controller("pi-saturation")
    for k in range(5):
        va, vb = np.array([4.0 + k, 8.0]), np.array([8.0, 4.0 + k])
        ra = a.accel(obs([30.0, 12.0], va, va - 1, vid=[3, 77]))
        rb = b.accel(obs([12.0, 30.0], vb, vb - 1, vid=[77, 3]))
        np.testing.assert_allclose(ra, rb[::-1])


def test_pi_saturation_reset_and_step_change():
    ctrl = make_controller("pi-saturation")
    first = ctrl.accel(obs(20.0, 5.0, 5.0))[0]
    ctrl.accel(obs(20.0, 9.0, 9.0))
    ctrl.reset()
    assert ctrl.accel(obs(20.0, 5.0, 5.0))[0] == pytest.approx(first)
    with pytest.raises(ValueError, match="step changed"):
        ctrl.accel(obs(20.0, 5.0, 5.0, dt=0.1))


@pytest.mark.parametrize(("overrides", "field"), [({"window": 0.0}, "window"), ({"g_u": 5.0}, "g_u"),
                                                  ({"v_catch": -1.0}, "v_catch")])
def test_pi_saturation_validation_names_the_field(overrides, field):
    with pytest.raises(ValueError, match=rf"PISaturationParams\.{field}\b"):
        PISaturationParams(**overrides)


# ------------------------------------------------------------------------------------ registry


def test_make_controller_errors_name_the_problem():
    with pytest.raises(KeyError, match="unknown controller 'nope'"):
        make_controller("nope")
    with pytest.raises(ValueError, match="no parameter 'vdes'"):
        make_controller("follower-stopper", {"vdes": "5"})
    with pytest.raises(ValueError, match=r"FollowerStopperParams\.v_des: cannot read 'fast'"):
        make_controller("follower-stopper", {"v_des": "fast"})


@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_controller_contract(name):
    """Every registered controller: finite accelerations of the right shape for awkward inputs."""
    ctrl = make_controller(name)
    assert dataclasses.is_dataclass(ctrl.params)
    rng = np.random.default_rng(3)
    n = 200
    gap = np.concatenate([rng.uniform(0.0, 150.0, n - 4), [np.inf, np.inf, 0.0, 1e-9]])
    v = np.concatenate([rng.uniform(0.0, 32.0, n - 4), [0.0, 25.0, 0.0, 12.0]])
    v_lead = np.clip(v + rng.normal(0, 3, n), 0, None)
    for step in range(3):
        o = obs(gap, v, v_lead, vid=np.arange(n) * 3 + 1, t=0.4 * step)
        out = ctrl.accel(o)
        assert isinstance(out, np.ndarray) and out.shape == (n,) and out.dtype == np.float64
        assert np.all(np.isfinite(out)), f"{name} returned non-finite accelerations"
    assert ctrl.accel(obs(np.zeros(0), np.zeros(0))).shape == (0,)
    ctrl.reset()


# ------------------------------------------------------------------------- user-defined (docs)


def _doc_example() -> str:
    """The plugin example of docs/controllers.md: its first python block, the one that registers
    ``gentle-follower`` (tests/docs runs every block; this one is checked as a plugin)."""
    blocks = re.findall(r"```python\n(.*?)```", DOCS.read_text(), flags=re.S)
    assert blocks and '"gentle-follower"' in blocks[0], "docs/controllers.md opens with the gentle-follower plugin"
    return blocks[0]


@pytest.fixture
def plugin_file(tmp_path):
    path = tmp_path / "gentle.py"
    path.write_text(_doc_example())
    yield path
    CONTROLLERS.pop("gentle-follower", None)


def test_docs_example_is_short_and_runs_as_plugin(plugin_file):
    code_lines = [ln for ln in _doc_example().splitlines() if ln.strip() and not ln.lstrip().startswith(("#", '"""'))]
    assert len(code_lines) <= 15, "the documented example stays a few lines"
    load_plugin(str(plugin_file))
    load_plugin(str(plugin_file))  # a second load is a no-op, not a duplicate registration
    ctrl = make_controller("gentle-follower", {"k": "0.3"})
    out = ctrl.accel(obs([10.0, np.inf], [5.0, 5.0], [6.0, 0.0]))
    np.testing.assert_allclose(out, [0.3 * (6.0 - 5.0), 0.3 * (8.0 - 5.0)])
    assert CONTROLLERS["gentle-follower"].reference == "a toy example"


def test_plugin_spec_and_environment(plugin_file, tmp_path):
    ctrl = make_controller(f"{plugin_file}:gentle-follower")
    assert ctrl.accel(obs(np.inf, 0.0))[0] == pytest.approx(0.4 * 8.0)
    other = tmp_path / "other.py"
    other.write_text(
        "from wavebench.sim.controllers import register_function_controller\n"
        "@register_function_controller('env-const')\n"
        "def const(obs, params):\n    return 0.5\n"
    )
    try:
        mods = load_env_plugins({"WAVEBENCH_PLUGINS": f"{plugin_file}:{other}"})
        assert len(mods) == 2
        np.testing.assert_array_equal(make_controller("env-const").accel(obs([1.0, 2.0], 3.0)), [0.5, 0.5])
    finally:
        CONTROLLERS.pop("env-const", None)


def test_plugin_errors_are_clear(tmp_path):
    with pytest.raises(PluginError, match="does not exist"):
        load_plugin(str(tmp_path / "missing.py"))
    broken = tmp_path / "broken.py"
    broken.write_text("raise RuntimeError('boom')\n")
    with pytest.raises(PluginError, match="broken.py.*RuntimeError: boom"):
        load_plugin(str(broken))
    with pytest.raises(PluginError, match="not found"):
        load_plugin("no_such_module_for_wavebench")
    assert PluginError("x").status == 400


def test_function_controller_shape_mismatch_is_reported():
    @register_function_controller("bad-shape")
    def bad(obs, params):
        return np.zeros(len(obs.v) + 1)

    try:
        with pytest.raises(ValueError, match="'bad-shape' returned shape"):
            make_controller("bad-shape").accel(obs([1.0, 2.0], 1.0))
        assert bad(obs([1.0], 1.0), None).shape == (2,), "the decorator returns the function itself"
    finally:
        CONTROLLERS.pop("bad-shape", None)
