"""The 2023 simplified models (pfm-v2): values worked out by hand, the form written out term by
term from the reference's words, and the physics it promises (grade, projection, fuel cut, floor, idle)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from wavebench.energy.fuel_models import ENERGY_MODELS, fuel_rate_by_model, get_energy_model

REPO = Path(__file__).resolve().parents[2]
# The test reads the shipped file itself rather than through the code under test.
RAW = json.loads((REPO / "energy" / "data" / "families" / "pfm-v2.json").read_text())
V2_IDS = [m for m in ENERGY_MODELS if m.startswith("pfm-v2/")]


def c(cls: str) -> dict:
    return RAW["classes"][cls]["coefficients"]


def reference_rate(cls: str, v: float, a: float, g: float, project: bool = True) -> float:
    """The reference README's §3 in plain scalar Python, each term as it is written there."""
    k = c(cls)
    diesel = RAW["classes"][cls]["fuel"] == "diesel"
    a_max = min(k["b1"], k["b2"] / max(v, 1e-12) - k["b3"] * v**2) - min(k["b4"], k["b5"] + k["b6"] * v) * g
    if project and a > a_max:
        a = a_max
    v = max(v, 0.0)
    a_star = -(k["p0"] + k["p1"] * v + k["p2"] * v**2) / (2 * (k["q0"] + k["q1"] * max(v, 1e-12)))
    ap = max(a, a_star)
    f = (k["c0"] + k["c1"] * v + k["c2"] * v**2 + k["c3"] * v**3 + k["p0"] * a + k["p1"] * a * v + k["p2"] * a * v**2
         + k["q0"] * ap**2 + k["q1"] * ap**2 * v + k["z0"] * g + k["z1"] * g * v + k["z2"] * g * v**2)
    if diesel:
        f = max(f, k["h0"] + k["h1"] * v)
    else:
        f = max(f, k["beta0"] if v <= k["vc"] else 0.0)
        a_brake = k["a0"] + k["a1"] * v + k["a2"] * g + k["a3"] * v**2 + k["a4"] * v * g
        if v > k["vc"] and a <= a_brake:
            f = 0.0
    if v < 0.1 and abs(a) < 0.01:
        f = k["f_idle"]
    return f


def rate(model_id: str, v: float, a: float, g: float = 0.0) -> float:
    return float(get_energy_model(model_id).fuel_rate(v, a, g))


def test_the_family_holds_the_six_2023_classes() -> None:
    assert [f"pfm-v2/{cls}" for cls in ("compact-sedan", "midsize-sedan", "midsize-suv", "light-duty-pickup",
                                                  "class4-pnd-truck", "class8-tractor-trailer")] == V2_IDS
    m = get_energy_model("pfm-v2/class4-pnd-truck")
    assert m.fuel.name == "diesel" and m.mass_kg == 5943 and m.params.engine == "ci" and m.params.project is True
    assert get_energy_model("pfm-v2/compact-sedan").mass_kg == 1543  # the 2023 release's test mass, not v1's 1450


def test_cruise_and_uphill_by_hand() -> None:
    k = c("compact-sedan")
    # 20 m/s on the flat: c0 + c1 20 + c3 20^3 (c2 = 0) = 0.15918 + 0.26926 + 0.255112.
    assert rate("pfm-v2/compact-sedan", 20.0, 0.0) == pytest.approx(0.683552, rel=1e-12)
    # 3 % uphill (g = 0.03 rad): + 0.03 (z0 + 20 z1 + 400 z2) = + 0.03 * 16.51897.
    uphill = 0.683552 + 0.03 * (k["z0"] + 20 * k["z1"] + 400 * k["z2"])
    assert uphill == pytest.approx(1.1791211, rel=1e-12)
    assert rate("pfm-v2/compact-sedan", 20.0, 0.0, 0.03) == pytest.approx(uphill, rel=1e-12)


def test_downhill_by_hand_and_fuel_cut_on_a_steeper_one() -> None:
    # 3 % downhill: 0.683552 - 0.4955691 = 0.1879829 g/s; a_brake(20, -0.03) = -0.1557 < 0 = a, so no cut.
    assert rate("pfm-v2/compact-sedan", 20.0, 0.0, -0.03) == pytest.approx(0.1879829, rel=1e-9)
    # 6 % downhill: a_brake = -0.26981 - 0.047992 + 0.543738 - 0.11686 + 0.0142788 = 0.12335 >= a = 0: cut.
    k = c("compact-sedan")
    a_brake = k["a0"] + k["a1"] * 20 + k["a2"] * -0.06 + k["a3"] * 400 + k["a4"] * 20 * -0.06
    assert a_brake == pytest.approx(0.1233548, abs=1e-7)
    assert rate("pfm-v2/compact-sedan", 20.0, 0.0, -0.06) == 0.0


def test_fuel_cut_when_braking_above_the_cut_off_speed() -> None:
    # a_brake(20, 0) = -0.26981 - 0.047992 - 0.11686 = -0.434662: braking at -1 m/s^2 burns nothing.
    k = c("compact-sedan")
    assert k["a0"] + 20 * k["a1"] + 400 * k["a3"] == pytest.approx(-0.434662, abs=1e-9)
    assert rate("pfm-v2/compact-sedan", 20.0, -1.0) == 0.0
    # Gently braking, above the line, still burns.
    assert rate("pfm-v2/compact-sedan", 20.0, -0.3) > 0.0
    # Below the cut-off speed vc = 5.04 m/s the floor is beta0: at 3 m/s and -2 m/s^2 the polynomial
    # is 0.20043 - 0.61751 + 0.23941 < 0, so the rate is beta0 = 0.0972.
    assert rate("pfm-v2/compact-sedan", 3.0, -2.0) == k["beta0"] == 0.0972


