"""Raw chunks of a trajectory file: the columns we read, as stored, with their row numbers.

Every reader streams: CSV through pyarrow's incremental reader, Parquet by record batches, XML by
``iterparse`` with each element cleared once read, so memory depends on the chunk size, not on
the file. CSV numbers are parsed as float64 directly; a block in which one does not parse is
read again as text, and XML values always stay text, so that validation can name the exact row
and column of a value that is not a number (``wavebench.pipeline.validate``).

Limits (``formats.ReadLimits``, from the settings, carried by the ``SourceSpec``) keep a hostile
file from taking unbounded memory or time: the longest line (CSV) or stretch without a complete
element (XML), the most bytes the file may decompress to, the most columns and rows, and (XML)
the deepest nesting. Each is checked as the file streams, and breaking one raises
``formats.LimitExceeded``, a rejection, at the chunk that breaks it.

A Parquet file in the compact form (``wavebench.core.compact``: values at their declared
precision, rows by vehicle within each row group) is read a row group at a time, decoded to the
plain columns and put back in time order (:func:`compact_spec` names its columns for the
readers); the row numbers stay those of the file.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, replace

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pcsv
import pyarrow.parquet as pq

from wavebench.core import compact
from wavebench.core import trajectory as contract
from wavebench.core.errors import Problem, TrajectoryError
from wavebench.pipeline.formats import (
    FCD_XML,
    PARQUET,
    SUMO_FORMATS,
    LimitExceeded,
    ReadLimits,
    SourceSpec,
    fcd_records,
    too_large,
    too_many_columns,
    too_many_rows,
)

#: Contract columns holding numbers; CSV parses them straight to float64 (lanes too, so that a
#: lane of 1.5 is reported as such by validation rather than as a parse failure).
_NUMERIC = frozenset(c.name for c in contract.COLUMNS if not pa.types.is_string(c.type))
#: Rows per chunk for Parquet and XML; CSV chunks are sized in bytes (about as many rows).
CHUNK_ROWS = 131_072
CSV_BLOCK_BYTES = 8 << 20  # [bytes] read per CSV block (~190 000 rows of 6 columns); memory follows it


def _too_long(file: str, line: int, limits: ReadLimits) -> LimitExceeded:
    return LimitExceeded(file, f"line {line} is longer than max_line_bytes = {limits.max_line_bytes} bytes")


def _long_line(block: bytes, start: int, end: int, cap: int) -> int:
    """Offset of the first line in ``block[start:end]`` longer than ``cap`` bytes, or -1.

    ``block[end]`` is a newline (or ``end`` the block's end). Each ``rfind`` jumps to the last
    newline within ``cap`` bytes, so two steps advance at least ``cap`` bytes: linear, with
    about ``2 * len(block) / cap`` calls.
    """
    p = start
    while end - p > cap:
        q = block.rfind(b"\n", p, p + cap + 1)
        if q < 0:
            return p
        p = q + 1
    return -1


@dataclass
class RawChunk:
    """A slice of the file.

    Attributes:
        table: the columns read, renamed to the contract's names (plus ``formats.SUMO_LANE``).
        rows: 1-based data row of each table row (header not counted; for XML the n-th
            ``<vehicle>`` record).
    """

    table: pa.Table
    rows: np.ndarray


class RowProblems:
    """Collects rows the CSV parser could not split into the header's number of fields.

    Attributes:
        first_row: data row number of the first line of the block being parsed.
        unnumbered: the parser ran multi-threaded and gave no row numbers.
    """

    def __init__(self, file: str) -> None:
        self.file = file
        self.problems: list[Problem] = []
        self.first_row = 1
        self.unnumbered = False
        self._found: list[Problem] = []

    def __call__(self, row: pcsv.InvalidRow) -> str:
        if row.number is None:
            self.unnumbered = True
        data_row = None if row.number is None else self.first_row + row.number - 1
        self._found.append(Problem(
            f"expected {row.expected_columns} fields, found {row.actual_columns}", self.file, data_row))
        return "skip"

    def start_block(self, first_row: int) -> None:
        self.first_row, self.unnumbered, self._found = first_row, False, []

    def commit(self) -> list[int]:
        """Keep the block's problems; returns the skipped rows' numbers, ascending."""
        self.problems.extend(self._found)
        return sorted(p.row for p in self._found if p.row is not None)


def _renamed(table: pa.Table, spec: SourceSpec) -> pa.Table:
    return table.rename_columns([spec.renames[n] for n in table.column_names])


def _lines(spec: SourceSpec) -> Iterator[bytes]:
    """The file in blocks of whole lines, header first.

    Blocks are cut at the last newline of each read so memory stays at about one block; pyarrow's
    own streaming reader reads ahead as fast as the disk allows, which on a slow consumer means
    the whole file in memory. A line running over several reads is collected as a list of
    pieces (linear, not re-joined per read) and is bounded by ``limits.max_line_bytes``.

    Raises:
        LimitExceeded: a line longer than ``limits.max_line_bytes``, or more than
            ``limits.max_decompressed_bytes`` in all.
    """
    limits = spec.limits
    file, cap = spec.path.name, limits.max_line_bytes
    raw = pa.OSFile(str(spec.path), "rb")
    stream = pa.CompressedInputStream(raw, "gzip") if spec.compression == "gzip" else raw
    pieces: list[bytes] = []  # the start of the current line, over earlier reads (no newline)
    pending = 0  # [bytes] in pieces
    line = 1  # number of the line pieces start (or the next block starts) with
    total = 0
    with stream:
        while True:
            block = stream.read(CSV_BLOCK_BYTES)
            total += len(block)
            if total > limits.max_decompressed_bytes:
                raise too_large(file, limits)
            if not block:
                if pieces:
                    yield b"".join(pieces)
                return
            first = block.find(b"\n")
            if first < 0:
                pending += len(block)
                if pending > cap:
                    raise _too_long(file, line, limits)
                pieces.append(block)
                continue
            if pending + first > cap:
                raise _too_long(file, line, limits)
            cut = block.rfind(b"\n")
            bad = _long_line(block, first + 1, cut, cap)
            if bad >= 0:
                raise _too_long(file, line + block.count(b"\n", 0, bad), limits)
            newlines = block.count(b"\n")
            tail = len(block) - cut - 1
            if tail > cap:
                raise _too_long(file, line + newlines, limits)
            data = b"".join([*pieces, block[: cut + 1]]) if pieces else block[: cut + 1]
            line += newlines
            pieces, pending = ([block[cut + 1:]], tail) if tail else ([], 0)
            yield data


def _parse(block: bytes, names: list[str], spec: SourceSpec, bad_rows: RowProblems, threads: bool,
           typed: bool) -> pa.Table:
    """One block as a table; numbers parsed as float64 when ``typed``, else everything as text."""
    def column_type(name: str) -> pa.DataType:
        return pa.float64() if typed and spec.renames[name] in _NUMERIC else pa.string()

    return pcsv.read_csv(
        pa.BufferReader(block),
        read_options=pcsv.ReadOptions(column_names=names, use_threads=threads),
        parse_options=pcsv.ParseOptions(delimiter=spec.delimiter, invalid_row_handler=bad_rows),
        convert_options=pcsv.ConvertOptions(
            column_types={name: column_type(name) for name in spec.renames},
            include_columns=list(spec.renames),
            strings_can_be_null=True,
            quoted_strings_can_be_null=True,
            null_values=[""],
        ),
    )


def _check_utf8(block: bytes, first_row: int, names: list[str], spec: SourceSpec) -> None:
    """Error path only: name the row and column of the first byte of ``block`` that is not UTF-8.

    Raises:
        TrajectoryError: the block is not UTF-8 text (pyarrow only says which column).
    """
    try:
        block.decode("utf-8")
    except UnicodeDecodeError as exc:
        line_start = block.rfind(b"\n", 0, exc.start) + 1
        field = block.count(spec.delimiter.encode(), line_start, exc.start)
        column = names[field] if field < len(names) else None
        row = first_row + block.count(b"\n", 0, exc.start)
        # Row and column go into the words: the problem stays "<file>: ..." like other decoding errors.
        where = f"row {row}" + (f", column {column!r}" if column else "")
        message = f"not UTF-8 text in {where}: byte 0x{block[exc.start]:02x} at offset {exc.start - line_start} of the row"
        raise TrajectoryError(f"{spec.path.name}: {message}", [Problem(message, spec.path.name)]) from None


def _csv_chunks(spec: SourceSpec, bad_rows: RowProblems) -> Iterator[RawChunk]:
    names: list[str] | None = None
    next_row = 1
    lines = 0  # lines after the header, blank ones included: a bomb of blank lines has no rows
    for block in _lines(spec):
        if names is None:
            block = block.removeprefix(b"\xef\xbb\xbf")
            while block.startswith(b"#"):  # comment lines before the header (provenance, notes)
                end = block.find(b"\n")
                block = b"" if end < 0 else block[end + 1:]
            end = block.find(b"\n")
            header, block = (block, b"") if end < 0 else (block[: end + 1], block[end + 1:])
            # pyarrow parses the header too, so quoting rules match the data's.
            names = pcsv.read_csv(pa.BufferReader(header), parse_options=pcsv.ParseOptions(
                delimiter=spec.delimiter)).column_names
            if len(names) > spec.limits.max_columns:
                raise too_many_columns(spec.path.name, len(names), spec.limits, names[spec.limits.max_columns])
        lines += block.count(b"\n")
        if lines > spec.limits.max_rows + 1:  # + 1: a last line without its newline
            raise LimitExceeded(spec.path.name, f"has more than max_rows = {spec.limits.max_rows} lines after the "
                                                "header (data rows, blank lines included)")
        if not block.strip():
            continue
        bad_rows.start_block(next_row)
        try:
            table = _parse(block, names, spec, bad_rows, threads=True, typed=True)
        except pa.ArrowInvalid:
            # Error path only: a text in a numeric column. Read the block as text, so that
            # validation names each such value's row and column.
            bad_rows.start_block(next_row)
            try:
                table = _parse(block, names, spec, bad_rows, threads=True, typed=False)
            except pa.ArrowInvalid:
                _check_utf8(block, next_row, names, spec)
                raise
        if bad_rows.unnumbered:
            # Error path only: parse the block again on one thread to learn the bad rows' numbers.
            bad_rows.start_block(next_row)
            table = _parse(block, names, spec, bad_rows, threads=False, typed=False)
        skipped = bad_rows.commit()
        rows = np.arange(next_row, next_row + table.num_rows, dtype=np.int64)
        for s in skipped:  # rows after a skipped one keep their own numbers
            rows[rows >= s] += 1
        next_row += table.num_rows + len(skipped)
        if next_row - 1 > spec.limits.max_rows:
            raise too_many_rows(spec.path.name, spec.limits)
        yield RawChunk(_renamed(table, spec), rows)


def compact_spec(spec: SourceSpec) -> SourceSpec:
    """``spec`` of a compact Parquet file with its difference columns read as their contract columns.

    ``formats.detect`` sees the stored names (``distance__minus__x``), which are no contract
    column; the footer record maps each to the column it holds. Any other spec is returned as is.
    """
    if spec.fmt != PARQUET:
        return spec
    metadata = pq.read_metadata(spec.path).metadata
    if not compact.is_compact(metadata):
        return spec
    try:
        record = compact.read_layout(metadata)
    except ValueError as exc:
        raise TrajectoryError(f"{spec.path.name}: {exc}", [Problem(str(exc), file=spec.path.name)]) from exc
    renames, ignored = dict(spec.renames), list(spec.ignored)
    for stored, entry in record["columns"].items():
        if stored in ignored and entry["column"] in contract.BY_NAME and entry["column"] not in renames.values():
            ignored.remove(stored)
            renames[stored] = entry["column"]
    return replace(spec, renames=renames, ignored=tuple(ignored))


def _compact_chunks(spec: SourceSpec, f: pq.ParquetFile) -> Iterator[RawChunk]:
    """A compact file's row groups, decoded and each put in time order (stably: by vehicle within a time).

    Text columns are read as dictionaries, so that putting the rows in order moves their
    indices, not their strings; they leave as plain strings.
    """
    metadata = f.metadata.metadata
    record = compact.read_layout(metadata)
    stored = f.schema_arrow.names
    wanted = [n for n in stored if n in spec.renames]
    # A difference column is read with its reference, whether or not that is read for itself.
    refs = {record["columns"].get(n, {}).get("minus") for n in wanted} - {None}
    columns = [n for n in stored if n in spec.renames or n in refs]
    missing = sorted(refs - set(stored))
    if missing:
        message = f"a difference column's reference is not in the file: {', '.join(missing)}"
        raise TrajectoryError(f"{spec.path.name}: {message}", [Problem(message, file=spec.path.name,
                                                                       column=missing[0])])
    texts = [n for n in columns if pa.types.is_string(f.schema_arrow.field(n).type)]
    next_row = 1
    with pq.ParquetFile(spec.path, pre_buffer=False, read_dictionary=texts) as g:
        for i in range(g.metadata.num_row_groups):
            raw = g.read_row_group(i, columns=columns)
            try:
                order = compact.time_order(raw)
                table = compact.decode(raw, record, take=order)
            except (ValueError, TypeError) as exc:  # a footer record that does not fit the columns
                message = f"not a readable compact trajectory ({exc})"
                raise TrajectoryError(f"{spec.path.name}: {message}",
                                      [Problem(message, file=spec.path.name)]) from exc
            table = table.select([spec.renames[n] for n in wanted])
            table = pa.table([c.cast(pa.string()) if pa.types.is_dictionary(c.type) else c for c in table.columns],
                             names=table.column_names)
            yield from _compact_rows(spec, table, order, next_row)
            next_row += table.num_rows


def _compact_rows(spec: SourceSpec, table: pa.Table, order: np.ndarray | None, next_row: int) -> Iterator[RawChunk]:
    """One decoded row group in chunks, each with the file's row numbers of its rows."""
    rows = np.arange(next_row, next_row + table.num_rows, dtype=np.int64)
    if order is not None:
        rows = rows[order]
    if next_row + table.num_rows - 1 > spec.limits.max_rows:  # more rows than the footer said
        raise too_many_rows(spec.path.name, spec.limits)
    for start in range(0, table.num_rows, CHUNK_ROWS):
        yield RawChunk(table.slice(start, CHUNK_ROWS), rows[start:start + CHUNK_ROWS])


def _parquet_chunks(spec: SourceSpec) -> Iterator[RawChunk]:
    next_row = 1
    # pre_buffer would read every row group's bytes ahead: the whole file in memory.
    with pq.ParquetFile(spec.path, pre_buffer=False) as f:
        if f.metadata.num_rows > spec.limits.max_rows:
            raise too_many_rows(spec.path.name, spec.limits, f.metadata.num_rows)
        if spec.fmt == PARQUET and compact.is_compact(f.metadata.metadata):
            yield from _compact_chunks(spec, f)
            return
        for batch in f.iter_batches(batch_size=CHUNK_ROWS, columns=list(spec.renames)):
            rows = np.arange(next_row, next_row + batch.num_rows, dtype=np.int64)
            next_row += batch.num_rows
            if next_row - 1 > spec.limits.max_rows:  # more rows than the footer said
                raise too_many_rows(spec.path.name, spec.limits)
            yield RawChunk(_renamed(pa.Table.from_batches([batch]), spec), rows)


def _xml_chunks(spec: SourceSpec) -> Iterator[RawChunk]:
    names = list(spec.renames)
    attrs = [n.removeprefix("vehicle_") for n in names if n != "timestep_time"]
    value_names = [n for n in names if n != "timestep_time"]
    columns: dict[str, list[str | None]] = {name: [] for name in names}
    times = columns["timestep_time"]
    next_row = 1

    def take(n: int) -> RawChunk:
        """The first ``n`` rows collected, as a chunk; the rest stay for the next one."""
        nonlocal next_row
        table = pa.table({spec.renames[name]: pa.array(col[:n], pa.string()) for name, col in columns.items()})
        for col in columns.values():
            del col[:n]
        next_row += n
        return RawChunk(table, np.arange(next_row - n, next_row, dtype=np.int64))

    for records in fcd_records(spec.path, spec.compression, spec.limits):
        times.extend(time for time, _ in records)
        for name, attr in zip(value_names, attrs, strict=True):
            columns[name].extend(a.get(attr) for _, a in records)
        while len(times) >= CHUNK_ROWS:
            yield take(CHUNK_ROWS)
    if times:
        yield take(len(times))


def _vehicles_counted(chunks: Iterator[RawChunk], spec: SourceSpec) -> Iterator[RawChunk]:
    """``chunks``, refused at the first one that brings the distinct ids past ``max_vehicles``.

    Only each chunk's distinct ids go through Python (a real file has a few thousand in all).
    """
    limit = spec.limits.max_vehicles
    seen: set[str] = set()
    for chunk in chunks:
        if "id" in chunk.table.column_names:
            ids = chunk.table.column("id").combine_chunks()
            if not pa.types.is_string(ids.type):
                ids = ids.cast(pa.string())
            distinct = pc.unique(ids).drop_null().to_pylist()  # in order of first appearance
            new = [v for v in distinct if v not in seen]
            if len(seen) + len(new) > limit:
                culprit = new[limit - len(seen)]
                row = int(chunk.rows[pc.index(ids, culprit).as_py()])
                column = spec.source_names.get("id", "id")
                raise LimitExceeded(spec.path.name, f"has more than max_vehicles = {limit} distinct vehicle ids "
                                                    f"(vehicle {culprit!r} is one too many)", row, column)
            seen.update(new)
        yield chunk


def iter_raw(spec: SourceSpec, bad_rows: RowProblems) -> Iterator[RawChunk]:
    """Stream the file of ``spec`` as raw chunks.

    Args:
        spec: what the file is (``formats.detect``).
        bad_rows: receives CSV rows with the wrong number of fields (they are skipped).

    Raises:
        LimitExceeded: the file breaks one of ``spec.limits`` (``max_vehicles`` counted here).
        TrajectoryError: an XML root other than ``<fcd-export>``, or a DOCTYPE.
        xml.parsers.expat.ExpatError: malformed XML (the caller turns it into a problem).
        pyarrow.ArrowInvalid: a CSV the parser cannot read at all.
        zlib.error, EOFError, OSError: damaged compression (``formats.DECODE_ERRORS``).
    """
    if spec.fmt == FCD_XML:
        chunks = _xml_chunks(spec)
    elif spec.fmt == PARQUET or (spec.fmt in SUMO_FORMATS and spec.fmt.endswith(PARQUET)):
        chunks = _parquet_chunks(spec)
    else:
        chunks = _csv_chunks(spec, bad_rows)
    yield from _vehicles_counted(chunks, spec)
