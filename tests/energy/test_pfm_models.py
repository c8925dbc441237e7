"""Fitted polynomial fuel models: check values, physics sanity, contract and unit constants."""

from __future__ import annotations

import dataclasses
import json
import os
import re
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from wavebench.core.units import METERS_PER_MILE
from wavebench.energy.coefficients import FeasibilityBoundary, PFMCoefficients
from wavebench.energy.fuel_models import (
    ENERGY_MODEL_IDS,
    ENERGY_MODELS,
    ENERGY_VERSION,
    feasibility_boundary_by_model,
    fuel_rate_by_model,
    gallons_per_gram,
    gallons_per_gram_by_model,
    get_energy_model,
    infeasible_by_model,
    model_codes,
    mpg,
    power_by_model,
)
from wavebench.energy.units import FUELS, Fuel, get_fuel

REPO = Path(__file__).resolve().parents[2]
# The test reads the shipped file itself rather than through the code under test.
DATA = REPO / "energy" / "data"
RAW = json.loads((DATA / "families" / "pfm-v1.json").read_text())
UNITS = json.loads((DATA / "units.json").read_text())
CHECKS = RAW["checks"]
CLASSES = ("compact-sedan", "midsize-sedan", "midsize-suv", "light-duty-pickup", "class3-pnd-truck",
           "rav4-2019", "class8-tractor-trailer")
V1_IDS = tuple(f"pfm-v1/{c}" for c in CLASSES)


def json_fuel_rate(cls: str, v: np.ndarray, a: np.ndarray) -> np.ndarray:
    """The json's ``form`` written out term by term (not Horner), from the json's numbers."""
    c = RAW["classes"][cls]["coefficients"]
    ap = np.maximum(a, 0)
    f = (c["C0"] + c["C1"] * v + c["C2"] * v**2 + c["C3"] * v**3 + c["p0"] * a + c["p1"] * a * v
         + c["p2"] * a * v**2 + c["q0"] * ap**2 + c["q1"] * ap**2 * v)
    return np.maximum(f, c["beta0"])


def json_boundary(cls: str, v: np.ndarray) -> np.ndarray:
    """The json's ``feasibility_boundary_form`` for 0 <= v <= vm."""
    b = RAW["classes"][cls]["coefficients"]
    vm = b["vm"]
    return b["b4"] * v + b["b5"] + (v != 0) * b["b1"] * (v / vm) ** b["b2"] * (1 - v / vm) ** b["b3"]


@pytest.mark.parametrize("row", CHECKS, ids=[f"{r['class']}@{r['v']},{r['a']}" for r in CHECKS])
def test_check_values_of_the_coefficient_file(row: dict) -> None:
    model = get_energy_model(f"pfm-v1/{row['class']}")
    fuel = float(model.fuel_rate(row["v"], row["a"]))
    assert fuel == pytest.approx(row["fuel_rate_gps"], abs=5e-7)
    assert bool(model.infeasible(row["v"], row["a"])) is row.get("infeasible", False)
    if "mpg" in row:
        # One second of driving: v metres on `fuel` grams.
        assert float(mpg(row["v"], fuel, model)) == pytest.approx(row["mpg"], abs=0.005)


def test_registry_holds_the_seven_classes_with_versioned_ids() -> None:
    assert ENERGY_VERSION.startswith("pfm-v1.") and "_pfm-v2." in ENERGY_VERSION
    assert ENERGY_MODEL_IDS[:7] == V1_IDS
    assert set(CLASSES) == set(RAW["classes"])


