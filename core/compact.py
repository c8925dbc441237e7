"""The compact form of a trajectory file: values stored at their declared precision.

A plain trajectory file (``wavebench.core.trajectory.SCHEMA``) stores every float column as
float64: 94 bytes per vehicle-sample for the simulator's I-210 run. The compact form stores each
float column at its declared precision (``Column.decimals``: 1 mm, 1 mm/s, 0.1 mm/s^2, 0.01 s)
as a Parquet ``DECIMAL`` held in integers, so that the integers' deltas can be bit-packed:

* every float column becomes ``decimal(9, decimals)`` (``INT32`` in the file; +-999 km at 1 mm),
  encoded with ``DELTA_BINARY_PACKED``; integers and strings stay as they are (dictionary-encoded strings);
* within each row group the rows go vehicle by vehicle, each vehicle's in time order, so that
  consecutive values of a column belong to one vehicle one step apart and their deltas are small;
* columns the contract nearly repeats are stored as an exact integer difference from the column
  they follow, under a name that says so: ``distance`` as ``distance__minus__x`` (constant along
  a vehicle), ``realized_accel`` as ``realized_accel__minus__target_accel_with_noise_with_failsafe``
  (zero unless the fail-safe or a stop intervened), ... (:data:`RESIDUALS`). A reference that is
  null counts as 0; the difference is null exactly where the column is;
* zstd on top.

The footer's key-value metadata holds :data:`FORMAT_KEY` (a JSON record of the stored columns),
which tells a compact file from a plain one (:func:`is_compact`). DECIMAL is a logical type every
Parquet reader knows, so DuckDB and pandas read the stored columns as exact decimals; only the
``__minus__`` columns need the addition that :func:`decode` (Arrow) and :func:`sql_select`
(DuckDB) do. ``docs/trajectory-format.md`` documents the form for users.

This module is pure: Arrow tables in, Arrow tables (or SQL text) out; no file is opened here.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from wavebench.core import trajectory as contract

#: Footer key-value metadata key of a compact file; its value is the JSON of :func:`layout`.
FORMAT_KEY = "wavebench.compact"
#: Version of the compact form, in the footer record.
FORMAT_VERSION = 1

#: Columns stored as their exact difference from another column of the same unit and precision:
#: ``column -> reference``. A reference is never itself stored as a difference.
RESIDUALS: dict[str, str] = {
    "distance": "x",
    "relative_position": "x",
    "realized_accel": "target_accel_with_noise_with_failsafe",
    "target_accel_with_noise_no_failsafe": "target_accel_with_noise_with_failsafe",
    "target_accel_no_noise_with_failsafe": "target_accel_no_noise_no_failsafe",
}

#: Columns that change seldom along a vehicle (besides the differences); see ``CompactOptions.quiet_plain``.
QUIET: tuple[str, ...] = ("time_step", "y", "road_grade")

#: Separator of a difference column's stored name: ``distance__minus__x``.
MINUS = "__minus__"


class OutOfRange(ValueError):
    """A value too large for its column's compact integer (more digits at its precision than it holds)."""


@dataclass(frozen=True)
class CompactOptions:
    """How a table is made compact (the choices ``bench/bench_compact.py`` measures).

    Attributes:
        order: ``"vehicle"`` (rows by vehicle, then time, within each table written) or
            ``"time"`` (as given).
        residuals: store :data:`RESIDUALS` as differences.
        digits: 9 (``INT32`` in the file: +-999 km at 1 mm, smaller and faster) or 18 (``INT64``).
        encoding: Parquet encoding of the integer columns (``DELTA_BINARY_PACKED``,
            ``BYTE_STREAM_SPLIT`` or ``PLAIN``).
        quiet_plain: write the :data:`QUIET` columns and the differences ``PLAIN`` whatever
            ``encoding`` says: long runs of one value (a lane's ``y``, a flat road's grade, a
            difference that is 0) or of one step (a vehicle's ``time_step``), which zstd
            squeezes as well as delta coding does, at a fraction of its CPU time.
        compression: Parquet compression codec.
        compression_level: codec level (None: the codec's default).
    """

    order: str = "vehicle"
    residuals: bool = True
    digits: int = 9
    encoding: str = "DELTA_BINARY_PACKED"
    quiet_plain: bool = True
    compression: str = "zstd"
    compression_level: int | None = 1


