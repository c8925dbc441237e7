"""Energy-model families as data: one JSON file per family, loaded into one registry.

A family file holds its id, its form (``wavebench.energy.forms``), its vehicle classes with
coefficients, fuel and mass, and the vehicle distributions it defines (shares of its classes for
human vehicles, the class of CAVs and of trucks). docs/energy-models.md, "Family files",
specifies the format. The registry loads

1. the families shipped with the package (``energy/data/families/*.json``: ``pfm-v1``, ``pfm-v2``);
2. every ``*.json`` in the directory named by ``WAVEBENCH_ENERGY_MODELS``, in name order.

Adding a family is adding a file: no code changes. The energy version a run's results are
computed with names every loaded family and the content hash of its file
(``pfm-v1.1a2b3c4d5e_pfm-v2.6f7a8b9c0d``), so a new or changed family makes earlier results
stale, and they are re-processed. A family is read when a process starts: a server or worker
sees a new file after a restart (which queues the stale runs itself).

Ids: a model is ``<family>/<class>``; a distribution of any family but ``pfm-v1`` ends in
``@<family>`` (``fleet-mix@pfm-v2``, ``all-compact-sedan@pfm-v2``), so it cannot be mistaken for a
``pfm-v1`` one (``fleet-mix-v1``, ``all-compact-sedan``, whose ids predate this scheme).
"""

from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from wavebench.core.errors import InvalidInput
from wavebench.core.provenance import content_hash
from wavebench.energy.coefficients import DATA_PACKAGE
from wavebench.energy.forms import get_form, power_factor_matches
from wavebench.energy.formula import NUMPY
from wavebench.energy.units import Fuel, get_fuel

#: Directory of extra family files (the server's and the worker's ``energy_models`` setting).
ENV_VAR = "WAVEBENCH_ENERGY_MODELS"

#: Families whose distribution ids predate the ``@<family>`` suffix.
LEGACY_DISTRIBUTION_IDS = frozenset({"pfm-v1"})

#: Digits of a family file's sha256 in the energy version.
HASH_DIGITS = 10

_ID = re.compile(r"[a-z][a-z0-9-]{0,47}")
_DISTRIBUTION_ID = re.compile(r"[a-z][a-z0-9-]{0,63}(@[a-z][a-z0-9-]{0,47})?")
_TOP_KEYS = {"family", "title", "form", "source", "reference", "options", "classes", "distributions",
             "per_class_distributions", "checks", "about", "form_in_words", "checks_note", "reduction"}
_CLASS_KEYS = {"title", "fuel", "mass_kg", "coefficients", "gs_to_kw", "source_name", "description", "reduction"}
_DIST_KEYS = {"id", "title", "human", "av", "truck"}
_CHECK_KEYS = {"class", "v", "a", "g", "fuel_rate_gps", "infeasible", "mpg", "note"}


class FamilyError(InvalidInput, ValueError):
    """A family file that cannot be loaded; the message names the file and the key."""


def _f64(x: Any) -> np.ndarray:
    return np.asarray(x, dtype=np.float64)


