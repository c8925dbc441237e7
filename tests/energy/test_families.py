"""Families are data: files are checked naming file and key, a directory adds families, and the
energy version names every family with the hash of its file."""

from __future__ import annotations

import copy
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from wavebench import options
from wavebench.energy.families import (
    ENV_VAR,
    REGISTRY,
    FamilyError,
    load_family,
    load_registry,
)

REPO = Path(__file__).resolve().parents[2]
V2 = json.loads((REPO / "energy" / "data" / "families" / "pfm-v2.json").read_text())


def custom_family(family_id: str = "lab-sedan", scale: float = 1.1) -> dict:
    """A one-class family of the 2023 form: the compact sedan with every cruising term scaled."""
    cls = copy.deepcopy(V2["classes"]["compact-sedan"])
    for key in ("c0", "c1", "c3"):
        cls["coefficients"][key] *= scale
    return {"family": family_id, "title": "A lab's sedan", "form": "pfm-v2", "source": "test",
            "classes": {"sedan": cls},
            "distributions": [{"id": f"fleet-mix@{family_id}", "title": "All sedans", "human": {"sedan": 1.0},
                               "av": "sedan", "truck": "sedan"}]}


def write(folder: Path, family: dict, name: str | None = None) -> Path:
    path = folder / (name or f"{family['family']}.json")
    path.write_text(json.dumps(family))
    return path


def test_packaged_families_and_the_energy_version() -> None:
    assert list(REGISTRY.families) == ["pfm-v1", "pfm-v2"]
    v1, v2 = REGISTRY.families.values()
    assert REGISTRY.version == f"pfm-v1.{v1.content_hash[:10]}_pfm-v2.{v2.content_hash[:10]}"
    assert v1.fleet_distribution.id == "fleet-mix-v1" and v2.fleet_distribution.id == "fleet-mix@pfm-v2"
    assert v1.packaged and v2.form.id == "pfm-v2" and v2.options == {"project": True}
    assert len(v2.checks) >= 5  # verified while loading


def test_a_directory_adds_a_family_and_changes_the_version(tmp_path: Path) -> None:
    write(tmp_path, custom_family())
    reg = load_registry(tmp_path)
    assert list(reg.families) == ["pfm-v1", "pfm-v2", "lab-sedan"]
    assert "lab-sedan/sedan" in reg.models and "fleet-mix@lab-sedan" in reg.distributions
    assert "all-sedan@lab-sedan" in reg.distributions  # one per class, by default
    assert reg.version.startswith(REGISTRY.version + "_lab-sedan.")
    # The same content gives the same version; one changed number gives another.
    assert load_registry(tmp_path).version == reg.version
    write(tmp_path, custom_family(scale=1.2))
    assert load_registry(tmp_path).version != reg.version
    lab, v2 = reg.models["lab-sedan/sedan"], reg.models["pfm-v2/compact-sedan"]
    assert float(lab.fuel_rate(20.0, 0.0)) == pytest.approx(1.1 * float(v2.fuel_rate(20.0, 0.0)), rel=1e-12)


def test_the_command_line_option_sets_the_registry_variable() -> None:
    # wavebench.options cannot import the registry (it would load it before the option is read).
    assert options.ENERGY_MODELS_ENV == ENV_VAR


def test_a_bad_directory_is_one_line_from_the_command_line(tmp_path: Path) -> None:
    write(tmp_path, {**custom_family(), "colour": "red"}, "bad.json")
    done = subprocess.run([sys.executable, "-m", "wavebench.cli", "energy", "list"],
                          env={**os.environ, ENV_VAR: str(tmp_path)}, capture_output=True, text=True, timeout=120)
    assert done.returncode != 0 and "Traceback" not in done.stderr
    assert f"{tmp_path / 'bad.json'}: unknown key(s) 'colour'" in done.stderr


