"""`wavebench energy fit`: FASTSim 2.1.5 reduced to a pfm-v2 family, loaded through the registry, and
validated on drive cycles (the seed paper's Table 1).

One FASTSim vehicle (the Corolla) on the coarse grid, fitted once by a real ``wavebench energy fit``
process; the fine-grid, three-vehicle table is bench/bench_fit.py's (docs/energy-models.md, "Reduction from FASTSim").
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from wavebench.commands import energy_fit
from wavebench.energy.families import load_family
from wavebench.energy.fit import fastsim_runner, fitting, validate
from wavebench.energy.fit.cycles import Samples

# FASTSim (the extra wavebench[fit]) is installed by `make setup`; these tests need it and never skip.

VEHICLE = "2016_TOYOTA_Corolla_4cyl_2WD"
CYCLES = ["udds", "hwfet", "us06", "wltc"]
#: [%] bound on |cycle error| of the coarse-grid Corolla: measured 3.12 % (us06; udds -2.82, hwfet
#: -1.56, wltc +0.16), so 4 % is the paper's claim with the measured margin, not a copy of the result.
COARSE_BOUND_PCT = 4.0
GASOLINE_KEYS = {"f_idle", "b1", "b2", "b3", "b4", "b5", "b6", "c0", "c1", "c2", "c3", "p0", "p1", "p2", "q0", "q1",
                 "z0", "z1", "z2", "vc", "beta0", "a0", "a1", "a2", "a3", "a4"}

# The command line as the main engineer wires it: register() on an `energy` group of an app.
_PROGRAM = textwrap.dedent("""
    import sys, typer
    from wavebench.commands import energy_fit
    app, energy = typer.Typer(), typer.Typer()
    energy_fit.register(energy)
    app.add_typer(energy, name="energy")
    app(sys.argv[1:], prog_name="wavebench")
