"""Validation of a trajectory stream: every problem named by file, row and column.

The checks (documented for submitters in ``docs/trajectory-format.md``):

* required columns (``contract.REQUIRED``) present, and a value in every row;
* numbers that parse (a text in a numeric column is a wrong type), are finite (no NaN/inf), and
  a speed that is not negative and not above ``MAX_SPEED_M_S``; a lane that is a whole number >= 0;
* time stamps on the 0.01 s grid (within 1e-6 s), never going backwards (the file is ordered
  by time), no vehicle twice at the same time;
* one step: every difference between consecutive distinct time stamps is a whole number of
  steps, the step being the smallest difference (a gap is allowed only while the road is
  empty), and every vehicle's consecutive samples are exactly one step apart;
* at least one data row, and at least ``MIN_TIME_STEPS`` (2) distinct time stamps: a run of one
  instant (one row, or a million vehicles at t = 0) has no step, no acceleration and no KPI
  (reported for a file without other problems).

Checks run chunk by chunk with a small carried state, so a file of any length is validated in
bounded memory. Up to ``MAX_PROBLEMS`` problems are collected before giving up.
"""

from __future__ import annotations

import math

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from wavebench.core import trajectory as contract
from wavebench.core.errors import Problem, TrajectoryError
from wavebench.pipeline.formats import SUMO_LANE

MAX_PROBLEMS = 50
#: Fewest distinct time stamps a run may have: the step, accelerations and every KPI are
#: differences in time, so a run of one instant measures nothing.
MIN_TIME_STEPS = 2
#: [m/s] fastest plausible speed (360 km/h): above any road vehicle's top speed, so a faster one is
#: a unit mix-up (mm/s, km/h in a m/s column) or a corrupt value, which would skew every KPI.
MAX_SPEED_M_S = 100.0
#: Time stamps are handled as integer hundredths of a second from here on.
TICKS_PER_S = 10**contract.TIME_DECIMALS
#: A time stamp may be this far off the 0.01 s grid [s] (float noise from a simulator's sum).
GRID_TOLERANCE_S = 1e-6
VEHICLE_TYPES = frozenset(contract.TYPE_PREFIXES.values())
_STRING_COLUMNS = (*(c.name for c in contract.COLUMNS if pa.types.is_string(c.type)), SUMO_LANE)


def _parse_float(value: str | None) -> float | None:
    if value is None:
        return math.nan
    try:
        return float(value)
    except ValueError:
        return None


