"""Streaming trajectory files in the contract schema (``wavebench.core.trajectory.SCHEMA``).

Simulators hand over column chunks as they go; the writer buffers at most ``chunk_rows`` rows, so
an hour-long 5-lane run never sits in memory. The file is written under a temporary name in the
target directory and renamed into place only when the writer closes without an error, so a reader
never sees half a trajectory. Parquet or CSV is chosen by the file extension.

Parquet chunks are encoded on a background thread while the simulator computes the next chunk
(Arrow releases the GIL while it encodes), with at most one chunk in flight, so memory stays
bounded. String columns reach Parquet as Arrow dictionaries, which Parquet's dictionary pages
store as they are instead of hashing every row's string again. The Arrow schema is not stored in
the file: the column types come from Parquet's own logical types, which read back as exactly
``SCHEMA`` (plain ``string``, not ``dictionary<string>``), whatever the in-memory encoding was.

``compact=True`` writes the compact form instead (``wavebench.core.compact``: every float at its
declared precision as bit-packed integer deltas, rows by vehicle within each row group, zstd),
about a tenth of the plain size; the encoder thread does the conversion, so the simulator's
thread pays nothing for it, except for the last chunk, which the caller's thread converts (it
would wait for the encoder anyway) while the encoder writes the chunk before it.
:func:`read_table` reads both forms back as ``SCHEMA``.
"""

from __future__ import annotations

import os
import queue
import threading
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from wavebench.core import compact as compact_form
from wavebench.core import provenance as provenance_format
from wavebench.core.trajectory import SCHEMA, TIME_DECIMALS

#: The in-memory type of string columns on their way to Parquet.
DICTIONARY = pa.dictionary(pa.int32(), pa.string())

#: Parquet settings: snappy (as the pipeline writes, see ``wavebench.pipeline.readers.PARQUET_OPTIONS``)
#: is faster than zstd for a few percent more bytes. Dictionary-encoding float columns costs more
#: than it saves (they rarely repeat), while identifiers repeat on every row. Min/max statistics
#: are kept only on the columns a reader prunes row groups by (time, position, lane): every row
#: group holds nearly every vehicle and edge, so string statistics prune nothing, and computing
#: statistics on all columns takes about a third of the write time. Large write batches cut the
#: encoder's per-batch overhead (about a tenth of the write time at the default 1024 rows), and
#: ``store_schema=False`` keeps the dictionary encoding out of the file's schema (module docstring).
PARQUET_WRITE_OPTIONS: dict = {
    "compression": "snappy",
    "use_dictionary": [f.name for f in SCHEMA if pa.types.is_string(f.type)],
    "write_statistics": ["time_step", "x", "lane_id"],
    "write_batch_size": 1 << 16,
    "store_schema": False,
}

#: ``SCHEMA`` with its string columns dictionary-encoded: what the writer hands to Parquet.
PARQUET_SINK_SCHEMA = pa.schema(
    [pa.field(f.name, DICTIONARY, nullable=True) if pa.types.is_string(f.type) else f for f in SCHEMA]
)

#: The compact form's sink schema and Parquet settings (``wavebench.core.compact``).
COMPACT_SINK_SCHEMA = compact_form.compact_schema(PARQUET_SINK_SCHEMA)
COMPACT_WRITE_OPTIONS: dict = compact_form.parquet_options(COMPACT_SINK_SCHEMA)

#: File extensions the writer understands.
FORMATS = {".parquet": "parquet", ".pq": "parquet", ".csv": "csv"}


def dictionary_column(codes: np.ndarray, names: Sequence[str] | pa.Array) -> pa.DictionaryArray:
    """A dictionary-encoded string column from integer codes into ``names``; negative codes are nulls.

    No string is built or looked up per row: the codes become the dictionary's indices as they
    are, and the writer passes the dictionary on to Parquet.
    """
    codes = np.asarray(codes).astype(np.int32, copy=False)
    dictionary = names if isinstance(names, pa.Array) else pa.array(list(names), pa.string())
    mask = codes < 0
    # Slots under the validity mask are never looked up, so the -1 codes may stay in place.
    indices = pa.array(codes, mask=mask) if mask.any() else pa.array(codes)
    return pa.DictionaryArray.from_arrays(indices, dictionary)


def string_column(codes: np.ndarray, names: Sequence[str] | pa.Array) -> pa.Array:
    """:func:`dictionary_column` decoded into a plain ``string`` column."""
    return dictionary_column(codes, names).cast(pa.string())