""")


def _app() -> typer.Typer:
    app, energy = typer.Typer(), typer.Typer()
    energy_fit.register(energy)
    app.add_typer(energy, name="energy")
    return app


@pytest.fixture(scope="module")
def fitted(tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    out = tmp_path_factory.mktemp("fit") / "corolla.json"
    done = subprocess.run([sys.executable, "-c", _PROGRAM, "energy", "fit", "--vehicle", VEHICLE, "--grid", "coarse",
                           "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, f"stdout:\n{done.stdout}\nstderr:\n{done.stderr}"
    return out, done


@pytest.fixture(scope="module")
def family_doc(fitted) -> dict:
    return json.loads(fitted[0].read_text())


def test_fit_prints_progress_and_statistics(fitted):
    _, done = fitted
    assert "FASTSim steps on the coarse grid" in done.stderr  # progress on stderr
    assert "rmse" in done.stdout and "r2" in done.stdout and "check values verified by the registry" in done.stdout
    for cycle in CYCLES:
        assert f"{cycle} " in done.stdout


def test_family_file_has_the_schema(family_doc):
    doc = family_doc
    assert set(doc) == {"family", "title", "source", "reference", "form", "options", "classes", "distributions", "checks"}
    assert doc["family"] == "fastsim-toyota-corolla-4cyl-2wd-2016" and doc["form"] == "pfm-v2"
    assert doc["options"] == {"project": True}
    assert "FASTSim 2.1.5" in doc["source"] and VEHICLE in doc["source"] and "--grid coarse" in doc["source"]
    (cls, entry), = doc["classes"].items()
    assert cls == "toyota-corolla-4cyl-2wd-2016"
    assert entry["fuel"] == "gasoline" and entry["gs_to_kw"] == 42.36 and 1500 < entry["mass_kg"] < 1600
    assert set(entry["coefficients"]) == GASOLINE_KEYS
    assert all(isinstance(x, float) and math.isfinite(x) for x in entry["coefficients"].values())
    red = entry["reduction"]
    assert (red["tool"], red["tool_version"], red["vehicle"]) == ("fastsim", "2.1.5", VEHICLE)
    assert red["grid"]["name"] == "coarse" and red["fit"]["samples"] > 5000
    assert red["fit"]["r2"] > 0.99 and red["fit"]["rmse_gps"] < 0.1
    assert doc["distributions"] == [{"id": f"fleet-mix@{doc['family']}", "title": doc["distributions"][0]["title"],
                                     "human": {cls: 1.0}, "av": cls, "truck": cls}]
    assert len(doc["checks"]) >= 5 and {r["class"] for r in doc["checks"]} == {cls}


def test_coefficients_keep_the_papers_constraints(family_doc):
    c = next(iter(family_doc["classes"].values()))["coefficients"]
    assert all(c[k] >= 0 for k in ("c0", "c1", "c2", "c3", "p0", "p1", "p2", "q0", "q1"))
    assert c["q0"] + c["q1"] > 0  # the vertex a* exists
    assert all(c[k] > 0 for k in ("b1", "b2", "b4")) and c["b3"] >= 0
    # FASTSim's conventional vehicles never cut fuel: the floor holds at every speed the model sees
    assert c["vc"] == fitting.NO_FUEL_CUT_VC and c["beta0"] == pytest.approx(c["f_idle"], rel=0.05)
    # plausible physics: FASTSim's Corolla idles at 5.47 kW of fuel (0.129 g/s) and reaches 2.5-4.5 m/s^2
    assert 0.1 < c["f_idle"] < 0.2 and 2.5 < c["b1"] < 4.5


def test_checks_match_this_evaluation_and_the_registry(fitted, family_doc):
    assert fitting.check_rows_match(family_doc) == []
    fam = load_family(fitted[0])  # verifies every check row with the registry's evaluation (rel 1e-6)
    assert len(fam.checks) == len(family_doc["checks"])
    (cls, model), = fam.models.items()
    entry = family_doc["classes"][cls]
    rng = np.random.default_rng(3)
    v, a, g = rng.uniform(-1, 40, 4000), rng.uniform(-4, 5, 4000), rng.uniform(-0.06, 0.06, 4000)
    v[:50], a[:50] = 0.0, 0.0  # idle
    ours = fitting.fuel_rate(entry["coefficients"], entry["fuel"], v, a, g)
    np.testing.assert_allclose(model.fuel_rate(v, a, g), ours, rtol=1e-12, atol=1e-12)


def test_own_evaluation_agrees_with_the_registry_on_the_released_models():
    fam = load_family(Path(__file__).resolve().parents[2] / "energy" / "data" / "families" / "pfm-v2.json")
    rng = np.random.default_rng(7)
    v, a, g = rng.uniform(-1, 40, 5000), rng.uniform(-4, 4, 5000), rng.uniform(-0.08, 0.08, 5000)
    v[:100], a[:100] = rng.uniform(0, 0.09, 100), rng.uniform(-0.009, 0.009, 100)
    for cls, model in fam.models.items():
        c = fam.raw["classes"][cls]["coefficients"]
        np.testing.assert_allclose(fitting.fuel_rate(c, model.fuel.name, v, a, g), model.fuel_rate(v, a, g),
                                   rtol=1e-12, atol=1e-12, err_msg=cls)


def test_cycle_table_is_within_the_measured_bound(fitted):
    rows = validate.cycle_table(fitted[0], CYCLES)
    assert [r["cycle"] for r in rows] == CYCLES
    for r in rows:
        assert r["vehicle"] == VEHICLE and r["fastsim_g"] > 300 and r["model_g"] > 0
        assert r["error_pct"] == pytest.approx(100 * (r["model_g"] - r["fastsim_g"]) / r["fastsim_g"])
        assert abs(r["error_pct"]) < COARSE_BOUND_PCT, r
    by = {r["cycle"]: r for r in rows}
    assert by["us06"]["trace_miss_mps"] > 0.5  # the Corolla cannot quite follow US06: allowed, reported
    assert by["udds"]["distance_km"] == pytest.approx(11.99, abs=0.01)
    text = validate.format_table(rows)
    assert "toyota-corolla-4cyl-2wd-2016" in text and all(c in text for c in CYCLES) and "worst |error|" in text


def test_a_family_without_reduction_names_its_classes():
    fam = load_family(Path(__file__).resolve().parents[2] / "energy" / "data" / "families" / "pfm-v2.json")
    with pytest.raises(ValueError, match=r"compact-sedan, midsize-sedan.*have no FASTSim reduction"):
        validate.cycle_table(fam, ["udds"])


def test_fastsim_vehicles_and_cycles_are_listed():
    vehicles = {v.name: v for v in fastsim_runner.list_vehicles()}
    assert {"2016_TOYOTA_Corolla_4cyl_2WD", "2017_Toyota_Highlander_3.5_L", "2017_Ford_F-150_Ecoboost",
            "Class_4_Box_Truck"} <= set(vehicles)
    assert vehicles["Class_4_Box_Truck"].fuel == "diesel" and vehicles["2016_TOYOTA_Prius_Two"].powertrain == "HEV"
    assert fastsim_runner.cycle_names()[:4] == CYCLES
    wltc = fastsim_runner.load_cycle("wltc")
    assert len(wltc.t) == 1801 and wltc.v.max() == pytest.approx(36.5, abs=0.1)
    assert len(fastsim_runner.vehicle_table_rows()) >= 70
    same = fastsim_runner.load_vehicle("2016 toyota corolla 4cyl 2wd")
    assert same.name == VEHICLE
    by_file = fastsim_runner.load_vehicle(vehicles[VEHICLE].file)
    assert by_file.title == vehicles[VEHICLE].title


def test_fuel_is_fuel_power_over_the_heating_value():
    veh = fastsim_runner.load_vehicle(VEHICLE)
    run = fastsim_runner.run_cycle(veh, fastsim_runner.load_cycle("udds"))
    np.testing.assert_allclose(run.fuel_gps, run.fuel_kw * 1000 / 42360.0)
    assert run.fuel_gps[0] == 0 and run.trace_miss_mps == 0
    assert run.fuel_g == pytest.approx(float(np.sum(run.fuel_kw[1:] * np.diff(run.cycle.t))) / 42.36)


def test_cli_refuses_a_hybrid_an_unknown_vehicle_and_a_bad_grid(tmp_path):
    runner = CliRunner()
    out = str(tmp_path / "x.json")
    r = runner.invoke(_app(), ["energy", "fit", "--vehicle", "2016_TOYOTA_Prius_Two", "--out", out, "--grid", "coarse"])
    assert r.exit_code == 2 and "conventional vehicles only" in r.output
    r = runner.invoke(_app(), ["energy", "fit", "--vehicle", "no-such-car", "--out", out])
    assert r.exit_code == 2 and "unknown FASTSim vehicle" in r.output and VEHICLE in r.output
    r = runner.invoke(_app(), ["energy", "fit", "--vehicle", VEHICLE, "--out", out, "--grid", "huge"])
    assert r.exit_code == 2 and "unknown grid" in r.output
    assert not Path(out).exists()


def test_missing_fastsim_says_what_to_install(monkeypatch):
    fastsim_runner._package_dir.cache_clear()
    monkeypatch.setattr(fastsim_runner.importlib.util, "find_spec", lambda name: None)
    try:
        with pytest.raises(fastsim_runner.FastsimMissing, match=r"install wavebench\[fit\]"):
            fastsim_runner.resources_dir()
    finally:
        monkeypatch.undo()
        fastsim_runner._package_dir.cache_clear()


def test_a_fuel_cut_in_the_samples_gives_vc_and_a_brake():
    # Synthetic steps (not FASTSim): braking harder than a = -0.5 - 0.01 v above 8 m/s burns nothing.
    rng = np.random.default_rng(1)
    v, a = rng.uniform(0.2, 35, 6000), rng.uniform(-3, 2, 6000)
    g = np.zeros_like(v)
    fuel = np.maximum(0.2 + 0.01 * v + 0.1 * a * v, 0.15)
    fuel[(v > 8) & (a <= -0.5 - 0.01 * v)] = 0.0
    s = Samples(v, a, g, fuel, np.zeros_like(v, dtype=bool), np.full(len(v), "ramp", dtype=object))
    c, _ = fitting._fit_floor(s, "gasoline")
    assert 8.0 <= c["vc"] < 8.5 and c["beta0"] == pytest.approx(0.15)
    assert c["a0"] + c["a1"] * 20 == pytest.approx(-0.7, abs=0.15)
