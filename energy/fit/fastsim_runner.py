"""Run NREL's FASTSim 2.1.5 (the optional extra ``wavebench[fit]``): its vehicles, its drive cycles, one run.

FASTSim is a time-stepping powertrain model: at each step of a speed trace it computes the power
the wheels need (inertia, drag, rolling resistance, grade), what the powertrain can deliver (fuel
converter power, its ramp rate, traction), the speed the vehicle achieves and the fuel power it
burns. wavebench uses it as the detailed model that ``wavebench energy fit`` reduces to the
pfm-v2 polynomial, as the seed paper reduced Autonomie (Lee et al. 2021, section 3).

Only FASTSim's Rust core (``fastsim.fastsimrust``, shipped in the 2.1.5 wheel) is used, loaded
from the installed package's folder without running ``fastsim/__init__.py``: that Python layer
builds a reference vehicle through pandas when it is imported, which fails under pandas 3
("Invalid value '0.833' for dtype 'str'"), and the project runs pandas 3. The core needs neither
pandas nor that layer; it reads the wheel's vehicle files (``resources/vehdb/*.yaml``) and runs
them over cycles given as arrays.

Units: FASTSim reports fuel *power* [kW] (``fs_kw_out_ach``); a rate [g/s] is that power divided
by the fuel's lower heating value (``wavebench.energy.units``: gasoline 42 360 J/g, diesel
42 470 J/g). FASTSim's grade is a slope (rise / run); wavebench's is an angle [rad].
"""

from __future__ import annotations

import csv
import importlib.machinery
import importlib.metadata
import importlib.util
import logging
import math
import re
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from wavebench.energy.units import get_fuel

#: The FASTSim release the reduction is defined against (its vehicles, cycles and physics).
FASTSIM_VERSION = "2.1.5"
#: What to install when FASTSim is missing.
INSTALL_HINT = "install wavebench[fit] (pip install 'wavebench[fit]', which brings fastsim==2.1.5)"
#: The Rust core's module inside the fastsim package.
_CORE = "fastsim.fastsimrust"
#: Loggers the Rust core writes its warnings to (trace misses, energy-audit notes).
_CORE_LOGGER = "fastsim_core"

#: Standard cycle names -> file of ``fastsim/resources/cycles`` (the names of the wheel differ).
CYCLE_FILES: dict[str, str] = {
    "udds": "udds.csv",  # EPA Urban Dynamometer Driving Schedule (FTP-72), 1370 s
    "hwfet": "hwfet.csv",  # EPA Highway Fuel Economy Test, 766 s
    "us06": "us06.csv",  # EPA supplemental FTP, aggressive driving, 601 s
    "wltc": "wltc_3b.csv",  # WLTC class 3b (vehicles above 34 W/kg, v_max >= 120 km/h), 1801 s
}


class FastsimMissing(ImportError):
    """FASTSim (the ``fit`` extra) is not installed, or is another release than 2.1.5."""


class FastsimVehicleError(ValueError):
    """A vehicle name or file FASTSim cannot load; the message lists what can be loaded."""


@lru_cache(maxsize=1)
def _package_dir() -> Path:
    spec = importlib.util.find_spec("fastsim")
    if spec is None or not spec.submodule_search_locations:
        raise FastsimMissing(f"FASTSim is not installed: {INSTALL_HINT}")
    try:
        version = importlib.metadata.version("fastsim")
    except importlib.metadata.PackageNotFoundError:
        version = "unknown"
    if version != FASTSIM_VERSION:
        raise FastsimMissing(f"FASTSim {version} is installed, the reduction needs {FASTSIM_VERSION} "
                             f"(3.x fetches its vehicles at run time): {INSTALL_HINT}")
    return Path(next(iter(spec.submodule_search_locations)))


_CORE_LOCK = threading.Lock()


def core() -> Any:
    """FASTSim's Rust core module (``RustVehicle``, ``RustCycle``, ``RustSimDrive``).

    Raises:
        FastsimMissing: fastsim 2.1.5 is not installed.
    """
    with _CORE_LOCK:
        loaded = sys.modules.get(_CORE)
        if loaded is not None and hasattr(loaded, "RustSimDrive"):
            return loaded
        folder = _package_dir()
        found = sorted(folder.glob("fastsimrust*.so")) + sorted(folder.glob("fastsimrust*.pyd"))
        if not found:
            raise FastsimMissing(f"{folder}: fastsim's Rust core (fastsimrust) is missing: {INSTALL_HINT}")
        # The extension is loaded by path, not with `import fastsim`: see the module docstring.
        loader = importlib.machinery.ExtensionFileLoader(_CORE, str(found[0]))
        spec = importlib.util.spec_from_file_location(_CORE, found[0], loader=loader)
        module = importlib.util.module_from_spec(spec)
        loader.exec_module(module)
        sys.modules[_CORE] = module  # a later `import fastsim` reuses it (PyO3 modules initialise once)
        return module