DEFAULT = CompactOptions()


def stored_name(name: str, options: CompactOptions = DEFAULT) -> str:
    """The name a contract column is stored under in the compact form."""
    ref = RESIDUALS.get(name) if options.residuals else None
    return name if ref is None else f"{name}{MINUS}{ref}"


def _decimal_type(decimals: int, digits: int) -> pa.DataType:
    return pa.decimal64(18, decimals) if digits == 18 else pa.decimal32(9, decimals)


def compact_schema(schema: pa.Schema, decimals: Mapping[str, int] | None = None,
                   options: CompactOptions = DEFAULT) -> pa.Schema:
    """The schema a plain ``schema`` is written with in the compact form.

    Args:
        schema: the plain schema (``contract.SCHEMA``, or it plus extra columns; string columns
            may be dictionaries).
        decimals: declared decimals of float columns beyond the contract's (``contract.DECIMALS``);
            a float column without any stays float64.
        options: the encoding choices.
    """
    known = {**contract.DECIMALS, **(decimals or {})}
    fields = []
    for f in schema:
        if pa.types.is_floating(f.type) and f.name in known:
            fields.append(pa.field(stored_name(f.name, options), _decimal_type(known[f.name], options.digits)))
        else:
            fields.append(f)
    return pa.schema(fields)


def layout(schema: pa.Schema, decimals: Mapping[str, int] | None = None,
           options: CompactOptions = DEFAULT) -> dict:
    """The footer record of a compact file written from the plain ``schema``.

    ``columns`` maps every stored column name to ``{"column": contract name, "decimals": d,
    "minus": reference or null}`` (``decimals`` null for a column stored as it is).
    """
    known = {**contract.DECIMALS, **(decimals or {})}
    columns = {}
    for f in schema:
        d = known.get(f.name) if pa.types.is_floating(f.type) else None
        ref = RESIDUALS.get(f.name) if options.residuals and d is not None else None
        columns[stored_name(f.name, options) if d is not None else f.name] = {
            "column": f.name, "decimals": d, "minus": ref}
    return {"version": FORMAT_VERSION, "order": options.order, "columns": columns}


def footer_metadata(schema: pa.Schema, decimals: Mapping[str, int] | None = None,
                    options: CompactOptions = DEFAULT) -> dict[str, str]:
    """Key-value metadata to add to a compact file's footer (``ParquetWriter.add_key_value_metadata``)."""
    return {FORMAT_KEY: json.dumps(layout(schema, decimals, options), separators=(",", ":"))}


def parquet_options(schema: pa.Schema, options: CompactOptions = DEFAULT) -> dict:
    """``pyarrow.parquet.ParquetWriter`` keyword arguments for a compact ``schema`` (:func:`compact_schema`).

    Decimal columns are written as integers with ``options.encoding`` (no dictionary: their
    values rarely repeat); strings and integers keep the dictionary, which run-length codes the
    long runs of one vehicle's rows. Statistics only on the columns a reader prunes row groups by.
    """
    numeric = [f.name for f in schema if pa.types.is_decimal(f.type)]
    out = {
        "compression": options.compression,
        "use_dictionary": [f.name for f in schema if f.name not in numeric],
        "store_decimal_as_integer": True,
        "write_statistics": [n for n in ("time_step", "x", "lane_id") if n in schema.names],
        "write_batch_size": 1 << 16,
        "store_schema": False,
    }
    if options.compression_level is not None:
        out["compression_level"] = options.compression_level
    if options.encoding != "PLAIN":
        out["column_encoding"] = {
            name: "PLAIN" if options.quiet_plain and (name in QUIET or MINUS in name) else options.encoding
            for name in numeric}
    return out


def is_compact(metadata: Mapping[bytes, bytes] | Mapping[str, str] | None) -> bool:
    """Whether Parquet footer key-value ``metadata`` (``FileMetaData.metadata``) marks a compact file."""
    if not metadata:
        return False
    return FORMAT_KEY in metadata or FORMAT_KEY.encode() in metadata


