"""Read any accepted trajectory file into the contract (``wavebench.core.trajectory.SCHEMA``), streaming.

Two entry points:

* ``iter_trajectory(src)`` yields record batches in ``SCHEMA``;
* ``convert_to_parquet(src, dst)`` writes them to a Parquet file, all or nothing (plain float64,
  or with ``compact=True`` the compact form of ``wavebench.core.compact``).

Accepted formats (``wavebench.pipeline.formats``): CSV and gzip-compressed CSV in our columns (the
predecessor's emission CSV as it is), Parquet in our columns, and SUMO FCD output as XML, CSV
or Parquet (our compact form too). What a format lacks is derived (see ``docs/trajectory-format.md``): acceleration
and odometer per vehicle (``wavebench.pipeline.vehicle_state``), leader, follower, gap and relative speed
per time step (``wavebench.pipeline.neighbours``), edge and lane from SUMO's lane id, the type from the id.

The file flows through in chunks: each is converted and validated (``wavebench.pipeline.validate``),
per-vehicle quantities are continued from the vehicle's last sample in earlier chunks, and, when
neighbours are derived, the rows of the last time stamp of a chunk wait for the next one, so
that they are always derived from a complete time step. Columns the file has pass through as
read; only missing ones are computed. Memory is bounded by the chunk size, the row-group size
of the output and the vehicle count.
"""

from __future__ import annotations

import functools
import os
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from wavebench.core import compact as compact_form
from wavebench.core import trajectory as contract
from wavebench.pipeline.formats import (
    DECODE_ERRORS,
    PARQUET,
    SUMO_LANE,
    SUMO_LEADER_SPEED,
    LimitExceeded,
    ReadLimits,
    SourceSpec,
    decode_problem,
    detect,
    over_time,
)
from wavebench.pipeline.neighbours import (
    DEFAULT_VEHICLE_LENGTH_M,
    derive_neighbours,
    followers_of,
    leader_rows,
    split_sumo_lanes,
)
from wavebench.pipeline.sources import RowProblems, compact_spec, iter_raw
from wavebench.pipeline.validate import TICKS_PER_S, Validator
from wavebench.pipeline.vehicle_state import VehicleState

NEIGHBOUR_COLUMNS = ("headway", "leader_id", "follower_id", "leader_rel_speed")

#: Rows gathered into one Parquet row group: large groups read fast in DuckDB, and the memory
#: of the conversion holds about one of them (~40 MB at 262 144 rows).
ROW_GROUP_ROWS = 1 << 18
#: Dictionary encoding pays for ids, edges and lanes, which repeat on every row, and costs more
#: than it saves on floats, which rarely do. Snappy: writing a 1.6 M-row I-210 run took 40 %
#: less CPU time than zstd level 1, for a file 9 % larger.
PARQUET_OPTIONS: dict = {
    "compression": "snappy",
    "use_dictionary": [f.name for f in contract.SCHEMA if not pa.types.is_floating(f.type)],
}
#: A work file's settings (``convert_to_parquet(work_file=True)``): read once from the local disk
#: and deleted, so compressing it buys nothing (a 1.3 M-row I-210 run: 1.4 s instead of 1.7 s).
WORK_OPTIONS: dict = {**PARQUET_OPTIONS, "compression": "none"}
#: The compact form's schema and Parquet settings (``wavebench.core.compact``).
COMPACT_SCHEMA = compact_form.compact_schema(contract.SCHEMA)
COMPACT_OPTIONS: dict = compact_form.parquet_options(COMPACT_SCHEMA)
_COMMANDS = tuple(c for c in contract.BY_NAME if c.startswith("target_accel_"))

Columns = dict[str, "np.ndarray | pa.Array"]


@dataclass(frozen=True)
class ConversionReport:
    """What a conversion read and wrote.

    Attributes:
        src: the input file.
        dst: the Parquet file written (None for ``iter_trajectory``).
        format: one of ``wavebench.pipeline.formats.FORMATS``.
        compression: ``"gzip"`` or None.
        rows: rows written (SUMO's empty time steps are not rows).
        vehicles: distinct vehicle ids.
        time_start: [s] first time stamp.
        time_end: [s] last time stamp.
        step: [s] simulation step; None when the file has a single time stamp.
        columns_read: contract columns taken from the file.
        columns_derived: contract columns computed or filled with their default.
        columns_ignored: source columns that are not part of the contract.
        reused: ``dst`` is ``src`` itself: a compact file that conversion would not have changed
            (``convert_to_parquet(reuse=True)``), validated and used as it is.
    """

    src: str
    dst: str | None
    format: str
    compression: str | None
    rows: int
    vehicles: int
    time_start: float | None
    time_end: float | None
    step: float | None
    columns_read: tuple[str, ...]
    columns_derived: tuple[str, ...]
    columns_ignored: tuple[str, ...]
    reused: bool = False