class Validator:
    """Collects the problems of one file while it streams past.

    Args:
        file: the file's name, written into every problem.
        source_names: contract column → the name in the file, so problems use the submitter's
            own column names (``vehicle_speed``, ``time``, ...).
        sumo: rows without a vehicle id are SUMO's empty time steps and are dropped silently.
        max_problems: stop collecting after this many.
    """

    def __init__(self, file: str, source_names: dict[str, str], *, sumo: bool = False,
                 max_problems: int = MAX_PROBLEMS) -> None:
        self.file = file
        self.source_names = source_names
        self.sumo = sumo
        self.max_problems = max_problems
        self.problems: list[Problem] = []
        self.rows_seen = 0
        self._last_tick: int | None = None
        self._tick_diffs: dict[int, int] = {}  # distinct difference [ticks] → first row with it
        self._vehicle_gaps: dict[int, list[tuple[int, str]]] = {}  # gap [ticks] → (row, id) samples

    @property
    def full(self) -> bool:
        return len(self.problems) >= self.max_problems

    def add(self, message: str, row: int | None = None, column: str | None = None) -> None:
        """Record one problem; ``column`` is a contract name, reported as the file calls it."""
        if not self.full:
            name = self.source_names.get(column, column) if column else None
            self.problems.append(Problem(message, self.file, int(row) if row is not None else None, name))

    def extend(self, problems: list[Problem]) -> None:
        for p in problems:
            if not self.full:
                self.problems.append(p)

    def _add_rows(self, mask: np.ndarray, rows: np.ndarray, message, column: str) -> None:
        for i in np.flatnonzero(mask)[: self.max_problems - len(self.problems)]:
            self.add(message(i) if callable(message) else message, rows[i], column)

    def require_columns(self, present: set[str]) -> None:
        """Missing required columns: nothing else can be checked without them."""
        for name in contract.REQUIRED:
            if name not in present:
                aliases = contract.BY_NAME[name].aliases
                hint = f" (or {', '.join(repr(a) for a in aliases)})" if aliases else ""
                self.add(f"required column {name!r}{hint} is missing", column=name)
        if self.problems:
            raise self.error()

    # -- per-chunk value checks ------------------------------------------------------------------
    # A valid chunk costs a few whole-array passes in Arrow or numpy per column; the row-by-row
    # work that names each bad value only runs for a column where such a pass found one.

    def _floats(self, name: str, arr: pa.Array, rows: np.ndarray) -> tuple[pa.Array, np.ndarray | None]:
        """Values as float64 (null where missing or not a number) and the mask of bad entries.

        The mask (not a number, or not finite) is None when there are none; nulls are not in it.
        """
        bad: np.ndarray | None = None
        if pa.types.is_string(arr.type) or pa.types.is_large_string(arr.type):
            try:
                values = pc.cast(arr, pa.float64())
            except pa.ArrowInvalid:
                values, bad = self._parse_slowly(name, arr, rows)
        elif pa.types.is_integer(arr.type) or pa.types.is_floating(arr.type):
            values = arr if arr.type == pa.float64() else pc.cast(arr, pa.float64())
        else:
            self.add(f"column has type {arr.type}, expected numbers", rows[0] if len(rows) else None, name)
            return pa.nulls(len(arr), pa.float64()), np.ones(len(arr), dtype=bool)
        if values.null_count < len(values) and not pc.all(pc.is_finite(values)).as_py():
            nonfinite = ~pc.is_finite(values).fill_null(True).to_numpy(zero_copy_only=False)
            self._add_rows(nonfinite, rows, lambda i: f"not a finite number: {values[int(i)].as_py()}", name)
            bad = nonfinite if bad is None else bad | nonfinite
        return values, bad

    def _parse_slowly(self, name: str, arr: pa.Array, rows: np.ndarray) -> tuple[pa.Array, np.ndarray]:
        """Error path only, for a chunk that holds a non-number: find and name every such row."""
        texts = arr.to_pylist()
        parsed = [_parse_float(v) for v in texts]
        bad = np.array([v is None for v in parsed], dtype=bool)
        self._add_rows(bad, rows, lambda i: f"not a number: {texts[int(i)]!r}", name)
        values = pa.array([None if t is None or v is None else v for t, v in zip(texts, parsed, strict=True)],
                          pa.float64())
        return values, bad

    @staticmethod
    def _strings(arr: pa.Array) -> pa.Array:
        # Integer ids in someone's Parquet are fine as text; dictionary columns are decoded.
        return arr if pa.types.is_string(arr.type) else pc.cast(arr, pa.string())

    def _check_id(self, name: str, raw: pa.Array, text: pa.Array, rows: np.ndarray) -> np.ndarray | None:
        """Rows without a value (null or empty text) in a required text column, or None."""
        if not raw.null_count and not pc.any(pc.equal(text, "")).as_py():
            return None
        missing = ~raw.is_valid().to_numpy(zero_copy_only=False) | (
            pc.equal(text, "").fill_null(True).to_numpy(zero_copy_only=False))
        self._add_rows(missing, rows, "missing value", name)
        return missing

    def _check_vehicle_types(self, name: str, text: pa.Array, rows: np.ndarray) -> None:
        # A handful of distinct values per chunk: check those, and only look for rows on failure.
        if set(pc.unique(text).drop_null().to_pylist()) <= VEHICLE_TYPES:
            return
        bad = ~pc.is_in(text, pa.array(sorted(VEHICLE_TYPES))).to_numpy(zero_copy_only=False)
        bad &= text.is_valid().to_numpy(zero_copy_only=False)
        self._add_rows(bad, rows, lambda i: (
            f"unknown vehicle type {text[int(i)].as_py()!r}; expected one of "
            f"{', '.join(sorted(VEHICLE_TYPES))}"), name)

    def _check_lanes(self, name: str, values: pa.Array, integral: bool, rows: np.ndarray) -> None:
        if integral and values.null_count < len(values) and pc.min(values).as_py() >= 0:
            return  # whole numbers already; only a negative lane could be wrong
        v = values.to_numpy(zero_copy_only=False)
        with np.errstate(invalid="ignore"):
            wrong = np.isfinite(v) & ((v != np.round(v)) | (v < 0))
        if wrong.any():
            self._add_rows(wrong, rows, lambda i: (
                f"lane must be a whole number >= 0 (0 = rightmost), got {v[i]}"), name)

    def check_chunk(self, table: pa.Table, rows: np.ndarray) -> tuple[dict[str, pa.Array | np.ndarray], np.ndarray]:
        """Convert and check one raw chunk.

        Args:
            table: raw columns under contract names (text or typed).
            rows: 1-based data row of each table row.

        Returns:
            The converted columns of the rows fit for the ordering checks, and those rows'
            numbers: numbers as float64 Arrow arrays (null where missing), text as Arrow
            strings, plus ``_tick``, the time stamps as a numpy array of integer hundredths of
            a second. Problems found are recorded.
        """
        table = table.combine_chunks()
        cols = {name: table.column(name).chunk(0) if table.column(name).num_chunks else
                pa.array([], table.column(name).type) for name in table.column_names}
        if self.sumo and "id" in cols and cols["id"].null_count:
            # SUMO writes a row with only the time for a step with no vehicle on the road.
            keep = cols["id"].is_valid()
            cols = {k: v.filter(keep) for k, v in cols.items()}
            rows = rows[keep.to_numpy(zero_copy_only=False)]
        self.rows_seen += len(rows)
        out: dict[str, pa.Array | np.ndarray] = {}
        unusable = np.zeros(len(rows), dtype=bool)
        for name, arr in cols.items():
            if name in _STRING_COLUMNS:
                out[name] = self._strings(arr)
                if name in contract.REQUIRED:
                    missing = self._check_id(name, arr, out[name], rows)
                    if missing is not None:
                        unusable |= missing
                elif name == "vehicle_type" and not self.sumo:
                    self._check_vehicle_types(name, out[name], rows)
                continue
            values, bad = self._floats(name, arr, rows)
            if name in contract.REQUIRED:
                if arr.null_count:
                    self._add_rows(arr.is_null().to_numpy(zero_copy_only=False), rows, "missing value", name)
                if name == "time_step":
                    # Without a time a row cannot be placed; a bad x or speed still can, and
                    # keeping it avoids reporting a false gap in that vehicle's samples.
                    if bad is not None:
                        unusable |= bad
                    if values.null_count:
                        unusable |= values.is_null().to_numpy(zero_copy_only=False)
            if name == "speed":
                v = values.to_numpy(zero_copy_only=False)
                with np.errstate(invalid="ignore"):
                    negative = v < 0
                if negative.any():
                    self._add_rows(negative, rows, lambda i, v=v: f"negative speed {v[i]} m/s", name)
                with np.errstate(invalid="ignore"):
                    fast = np.isfinite(v) & (v > MAX_SPEED_M_S)
                if fast.any():
                    self._add_rows(fast, rows, lambda i, v=v: (
                        f"speed {v[i]:g} m/s is above MAX_SPEED_M_S = {MAX_SPEED_M_S:g} m/s (360 km/h): "
                        "wrong unit or a corrupt value"), name)
            if name == "lane_id":
                self._check_lanes(name, values, pa.types.is_integer(arr.type), rows)
            out[name] = values
        if "time_step" in out:
            t = out["time_step"].to_numpy(zero_copy_only=False)
            ticks = np.round(t * TICKS_PER_S)
            with np.errstate(invalid="ignore"):
                off = ~unusable & (np.abs(t - ticks / TICKS_PER_S) > GRID_TOLERANCE_S)
            if off.any():
                self._add_rows(off, rows, lambda i: f"time {t[i]} s is not on the 0.01 s grid", "time_step")
            out["_tick"] = np.where(unusable, 0, ticks).astype(np.int64) if unusable.any() else ticks.astype(np.int64)
        if unusable.any():
            keep = ~unusable
            mask = pa.array(keep)
            out = {k: (v[keep] if isinstance(v, np.ndarray) else v.filter(mask)) for k, v in out.items()}
            rows = rows[keep]
        return out, rows

    # -- ordering checks, carried across chunks --------------------------------------------------

    def check_order(self, ticks: np.ndarray, rows: np.ndarray) -> None:
        """Time never goes backwards; remember the distinct differences for ``finish``."""
        if not len(ticks):
            return
        prev = np.empty_like(ticks)
        prev[0] = ticks[0] if self._last_tick is None else self._last_tick
        prev[1:] = ticks[:-1]
        running = np.maximum.accumulate(prev)
        back = ticks < running
        self._add_rows(back, rows, lambda i: (
            f"time goes backwards: {ticks[i] / TICKS_PER_S} s after {running[i] / TICKS_PER_S} s "
            "(rows must be ordered by time)"), "time_step")
        diff = ticks - prev
        for d in np.unique(diff[diff > 0]):
            self._tick_diffs.setdefault(int(d), int(rows[np.argmax(diff == d)]))
        self._last_tick = int(max(int(running[-1]), int(ticks[-1])))

    def check_vehicle_steps(self, prev_ticks: np.ndarray, ticks: np.ndarray, rows: np.ndarray,
                            ids: pa.Array) -> None:
        """Duplicates (a vehicle twice at one time) and the gaps between a vehicle's samples.

        Args:
            prev_ticks: each row's vehicle's previous time stamp [0.01 s], -1 for a first sample.
            ticks: the rows' time stamps [0.01 s].
            rows: their row numbers.
            ids: their vehicle ids.
        """
        seen = prev_ticks >= 0
        gap = ticks - prev_ticks
        dup = seen & (gap == 0)
        if dup.any():
            self._add_rows(dup, rows, lambda i: (
                f"vehicle {ids[int(i)].as_py()!r} appears twice at time {ticks[i] / TICKS_PER_S} s"), "id")
        gaps = gap[seen & (gap > 0)]
        # In a good file every gap is the one step: skip the sort behind np.unique then.
        distinct = gaps[:1] if len(gaps) and (gaps == gaps[0]).all() else np.unique(gaps)
        for g in distinct:
            samples = self._vehicle_gaps.setdefault(int(g), [])
            if len(samples) < self.max_problems:
                idx = np.flatnonzero(seen & (gap == g))[: self.max_problems - len(samples)]
                samples.extend((int(rows[i]), ids[int(i)].as_py()) for i in idx)

    def finish(self) -> float | None:
        """Checks that need the whole file; returns the step [s] (None, and a problem, for a single
        time stamp)."""
        if self.rows_seen == 0:
            self.add("the file has no data rows")
            return None
        if not self._tick_diffs:
            # Rows were placed in time, all at one instant. Only said of an otherwise valid file:
            # its other problems are the ones to fix first (and may be why one instant is left).
            if self._last_tick is not None and not self.problems:
                self.add(f"the trajectory has a single time step (t = {self._last_tick / TICKS_PER_S:g} s over "
                         f"{self.rows_seen} row(s)); a run needs at least MIN_TIME_STEPS = {MIN_TIME_STEPS} "
                         "time steps (the step, accelerations and every KPI are differences in time)",
                         column="time_step")
            return None
        step = min(self._tick_diffs)
        for d, row in sorted(self._tick_diffs.items()):
            if d % step:
                self.add(f"time jumps by {d / TICKS_PER_S} s, not a whole number of steps of "
                         f"{step / TICKS_PER_S} s", row, "time_step")
        for g, samples in sorted(self._vehicle_gaps.items()):
            if g != step:
                for row, vid in samples:
                    self.add(f"vehicle {vid!r} has no sample for {g / TICKS_PER_S - step / TICKS_PER_S:g} s "
                             f"(consecutive samples {g / TICKS_PER_S:g} s apart, step {step / TICKS_PER_S:g} s)",
                             row, "time_step")
        return step / TICKS_PER_S

    def error(self) -> TrajectoryError:
        """The error to raise for the problems collected."""
        n = len(self.problems)
        more = f" (stopped after {n})" if self.full else ""
        # Found column by column and chunk by chunk; reported in file order.
        problems = sorted(self.problems, key=lambda p: p.row or 0)
        return TrajectoryError(f"{self.file}: {n} problem(s) in the trajectory{more}; first: {problems[0]}",
                               problems)