def read_layout(metadata: Mapping[bytes, bytes] | Mapping[str, str]) -> dict:
    """The footer record of a compact file (:func:`layout`).

    Raises:
        ValueError: there is none, or it is not a record of this version (a hostile footer).
    """
    raw = None
    if metadata:
        raw = metadata.get(FORMAT_KEY.encode()) or metadata.get(FORMAT_KEY)  # type: ignore[call-overload]
    if raw is None:
        raise ValueError("not a compact trajectory file: no wavebench.compact footer record")
    record = json.loads(raw)
    if not isinstance(record, dict) or record.get("version") != FORMAT_VERSION:
        version = record.get("version") if isinstance(record, dict) else None
        raise ValueError(f"compact trajectory version {version!r}; this reader knows {FORMAT_VERSION}")
    columns = record.get("columns")
    if not isinstance(columns, dict) or not all(
            isinstance(e, dict) and isinstance(e.get("column"), str)
            and (e.get("decimals") is None or isinstance(e.get("decimals"), int))
            and (e.get("minus") is None or isinstance(e.get("minus"), str)) for e in columns.values()):
        raise ValueError("the wavebench.compact footer record does not describe its columns")
    return record


# -- encoding -------------------------------------------------------------------------------------


def _bound(digits: int) -> int:
    return 10**digits - 1


def _units(values: pa.Array | pa.ChunkedArray, decimals: int, digits: int) -> tuple[np.ndarray, np.ndarray | None]:
    """Float values as integers of ``10**-decimals`` (rounded half to even) and their null mask.

    Raises:
        OutOfRange: a value needs more than ``digits`` digits, or is not finite.
    """
    if isinstance(values, pa.ChunkedArray):
        values = values.combine_chunks()
    if values.type != pa.float64():
        values = values.cast(pa.float64())
    floats, mask = _float64_view(values)
    scaled = np.multiply(floats, 10.0**decimals)
    np.rint(scaled, out=scaled)
    if mask is not None:
        scaled[mask] = 0.0
    bound = _bound(digits)
    if len(scaled) and not (scaled.min() >= -bound and scaled.max() <= bound):  # NaN fails too
        raise OutOfRange(f"values beyond {digits} digits at {decimals} decimals, or not finite")
    return scaled.astype(np.int32 if digits <= 9 else np.int64), mask


def _float64_view(values: pa.Array) -> tuple[np.ndarray, np.ndarray | None]:
    """A float64 array's values (zero-copy; arbitrary under nulls) and its null mask (None: no nulls).

    Read from the buffers directly: ``to_numpy`` of an array with nulls goes through a NaN-filling
    copy that costs more than the rest of the encoding.
    """
    n, offset = len(values), values.offset
    validity, data = values.buffers()[:2]
    floats = np.frombuffer(data, dtype=np.float64, count=offset + n)[offset:]
    if not values.null_count:
        return floats, None
    bits = np.unpackbits(np.frombuffer(validity, dtype=np.uint8), count=offset + n, bitorder="little")
    return floats, bits[offset:] == 0


def _decimal_array(units: np.ndarray, mask: np.ndarray | None, type_: pa.DataType) -> pa.Array:
    validity = None
    nulls = 0
    if mask is not None and mask.any():
        validity = pa.array(~mask).buffers()[1]
        nulls = int(mask.sum())
    return pa.Array.from_buffers(type_, len(units), [validity, pa.py_buffer(np.ascontiguousarray(units))],
                                 null_count=nulls)


def _vehicle_order(table: pa.Table) -> np.ndarray | None:
    """Row indices putting ``table`` in (vehicle, time) order, or None when it already is."""
    ids = table.column("id").combine_chunks() if "id" in table.column_names else None
    if ids is None or len(ids) < 2:
        return None
    codes = (ids if pa.types.is_dictionary(ids.type) else pc.dictionary_encode(ids)).indices
    if codes.null_count:  # (fill_null costs ~100 ns a row even without nulls: only when needed)
        codes = codes.fill_null(-1)
    codes = codes.to_numpy(zero_copy_only=False)
    times = table.column("time_step").to_numpy() if "time_step" in table.column_names else None
    if times is None:
        order = np.argsort(codes, kind="stable")
    elif np.all(times[1:] >= times[:-1]):
        order = np.argsort(codes, kind="stable")  # time-major input: a stable sort by vehicle suffices
    else:
        order = np.lexsort((times, codes))
    return order


