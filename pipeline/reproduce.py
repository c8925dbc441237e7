"""The server reproduces what it ranks: a done run is simulated again from its provenance and compared.

After a run is processed, the handler queues a low-priority *reproduce* job on the same queue
(:mod:`wavebench.pipeline.jobs`; the same handler code runs it on AWS). The job reads the run's
``wavebench.run`` record, simulates the run again on this server, computes its KPIs with the same
pipeline and compares the fleet fuel economy (default distribution) with the submitted file's:

- **numpy engine at the same version**: the engine is deterministic (same seed, same bits), so the
  two must agree to a relative :data:`NUMPY_TOLERANCE` of 1e-9 (the KPIs' own summation order is
  fixed, see ``sql/kpi/fuel_economy.sql``);
- **SUMO at the same version**: SUMO is deterministic for a seed too, but its floating-point
  results may differ between builds and CPUs (compiler, libm); :data:`SUMO_TOLERANCE` of 1e-6 is
  far above such differences and four orders below the 1 % effects a leaderboard ranks.

The outcome is stored with the run: ``reproduced``, ``not reproduced (fleet mpg 19.42 submitted,
21.03 re-simulated)``, or ``not checked: <why>`` (no provenance, an engine or version this server
does not run, a controller it does not have with the same source hash).
"""

from __future__ import annotations

import logging
import math
import tempfile
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from wavebench.core.errors import WavebenchError
from wavebench.core.scenarios import UnknownScenario, get_scenario
from wavebench.core.version import VERSION
from wavebench.energy.distributions import DEFAULT_DISTRIBUTION
from wavebench.sim import sumo
from wavebench.sim.car_following import MODELS
from wavebench.sim.controllers import CONTROLLERS
from wavebench.sim.provenance import controller_source_hash, overrides_from_record
from wavebench.sim.run import simulate

log = logging.getLogger(__name__)

#: Relative agreement of fleet mpg required of a numpy-engine run at the same version.
NUMPY_TOLERANCE = 1e-9
#: Relative agreement required of a SUMO-backend run at the same SUMO version.
SUMO_TOLERANCE = 1e-6

#: Provenance fields a re-simulation needs.
NEEDED = ("scenario_id", "engine", "engine_version", "controller", "params", "settings", "penetration",
          "seed", "duration")

REPRODUCED, NOT_REPRODUCED, NOT_CHECKED, PENDING = "reproduced", "not reproduced", "not checked", "pending"


def outcome(state: str, message: str, **extra: Any) -> dict[str, Any]:
    """A reproduction result as stored with the run."""
    return {"state": state, "message": message, "checked_at": datetime.now(UTC).isoformat(timespec="seconds"),
            **extra}


def pending() -> dict[str, Any]:
    return outcome(PENDING, "queued for re-simulation")


def turned_off() -> dict[str, Any]:
    return outcome(NOT_CHECKED, "not checked: re-simulation is turned off on this server")


def _sumo_version() -> str | None:
    """SUMO's version string as the backend records it, or None without SUMO."""
    if not sumo.available():
        return None
    version = sumo.require_libsumo().getVersion()
    return str(version[1] if isinstance(version, tuple) else version)


def why_not(record: dict[str, Any] | None) -> str | None:
    """Why a run with this provenance cannot be re-simulated here, or None when it can."""
    if record is None:
        return "the file carries no wavebench.run provenance record"
    missing = [f for f in NEEDED if f not in record]
    if missing:
        return f"its provenance lacks {', '.join(missing)}"
    try:
        scenario = get_scenario(record["scenario_id"])
    except UnknownScenario:
        return f"scenario {record['scenario_id']!r} is not defined on this server"
    duration = record["duration"]
    # Bounded work: a record cannot ask the server for more than the scenario's own run.
    if not (isinstance(duration, (int, float)) and 0 < duration <= scenario.duration + scenario.dt):
        return (f"its duration {duration!r} s is not within the scenario's 0..{scenario.duration:g} s "
                "(warm-up and horizon)")
    if not isinstance(record["seed"], int) or isinstance(record["seed"], bool):
        return f"its seed {record['seed']!r} is not an integer"
    engine, version = record["engine"], record["engine_version"]
    if engine == "numpy":
        if version != VERSION:
            return f"it was simulated with numpy engine {version}; this server runs {VERSION}"
    elif engine == "sumo":
        here = _sumo_version()
        if here is None:
            return "SUMO is not installed on this server"
        if version != here:
            return f"it was simulated with SUMO {version}; this server has SUMO {here}"
    else:
        return f"engine {engine!r} does not run on this server"
    human = (record.get("settings") or {}).get("human_model", "idm")
    if human not in MODELS:
        return f"human model {human!r} is not installed on this server"
    name = record["controller"]
    if name is not None:
        cls = CONTROLLERS.get(name)
        if cls is None:
            return f"controller {name!r} is not installed on this server"
        if controller_source_hash(cls) != record.get("controller_source_hash"):
            return f"controller {name!r} on this server has other source code than the one that ran"
    return None


