"""Car-following models: hand-computed values, equilibrium, validation, and the registry contract."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from wavebench.sim.car_following import (
    MODELS,
    IDMParams,
    OVFTLParams,
    equilibrium_gap,
    free_flow_speed,
    get_model,
    idm_accel,
    make_model_params,
    optimal_velocity,
    ovftl_accel,
    register_model,
)


def test_idm_closing_in_by_hand():
    # s* = 1 + 10*1 + 10*2 / (2 sqrt(1.3*2)) = 17.2017 m; a (1 - (10/30)^4 - (s*/20)^2)
    s_star = 11.0 + 20.0 / (2.0 * math.sqrt(2.6))
    expected = 1.3 * (1.0 - (1.0 / 3.0) ** 4 - (s_star / 20.0) ** 2)
    got = idm_accel(np.array([20.0]), np.array([10.0]), np.array([-2.0]), IDMParams())
    assert got[0] == pytest.approx(expected, rel=1e-12)
    assert got[0] == pytest.approx(0.322276, abs=1e-6)


def test_idm_opening_gap_has_no_dynamic_term():
    # dv > 0: max(0, -v dv) = 0, so s* = s0 + v T = 11 m.
    got = idm_accel(np.array([20.0]), np.array([10.0]), np.array([3.0]), IDMParams())
    assert got[0] == pytest.approx(1.3 * (1.0 - (1.0 / 3.0) ** 4 - (11.0 / 20.0) ** 2), rel=1e-12)


def test_idm_free_road():
    v = np.array([0.0, 15.0, 30.0, 33.0])
    got = idm_accel(np.full(4, np.inf), v, np.zeros(4), IDMParams())
    np.testing.assert_allclose(got, 1.3 * (1.0 - (v / 30.0) ** 4))
    assert got[2] == 0.0 and got[3] < 0.0


def test_idm_standing_car_does_not_reverse():
    gap = np.array([0.2, 0.5, 0.99, 5.0])
    got = idm_accel(gap, np.zeros(4), np.zeros(4), IDMParams())
    assert np.all(got[:3] == 0.0), "negative acceleration at v = 0 must become 0"
    assert got[3] > 0.0, "a standing car with room ahead starts"
    moving = idm_accel(gap, np.full(4, 0.1), np.zeros(4), IDMParams())
    assert np.all(moving[:3] < 0.0), "the floor applies only at v = 0"


def test_ovftl_by_hand():
    v_opt = 9.72 * (math.tanh(5.0 / 2.23 - 2.0) + math.tanh(2.0)) / (1.0 + math.tanh(2.0))
    got = ovftl_accel(np.array([5.0]), np.array([4.0]), np.array([1.0]), OVFTLParams())
    assert got[0] == pytest.approx(0.5 * (v_opt - 4.0) + 20.0 * 1.0 / 25.0, rel=1e-12)
    assert optimal_velocity(np.array([0.0]), OVFTLParams())[0] == pytest.approx(0.0, abs=1e-12)
    assert optimal_velocity(np.array([np.inf]), OVFTLParams())[0] == pytest.approx(9.72)


@pytest.mark.parametrize("name", sorted(MODELS))
def test_equilibrium_gap_zeroes_acceleration(name):
    spec = get_model(name)
    p = spec.params()
    v = free_flow_speed(spec, p) * np.linspace(0.02, 0.98, 25)
    s = equilibrium_gap(name, v, p)
    assert np.all(np.isfinite(s)) and np.all(np.diff(s) > 0), "s_e grows with v"
    np.testing.assert_allclose(spec.accel(s, v, np.zeros_like(v), p), 0.0, atol=1e-9)
    # Slightly closer brakes, slightly farther accelerates.
    assert np.all(spec.accel(0.99 * s, v, np.zeros_like(v), p) < 0)
    assert np.all(spec.accel(1.01 * s, v, np.zeros_like(v), p) > 0)


@pytest.mark.parametrize("name", sorted(MODELS))
def test_numerical_equilibrium_matches_closed_form(name):
    spec = get_model(name)
    numeric = dataclasses.replace(spec, equilibrium_gap=None)
    v = free_flow_speed(spec) * np.linspace(0.05, 0.95, 10)
    np.testing.assert_allclose(equilibrium_gap(numeric, v), equilibrium_gap(spec, v), rtol=1e-9)


def test_idm_equilibrium_closed_form_and_limits():
    p = IDMParams()
    assert equilibrium_gap("idm", np.array([0.0]), p)[0] == pytest.approx(p.s0)
    v = 20.0
    expected = (1.0 + 20.0) / math.sqrt(1.0 - (20.0 / 30.0) ** 4)
    assert equilibrium_gap("idm", np.array([v]), p)[0] == pytest.approx(expected)
    assert np.isinf(equilibrium_gap("idm", np.array([30.0, 31.0]), p)).all()


def test_free_flow_speed():
    assert free_flow_speed("idm") == pytest.approx(30.0, abs=1e-9)
    assert free_flow_speed("ov-ftl", OVFTLParams(v_max=12.0)) == pytest.approx(12.0, abs=1e-9)


@pytest.mark.parametrize(("cls", "field", "value"), [
    (IDMParams, "T", 0.0), (IDMParams, "s0", -1.0), (IDMParams, "a", float("nan")),
    (OVFTLParams, "d0", -2.0), (OVFTLParams, "beta", float("inf")),
])
def test_params_validation_names_the_field(cls, field, value):
    with pytest.raises(ValueError, match=rf"{cls.__name__}\.{field}\b"):
        cls(**{field: value})


def test_make_model_params_converts_and_rejects():
    assert make_model_params("idm", {"T": "1.5"}) == IDMParams(T=1.5)
    with pytest.raises(ValueError, match="no parameter 'tau'"):
        make_model_params("idm", {"tau": "1"})
    with pytest.raises(ValueError, match=r"IDMParams\.T"):
        make_model_params("idm", {"T": "fast"})
    with pytest.raises(KeyError, match="unknown car-following model 'gipps'"):
        make_model_params("gipps")


def test_registry_rejects_duplicates():
    with pytest.raises(ValueError, match="already registered"):
        register_model("idm", IDMParams, idm_accel, "dup")


@pytest.mark.parametrize("name", sorted(MODELS))
def test_model_contract(name):
    """Every registered model: shape kept, finite everywhere, inf gap (no leader) handled."""
    spec = get_model(name)
    assert spec.reference and dataclasses.is_dataclass(spec.params)
    p = spec.params()
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(p, dataclasses.fields(p)[0].name, 1.0)
    rng = np.random.default_rng(7)
    n = 500
    gap = np.concatenate([rng.uniform(0, 200, n - 4), [np.inf, np.inf, 0.0, 1e-9]])
    v = np.concatenate([rng.uniform(0, 35, n - 4), [0.0, 20.0, 0.0, 10.0]])
    dv = np.concatenate([rng.uniform(-15, 15, n - 4), [0.0, -20.0, -5.0, -10.0]])
    out = spec.accel(gap, v, dv, p)
    assert out.shape == (n,) and out.dtype == np.float64
    assert np.all(np.isfinite(out))
    assert np.all(out[v <= 0] >= 0), "no model reverses a standing car"
    grid = spec.accel(gap.reshape(20, 25), v.reshape(20, 25), dv.reshape(20, 25), p)
    np.testing.assert_array_equal(grid.ravel(), out)