def resources_dir() -> Path:
    """``fastsim/resources`` of the installed wheel (vehicle files, cycles, the vehicle table)."""
    return _package_dir() / "resources"


# --- vehicles -------------------------------------------------------------------------------------

#: FASTSim's ``veh_pt_type`` values.
POWERTRAINS = {"Conv": "conventional", "HEV": "hybrid", "PHEV": "plug-in hybrid", "BEV": "battery electric"}


@dataclass(frozen=True)
class FastsimVehicle:
    """A FASTSim vehicle, loaded.

    Attributes:
        name: what loads it again: the file stem of a shipped vehicle
            (``2016_TOYOTA_Corolla_4cyl_2WD``) or the absolute path of a vehicle file.
        title: FASTSim's ``scenario_name`` (``2016 TOYOTA Corolla 4cyl 2WD``).
        file: the vehicle file read.
        powertrain: FASTSim's ``veh_pt_type``: ``Conv``, ``HEV``, ``PHEV``, ``BEV``.
        engine: FASTSim's ``fc_eff_type`` (``SI``, ``Atkinson``, ``Diesel``, ``HD_Diesel``).
        fuel: ``gasoline`` or ``diesel`` (from ``engine``).
        mass_kg: [kg] FASTSim's test mass ``veh_kg`` (cargo included).
        fc_max_kw: [kW] fuel converter (engine) power.
        rust: the ``RustVehicle``.
    """

    name: str
    title: str
    file: str
    powertrain: str
    engine: str
    fuel: str
    mass_kg: float
    fc_max_kw: float
    rust: Any = field(repr=False, compare=False)

    @property
    def conventional(self) -> bool:
        """A conventional vehicle: an engine and no traction battery (what pfm-v2 models)."""
        return self.powertrain == "Conv"


def fuel_of_engine(engine: str) -> str:
    """``diesel`` for FASTSim's diesel engine maps (``Diesel``, ``HD_Diesel``), else ``gasoline``."""
    return "diesel" if "diesel" in engine.lower() else "gasoline"


def shipped_vehicle_files() -> dict[str, Path]:
    """Vehicle files of the wheel by name (file stem), ``resources/vehdb/*.yaml`` minus its templates."""
    folder = resources_dir() / "vehdb"
    skip = re.compile(r"(template|overrides)", re.IGNORECASE)
    return {p.stem: p for p in sorted(folder.glob("*.yaml")) if not skip.search(p.stem)}


def _wrap(name: str, file: Path, rust: Any) -> FastsimVehicle:
    engine = str(rust.fc_eff_type)
    return FastsimVehicle(name=name, title=str(rust.scenario_name), file=str(file), powertrain=str(rust.veh_pt_type),
                          engine=engine, fuel=fuel_of_engine(engine), mass_kg=float(rust.veh_kg),
                          fc_max_kw=float(rust.fc_max_kw), rust=rust)


def _normal(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "", text.lower())


def load_vehicle(name_or_file: str | Path) -> FastsimVehicle:
    """Load a vehicle: a shipped one by name, or a FASTSim 2 vehicle file (``.yaml`` / ``.json``).

    A name matches a shipped file stem or a ``scenario_name`` ignoring case, spaces and punctuation
    (``2016_TOYOTA_Corolla_4cyl_2WD``, ``"2016 TOYOTA Corolla 4cyl 2WD"``, ``2016-toyota-corolla-4cyl-2wd``).

    Raises:
        FastsimMissing: FASTSim 2.1.5 is not installed.
        FastsimVehicleError: unknown name, or a file FASTSim cannot read.
    """
    fs = core()
    text = str(name_or_file)
    path = Path(text).expanduser()
    if path.suffix.lower() in (".yaml", ".yml", ".json") and path.is_file():
        try:
            return _wrap(str(path.resolve()), path, fs.RustVehicle.from_file(str(path.resolve())))
        except Exception as exc:  # the core raises OSError or its own ValueError with a Rust backtrace
            raise FastsimVehicleError(f"{path}: FASTSim cannot read this vehicle file: {_first_line(exc)}") from None
    if path.suffix.lower() == ".csv":
        raise FastsimVehicleError(f"{text}: FASTSim's legacy CSV vehicle files need its Python layer, which does "
                                  "not run under pandas 3; give a .yaml vehicle file (FASTSim 2 format)")
    files = shipped_vehicle_files()
    wanted = _normal(text)
    for stem, file in files.items():
        if _normal(stem) == wanted:
            return _wrap(stem, file, fs.RustVehicle.from_file(str(file)))
    for stem, file in files.items():
        rust = fs.RustVehicle.from_file(str(file))
        if _normal(str(rust.scenario_name)) == wanted:
            return _wrap(stem, file, rust)
    raise FastsimVehicleError(f"unknown FASTSim vehicle {text!r} (and no such .yaml file); shipped vehicles: "
                              f"{', '.join(files)}")


