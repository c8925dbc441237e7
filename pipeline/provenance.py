"""What the server believes about a run: the file's own provenance, checked against what was declared.

A trajectory written by wavebench (or any simulator following ``docs/trajectory-format.md``)
carries a ``wavebench.run`` record (:mod:`wavebench.core.provenance`). At submission
:func:`resolve` merges it with the fields a submitter typed: a field the file carries may be left
out, and one that contradicts the file is refused with both values named. After conversion,
:func:`scenario_fit` checks that the trajectory fits the scenario it was submitted to (time step,
lanes, edges, extent, and on a scenario with grade the written grade), so a ring run cannot be
ranked on I-210.
"""

from __future__ import annotations

import math
from typing import Any

import duckdb

from wavebench.core import compact, provenance
from wavebench.core.errors import InvalidInput, Problem
from wavebench.core.scenarios import GradeProfile, Scenario, UnknownScenario, get_scenario

#: Controller names that declare the all-human baseline (a record says ``controller: null``).
BASELINE_NAMES = frozenset({"idm", "none", "baseline", "human", "uncontrolled"})
#: The controller name the catalog records for a run without a controller.
BASELINE_CONTROLLER = "idm"

#: Metadata fields a record can supply, and the record field each comes from.
FROM_RECORD: dict[str, str] = {
    "scenario_id": "scenario_id", "controller": "controller", "params": "params",
    "penetration": "penetration", "seed": "seed", "engine": "engine", "engine_version": "engine_version",
}

#: [m] how far positions may lie beyond the road's ends (a vehicle's length and a step's travel).
EXTENT_SLACK_M = 20.0
#: [s] how far the data's time step may differ from the scenario's.
STEP_TOLERANCE_S = 1e-6
#: [m] window around a sample's ``x`` in which its ``road_grade`` may take any grade of the
#: scenario's profile: upstream a vehicle's length and more (SUMO's slope is the chord from the back
#: bumper to the front one, so it ramps over one vehicle length past each breakpoint), downstream a
#: little for rounding of positions.
GRADE_WINDOW_UP_M, GRADE_WINDOW_DOWN_M = 10.0, 2.0
#: [-] how far ``road_grade`` may lie outside the grades of that window: well above rounding (SUMO's
#: XML/CSV FCD writes slope to 0.01 deg, 1.7e-4 of grade; netconvert elevations to 0.01 m) and well
#: below a 3 % grade, so a slope left in degrees or a flipped sign does not fit.
GRADE_TOLERANCE = 0.005


def _same_number(a: Any, b: Any) -> bool:
    try:
        x, y = float(a), float(b)
    except (TypeError, ValueError):
        return a == b
    return x == y or (math.isfinite(x) and math.isfinite(y) and abs(x - y) <= 1e-9 * max(abs(x), abs(y), 1.0))


def _contradiction(name: str, declared: Any, recorded: Any, filename: str) -> Problem:
    return Problem(f"{name} {declared!r} was declared but the file's {provenance.KEY} record says {recorded!r}",
                   file=filename, column=name)


def resolve(declared: dict[str, Any], record: dict[str, Any] | None, filename: str) -> dict[str, Any]:
    """Metadata fields from a submitter's ``declared`` ones and the file's ``record``.

    Without a record the declared fields stand (``scenario_id`` and ``controller`` must then be
    given). With one, every field the record has is taken from it, and a declared value that
    differs is a problem naming both. The result also holds ``provenance`` (the record or None).

    Raises:
        InvalidInput: contradictions, a record for another definition of the scenario, or a
            required field that neither the submitter nor the file gave.
    """
    out = dict(declared)
    problems: list[Problem] = []
    if record is not None:
        for name, key in FROM_RECORD.items():
            if key not in record:
                continue
            value = record[key]
            given = declared.get(name)
            if name == "controller":
                value = value or BASELINE_CONTROLLER
                same = given is None or given == value or (value == BASELINE_CONTROLLER and given in BASELINE_NAMES)
            elif name == "params":
                value = value or {}
                same = True
                for k, v in (given or {}).items():
                    if k not in value:
                        problems.append(Problem(f"param {k!r} was declared but the file's controller has no "
                                                f"parameter {k!r} (it has {', '.join(sorted(value)) or 'none'})",
                                                file=filename, column="params"))
                    elif not _same_number(v, value[k]):
                        problems.append(_contradiction(f"param {k}", v, value[k], filename))
            elif name in ("penetration", "seed"):
                same = given is None or _same_number(given, value)
            else:
                same = given in (None, "", "unknown") or given == value
            if not same:
                problems.append(_contradiction(name, given, value, filename))
            if value is not None:
                out[name] = value
        scenario_id = record.get("scenario_id")
        recorded_hash = record.get("scenario_hash")
        try:
            current = provenance.scenario_hash(get_scenario(scenario_id))
        except UnknownScenario as exc:
            problems.append(Problem(exc.message, file=filename, column="scenario_id"))
        else:
            if recorded_hash is not None and recorded_hash != current:
                problems.append(Problem(
                    f"the file was simulated on another definition of {scenario_id} (scenario_hash {recorded_hash}; "
                    f"this server's is {current}): its numbers differ, so it cannot be ranked with it",
                    file=filename, column="scenario_hash"))
    out["provenance"] = record
    for name in ("scenario_id", "controller"):
        if not out.get(name):
            problems.append(Problem(f"{name} is required: give it, or submit a file whose {provenance.KEY} "
                                    "record carries it", file=filename, column=name))
    if problems:
        raise InvalidInput(f"{filename}: the declared run does not match the file", problems)
    return out