@pytest.mark.parametrize("model_id", V1_IDS)
def test_energy_model_contract(model_id: str) -> None:
    model = ENERGY_MODELS[model_id]
    raw = RAW["classes"][model.vehicle_class]
    assert model.id == f"{model.version}/{model.vehicle_class}" and model.version == "pfm-v1"
    assert model.fuel.name == raw["fuel"] and model.mass_kg == raw["mass_kg"] and model.title == raw["title"]
    assert {**dataclasses.asdict(model.coefficients), **dataclasses.asdict(model.boundary)} == raw["coefficients"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        model.mass_kg = 1.0  # type: ignore[misc]

    v, a = np.meshgrid(np.linspace(0.0, 39.9, 80), np.linspace(-4.0, 4.0, 81))
    fuel = model.fuel_rate(v, a)
    assert fuel.shape == v.shape and np.isfinite(fuel).all()
    assert (fuel >= model.coefficients.beta0).all() and (fuel >= 0).all()
    np.testing.assert_allclose(fuel, json_fuel_rate(model.vehicle_class, v, a), rtol=1e-12, atol=1e-15)
    # Non-negative coefficients: more throttle or more speed never burns less.
    assert (np.diff(fuel[a[:, 0] >= 0], axis=0) >= -1e-15).all()
    assert (np.diff(fuel[a[:, 0] >= 0], axis=1) >= -1e-15).all()
    np.testing.assert_allclose(model.power(v, a), fuel * UNITS[f"{raw['fuel']}_J_per_g"], rtol=1e-15)

    g = model.feasibility_boundary(v[0])
    np.testing.assert_allclose(g, json_boundary(model.vehicle_class, v[0]), rtol=1e-12, atol=1e-12)
    assert float(model.feasibility_boundary(0.0)) == pytest.approx(raw["coefficients"]["b5"], rel=1e-15)
    np.testing.assert_array_equal(model.infeasible(v, a), a > json_boundary(model.vehicle_class, v))
    above = np.array([40.5, 45.0, 60.0])
    assert model.infeasible(above, np.full(3, -5.0)).all()
    assert np.isfinite(model.feasibility_boundary(above)).all()

    flat_v, flat_a = v.ravel(), a.ravel()
    np.testing.assert_array_equal(fuel_rate_by_model([model_id] * flat_v.size, flat_v, flat_a), fuel.ravel())


def test_per_row_models_match_each_model_on_a_mixed_batch() -> None:
    rng = np.random.default_rng(7)
    n = 50_000  # several evaluation blocks, every model in each
    idx = rng.integers(0, len(ENERGY_MODEL_IDS), n)
    ids = pa.array(np.array(ENERGY_MODEL_IDS, dtype=object)[idx])
    v, a = rng.uniform(0, 45, n), rng.uniform(-4, 4, n)
    fuel, power = fuel_rate_by_model(ids, v, a), power_by_model(ids, v, a)
    flags, g = infeasible_by_model(ids, v, a), feasibility_boundary_by_model(ids, v)
    gpg = gallons_per_gram_by_model(ids)
    for k, model in enumerate(ENERGY_MODELS.values()):
        rows = idx == k
        np.testing.assert_array_equal(fuel[rows], model.fuel_rate(v[rows], a[rows]))
        np.testing.assert_array_equal(power[rows], model.power(v[rows], a[rows]))
        np.testing.assert_array_equal(flags[rows], model.infeasible(v[rows], a[rows]))
        np.testing.assert_array_equal(g[rows], model.feasibility_boundary(v[rows]))
        assert (gpg[rows] == model.gallons_per_gram).all()
    v1 = np.isin(np.array(ENERGY_MODEL_IDS, dtype=object)[idx], V1_IDS)
    assert flags[v1 & (v > 40)].all() and 0 < flags.mean() < 1


def test_id_inputs_of_every_kind_give_the_same_codes() -> None:
    ids = ["pfm-v1/rav4-2019", None, "pfm-v1/compact-sedan", "pfm-v1/rav4-2019"]
    expected = [5, -1, 0, 5]
    for form in (ids, np.array(ids, dtype=object), pa.array(ids), pa.chunked_array([ids[:2], ids[2:]]),
                 pa.array(ids).dictionary_encode()):
        assert model_codes(form).tolist() == expected
    assert model_codes("pfm-v1/class8-tractor-trailer").tolist() == [6]
    fuel = fuel_rate_by_model(ids, 10.0, 0.5)
    assert np.isnan(fuel[1]) and np.isfinite(fuel[[0, 2, 3]]).all()
    assert infeasible_by_model(ids, 50.0, 0.0).tolist() == [True, False, True, True]
    assert fuel_rate_by_model([], [], []).shape == (0,)


def test_unit_constants_are_the_documented_single_set() -> None:
    units = UNITS
    assert METERS_PER_MILE == units["meters_per_mile"] == 1609.344
    assert FUELS["gasoline"].gal_per_h_per_g_per_s == units["gasoline_gal_per_h_per_g_per_s"] == 1.268
    assert FUELS["diesel"].gal_per_h_per_g_per_s == units["diesel_gal_per_h_per_g_per_s"] == 1.119
    assert FUELS["gasoline"].j_per_g == units["gasoline_J_per_g"]
    assert FUELS["diesel"].j_per_g == units["diesel_J_per_g"]
    assert gallons_per_gram("pfm-v1/midsize-sedan") == pytest.approx(1.268 / 3600, rel=1e-15)
    assert gallons_per_gram("pfm-v1/class3-pnd-truck") == pytest.approx(1.119 / 3600, rel=1e-15)
    assert FUELS["gasoline"].grams_per_gallon == pytest.approx(2839.1, abs=0.1)
    # Fleet mpg mixes fuels by volume: 1609.344 m on 2839.1 g of gasoline is one mile per gallon.
    assert mpg(METERS_PER_MILE, FUELS["gasoline"].grams_per_gallon, "pfm-v1/compact-sedan") == pytest.approx(1.0)
    assert mpg(100.0, 0.0, "pfm-v1/compact-sedan") == np.inf


def test_unknown_ids_name_the_known_ones() -> None:
    with pytest.raises(KeyError) as err:
        get_energy_model("pfm-v1/hovercraft")
    assert "pfm-v1/hovercraft" in str(err.value) and "pfm-v1/rav4-2019" in str(err.value)
    with pytest.raises(KeyError, match=r"'compact-sedan'.*known ids: pfm-v1/compact-sedan"):
        fuel_rate_by_model(["pfm-v1/rav4-2019", "compact-sedan"], [1.0, 1.0], [0.0, 0.0])
    with pytest.raises(KeyError, match="known fuels: diesel, gasoline"):
        get_fuel("hydrogen")


def test_parameters_are_validated_naming_the_field() -> None:
    good = dataclasses.asdict(ENERGY_MODELS["pfm-v1/rav4-2019"].coefficients)
    with pytest.raises(ValueError, match=r"PFMCoefficients\.C3 must be >= 0"):
        PFMCoefficients(**{**good, "C3": -1e-5})
    with pytest.raises(ValueError, match=r"PFMCoefficients\.beta0 must be a finite number"):
        PFMCoefficients(**{**good, "beta0": float("nan")})
    with pytest.raises(ValueError, match=r"FeasibilityBoundary\.vm must be > 0"):
        FeasibilityBoundary(b1=1.0, b2=2.0, b3=3.0, b4=-0.1, b5=2.0, vm=0.0)
    with pytest.raises(ValueError, match="j_per_g"):
        Fuel("gasoline", 1.268, 0.0)
    with pytest.raises(ValueError, match="EnergyModel.id"):
        dataclasses.replace(ENERGY_MODELS["pfm-v1/rav4-2019"], id="rav4-2019")


def test_no_coefficient_is_written_outside_the_data_file() -> None:
    """The predecessor's copies drifted: the ten leading digits of every coefficient appear nowhere else."""
    def leading_digits(number: str) -> str:
        return re.sub(r"\D", "", number).lstrip("0")[:10]

    digits = set()
    for family in sorted((DATA / "families").glob("*.json")):
        entries = json.loads(family.read_text())["classes"].values()
        for value in (v for entry in entries for v in entry["coefficients"].values()):
            lead = leading_digits(repr(float(value)).split("e")[0])
            if len(lead.rstrip("0")) >= 8:  # long fitted numbers only, not 0 or 40
                digits.add(lead)
    assert len(digits) > 80
    offenders = []
    for root, dirs, files in os.walk(REPO):
        dirs[:] = [d for d in dirs if d not in {".venv", ".git", "build", "node_modules", "__pycache__"}]
        for name in files:
            if Path(name).suffix not in {".py", ".sql", ".js", ".md", ".html", ".toml", ".yaml", ".yml"}:
                continue
            path = Path(root) / name
            numbers = {leading_digits(n) for n in re.findall(r"\d[\d.]*", path.read_text(errors="ignore"))}
            offenders += [f"{path.relative_to(REPO)}: {d}" for d in digits & numbers]
    assert offenders == []