def encode(table: pa.Table, decimals: Mapping[str, int] | None = None,
           options: CompactOptions = DEFAULT) -> pa.Table:
    """A plain trajectory ``table`` in the compact form (:func:`compact_schema`); no metadata attached.

    Raises:
        OutOfRange: a value does not fit its column's integer at its precision.
    """
    known = {**contract.DECIMALS, **(decimals or {})}
    order = _vehicle_order(table) if options.order == "vehicle" else None
    units: dict[str, tuple[np.ndarray, np.ndarray | None]] = {}
    schema = compact_schema(table.schema, decimals, options)
    arrays = []
    for f, out in zip(table.schema, schema, strict=True):
        column = table.column(f.name)
        if not pa.types.is_decimal(out.type):
            arrays.append(column if order is None else column.take(order))
            continue
        if f.name not in units:
            units[f.name] = _units(column, known[f.name], options.digits)
        values, mask = units[f.name]
        ref = RESIDUALS.get(f.name) if options.residuals else None
        if ref is not None and ref in table.column_names:
            if ref not in units:
                units[ref] = _units(table.column(ref), known[ref], options.digits)
            values = values - units[ref][0]  # a null reference holds 0 (see _units)
            bound = _bound(options.digits)
            if len(values) and not (values.min() >= -bound and values.max() <= bound):
                raise OutOfRange(f"{f.name} minus {ref} needs more than {options.digits} digits")
        elif ref is not None:
            raise ValueError(f"{f.name} is stored as its difference from {ref}, which the table lacks")
        if order is not None:  # integers permute faster than Arrow columns are taken
            values, mask = values[order], None if mask is None else mask[order]
        arrays.append(_decimal_array(values, mask, out.type))
    return pa.Table.from_arrays(arrays, schema=schema)


# -- decoding -------------------------------------------------------------------------------------


def _decimal_units(values: pa.Array | pa.ChunkedArray) -> tuple[np.ndarray, np.ndarray | None]:
    """The integers behind a decimal column (any width) and its null mask."""
    if isinstance(values, pa.ChunkedArray):
        values = values.combine_chunks()
    width = values.type.bit_width
    raw = np.frombuffer(values.buffers()[1], dtype=np.int64 if width >= 64 else np.int32)
    step = width // 64 if width >= 64 else 1  # decimal128: the low word of each little-endian pair
    start = values.offset * step
    ints = raw[start:start + len(values) * step:step].astype(np.int64)
    mask = values.is_null().to_numpy(zero_copy_only=False) if values.null_count else None
    return ints, mask


def time_order(table: pa.Table) -> np.ndarray | None:
    """Row indices putting a compact ``table`` in time order (stably: by vehicle within a time),
    or None when it is in time order already (or has no ``time_step``)."""
    if "time_step" not in table.column_names or table.num_rows < 2:
        return None
    column = table.column("time_step")
    times = _decimal_units(column)[0] if pa.types.is_decimal(column.type) else column.to_numpy()
    if np.all(times[1:] >= times[:-1]):
        return None
    return np.argsort(times, kind="stable")