def trajectory_format(path: str | os.PathLike) -> str:
    """``"parquet"`` or ``"csv"`` from the file extension; ValueError for anything else."""
    suffix = Path(path).suffix.lower()
    try:
        return FORMATS[suffix]
    except KeyError:
        raise ValueError(f"{path}: trajectory files end in .parquet or .csv, not {suffix or 'nothing'!r}") from None


@dataclass(frozen=True)
class _Encoded:
    """A chunk already in the compact form (the last one, converted by the caller's thread)."""

    table: pa.Table


class TrajectoryWriter:
    """Context manager streaming trajectory chunks to Parquet or CSV, atomically.

    Example::

        with TrajectoryWriter("run.parquet") as w:
            w.write({"time_step": t, "id": ids, "x": x, "speed": v})

    Columns missing from a chunk are written as nulls; float ``NaN`` becomes null; ``time_step``
    is rounded to 0.01 s. String columns may be given as strings or as Arrow dictionary arrays
    (see :func:`dictionary_column`). Unknown column names raise ``ValueError``. An error while
    encoding a chunk is raised by the next :meth:`write` or when the block ends.

    Args:
        path: destination; ``.parquet`` (:data:`PARQUET_WRITE_OPTIONS`) or ``.csv``.
        chunk_rows: rows buffered before a chunk is written (bounds the memory); one row group
            each.
        provenance: the run's ``wavebench.run`` record (:mod:`wavebench.core.provenance`): the
            Parquet footer's key-value metadata, or a CSV's first line.
        compact: Parquet in the compact form (:data:`COMPACT_WRITE_OPTIONS`, module docstring)
            instead of plain float64; ignored for CSV, which is always plain text. A value the
            compact integers cannot hold (beyond +-999 km at 1 mm, say) fails the write with
            ``wavebench.core.compact.OutOfRange``.
    """

    def __init__(self, path: str | os.PathLike, chunk_rows: int = 250_000,
                 provenance: Mapping[str, Any] | None = None, compact: bool = False) -> None:
        self.path = Path(path)
        self.provenance = dict(provenance) if provenance is not None else None
        self.format = trajectory_format(self.path)
        self.compact = bool(compact) and self.format == "parquet"
        self.chunk_rows = int(chunk_rows)
        self.rows = 0
        self._schema = PARQUET_SINK_SCHEMA if self.format == "parquet" else SCHEMA
        self._pending: list[pa.RecordBatch] = []
        self._pending_rows = 0
        self._tmp: Path | None = None
        self._sink = None
        self._file = None  # CSV: the open temporary file (the provenance line goes first)
        # Parquet only: chunks waiting for the encoder thread (one at most) and its first error.
        self._chunks: queue.Queue[pa.Table | _Encoded | None] | None = None
        self._encoder: threading.Thread | None = None
        self._error: BaseException | None = None

    def __enter__(self) -> TrajectoryWriter:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # A fresh name rather than a pre-created file (mkstemp): on ext4, a file that is truncated
        # and rewritten, as the writers do with an existing path, is flushed to disk on close,
        # which cost ~0.15 s per I-210 run.
        self._tmp = self.path.parent / f".{self.path.name}.{uuid.uuid4().hex}.tmp"
        if self.format == "parquet":
            if self.compact:
                self._sink = pq.ParquetWriter(self._tmp, COMPACT_SINK_SCHEMA, **COMPACT_WRITE_OPTIONS)
            else:
                self._sink = pq.ParquetWriter(self._tmp, PARQUET_SINK_SCHEMA, **PARQUET_WRITE_OPTIONS)
            self._chunks = queue.Queue(maxsize=1)
            self._encoder = threading.Thread(target=self._encode, name="trajectory-encoder", daemon=True)
            self._encoder.start()
        else:
            self._file = self._tmp.open("wb")
            if self.provenance is not None:
                self._file.write(provenance_format.csv_line(self.provenance))
            self._sink = pacsv.CSVWriter(self._file, SCHEMA)
        return self

    def write(self, columns: Mapping[str, np.ndarray | pa.Array | Sequence]) -> None:
        """Append rows given as equal-length columns (numpy arrays, Arrow arrays or lists)."""
        if self._sink is None:
            raise RuntimeError("TrajectoryWriter.write called outside its 'with' block")
        self._raise_encoder_error()
        unknown = set(columns) - set(SCHEMA.names)
        if unknown:
            raise ValueError(f"not trajectory columns: {', '.join(sorted(unknown))}")
        lengths = {len(c) for c in columns.values()}
        if len(lengths) > 1:
            raise ValueError(f"columns of one chunk differ in length: {sorted(lengths)}")
        n = lengths.pop() if lengths else 0
        if n == 0:
            return
        arrays = [self._column(field, columns.get(field.name), n) for field in self._schema]
        self._pending.append(pa.RecordBatch.from_arrays(arrays, schema=self._schema))
        self._pending_rows += n
        self.rows += n
        if self._pending_rows >= self.chunk_rows:
            self._flush()

    @staticmethod
    def _column(field: pa.Field, values, n: int) -> pa.Array:
        if values is None:
            return pa.nulls(n, field.type)
        if isinstance(values, pa.ChunkedArray):
            values = values.combine_chunks()
        if not isinstance(values, pa.Array):
            arr = np.asarray(values)
            if field.name == "time_step":
                arr = np.round(arr.astype(np.float64), TIME_DECIMALS)
            if arr.dtype.kind == "f":
                arr = arr.astype(np.float64, copy=False)
                # One sum tells whether there is any NaN at all (it propagates): most columns have
                # none and go over without a copy; an explicit mask costs half of from_pandas.
                if not np.isnan(arr.sum()):
                    return pa.array(arr, type=field.type)
                return pa.array(arr, type=field.type, mask=np.isnan(arr))
            values = pa.array(arr, type=pa.string() if field.type == DICTIONARY else field.type)
        if values.type == field.type:
            return values
        if field.type == DICTIONARY and not pa.types.is_dictionary(values.type):
            return pc.dictionary_encode(values.cast(pa.string()))
        return values.cast(field.type)

    def _flush(self, last: bool = False) -> None:
        if not self._pending:
            return
        table = pa.Table.from_batches(self._pending, schema=self._schema)
        self._pending = []
        self._pending_rows = 0
        if self._chunks is None:
            self._sink.write_table(table)
            return
        # Parquet keeps a column chunk dictionary-encoded only while its dictionary stays the
        # same, so the batches of one row group share one dictionary.
        self._raise_encoder_error()
        table = table.unify_dictionaries()
        if last and self.compact:
            table = _Encoded(compact_form.encode(table))
        self._chunks.put(table)

    def _encode(self) -> None:
        """Encoder thread: write queued tables until the ``None`` that ends the file."""
        while (table := self._chunks.get()) is not None:
            if self._error is None:
                try:
                    if isinstance(table, _Encoded):
                        table = table.table
                    elif self.compact:
                        table = compact_form.encode(table)
                    self._sink.write_table(table)
                except BaseException as exc:  # handed to the caller's thread, see _raise_encoder_error
                    self._error = exc

    def _raise_encoder_error(self) -> None:
        if self._error is not None:
            raise self._error

    def _stop_encoder(self) -> None:
        if self._encoder is not None:
            self._chunks.put(None)
            self._encoder.join()
            self._encoder = None

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        ok = False
        try:
            try:
                if exc_type is None:
                    self._flush(last=True)
            finally:
                self._stop_encoder()
                if self.format == "parquet" and self._error is None:
                    footer = compact_form.footer_metadata(SCHEMA) if self.compact else {}
                    if self.provenance is not None:
                        footer.update({k.decode(): v.decode()
                                       for k, v in provenance_format.parquet_metadata(self.provenance).items()})
                    if footer:
                        self._sink.add_key_value_metadata(footer)
                self._sink.close()
                if self._file is not None:
                    self._file.close()
            self._raise_encoder_error()
            ok = exc_type is None
        finally:
            self._sink = None
            if ok:
                os.replace(self._tmp, self.path)
            else:
                self._tmp.unlink(missing_ok=True)


def read_table(path: str | os.PathLike) -> pa.Table:
    """A trajectory file written by :class:`TrajectoryWriter` as an Arrow table in ``SCHEMA``.

    A compact Parquet file (``wavebench.core.compact``) is decoded to the plain columns, its rows
    back in time order (within a time step, by vehicle). CSV files start with the provenance
    line (``#wavebench.run {...}``), which this skips; with pandas, ``pd.read_csv(path,
    comment="#")`` does the same.
    """
    if trajectory_format(path) == "parquet":
        metadata = pq.read_metadata(path).metadata
        if compact_form.is_compact(metadata):
            plain = compact_form.decode(pq.read_table(path), metadata, order="time")
            return plain.select(SCHEMA.names).cast(SCHEMA)
        return pq.read_table(path, schema=SCHEMA)
    with open(path, "rb") as fh:
        skip = 1 if fh.read(1) == b"#" else 0
    return pacsv.read_csv(path, read_options=pacsv.ReadOptions(skip_rows=skip),
                          convert_options=pacsv.ConvertOptions(column_types=SCHEMA))