#: Columns whose nulls conversion fills (with a default or a derived value). ``realized_accel``
#: too, but a vehicle's first sample has none in our simulator's files and conversion makes it 0,
#: which the KPIs' reading of a reused file repeats (``compute_kpis(as_run=...)``).
_FILLED = ("y", "road_grade", "edge_id", "lane_id", "distance", "relative_position")


def _concat(a: Columns, b: Columns) -> Columns:
    return {k: np.concatenate([a[k], v]) if isinstance(v, np.ndarray) else pa.concat_arrays([a[k], v])
            for k, v in b.items()}


def _slice(cols: Columns, start: int, stop: int | None = None) -> Columns:
    return {k: v[start:stop] for k, v in cols.items()}


def _floats(values: np.ndarray) -> pa.Array:
    return pa.array(values, pa.float64())


def _nullable(values: np.ndarray) -> pa.Array:
    """Float64 column with NaN read as null (real NaN never gets past validation)."""
    return pa.array(values, pa.float64(), mask=np.isnan(values))


def _filled(values: pa.Array | None, default: pa.Array | float | str, n: int) -> pa.Array:
    """The file's column with its nulls replaced by ``default``; all ``default`` when absent."""
    if values is None:
        if isinstance(default, pa.Array):
            return default
        return pa.repeat(default, n) if isinstance(default, str) else _floats(np.full(n, default))
    if not values.null_count:
        return values
    return pc.coalesce(values, default) if isinstance(default, pa.Array) else values.fill_null(default)


def _types_from(values: pa.Array) -> pa.Array:
    """Map each distinct text through the id-prefix rule; unknown prefixes give null."""
    encoded = values if isinstance(values, pa.DictionaryArray) else pc.dictionary_encode(values)
    mapped = []
    for v in encoded.dictionary.to_pylist():
        head = v.replace(".", "_", 1).split("_", 1)[0].lower()
        mapped.append(contract.TYPE_PREFIXES.get(head))
    return pa.array(mapped, pa.string()).take(encoded.indices)


def _no_empty_ids(values: pa.Array) -> pa.Array:
    """An empty id means "none" (the predecessor's files): null."""
    empty = pc.equal(values, "")
    return pc.if_else(empty, pa.scalar(None, pa.string()), values) if pc.any(empty).as_py() else values


