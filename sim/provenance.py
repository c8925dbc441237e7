"""The provenance record of a simulated run (``wavebench.core.provenance``), from what the engine ran.

Both engines call :func:`run_record` with the objects they actually simulated, so the record holds
the parameters in force (defaults included), not only the overrides a user typed: two runs with the
same record ran the same experiment, and the record is enough to run it again
(:func:`overrides_from_record`).
"""

from __future__ import annotations

import dataclasses
import inspect
from pathlib import Path
from typing import Any

from wavebench.core import provenance
from wavebench.core.scenarios import Scenario
from wavebench.core.version import VERSION
from wavebench.sim.controllers.base import Controller

#: Modules of the controllers that ship with wavebench (no source hash: the version says it).
BUILTIN_PREFIX = "wavebench.sim.controllers."


def controller_source_hash(controller: Controller | type[Controller] | None) -> str | None:
    """sha256 of the file defining a user controller; None for a built-in one or no controller."""
    if controller is None:
        return None
    cls = controller if isinstance(controller, type) else type(controller)
    if cls.__module__.startswith(BUILTIN_PREFIX):
        return None
    source = inspect.getsourcefile(cls)
    return provenance.file_hash(source) if source and Path(source).is_file() else None


def _fields(params: Any) -> dict[str, Any]:
    if params is None or not dataclasses.is_dataclass(params):
        return {}
    return {f.name: getattr(params, f.name) for f in dataclasses.fields(params)}


def run_record(*, scenario: Scenario, engine: str, engine_version: str, controller: Controller | None,
               penetration: float, seed: int, duration: float, human_model: str, human_params: Any,
               lc: Any = None, failsafe: Any = None, engine_params: Any = None) -> dict[str, Any]:
    """The ``wavebench.run`` record of one run (``wavebench.core.provenance.FIELDS``).

    Args:
        scenario: the scenario simulated.
        engine: ``"numpy"`` or ``"sumo"``.
        engine_version: the engine's version (SUMO's own for the SUMO backend).
        controller: the controller instance that drove the CAVs, or None.
        penetration: [-] requested CAV share (0 without a controller).
        seed: random seed.
        duration: [s] simulated time.
        human_model: registered car-following model of the humans.
        human_params: its parameter dataclass.
        lc, failsafe, engine_params: lane-change, fail-safe and engine parameter dataclasses
            (left out of the record when the engine has none of its own).
    """
    settings: dict[str, Any] = {"human_model": human_model, "human": _fields(human_params)}
    for name, params in (("lc", lc), ("failsafe", failsafe), ("engine", engine_params)):
        if params is not None:
            settings[name] = _fields(params)
    return provenance.make_record(
        scenario_id=scenario.id,
        scenario_hash=provenance.scenario_hash(scenario),
        engine=engine,
        engine_version=engine_version,
        wavebench_version=VERSION,
        controller=controller.name if controller is not None else None,
        params=_fields(controller.params) if controller is not None else {},
        controller_source_hash=controller_source_hash(controller),
        settings=settings,
        penetration=float(penetration) if controller is not None else 0.0,
        seed=int(seed),
        duration=float(duration),
        dt=float(scenario.dt),
    )


def overrides_from_record(record: dict[str, Any]) -> dict[str, Any]:
    """The ``--param`` overrides that run a record's experiment again (controller and settings).

    ``human_model`` is not a parameter; read it from ``record["settings"]["human_model"]``.
    """
    out: dict[str, Any] = dict(record.get("params") or {})
    for prefix, values in (record.get("settings") or {}).items():
        if isinstance(values, dict):
            out.update({f"{prefix}.{k}": v for k, v in values.items()})
    return out