def list_vehicles() -> list[FastsimVehicle]:
    """Every vehicle file FASTSim 2.1.5 ships (``resources/vehdb``), loaded, in name order."""
    fs = core()
    return [_wrap(stem, file, fs.RustVehicle.from_file(str(file))) for stem, file in shipped_vehicle_files().items()]


def vehicle_table_rows() -> list[dict[str, str]]:
    """The rows of FASTSim's 70-vehicle table (``resources/FASTSim_py_veh_db.csv``): selection, name, powertrain.

    Listed for reference: loading a row needs FASTSim's Python layer (not usable under pandas 3),
    so :func:`load_vehicle` loads the ``vehdb`` files, which hold the table's conventional
    vehicles of interest (Corolla, Highlander, F-150, the Class 4 truck, ...).
    """
    with (resources_dir() / "FASTSim_py_veh_db.csv").open(newline="", encoding="utf-8-sig") as fh:
        return [{"selection": r["selection"], "name": r["Scenario name"], "powertrain": r["veh_pt_type"]}
                for r in csv.DictReader(fh)]


# --- cycles -----------------------------------------------------------------------------------------

@dataclass(frozen=True)
class DriveCycle:
    """A speed trace.

    Attributes:
        name: the cycle's name (``udds``).
        t: [s] time of each sample, increasing.
        v: [m/s] target speed.
        grade: [rise/run] road slope at each sample (FASTSim's unit; 0 for the EPA and WLTC cycles).
    """

    name: str
    t: np.ndarray
    v: np.ndarray
    grade: np.ndarray

    def __post_init__(self) -> None:
        if not (len(self.t) == len(self.v) == len(self.grade)) or len(self.t) < 2:
            raise ValueError(f"cycle {self.name!r}: t, v and grade need the same length, at least 2")
        if np.any(np.diff(self.t) <= 0):
            raise ValueError(f"cycle {self.name!r}: time must increase")

    @property
    def duration_s(self) -> float:
        return float(self.t[-1] - self.t[0])

    @property
    def distance_m(self) -> float:
        """[m] distance of the target trace (trapezoids, as FASTSim integrates)."""
        return float(np.sum(np.diff(self.t) * (self.v[1:] + self.v[:-1]) / 2.0))


def cycle_names() -> list[str]:
    """Cycles :func:`load_cycle` knows: the standard names, then every other file the wheel ships."""
    stems = sorted(p.stem for p in (resources_dir() / "cycles").glob("*.csv"))
    mapped = {Path(f).stem for f in CYCLE_FILES.values()}
    return [*CYCLE_FILES, *(s for s in stems if s not in mapped)]


def read_cycle_file(path: str | Path, name: str | None = None) -> DriveCycle:
    """A FASTSim cycle CSV (columns ``cycSecs``, ``cycMps``, optional ``cycGrade``)."""
    path = Path(path)
    with path.open(newline="", encoding="utf-8-sig") as fh:  # some of the wheel's files start with a BOM
        rows = list(csv.DictReader(fh))
    if not rows or "cycSecs" not in rows[0] or "cycMps" not in rows[0]:
        raise ValueError(f"{path}: not a FASTSim cycle (needs columns cycSecs, cycMps)")
    t = np.array([float(r["cycSecs"]) for r in rows])
    v = np.array([float(r["cycMps"]) for r in rows])
    grade = np.array([float(r.get("cycGrade") or 0.0) for r in rows])
    return DriveCycle(name or path.stem, t, v, grade)


def load_cycle(name: str) -> DriveCycle:
    """A drive cycle shipped with FASTSim 2.1.5 by name (``udds``, ``hwfet``, ``us06``, ``wltc``, a
    file stem of ``resources/cycles``) or a path to a cycle CSV.

    Raises:
        KeyError: unknown name; the message lists the known ones.
    """
    if Path(name).suffix.lower() == ".csv" and Path(name).is_file():
        return read_cycle_file(name)
    folder = resources_dir() / "cycles"
    file = folder / CYCLE_FILES.get(name.lower(), f"{name}.csv")
    if not file.is_file():
        raise KeyError(f"unknown drive cycle {name!r}; known: {', '.join(cycle_names())}")
    return read_cycle_file(file, name.lower() if name.lower() in CYCLE_FILES else name)