def test_the_environment_variable_reaches_every_registry_user(tmp_path: Path) -> None:
    write(tmp_path, custom_family())
    code = ("from wavebench.energy.fuel_models import ENERGY_MODELS, ENERGY_VERSION\n"
            "from wavebench.energy.distributions import DISTRIBUTIONS\n"
            "import duckdb\nfrom wavebench.energy import duckdb as e\n"
            "c = duckdb.connect(); e.register(c)\n"
            "print(ENERGY_VERSION, 'lab-sedan/sedan' in ENERGY_MODELS, 'fleet-mix@lab-sedan' in DISTRIBUTIONS,\n"
            "      c.sql(\"SELECT wb_fuel_rate_gps('lab-sedan/sedan', 20, 0, 0.01) > 0\").fetchall()[0][0])\n")
    out = subprocess.run([sys.executable, "-c", code], env={**os.environ, ENV_VAR: str(tmp_path)},
                         capture_output=True, text=True, timeout=120, check=True).stdout.split()
    assert out[0] == load_registry(tmp_path).version and out[1:] == ["True", "True", "True"]


@pytest.mark.parametrize("edit, message", [
    (lambda f: f.update(colour="red"), "unknown key(s) 'colour'"),
    (lambda f: f.update(form="pfm-v9"), "form: unknown energy-model form 'pfm-v9'; known forms: pfm-v1, pfm-v2"),
    (lambda f: f.update(family="Lab Sedan"), "family: 'Lab Sedan'"),
    (lambda f: f["classes"]["sedan"]["coefficients"].pop("q1"), "classes.sedan.coefficients: missing key(s) 'q1'"),
    (lambda f: f["classes"]["sedan"]["coefficients"].update(h0=0.1), "classes.sedan.coefficients: unknown key(s) 'h0'"),
    (lambda f: f["classes"]["sedan"]["coefficients"].update(c3=-1e-5), "PFMv2Coefficients.c3 must be >= 0"),
    (lambda f: f["classes"]["sedan"]["coefficients"].update(z0="big"), "classes.sedan.coefficients.z0: must be a finite"),
    (lambda f: f["classes"]["sedan"].update(fuel="hydrogen"), "classes.sedan.fuel: unknown fuel 'hydrogen'"),
    (lambda f: f["classes"]["sedan"].update(gs_to_kw=42.47), "classes.sedan.gs_to_kw: 42.47 kW per g/s disagrees"),
    (lambda f: f["classes"]["sedan"].update(mass_kg=0), "classes.sedan.mass_kg: must be > 0"),
    (lambda f: f["distributions"][0].update(id="fleet-mix-v2"), "'fleet-mix-v2' must end in '@lab-sedan'"),
    (lambda f: f["distributions"][0].update(av="rav4"), "distributions[0].av: 'rav4' is not a class of this family"),
    (lambda f: f["distributions"][0]["human"].update(sedan=0.5), "human shares must sum to 1"),
    (lambda f: f.update(distributions=[]), "distributions: must list at least one"),
    (lambda f: f.update(checks=[{"class": "sedan", "v": 20, "a": 0, "fuel_rate_gps": 0.5}]), "checks[0]: lab-sedan/sedan"),
])
def test_a_bad_family_file_is_refused_naming_file_and_key(tmp_path: Path, edit, message: str) -> None:
    family = custom_family()
    edit(family)
    path = write(tmp_path, family, "bad.json")
    with pytest.raises(FamilyError) as err:
        load_family(path)
    assert str(err.value).startswith(f"{path}: ") and message in str(err.value)


def test_files_that_clash_or_do_not_parse_are_refused(tmp_path: Path) -> None:
    (tmp_path / "broken.json").write_text("{not json")
    with pytest.raises(FamilyError, match=r"broken\.json: not JSON"):
        load_registry(tmp_path)
    (tmp_path / "broken.json").unlink()
    write(tmp_path, {**custom_family("pfm-v2"), "distributions": [
        {"id": "fleet-mix@pfm-v2", "title": "x", "human": {"sedan": 1.0}, "av": "sedan", "truck": "sedan"}]})
    with pytest.raises(FamilyError, match="family 'pfm-v2' is already defined by package:pfm-v2.json"):
        load_registry(tmp_path)
    with pytest.raises(FamilyError, match="not a directory"):
        load_registry(tmp_path / "missing")


def test_projection_can_be_turned_off_by_the_family(tmp_path: Path) -> None:
    family = custom_family()
    family["options"] = {"project": False}
    lab = load_family(family).models["sedan"]
    projected = load_family(custom_family()).models["sedan"]
    assert float(lab.fuel_rate(10.0, 6.0)) > float(projected.fuel_rate(10.0, 6.0))
    with pytest.raises(FamilyError, match="options: unknown key"):
        load_family({**custom_family(), "options": {"smooth": True}})