@dataclass(frozen=True)
class EnergyModel:
    """One vehicle class of a family: its fuel-rate model.

    Attributes:
        id: ``<family>/<class>`` (``pfm-v1/rav4-2019``, ``pfm-v2/midsize-suv``).
        vehicle_class: the class part of the id.
        title: human-readable name.
        fuel: the fuel it burns, with its unit constants.
        mass_kg: [kg] test mass of the modelled vehicle.
        form: the family's form (``wavebench.energy.forms``).
        coefficients: the typed, validated coefficients of the form.
        boundary: the pfm-v1 feasibility boundary (None for other forms).
        params: the numbers the formulas read (plus ``j_per_g`` and the form's flags).
        family: the family id.
        source_name: name of the coefficient set in the publishing code base.
        reference: where the model comes from.
    """

    id: str
    vehicle_class: str
    title: str
    fuel: Fuel
    mass_kg: float  # [kg]
    form: Any
    coefficients: Any
    boundary: Any
    params: SimpleNamespace = field(repr=False, compare=False)
    family: str = ""
    source_name: str = ""
    reference: str = ""

    def __post_init__(self) -> None:
        family, _, cls = self.id.partition("/")
        if not (family == self.family and cls == self.vehicle_class and _ID.fullmatch(family) and _ID.fullmatch(cls)):
            raise ValueError(f"EnergyModel.id must be '{self.family}/{self.vehicle_class}', got {self.id!r}")
        if not (math.isfinite(self.mass_kg) and self.mass_kg > 0):
            raise ValueError(f"EnergyModel.mass_kg must be a finite number > 0, got {self.mass_kg!r}")

    @property
    def version(self) -> str:
        """The family id (the version part of the model id)."""
        return self.family

    @property
    def gallons_per_gram(self) -> float:
        """[gal/g] of this model's fuel."""
        return self.fuel.gallons_per_gram

    def fuel_rate(self, v: Any, a: Any, g: Any = 0.0) -> np.ndarray:
        """Fuel mass rate [g/s] at speed v [m/s], acceleration a [m/s^2] and grade g [rad]."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.asarray(self.form.fuel_rate(self.params, _f64(v), _f64(a), _f64(g), NUMPY), dtype=np.float64)

    def feasibility_boundary(self, v: Any, g: Any = 0.0) -> np.ndarray:
        """Largest feasible acceleration [m/s^2] at speed v [m/s] and grade g [rad]."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.asarray(self.form.max_accel(self.params, _f64(v), _f64(g), NUMPY), dtype=np.float64)

    def infeasible(self, v: Any, a: Any, g: Any = 0.0) -> np.ndarray:
        """True where the sample lies outside what the vehicle can do (the form says how). False for NaN."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.asarray(self.form.infeasible(self.params, _f64(v), _f64(a), _f64(g), NUMPY), dtype=bool)

    def power(self, v: Any, a: Any, g: Any = 0.0) -> np.ndarray:
        """Fuel power [W]: fuel rate [g/s] times the fuel's lower heating value [J/g].

        This is the chemical energy flow into the engine, not the power at the wheels.
        """
        return self.fuel_rate(v, a, g) * self.fuel.j_per_g

    def gallons(self, fuel_g: Any) -> np.ndarray:
        """Fuel mass [g] to volume [gal]."""
        return _f64(fuel_g) * self.fuel.gallons_per_gram


@dataclass(frozen=True)
class VehicleDistribution:
    """How the vehicles of a run map to energy models.

    Attributes:
        id: versioned id (``fleet-mix-v1``, ``all-midsize-suv``, ``fleet-mix@pfm-v2``).
        title: human-readable name.
        human: (energy model id, share) pairs for human vehicles; shares sum to 1.
        av: energy model id of automated vehicles (``vehicle_type`` ``av``).
        truck: energy model id of vehicles of type ``truck``.
        family: the family that defines it.
    """

    id: str
    title: str
    human: tuple[tuple[str, float], ...]
    av: str
    truck: str
    family: str = ""

    def __post_init__(self) -> None:
        if not self.human:
            raise ValueError(f"VehicleDistribution {self.id!r}: human must list at least one model")
        shares = [s for _, s in self.human]
        if any(not (math.isfinite(s) and 0 < s <= 1) for s in shares):
            raise ValueError(f"VehicleDistribution {self.id!r}: human shares must be in (0, 1], got {shares}")
        if abs(math.fsum(shares) - 1.0) > 1e-9:
            raise ValueError(f"VehicleDistribution {self.id!r}: human shares must sum to 1, got {math.fsum(shares)}")

    @property
    def human_models(self) -> tuple[str, ...]:
        """Energy model ids of human vehicles, in share order."""
        return tuple(m for m, _ in self.human)

    @property
    def human_shares(self) -> np.ndarray:
        """Target share of each human model, in the order of ``human_models``."""
        return np.array([s for _, s in self.human])

    @property
    def model_ids(self) -> tuple[str, ...]:
        """Every model the distribution uses."""
        return tuple(dict.fromkeys((*self.human_models, self.av, self.truck)))

    def model_for_unit(self, u: np.ndarray) -> np.ndarray:
        """Human energy model id (object array) for positions u in [0, 1)."""
        edges = np.cumsum(self.human_shares)[:-1]
        picks = np.searchsorted(edges, np.asarray(u, dtype=float), side="right")
        return np.array(self.human_models, dtype=object)[picks]


@dataclass(frozen=True)
class Family:
    """One family file, loaded and checked.

    Attributes:
        id: the family id (``pfm-v2``).
        title, source, reference: what it is and where its numbers come from.
        form: its form object.
        options: the form's options with the file's values (``{"project": true}``).
        models: its models by class id, in file order.
        distributions: the distributions it defines; the first is its fleet mix.
        content_hash: sha256 (hex) of the file's canonical JSON.
        origin: where it was read from (``package:pfm-v2.json`` or a path).
        checks: the file's check rows (single-sample values the loader verified).
        raw: the parsed file.
    """

    id: str
    title: str
    source: str
    reference: str
    form: Any
    options: dict[str, Any]
    models: dict[str, EnergyModel]
    distributions: tuple[VehicleDistribution, ...]
    content_hash: str
    origin: str
    checks: tuple[dict[str, Any], ...] = ()
    raw: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    @property
    def tag(self) -> str:
        """``<family>.<hash>``: this family's part of the energy version."""
        return f"{self.id}.{self.content_hash[:HASH_DIGITS]}"

    @property
    def fleet_distribution(self) -> VehicleDistribution:
        """The family's fleet mix: its first declared distribution."""
        return self.distributions[0]

    @property
    def packaged(self) -> bool:
        return self.origin.startswith("package:")


