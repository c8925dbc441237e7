"""Trajectory encodings compared: bytes per vehicle-sample and write time of each option.

Simulates ``i210-5lane-v1`` (``--duration``, default 900 s) once with the plain writer, then
re-writes its row groups with each candidate encoding (``wavebench.core.compact.CompactOptions``
and two float baselines) and prints, per option, bytes per vehicle-sample, the write time (encode
plus Parquet, one thread: the CPU time of the writing thread, best of ``--repeat``, which the
load of a shared machine disturbs less than wall time) and the size ratio against the plain
writer; the last line names the smallest option and the default (``compact.DEFAULT``).

Run: ``.venv/bin/python bench/bench_compact.py [--duration S] [--src plain.parquet] [--repeat N]``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from wavebench.core import compact
from wavebench.sim.run import simulate
from wavebench.sim.trajectory import PARQUET_SINK_SCHEMA, PARQUET_WRITE_OPTIONS

D = compact.DEFAULT
#: name -> options, or a float baseline ("plain": today's writer, "float32").
OPTIONS: dict[str, compact.CompactOptions | str] = {
    "plain float64 + snappy (today)": "plain",
    "float32 + byte-stream-split + zstd": "float32",
    "int32 time-major, PLAIN + zstd": replace(D, order="time", residuals=False, encoding="PLAIN"),
    "int32 time-major, delta + zstd": replace(D, order="time", residuals=False),
    "int32 vehicle-major, PLAIN + zstd": replace(D, residuals=False, encoding="PLAIN"),
    "int32 vehicle-major, byte-stream-split + zstd": replace(D, residuals=False, encoding="BYTE_STREAM_SPLIT"),
    "int32 vehicle-major, delta + zstd": replace(D, residuals=False),
    "int32 time-major, delta + differences + zstd": replace(D, order="time"),
    "int32 vehicle-major, delta + differences + zstd, all delta": replace(D, quiet_plain=False),
    "int32 vehicle-major, delta + differences + zstd, quiet ones PLAIN (default)": D,
    "int32 (no DECIMAL type, scale in footer), as default": "int32",
    "int64 vehicle-major, delta + differences + zstd, quiet ones PLAIN": replace(D, digits=18),
    "int32 vehicle-major, delta + differences + lz4 (all delta)": replace(D, compression="lz4", compression_level=None,
                                                                          quiet_plain=False),
    "int32 vehicle-major, delta + differences + snappy (all delta)": replace(
        D, compression="snappy", compression_level=None, quiet_plain=False),
    "int32 vehicle-major, delta + differences, no codec (all delta)": replace(
        D, compression="none", compression_level=None, quiet_plain=False),
    "int32 vehicle-major, delta + differences + zstd 3": replace(D, compression_level=3),
    "int32 vehicle-major, delta + differences + zstd 9": replace(D, compression_level=9),
}


def _float32(table: pa.Table) -> pa.Table:
    return pa.table({f.name: pc.cast(table[f.name], pa.float32()) if pa.types.is_floating(f.type) else table[f.name]
                     for f in table.schema})


def _int32(table: pa.Table) -> pa.Table:
    """The compact table with its decimal32 columns as plain int32 (the same integers)."""
    return pa.table({f.name: pa.Array.from_buffers(pa.int32(), len(table), table[f.name].combine_chunks().buffers()[:2],
                                                   null_count=table[f.name].null_count)
                     if pa.types.is_decimal(f.type) else table[f.name] for f in table.schema})


def write(groups: list[pa.Table], dst: Path, option: compact.CompactOptions | str) -> float:
    """Write ``groups`` (one row group each) to ``dst`` with ``option``; the thread's CPU seconds."""
    started = time.thread_time()
    schema = groups[0].schema
    if option == "plain":
        with pq.ParquetWriter(dst, schema, **PARQUET_WRITE_OPTIONS) as w:
            for g in groups:
                w.write_table(g)
    elif option == "float32":
        floats = [f.name for f in schema if pa.types.is_floating(f.type)]
        opts = {"compression": "zstd", "compression_level": 1, "store_schema": False,
                "use_dictionary": [n for n in schema.names if n not in floats],
                "column_encoding": dict.fromkeys(floats, "BYTE_STREAM_SPLIT")}
        with pq.ParquetWriter(dst, _float32(groups[0]).schema, **opts) as w:
            for g in groups:
                w.write_table(_float32(g))
    elif option == "int32":
        out_schema = _int32(compact.encode(groups[0].slice(0, 1))).schema
        opts = compact.parquet_options(compact.compact_schema(schema))
        with pq.ParquetWriter(dst, out_schema, **opts) as w:
            for g in groups:
                w.write_table(_int32(compact.encode(g)))
    else:
        out_schema = compact.compact_schema(schema, options=option)
        with pq.ParquetWriter(dst, out_schema, **compact.parquet_options(out_schema, option)) as w:
            for g in groups:
                w.write_table(compact.encode(g, options=option))
            w.add_key_value_metadata(compact.footer_metadata(schema, options=option))
    return time.thread_time() - started


def _as_sink(table: pa.Table) -> pa.Table:
    return pa.table({n: pc.dictionary_encode(table[n]) if pa.types.is_string(table.schema.field(n).type)
                     else table[n] for n in table.column_names}).cast(PARQUET_SINK_SCHEMA).unify_dictionaries()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=900.0, help="[s] I-210 simulated time")
    parser.add_argument("--src", type=Path, default=None, help="a plain trajectory file instead of simulating")
    parser.add_argument("--repeat", type=int, default=3, help="writes per option (best time kept)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="wavebench-bench-") as tmp:
        src = args.src
        if src is None:
            src = Path(tmp) / "plain.parquet"
            simulate("i210-5lane-v1", duration=args.duration, out=src, seed=0)
        f = pq.ParquetFile(src)
        # As the simulator's writer hands them over: strings as dictionaries.
        groups = [_as_sink(f.read_row_group(i)) for i in range(f.metadata.num_row_groups)]
        rows = sum(g.num_rows for g in groups)
        print(f"{src.name}: {rows:,} vehicle-samples in {len(groups)} row groups")
        sizes: dict[str, float] = {}
        base = None
        for name, option in OPTIONS.items():
            dst = Path(tmp) / "out.parquet"
            seconds = min(write(groups, dst, option) for _ in range(args.repeat))
            size = dst.stat().st_size
            base = base or size
            sizes[name] = size / rows
            print(f"{name:72s} {size / rows:6.2f} B/sample  {seconds:5.2f} s write  "
                  f"{base / size:5.1f}x smaller than plain")
        best = min(sizes, key=sizes.get)
        default = next(n for n, o in OPTIONS.items() if o == compact.DEFAULT)
        print(f"smallest: {best} ({sizes[best]:.2f} B/sample); default: {default} ({sizes[default]:.2f} B/sample)")


if __name__ == "__main__":
    main()