class Conversion:
    """One pass over one file; ``batches()`` streams, ``report()`` summarises afterwards.

    Columns the file has are passed through as read (after validation), with only the fix-ups
    the contract asks for (nulls filled with defaults, "no leader" markers nulled); a column is
    computed only where the file lacks it. A Parquet file of our own simulator, which has every
    column, therefore goes through without any derivation.

    Args:
        src: the trajectory file.
        fmt: force a format (``wavebench.pipeline.formats.FORMATS``) instead of detecting it.
        source_id: written into every row's ``source_id`` (replacing the file's), if given.
        run_id: written into every row's ``run_id`` (replacing the file's), if given.
        vehicle_length: [m] length of every vehicle, for gaps derived from positions.
        limits: line and size limits (``ReadLimits.of(settings)``); the defaults when None.

    Raises:
        TrajectoryError: the file is unreadable or misses a required column.
    """

    def __init__(self, src: Path, fmt: str | None = None, *, source_id: str | None = None,
                 run_id: str | None = None, vehicle_length: float = DEFAULT_VEHICLE_LENGTH_M,
                 limits: ReadLimits | None = None) -> None:
        if not vehicle_length > 0:
            raise ValueError(f"vehicle_length must be > 0 m, got {vehicle_length}")
        self.limits = limits or ReadLimits()
        #: When the run's time budget (``max_run_s``, counted from here) is spent; None: no budget.
        self.deadline = self.limits.deadline()
        self.spec: SourceSpec = compact_spec(detect(Path(src), fmt, limits))
        self.source_id, self.run_id, self.vehicle_length = source_id, run_id, vehicle_length
        self.validator = Validator(self.spec.path.name, self.spec.source_names, sumo=self.spec.is_sumo)
        self.present = set(self.spec.renames.values())
        self.validator.require_columns(self.present)
        self.state = VehicleState()
        self.rows = 0
        self.step: float | None = None
        self._first_tick: int | None = None
        self._last_tick: int | None = None
        #: SampleNeighbours are derived from whole time steps: a chunk's last one waits for the next.
        self.whole_steps = any(c not in self.present for c in NEIGHBOUR_COLUMNS)
        read = self.present - {SUMO_LANE}
        if SUMO_LANE in self.present:
            read -= {"edge_id", "lane_id"}
        if source_id is not None:
            read.discard("source_id")
        if run_id is not None:
            read.discard("run_id")
        self.columns_read = tuple(c for c in contract.BY_NAME if c in read)
        self.columns_derived = tuple(c for c in contract.BY_NAME if c not in read)
        #: Contract columns (other than the ids set by argument) whose values this pass made or
        #: changed: derived, nulls filled, markers nulled, times snapped to the grid, SUMO's units.
        #: A compact file for which it stays empty is what conversion would write (:attr:`reusable`).
        self.altered: set[str] = set(self.columns_derived) - {"source_id", "run_id"}
        if self.spec.is_sumo:
            self.altered.add("road_grade")

    @functools.cached_property
    def compact_source(self) -> bool:
        """Whether the file is a compact Parquet file (``wavebench.core.compact``) with no column
        outside the contract: the form the pipeline computes from directly when it needs no change."""
        return (self.spec.fmt == PARQUET and self.spec.compression is None and not self.spec.ignored
                and compact_form.is_compact(pq.read_metadata(self.spec.path).metadata))

    @property
    def reusable(self) -> bool:
        """After a complete pass: whether the file can stand for its conversion (a compact source
        whose every value conversion kept as it was)."""
        return not self.altered and self.compact_source

    # -- streaming -------------------------------------------------------------------------------

    def batches(self) -> Iterator[pa.RecordBatch]:
        """Record batches in ``contract.SCHEMA``, in the file's row order.

        Raises:
            TrajectoryError: after the last good batch, when problems were found. Batches
                stop as soon as a problem is seen; validation goes on to collect more.
        """
        v = self.validator
        bad_rows = RowProblems(self.spec.path.name)
        raw_chunks = iter_raw(self.spec, bad_rows)
        pending: Columns | None = None  # rows of the last time stamp seen, when whole_steps
        unreadable = False  # reading stopped on an error: whole-file checks would mislead
        while not v.full:
            try:
                if self.deadline is not None and time.monotonic() > self.deadline:
                    raise over_time(self.spec.path.name, self.limits, self.validator.rows_seen)
                raw = next(raw_chunks)
            except StopIteration:
                break
            except LimitExceeded as exc:
                v.extend(exc.problems)
                unreadable = True
                break
            except DECODE_ERRORS as exc:  # the file's bytes, not our side: a problem to report
                v.add(decode_problem(exc))
                unreadable = True
                break
            finally:
                v.extend(bad_rows.problems)
                bad_rows.problems.clear()
            cols, rows = v.check_chunk(raw.table, raw.rows)
            if not len(rows) or v.full:
                continue
            tick = cols["_tick"]
            v.check_order(tick, rows)
            ids = pc.dictionary_encode(cols["id"])  # shared by the vehicle state and the types
            steps = self.state.advance(ids, tick, cols["speed"].to_numpy(zero_copy_only=False),
                                       cols["x"].to_numpy(zero_copy_only=False))
            v.check_vehicle_steps(steps.prev_tick, tick, rows, cols["id"])
            if v.problems:
                continue  # nothing more is written; keep collecting problems
            cols["_accel"], cols["_distance"], cols["_ids"] = steps.accel, steps.distance, ids
            cols["_first"] = steps.prev_tick < 0
            if not self.whole_steps:
                yield self._batch(cols)
                continue
            if pending is not None:
                # Complete the held-back time stamp with its rows at the head of this chunk.
                head = int(np.searchsorted(tick, pending["_tick"][-1], side="right"))
                if head == len(tick):
                    pending = _concat(pending, cols)
                    continue
                yield self._batch(_concat(pending, _slice(cols, 0, head)))
                cols, tick = _slice(cols, head), tick[head:]
            # The last time stamp may go on in the next chunk: hold it back.
            cut = int(np.searchsorted(tick, tick[-1], side="left"))
            if cut:
                yield self._batch(_slice(cols, 0, cut))
            pending = _slice(cols, cut)
        if not v.full and not unreadable:
            self.step = v.finish()
        if v.problems:
            raise v.error()
        if pending is not None:
            yield self._batch(pending)

    def _batch(self, cols: Columns) -> pa.RecordBatch:
        tick = cols["_tick"]
        n = len(tick)
        ids: pa.Array = cols["id"]
        if self._first_tick is None:
            self._first_tick = int(tick[0])
        self._last_tick = int(tick[-1])
        self.rows += n

        for name in _FILLED:
            if name in cols and cols[name].null_count:
                self.altered.add(name)
        accel = cols.get("realized_accel")
        if (accel is not None and accel.null_count and "realized_accel" not in self.altered
                and (accel.is_null().to_numpy(zero_copy_only=False) & ~cols["_first"]).any()):
            self.altered.add("realized_accel")  # filled with the derived acceleration
        x = cols["x"]
        position = _filled(cols.get("relative_position"), x, n)
        if SUMO_LANE in cols:
            edge, lanes = split_sumo_lanes(cols[SUMO_LANE])
            lane = pa.array(lanes, pa.int32())
        else:
            edge = _filled(cols.get("edge_id"), "", n)
            lane = pc.cast(_filled(cols.get("lane_id"), 0.0, n), pa.int32())
        grade = _filled(cols.get("road_grade"), 0.0, n)
        if self.spec.is_sumo:  # SUMO's slope is an angle in degrees
            grade = _floats(np.tan(np.radians(grade.to_numpy(zero_copy_only=False))))

        given = cols.get("vehicle_type")
        if given is not None and not self.spec.is_sumo and not given.null_count:
            vtype = given  # validated: every value is a type already
        else:
            self.altered.add("vehicle_type")
            vtype = None if given is None else _types_from(given)
            if vtype is None or vtype.null_count:
                from_id = _types_from(cols["_ids"]).fill_null("human")
                vtype = from_id if vtype is None else pc.coalesce(vtype, from_id)

        time_step = tick / TICKS_PER_S
        if "time_step" not in self.altered and not np.array_equal(
                time_step, cols["time_step"].to_numpy(zero_copy_only=False)):
            self.altered.add("time_step")  # snapped to the 0.01 s grid
        out: dict[str, pa.Array] = {
            "time_step": _floats(time_step),
            "id": ids,
            "x": x,
            "y": _filled(cols.get("y"), 0.0, n),
            "speed": cols["speed"],
            "realized_accel": _filled(cols.get("realized_accel"), _floats(cols["_accel"]), n),
            "road_grade": grade,
            "edge_id": edge,
            "lane_id": lane,
            "distance": _filled(cols.get("distance"), _floats(cols["_distance"]), n),
            "relative_position": position,
            "vehicle_type": vtype,
        }
        for name in _COMMANDS:
            out[name] = cols[name] if name in cols else pa.nulls(n, pa.float64())
        out.update(self._neighbours(cols, tick, edge, lane, position, ids))
        for name, value in (("source_id", self.source_id), ("run_id", self.run_id)):
            if value is not None:
                out[name] = pa.repeat(value, n)
            else:
                out[name] = cols[name] if name in cols else pa.nulls(n, pa.string())
        return pa.RecordBatch.from_arrays([out[f.name] for f in contract.SCHEMA], schema=contract.SCHEMA)

    def _neighbours(self, cols: Columns, tick: np.ndarray, edge: pa.Array, lane: pa.Array,
                    position: pa.Array, ids: pa.Array) -> dict[str, pa.Array]:
        if SUMO_LEADER_SPEED in cols and "leader_rel_speed" not in cols:
            # SUMO's own leader speed (also for a leader that has no row of its own here) makes
            # the relative speed a column of the file.
            cols = {**cols, "leader_rel_speed": pc.subtract(cols[SUMO_LEADER_SPEED], cols["speed"])}
        out: dict[str, pa.Array] = {}
        # An empty id means "no leader" (the predecessor's files, SUMO's leaderID="").
        given = _no_empty_ids(cols["leader_id"]) if "leader_id" in cols else None
        if given is not None and given is not cols["leader_id"]:
            self.altered.add("leader_id")
        speed = cols["speed"].to_numpy(zero_copy_only=False)
        missing = [c for c in NEIGHBOUR_COLUMNS if c not in cols] if self.whole_steps else []
        if given is not None and missing:
            # The file names the leaders: followers and relative speeds follow from those,
            # not from queues that stop at the edge's end.
            row = leader_rows(tick, ids, given)
            if "follower_id" in missing:
                gap = (cols["headway"].to_numpy(zero_copy_only=False) if "headway" in cols
                       else np.full(len(tick), np.nan))
                out["follower_id"] = followers_of(ids, row, gap)
            if "leader_rel_speed" in missing:
                found = row >= 0
                out["leader_rel_speed"] = _nullable(np.where(found, speed[np.maximum(row, 0)] - speed, np.nan))
            missing = [c for c in missing if c not in out]
        if missing:  # from per-edge queues
            nb = derive_neighbours(tick, edge, lane.to_numpy(zero_copy_only=False),
                                   position.to_numpy(zero_copy_only=False), speed, ids, self.vehicle_length)
            derived = {"headway": _nullable(nb.headway), "leader_id": nb.leader_id,
                       "follower_id": nb.follower_id, "leader_rel_speed": _nullable(nb.leader_rel_speed)}
            out.update({c: derived[c] for c in missing})
        # The file's own columns. The predecessor wrote headway 1000 and an empty leader for
        # "no leader", SUMO -1: that becomes null, and so does the relative speed of a vehicle
        # without one.
        if given is not None:
            no_leader = given.is_null()
        elif "headway" in cols:
            no_leader = pc.equal(cols["headway"], contract.NO_LEADER_HEADWAY_M).fill_null(False)
        else:
            no_leader = None
        for name in ("headway", "leader_rel_speed"):
            if name in cols:
                values = cols[name]
                if no_leader is not None and pc.any(pc.and_(no_leader, values.is_valid())).as_py():
                    values = pc.if_else(no_leader, pa.scalar(None, pa.float64()), values)
                    self.altered.add(name)
                out[name] = values
        if given is not None:
            out["leader_id"] = given
        if "follower_id" in cols:
            out["follower_id"] = _no_empty_ids(cols["follower_id"])
            if out["follower_id"] is not cols["follower_id"]:
                self.altered.add("follower_id")
        return out

    def report(self, dst: Path | None = None, reused: bool = False) -> ConversionReport:
        """Summary of the pass; call after ``batches()`` is exhausted."""
        def seconds(tick: int | None) -> float | None:
            return None if tick is None else tick / TICKS_PER_S

        return ConversionReport(
            src=str(self.spec.path), dst=None if dst is None else str(dst), format=self.spec.fmt,
            compression=self.spec.compression, rows=self.rows, vehicles=self.state.vehicles,
            time_start=seconds(self._first_tick), time_end=seconds(self._last_tick), step=self.step,
            columns_read=self.columns_read, columns_derived=self.columns_derived,
            columns_ignored=self.spec.ignored, reused=reused)