def read_record(path, filename: str) -> dict[str, Any] | None:
    """The provenance record of an uploaded file; a broken record is an :class:`InvalidInput`."""
    try:
        return provenance.read(path, filename or None)
    except provenance.ProvenanceError as exc:
        raise InvalidInput(str(exc), [Problem(str(exc), file=filename, column=provenance.KEY)]) from None


def _grade_sql(profile: GradeProfile, x: str) -> str:
    """SQL for the profile's grade at the position expression ``x`` (see ``GradeProfile.at``)."""
    whens = " ".join(f"WHEN {x} >= {float(s)!r} THEN {float(g)!r}" for s, g in reversed(profile.breaks))
    return f"(CASE {whens} ELSE 0.0 END)"


def _grade_fit(con: duckdb.DuckDBPyConnection, parquet: str, scenario: Scenario, filename: str) -> list[Problem]:
    """Whether a file's ``road_grade`` follows ``scenario``'s grade profile (a scenario with grade only).

    A file that writes no grade (0 everywhere, the contract's "absent") is not judged. Otherwise
    each sample's grade must lie within :data:`GRADE_TOLERANCE` of the grades the profile takes on
    ``[x - GRADE_WINDOW_UP_M, x + GRADE_WINDOW_DOWN_M]``.
    """
    profile = scenario.grade
    up, down = f"(x - {GRADE_WINDOW_UP_M!r})", f"(x + {GRADE_WINDOW_DOWN_M!r})"
    inside = [f"CASE WHEN {float(s)!r} > {up} AND {float(s)!r} <= {down} THEN {float(g)!r} END"
              for s, g in profile.breaks]
    terms = ", ".join([_grade_sql(profile, up), *inside])
    bad, n, x, grade, expected = con.execute(
        f"WITH g AS (SELECT x, road_grade, least({terms}) AS lo, greatest({terms}) AS hi, "
        f"{_grade_sql(profile, 'x')} AS expected FROM {compact.sql_from(parquet)}), "
        f"m AS (SELECT * FROM g WHERE road_grade NOT BETWEEN lo - {GRADE_TOLERANCE!r} AND hi + {GRADE_TOLERANCE!r}) "
        "SELECT (SELECT count(*) FROM m), (SELECT count(*) FROM g WHERE road_grade <> 0), "
        "x, road_grade, expected FROM (SELECT 1) LEFT JOIN (SELECT * FROM m ORDER BY abs(road_grade - expected) DESC, x LIMIT 1) ON true",
        [parquet]).fetchone()
    if not n or not bad:
        return []
    return [Problem(f"road_grade does not follow scenario {scenario.id}'s grade profile in {bad} rows, worst "
                    f"{grade:g} at x = {x:.1f} m where the road's grade is {expected:g} (grade is rise over run, "
                    "positive uphill; SUMO's slope in degrees becomes tan(slope))",
                    file=filename, column="road_grade")]


def scenario_fit(con: duckdb.DuckDBPyConnection, parquet: str, scenario: Scenario, step: float | None,
                 filename: str) -> list[Problem]:
    """Whether a converted trajectory fits ``scenario``: what did not fit, or nothing.

    Checks the time step (against ``scenario.dt``), lanes (``lane_id < scenario.lanes``), edges
    (every non-empty ``edge_id`` is a segment of the scenario, or one of its parts ``<segment>_<k>``
    as SUMO names a ring's edges) and the extent of ``x``: within the road (a ring's circumference),
    and on a road reaching the measured domain's downstream end; on a scenario with a grade profile,
    a ``road_grade`` that is written (not 0 everywhere) must follow it (:func:`_grade_fit`).
    """
    problems: list[Problem] = []
    source = compact.sql_from(parquet)  # a reused compact upload is read decoded
    if step is not None and abs(step - scenario.dt) > STEP_TOLERANCE_S:
        problems.append(Problem(f"the time step is {step:g} s but scenario {scenario.id} steps {scenario.dt:g} s",
                                file=filename, column="time_step"))
    lo, hi, max_lane = con.execute(
        f"SELECT min(x), max(x), max(lane_id) FROM {source}", [parquet]).fetchone()
    if max_lane is not None and max_lane >= scenario.lanes:
        problems.append(Problem(f"lane_id reaches {max_lane} but scenario {scenario.id} has {scenario.lanes} "
                                f"lane{'s' if scenario.lanes != 1 else ''} (0..{scenario.lanes - 1})",
                                file=filename, column="lane_id"))
    segments = {s.id for s in scenario.segments}
    edges = [r[0] for r in con.execute(
        f"SELECT DISTINCT edge_id FROM {source} WHERE edge_id IS NOT NULL AND edge_id <> '' "
        "ORDER BY edge_id LIMIT 1000", [parquet]).fetchall()]
    foreign = [e for e in edges if e not in segments and e.rpartition("_")[0] not in segments]
    if foreign:
        problems.append(Problem(f"edge_id {', '.join(repr(e) for e in foreign[:5])} "
                                f"{'is' if len(foreign) == 1 else 'are'} not part of scenario {scenario.id} "
                                f"(its edges: {', '.join(sorted(segments))})", file=filename, column="edge_id"))
    if lo is not None:
        if lo < -EXTENT_SLACK_M or hi > scenario.length + EXTENT_SLACK_M:
            problems.append(Problem(f"positions span {lo:.1f}..{hi:.1f} m, outside scenario {scenario.id}'s "
                                    f"0..{scenario.length:g} m", file=filename, column="x"))
        elif scenario.kind == "road" and hi < scenario.domain[1]:
            problems.append(Problem(f"positions reach only {hi:.1f} m but scenario {scenario.id}'s measured domain "
                                    f"ends at {scenario.domain[1]:g} m", file=filename, column="x"))
    if not scenario.grade.flat:
        problems.extend(_grade_fit(con, parquet, scenario, filename))
    return problems