def _fail(origin: str, where: str, message: str) -> FamilyError:
    return FamilyError(f"{origin}: {where}: {message}" if where else f"{origin}: {message}")


def _number(origin: str, where: str, value: Any, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise _fail(origin, where, f"must be a finite number, got {value!r}")
    if positive and value <= 0:
        raise _fail(origin, where, f"must be > 0, got {value!r}")
    return float(value)


def _text(origin: str, where: str, value: Any, *, required: bool = True) -> str:
    if value is None and not required:
        return ""
    if not isinstance(value, str) or (required and not value.strip()):
        raise _fail(origin, where, f"must be a non-empty string, got {value!r}")
    return value


def _keys(origin: str, where: str, obj: Any, allowed: set[str], required: tuple[str, ...]) -> dict[str, Any]:
    if not isinstance(obj, dict):
        raise _fail(origin, where, f"must be an object, got {type(obj).__name__}")
    unknown = sorted(set(obj) - allowed)
    if unknown:
        raise _fail(origin, where, f"unknown key(s) {', '.join(map(repr, unknown))}; allowed: {', '.join(sorted(allowed))}")
    missing = [k for k in required if k not in obj]
    if missing:
        raise _fail(origin, where, f"missing key(s) {', '.join(map(repr, missing))}")
    return obj


def _model(origin: str, family_id: str, form: Any, options: dict[str, Any], cls: str, entry: Any,
           reference: str) -> EnergyModel:
    where = f"classes.{cls}"
    if not _ID.fullmatch(cls):
        raise _fail(origin, where, "a class id is lower-case letters, digits and '-', starting with a letter")
    _keys(origin, where, entry, _CLASS_KEYS, ("title", "fuel", "mass_kg", "coefficients"))
    try:
        fuel = get_fuel(entry["fuel"])
    except KeyError as exc:
        raise _fail(origin, f"{where}.fuel", exc.args[0]) from None
    mass = _number(origin, f"{where}.mass_kg", entry["mass_kg"], positive=True)
    if "gs_to_kw" in entry and not power_factor_matches(_number(origin, f"{where}.gs_to_kw", entry["gs_to_kw"]), fuel):
        raise _fail(origin, f"{where}.gs_to_kw", f"{entry['gs_to_kw']!r} kW per g/s disagrees with {fuel.name}'s "
                    f"lower heating value {fuel.j_per_g} J/g (the one set of units, energy/data/units.json)")
    coefficients = _keys(origin, f"{where}.coefficients", entry["coefficients"], set(form.coefficient_names(fuel)),
                         form.coefficient_names(fuel))
    for name, value in coefficients.items():
        _number(origin, f"{where}.coefficients.{name}", value)
    try:
        typed, boundary, params = form.parse(coefficients, fuel, options)
    except ValueError as exc:
        raise _fail(origin, f"{where}.coefficients", str(exc)) from None
    return EnergyModel(id=f"{family_id}/{cls}", vehicle_class=cls, title=_text(origin, f"{where}.title", entry["title"]),
                       fuel=fuel, mass_kg=mass, form=form, coefficients=typed, boundary=boundary, params=params,
                       family=family_id, source_name=str(entry.get("source_name", "")), reference=reference)


def _distribution(origin: str, family_id: str, models: dict[str, EnergyModel], k: int, entry: Any) -> VehicleDistribution:
    where = f"distributions[{k}]"
    _keys(origin, where, entry, _DIST_KEYS, ("id", "title", "human", "av", "truck"))
    dist_id = _text(origin, f"{where}.id", entry["id"])
    _check_distribution_id(origin, f"{where}.id", family_id, dist_id)

    def model_of(key: str, cls: Any) -> str:
        if cls not in models:
            raise _fail(origin, f"{where}.{key}", f"{cls!r} is not a class of this family; its classes: {', '.join(models)}")
        return models[cls].id

    human = entry["human"]
    if not isinstance(human, dict) or not human:
        raise _fail(origin, f"{where}.human", "must be an object of class -> share with at least one class")
    pairs = tuple((model_of(f"human.{cls}", cls), _number(origin, f"{where}.human.{cls}", share))
                  for cls, share in human.items())
    try:
        return VehicleDistribution(dist_id, _text(origin, f"{where}.title", entry["title"]), pairs,
                                   model_of("av", entry["av"]), model_of("truck", entry["truck"]), family_id)
    except ValueError as exc:
        raise _fail(origin, where, str(exc)) from None


def _check_distribution_id(origin: str, where: str, family_id: str, dist_id: str) -> None:
    if not _DISTRIBUTION_ID.fullmatch(dist_id):
        raise _fail(origin, where, f"{dist_id!r} is not a distribution id (lower-case letters, digits, '-', then '@<family>')")
    if family_id not in LEGACY_DISTRIBUTION_IDS and not dist_id.endswith(f"@{family_id}"):
        raise _fail(origin, where, f"{dist_id!r} must end in '@{family_id}', so that it names its family")


def _verify_checks(origin: str, models: dict[str, EnergyModel], checks: Any) -> tuple[dict[str, Any], ...]:
    if not isinstance(checks, list):
        raise _fail(origin, "checks", "must be a list")
    rows = []
    for k, row in enumerate(checks):
        where = f"checks[{k}]"
        _keys(origin, where, row, _CHECK_KEYS, ("class", "v", "a", "fuel_rate_gps"))
        if row["class"] not in models:
            raise _fail(origin, f"{where}.class", f"{row['class']!r} is not a class of this family")
        model = models[row["class"]]
        v, a = _number(origin, f"{where}.v", row["v"]), _number(origin, f"{where}.a", row["a"])
        g = _number(origin, f"{where}.g", row.get("g", 0.0))
        want = _number(origin, f"{where}.fuel_rate_gps", row["fuel_rate_gps"])
        got = float(model.fuel_rate(v, a, g))
        if not math.isclose(got, want, rel_tol=1e-6, abs_tol=1e-6):
            raise _fail(origin, where, f"{model.id} at v={v} m/s, a={a} m/s^2, g={g} rad gives {got!r} g/s, "
                        f"the file says {want!r}")
        if "infeasible" in row and bool(model.infeasible(v, a, g)) != bool(row["infeasible"]):
            raise _fail(origin, f"{where}.infeasible", f"{model.id} says {not row['infeasible']}")
        if "mpg" in row:
            mpg = (v / 1609.344) / (got * model.gallons_per_gram) if got > 0 else math.inf
            if not math.isclose(mpg, _number(origin, f"{where}.mpg", row["mpg"]), rel_tol=1e-3):
                raise _fail(origin, f"{where}.mpg", f"{model.id} gives {mpg:.4g} mpg, the file says {row['mpg']!r}")
        rows.append(dict(row))
    return tuple(rows)


def load_family(source: str | Path | dict[str, Any], origin: str | None = None) -> Family:
    """Load and check one family: a file path, or an already parsed dict.

    Checks: known keys only (a misspelt key is an error, not ignored), ids, every coefficient the
    form needs and the form's constraints, fuels and units, distributions over the family's own
    classes with shares summing to 1, and the file's check values (``checks``) against the
    evaluation here.

    Raises:
        FamilyError: naming the file and the key (``classes.compact-sedan.coefficients.q1``).
    """
    if isinstance(source, dict):
        raw, origin = source, origin or "<family>"
    else:
        path = Path(source)
        origin = origin or str(path)
        try:
            raw = json.loads(path.read_text(encoding="utf-8"))
        except OSError as exc:
            raise FamilyError(f"{origin}: cannot read: {exc.strerror or exc}") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise FamilyError(f"{origin}: not JSON: {exc}") from None
    _keys(origin, "", raw, _TOP_KEYS, ("family", "title", "form", "classes", "distributions"))
    family_id = _text(origin, "family", raw["family"])
    if not _ID.fullmatch(family_id):
        raise _fail(origin, "family", f"{family_id!r}: a family id is lower-case letters, digits and '-', starting with a letter")
    try:
        form = get_form(raw["form"])
    except KeyError as exc:
        raise _fail(origin, "form", exc.args[0]) from None
    options = _keys(origin, "options", raw.get("options", {}), set(form.options), ())
    options = {**form.options, **options}
    reference = _text(origin, "reference", raw.get("reference"), required=False)
    classes = raw["classes"]
    if not isinstance(classes, dict) or not classes:
        raise _fail(origin, "classes", "must be an object with at least one class")
    models = {cls: _model(origin, family_id, form, options, cls, entry, reference) for cls, entry in classes.items()}
    declared = raw["distributions"]
    if not isinstance(declared, list) or not declared:
        raise _fail(origin, "distributions", "must list at least one distribution (the first is the family's fleet mix)")
    distributions = [_distribution(origin, family_id, models, k, d) for k, d in enumerate(declared)]
    pattern = raw.get("per_class_distributions", "all-{class}@{family}")
    if pattern is not None:
        if not isinstance(pattern, str) or "{class}" not in pattern:
            raise _fail(origin, "per_class_distributions", "must be null or a pattern with '{class}'")
        for cls, model in models.items():
            dist_id = pattern.replace("{class}", cls).replace("{family}", family_id)
            _check_distribution_id(origin, "per_class_distributions", family_id, dist_id)
            distributions.append(VehicleDistribution(dist_id, f"All vehicles: {model.title}" + (
                "" if family_id in LEGACY_DISTRIBUTION_IDS else f" ({family_id})"), ((model.id, 1.0),),
                model.id, model.id, family_id))
    seen: dict[str, int] = {}
    for d in distributions:
        if d.id in seen:
            raise _fail(origin, "distributions", f"distribution id {d.id!r} is defined twice")
        seen[d.id] = 1
    checks = _verify_checks(origin, models, raw.get("checks", []))
    return Family(id=family_id, title=_text(origin, "title", raw["title"]),
                  source=_text(origin, "source", raw.get("source"), required=False), reference=reference,
                  form=form, options=options, models=models, distributions=tuple(distributions),
                  content_hash=content_hash(raw, length=64), origin=origin, checks=checks, raw=raw)


@dataclass(frozen=True)
class Registry:
    """Every loaded family, model and distribution, and the energy version they make.

    Attributes:
        families: by id, packaged first, then the directory's files in name order.
        models: every model by id, in family then file order.
        distributions: every distribution by id; ``fleet-mix-v1`` first.
        version: the energy version: ``<family>.<hash>`` of each family, joined by ``_``.
        directory: the extra directory read, if any.
    """

    families: dict[str, Family]
    models: dict[str, EnergyModel]
    distributions: dict[str, VehicleDistribution]
    version: str
    directory: str | None = None


def packaged_family_files() -> list[tuple[str, Any]]:
    """``(origin, traversable)`` of the families shipped with the package, in name order."""
    folder = resources.files(DATA_PACKAGE).joinpath("data", "families")
    files = sorted((p for p in folder.iterdir() if p.name.endswith(".json")), key=lambda p: p.name)
    return [(f"package:{p.name}", p) for p in files]


def directory_family_files(directory: str | Path) -> list[Path]:
    """The ``*.json`` family files of a directory, in name order.

    Raises:
        FamilyError: the directory does not exist.
    """
    folder = Path(directory)
    if not folder.is_dir():
        raise FamilyError(f"{ENV_VAR}={directory}: not a directory")
    return sorted(folder.glob("*.json"))


def load_registry(directory: str | Path | None = None) -> Registry:
    """Load the packaged families and those of ``directory``.

    Raises:
        FamilyError: a file does not load, or two files define the same family or distribution id.
    """
    loaded: list[Family] = [load_family(json.loads(t.read_text(encoding="utf-8")), origin)
                            for origin, t in packaged_family_files()]
    if directory:
        loaded += [load_family(path) for path in directory_family_files(directory)]
    families: dict[str, Family] = {}
    distributions: dict[str, VehicleDistribution] = {}
    for fam in loaded:
        if fam.id in families:
            raise FamilyError(f"{fam.origin}: family {fam.id!r} is already defined by {families[fam.id].origin}")
        families[fam.id] = fam
        for d in fam.distributions:
            if d.id in distributions:
                raise FamilyError(f"{fam.origin}: distribution {d.id!r} is already defined by "
                                  f"{families[distributions[d.id].family].origin}")
            distributions[d.id] = d
    models = {m.id: m for fam in families.values() for m in fam.models.values()}
    version = "_".join(f.tag for f in families.values())
    return Registry(families, models, distributions, version, str(directory) if directory else None)


#: The registry of this process: the packaged families and those of ``$WAVEBENCH_ENERGY_MODELS``.
REGISTRY: Registry = load_registry(os.environ.get(ENV_VAR) or None)

__all__ = ["ENV_VAR", "REGISTRY", "EnergyModel", "Family", "FamilyError", "Registry",
           "VehicleDistribution", "load_family", "load_registry"]