def iter_trajectory(src: Path, fmt: str | None = None, *, source_id: str | None = None,
                    run_id: str | None = None, vehicle_length: float = DEFAULT_VEHICLE_LENGTH_M,
                    limits: ReadLimits | None = None) -> Iterator[pa.RecordBatch]:
    """Stream a trajectory file as record batches in ``contract.SCHEMA``.

    Args:
        src: CSV, gzip CSV, Parquet or SUMO FCD (XML, CSV, Parquet) file.
        fmt: force one of ``wavebench.pipeline.formats.FORMATS``; detected when None.
        source_id: set every row's ``source_id``.
        run_id: set every row's ``run_id``.
        vehicle_length: [m] used for gaps derived from positions.
        limits: line and size limits; the defaults when None.

    Raises:
        TrajectoryError: with every problem (file, row, column), possibly after some batches
            were yielded; use ``convert_to_parquet`` for all-or-nothing.
    """
    yield from Conversion(src, fmt, source_id=source_id, run_id=run_id,
                          vehicle_length=vehicle_length, limits=limits).batches()


def convert_to_parquet(src: Path, dst: Path, *, source_id: str | None = None, run_id: str | None = None,
                       fmt: str | None = None, vehicle_length: float = DEFAULT_VEHICLE_LENGTH_M,
                       limits: ReadLimits | None = None, compact: bool = False,
                       work_file: bool = False, reuse: bool = False) -> ConversionReport:
    """Validate ``src`` and write it as Parquet in ``contract.SCHEMA``; nothing is written on failure.

    The output goes to a temporary file next to ``dst`` and is renamed onto ``dst`` only when the
    whole input passed, so ``dst`` never holds half a submission.

    Args:
        src: the trajectory file (any accepted format).
        dst: the Parquet file to write.
        source_id: set every row's ``source_id``.
        run_id: set every row's ``run_id``.
        fmt: force one of ``wavebench.pipeline.formats.FORMATS``; detected when None.
        vehicle_length: [m] used for gaps derived from positions.
        limits: line and size limits (``ReadLimits.of(settings)``); the defaults when None.
        compact: write the compact form (``wavebench.core.compact``, values at their declared
            precision; about a tenth of the size). A file with a value the compact integers
            cannot hold (beyond +-999 km at 1 mm, say) is written plain instead.
        work_file: ``dst`` is read once on this disk and deleted (the handler's converted file):
            written plain without compression (:data:`WORK_OPTIONS`), which takes about a fifth
            less time than Snappy for twice the bytes.
        reuse: a compact Parquet file with every contract column and no other
            (:attr:`Conversion.compact_source`) is validated without writing anything, and when
            conversion would not have changed a value (:attr:`Conversion.reusable`) the report
            says ``reused`` and names ``src`` as its ``dst``: the caller reads ``src`` in its place
            (its ``source_id`` and ``run_id`` are the file's, not the arguments'). Otherwise it is
            converted as usual, in a second pass. Our simulator's files, as ``wavebench simulate``
            writes them, are reused: the server does not rewrite them.

    Returns:
        What was read and written.

    Raises:
        TrajectoryError: with every problem found (up to ``validate.MAX_PROBLEMS``).
    """
    dst = Path(dst)
    args = dict(source_id=source_id, run_id=run_id, vehicle_length=vehicle_length, limits=limits)
    if reuse:
        conversion = Conversion(src, fmt, **args)
        if conversion.compact_source and not conversion.altered:
            for _ in conversion.batches():  # validation only; raises TrajectoryError as a conversion would
                pass
            if conversion.reusable:
                return conversion.report(Path(src), reused=True)
    if compact:
        try:
            return _convert(Conversion(src, fmt, **args), dst, compact=True)
        except compact_form.OutOfRange:
            pass  # a value too large for the compact integers: the plain form holds any float
    return _convert(Conversion(src, fmt, **args), dst, compact=False,
                    options=WORK_OPTIONS if work_file else PARQUET_OPTIONS)