def test_projection_of_an_infeasible_acceleration() -> None:
    # Midsize SUV at 10 m/s asked for 5 m/s^2: a_max = min(b1, b2/10 - 100 b3) = min(3.3377, 5.3219) = 3.3377.
    m = get_energy_model("pfm-v2/midsize-suv")
    k = c("midsize-suv")
    assert float(m.feasibility_boundary(10.0)) == k["b1"] == 3.3377
    a = 3.3377
    lin = k["p0"] + 10 * k["p1"] + 100 * k["p2"]
    by_hand = k["c0"] + 10 * k["c1"] + 1000 * k["c3"] + a * lin + a * a * (k["q0"] + 10 * k["q1"])
    assert by_hand == pytest.approx(7.665960041936, rel=1e-12)
    assert rate("pfm-v2/midsize-suv", 10.0, 5.0) == pytest.approx(by_hand, rel=1e-12)
    assert bool(m.infeasible(10.0, 5.0)) and not bool(m.infeasible(10.0, 3.0))
    # Projection on: asking for more than a_max burns no more than a_max does.
    assert rate("pfm-v2/midsize-suv", 10.0, 9.0) == rate("pfm-v2/midsize-suv", 10.0, 3.3377)
    # Off (extrapolate): the polynomial at a = 5, larger.
    assert reference_rate("midsize-suv", 10.0, 5.0, 0.0, project=False) > by_hand
    # Uphill the limit drops by min(b4, b5 + b6 v) g.
    assert float(m.feasibility_boundary(10.0, 0.05)) == pytest.approx(3.3377 - min(k["b4"], k["b5"] + 10 * k["b6"]) * 0.05)


def test_idle_and_the_diesel_floor() -> None:
    assert rate("pfm-v2/compact-sedan", 0.0, 0.0) == 0.0972
    assert rate("pfm-v2/class8-tractor-trailer", 0.05, 0.005) == 0.2384
    # Standing with the brake released is not idle: |a| >= 0.01.
    assert rate("pfm-v2/compact-sedan", 0.0, 0.5) != 0.0972
    # Class 4 PND braking hard at 20 m/s: the polynomial is negative, the floor is h0 + 20 h1 = 0.63438.
    assert rate("pfm-v2/class4-pnd-truck", 20.0, -3.0) == pytest.approx(0.63438, rel=1e-12)


def test_negative_speed_counts_as_zero_and_is_flagged() -> None:
    m = get_energy_model("pfm-v2/compact-sedan")
    assert rate("pfm-v2/compact-sedan", -1.0, 0.0) == rate("pfm-v2/compact-sedan", 0.0, 0.0)
    assert bool(m.infeasible(-1.0, 0.0)) and not bool(m.infeasible(0.0, 0.0))


@pytest.mark.parametrize("model_id", V2_IDS)
def test_the_form_equals_the_reference_written_out(model_id: str) -> None:
    cls = model_id.split("/")[1]
    rng = np.random.default_rng(11)
    v = np.concatenate([rng.uniform(-0.5, 40.0, 3000), [0.0, 0.05, 5.04, 9.16, 11.0, 30.0]])
    a = np.concatenate([rng.uniform(-4.0, 4.0, 3000), [0.0, 0.0, -0.5, -0.5, -1.0, 0.2]])
    g = np.concatenate([rng.uniform(-0.06, 0.06, 3000), [0.0, 0.0, 0.0, -0.03, 0.03, -0.06]])
    got = get_energy_model(model_id).fuel_rate(v, a, g)
    want = np.array([reference_rate(cls, *x) for x in zip(v, a, g, strict=True)])
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)
    # Per-row evaluation over mixed families gives the same.
    ids = np.array([model_id, "pfm-v1/compact-sedan"] * (v.size // 2), dtype=object)
    mixed = fuel_rate_by_model(ids, v, a, g)
    np.testing.assert_array_equal(mixed[ids == model_id], got[ids == model_id])


@pytest.mark.parametrize("model_id", V2_IDS)
def test_physics_of_the_form(model_id: str) -> None:
    m = get_energy_model(model_id)
    v, a = np.meshgrid(np.linspace(0.5, 35.0, 70), np.linspace(-3.0, 3.0, 121))
    for g in (-0.03, 0.0, 0.03):
        f = m.fuel_rate(v, a, g)
        assert np.isfinite(f).all() and (f >= 0).all()
        # More throttle never burns less (the vertex a+ keeps the rate from rising again as a falls;
        # the fuel cut only lowers it), apart from the cut's and floors' steps, which are up as a rises.
        assert (np.diff(f, axis=0) >= -1e-12).all(), g
    # Uphill burns more than flat, flat more than downhill, at cruise.
    cruise = np.linspace(5.0, 30.0, 26)
    up, flat, down = (m.fuel_rate(cruise, 0.0, g) for g in (0.03, 0.0, -0.03))
    assert (up > flat).all() and (flat >= down).all()
    assert math.isclose(float(m.fuel_rate(20.0, 0.0, 0.0)), float(m.fuel_rate(20.0, 0.0)), rel_tol=0)