def decode(table: pa.Table, metadata: Mapping[bytes, bytes] | Mapping[str, str] | dict | None = None,
           *, order: str | None = None, take: np.ndarray | None = None) -> pa.Table:
    """A compact table back in the plain form: contract names and float64 columns.

    Args:
        table: columns as read from a compact file (any subset that includes the references of
            the difference columns read).
        metadata: the file's footer metadata, or its parsed record (:func:`layout`); when None,
            names and types tell (``__minus__`` names, decimal columns).
        order: ``"time"`` re-orders the rows by time, keeping each time's rows in vehicle order
            (the plain writers' order, which the converter needs); None keeps the stored order.
        take: row indices to put the rows in (:func:`time_order`'s), instead of ``order``.

    Float values come back as the nearest float64 to ``units / 10**decimals``; the plain file's
    values are within half a unit of them.
    """
    if metadata is None:
        record = None
    elif isinstance(metadata, dict) and "columns" in metadata:
        record = metadata
    else:
        record = read_layout(metadata)
    columns = record["columns"] if record else {}
    if take is None and order == "time":
        take = time_order(table)
    units: dict[str, tuple[np.ndarray, np.ndarray | None, int]] = {}
    plan: list[tuple[str, str, str | None]] = []  # (stored, contract name, reference)
    for name in table.column_names:
        entry = columns.get(name)
        if entry is not None:
            plan.append((name, entry["column"], entry["minus"]))
        elif MINUS in name:
            column, ref = name.split(MINUS, 1)
            plan.append((name, column, ref))
        else:
            plan.append((name, name, None))
    for stored, _, _ in plan:
        column = table.column(stored)
        if pa.types.is_decimal(column.type):
            ints, mask = _decimal_units(column)
            if take is not None:  # integers permute faster than Arrow columns are taken
                ints, mask = ints[take], None if mask is None else mask[take]
            units[stored] = (ints, mask, column.type.scale)
    fields, arrays = [], []
    for stored, name, ref in plan:
        column = table.column(stored)
        if stored not in units:
            fields.append(table.schema.field(stored).with_name(name))
            arrays.append(column if take is None else column.take(take))
            continue
        ints, mask, scale = units[stored]
        if ref is not None:
            if ref not in units:
                raise ValueError(f"{stored} needs its reference column {ref} to be read too")
            ref_ints, ref_mask, _ = units[ref]
            ints = ints + (ref_ints if ref_mask is None else np.where(ref_mask, 0, ref_ints))
        floats = ints / 10.0**scale
        fields.append(pa.field(name, pa.float64()))
        arrays.append(pa.array(floats, pa.float64(), mask=mask))
    return pa.Table.from_arrays(arrays, schema=pa.schema(fields))


def plain_schema(schema: pa.Schema, metadata: Mapping[bytes, bytes] | Mapping[str, str] | None = None) -> pa.Schema:
    """The plain schema a compact file's ``schema`` decodes to (names and float64 types)."""
    return decode(schema.empty_table(), metadata).schema


def sql_from(path: str | Path) -> str:
    """A DuckDB ``FROM`` item reading the Parquet file bound to its one ``?`` in the plain form:
    ``read_parquet(?)`` for a plain file, a sub-query of :func:`sql_select` for a compact one.

    ``con.execute(f"SELECT min(x) FROM {sql_from(path)}", [str(path)])``.
    """
    meta = pq.read_metadata(str(path))
    if not is_compact(meta.metadata):
        return "read_parquet(?)"
    schema = meta.schema.to_arrow_schema().with_metadata(meta.metadata or {})
    return f"(SELECT {sql_select(schema)} FROM read_parquet(?))"


def sql_select(schema: pa.Schema) -> str:
    """DuckDB select list turning a compact file's columns into the plain ones, as DOUBLE.

    ``SELECT {sql_select(schema)} FROM read_parquet('run.parquet')`` gives the plain columns
    (difference columns added to their references in exact decimal arithmetic, then cast).
    A plain ``schema`` gives ``*``.
    """
    if not any(pa.types.is_decimal(f.type) for f in schema):
        return "*"
    names = set(schema.names)
    items = []
    for f in schema:
        if not pa.types.is_decimal(f.type):
            items.append(_quote(f.name))
            continue
        if MINUS in f.name:
            name, ref = f.name.split(MINUS, 1)
            if ref not in names:
                raise ValueError(f"{f.name} needs its reference column {ref}")
            expr = f"CAST({_quote(f.name)} + coalesce({_quote(ref)}, 0) AS DOUBLE)"
        else:
            name, expr = f.name, f"CAST({_quote(f.name)} AS DOUBLE)"
        items.append(f"{expr} AS {_quote(name)}")
    return ", ".join(items)


def _quote(name: str) -> str:
    return '"' + name.replace('"', '""') + '"'