def tolerance(engine: str) -> float:
    return NUMPY_TOLERANCE if engine == "numpy" else SUMO_TOLERANCE


def resimulate(record: dict[str, Any], out: Path) -> None:
    """Run a provenance record's experiment again, writing its trajectory to ``out``."""
    scenario = get_scenario(record["scenario_id"])
    overrides = overrides_from_record(record)
    human_model = (record.get("settings") or {}).get("human_model", "idm")
    controller = record["controller"]
    if record["engine"] == "sumo":
        sumo.run(scenario, controller=controller, penetration=float(record["penetration"]), params=overrides,
                 seed=int(record["seed"]), duration=float(record["duration"]), out=out)
        return
    simulate(scenario, controller, float(record["penetration"]), params=overrides, seed=int(record["seed"]),
             duration=float(record["duration"]), out=out, human_model=human_model)


def fleet_mpg(summary: dict[str, Any] | None) -> float | None:
    value = ((summary or {}).get("fuel_economy_mpg") or {}).get(DEFAULT_DISTRIBUTION)
    return float(value) if isinstance(value, (int, float)) and math.isfinite(value) else None


def reproduce_run(run_id: str, deps) -> dict[str, Any] | None:
    """Re-simulate one done run and store the outcome with it; returns the outcome (None: skipped).

    A run that is not done (rejected, deleted, being re-processed) is skipped: the job of its next
    processing checks it.
    """
    record = deps.states.catalog.get(run_id)
    if record is None or record.status != "done":
        return None
    prov = record.metadata.provenance
    reason = why_not(prov)
    submitted = fleet_mpg(record.summary)
    if reason is None and submitted is None:
        reason = "the submitted run has no fleet fuel economy to compare"
    if reason is not None:
        result = outcome(NOT_CHECKED, f"not checked: {reason}")
    else:
        scenario = get_scenario(prov["scenario_id"])
        with tempfile.TemporaryDirectory(prefix="wavebench-reproduce-") as tmp:
            raw, parquet = Path(tmp, "resimulated.parquet"), Path(tmp, "trajectory.parquet")
            try:
                resimulate(prov, raw)
            except (ValueError, KeyError, TypeError, WavebenchError) as exc:
                # The record names settings this server's engine refuses: it cannot be run here.
                result = outcome(NOT_CHECKED, f"not checked: its provenance cannot be simulated here ({exc})")
                deps.states.set_reproduction(run_id, result)
                return result
            report = deps.convert(raw, parquet, source_id=run_id, run_id=run_id, work_file=True, reuse=True)
            again = fleet_mpg(deps.compute(Path(report.dst), scenario,
                                           as_run=run_id if report.reused else None).summary)
        tol = tolerance(prov["engine"])
        numbers = {"submitted_mpg": submitted, "resimulated_mpg": again, "tolerance": tol}
        if again is not None and abs(again - submitted) <= tol * max(abs(again), abs(submitted)):
            result = outcome(REPRODUCED, "reproduced", **numbers)
        else:
            shown = "none" if again is None else f"{again:.2f}"
            result = outcome(NOT_REPRODUCED, f"not reproduced (fleet mpg {submitted:.2f} submitted, {shown} "
                                             "re-simulated)", **numbers)
    deps.states.set_reproduction(run_id, result)
    log.info("run %s: %s", run_id, result["message"])
    return result