# --- running ----------------------------------------------------------------------------------------

@dataclass(frozen=True)
class CycleRun:
    """One FASTSim run over a trace.

    Step i (i >= 1) covers (t[i-1], t[i]]: FASTSim's kinetic-energy term is
    ``m (v[i]^2 - v[i-1]^2) / (2 dt)`` and its drag and grade terms use the mean speed, so step i is
    the sample ``(v_mean[i], a[i], grade[i])`` with ``a = (v[i] - v[i-1]) / dt``. Step 0 is the
    initial state (no fuel).

    Attributes:
        cycle: the trace asked for.
        vehicle: the vehicle.
        v_achieved: [m/s] speed FASTSim achieved (below the target where the vehicle cannot follow).
        fuel_kw: [kW] fuel power at each step.
        fuel_gps: [g/s] fuel rate at each step (fuel power / lower heating value).
        trace_miss_mps: [m/s] largest shortfall of the achieved speed below the target.
    """

    cycle: DriveCycle
    vehicle: FastsimVehicle
    v_achieved: np.ndarray
    fuel_kw: np.ndarray
    fuel_gps: np.ndarray
    trace_miss_mps: float

    @property
    def dt(self) -> np.ndarray:
        """[s] length of each step (0 for step 0)."""
        return np.diff(self.cycle.t, prepend=self.cycle.t[0])

    @property
    def fuel_g(self) -> float:
        """[g] fuel over the run."""
        return float(np.sum(self.fuel_gps * self.dt))

    def samples(self, achieved: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(dt, v_mean, a, grade)`` of steps 1..n-1, from the achieved (or target) speed."""
        return step_samples(self.cycle.t, self.v_achieved if achieved else self.cycle.v, self.cycle.grade)


def step_samples(t: np.ndarray, v: np.ndarray, grade: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The finite difference FASTSim uses: ``(dt, (v[i-1] + v[i]) / 2, (v[i] - v[i-1]) / dt, grade[i])`` for i >= 1."""
    t, v, grade = (np.asarray(x, dtype=float) for x in (t, v, grade))
    dt = np.diff(t)
    return dt, (v[1:] + v[:-1]) / 2.0, np.diff(v) / dt, grade[1:]


class _Collect(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


@contextmanager
def _quiet_core() -> Iterator[_Collect]:
    """Hold back the core's log lines (trace-miss and energy-audit notes) and collect them instead."""
    log = logging.getLogger(_CORE_LOGGER)
    handler, level, propagate = _Collect(), log.level, log.propagate
    log.addHandler(handler)
    log.propagate = False
    try:
        yield handler
    finally:
        log.removeHandler(handler)
        log.propagate, log.level = propagate, level


def _array(x: Any) -> np.ndarray:
    return np.asarray(x.tolist() if hasattr(x, "tolist") else list(x), dtype=float)


def run_cycle(vehicle: FastsimVehicle, cycle: DriveCycle) -> CycleRun:
    """Run ``vehicle`` over ``cycle`` and return the per-step fuel rate.

    Trace misses are allowed: where the vehicle cannot follow the target (US06 in heavy vehicles,
    the full-throttle runs of the fit), FASTSim drives at what it can deliver and the run reports
    the largest shortfall (``trace_miss_mps``) instead of warning; its energy-audit notes are held
    back too.
    """
    fs = core()
    t = np.asarray(cycle.t, dtype=float)
    rust_cycle = fs.RustCycle.from_dict({
        "time_s": t.tolist(), "mps": np.asarray(cycle.v, dtype=float).tolist(),
        "grade": np.asarray(cycle.grade, dtype=float).tolist(), "road_type": [0.0] * len(t), "name": cycle.name,
    })
    sd = fs.RustSimDrive(rust_cycle, vehicle.rust)
    params = sd.sim_params
    params.reset_orphaned()
    params.trace_miss_speed_mps_tol = math.inf
    params.trace_miss_dist_tol = math.inf
    params.trace_miss_time_tol = math.inf
    params.energy_audit_error_tol = math.inf
    sd.sim_params = params
    with _quiet_core():
        sd.sim_drive()
    v_ach = _array(sd.mps_ach)
    fuel_kw = _array(sd.fs_kw_out_ach)
    j_per_g = get_fuel(vehicle.fuel).j_per_g
    return CycleRun(cycle=cycle, vehicle=vehicle, v_achieved=v_ach, fuel_kw=fuel_kw,
                    fuel_gps=fuel_kw * 1000.0 / j_per_g,
                    trace_miss_mps=float(np.max(np.asarray(cycle.v, dtype=float) - v_ach, initial=0.0)))


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__