def _convert(conversion: Conversion, dst: Path, *, compact: bool, options: dict | None = None) -> ConversionReport:
    tmp = dst.with_name(f".{dst.name}.{uuid.uuid4().hex[:12]}.tmp")
    writer: pq.ParquetWriter | None = None

    def write(table: pa.Table) -> None:
        if compact:
            table = compact_form.encode(table)
        writer.write_table(table, row_group_size=ROW_GROUP_ROWS)

    try:
        if compact:
            writer = pq.ParquetWriter(tmp, COMPACT_SCHEMA, **COMPACT_OPTIONS)
        else:
            writer = pq.ParquetWriter(tmp, contract.SCHEMA, **(options or PARQUET_OPTIONS))
        group: list[pa.RecordBatch] = []  # batches gathered into row groups of ROW_GROUP_ROWS
        rows = 0
        for batch in conversion.batches():
            group.append(batch)
            rows += batch.num_rows
            if rows >= ROW_GROUP_ROWS:
                table = pa.Table.from_batches(group, contract.SCHEMA)
                full = rows - rows % ROW_GROUP_ROWS
                for start in range(0, full, ROW_GROUP_ROWS):
                    write(table.slice(start, ROW_GROUP_ROWS))
                group, rows = table.slice(full).to_batches(), rows - full
        if rows:
            write(pa.Table.from_batches(group, contract.SCHEMA))
        if compact:
            writer.add_key_value_metadata(compact_form.footer_metadata(contract.SCHEMA))
        writer.close()
        writer = None
        os.replace(tmp, dst)
    finally:
        if writer is not None:
            writer.close()
        tmp.unlink(missing_ok=True)
    return conversion.report(dst)
