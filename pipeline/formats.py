"""Trajectory file formats: which one a file is, and how its columns map onto the contract.

Detection has two stages. The file name's extension, when it is one we know, tells the container
(``.csv``/``.csv.gz``/``.txt`` → CSV, ``.parquet``/``.pq`` → Parquet, ``.xml``/``.xml.gz`` →
XML); otherwise the first bytes do (``PAR1`` → Parquet, ``<`` → XML, anything else → CSV;
gzip compression is recognised by its magic bytes either way). The content then tells the
dialect: a CSV header or Parquet schema with ``timestep_time``/``vehicle_id`` is SUMO FCD
output, anything else is our own contract (``wavebench.core.trajectory``, aliases accepted); an XML file
must have SUMO's ``<fcd-export>`` root.

A file that cannot be decoded (damaged gzip, invalid XML, bytes that are not text) is the
submitter's mistake: every such error (``DECODE_ERRORS``) becomes a ``TrajectoryError`` naming the
file, so the run is rejected rather than retried. ``ReadLimits`` bound what a file may take.

SUMO FCD XML is read by expat directly (:func:`fcd_records`), not through ElementTree: no tree is
built, every element's depth is counted, and a DOCTYPE is refused the moment it starts, before any
entity it declares could expand (billion laughs) or be fetched (``SYSTEM "file:///etc/passwd"``).
SUMO never writes one.
"""

from __future__ import annotations

import gzip
import time
import xml.etree.ElementTree as ET
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import BinaryIO
from xml.parsers import expat

import pyarrow as pa
import pyarrow.parquet as pq

from wavebench.core import trajectory as contract
from wavebench.core.errors import Problem, TrajectoryError
from wavebench.pipeline.settings import (
    MAX_COLUMNS,
    MAX_DECOMPRESSED_BYTES,
    MAX_LINE_BYTES,
    MAX_ROWS,
    MAX_RUN_S,
    MAX_TIME_STEPS,
    MAX_VEHICLES,
    MAX_XML_DEPTH,
    PipelineSettings,
)

#: Format names accepted by ``fmt=`` and written into conversion reports.
CSV, PARQUET = "csv", "parquet"
FCD_XML, FCD_CSV, FCD_PARQUET = "sumo-fcd-xml", "sumo-fcd-csv", "sumo-fcd-parquet"
FORMATS: tuple[str, ...] = (CSV, PARQUET, FCD_XML, FCD_CSV, FCD_PARQUET)
SUMO_FORMATS = frozenset({FCD_XML, FCD_CSV, FCD_PARQUET})
#: Shorter names accepted for ``fmt=`` as well.
FORMAT_ALIASES: dict[str, str] = {"csv.gz": CSV, "pq": PARQUET, "xml": FCD_XML, "fcd-xml": FCD_XML,
                                  "fcd-csv": FCD_CSV, "fcd-parquet": FCD_PARQUET}

#: Internal column holding SUMO's lane id (``edge_2``) until it is split into edge and lane.
SUMO_LANE = "_sumo_lane"

#: Internal column holding SUMO's ``leaderSpeed`` until it becomes the leader's relative speed.
SUMO_LEADER_SPEED = "_sumo_leader_speed"

#: SUMO FCD columns (as SUMO names them in CSV and Parquet; the XML attributes without the
#: ``timestep_``/``vehicle_`` prefix) and where they go in the contract. Everything else SUMO
#: writes (angle, kilometrage ``distance``, signals, ...) is ignored. SUMO writes the leader
#: attributes with ``--fcd-output.max-leader-distance D``: its own leader within D metres along
#: the route, across edges and junctions, with the bumper-to-bumper gap (``""``, -1, -1 when
#: there is none).
FCD_RENAMES: dict[str, str] = {
    "timestep_time": "time_step",
    "vehicle_id": "id",
    "vehicle_x": "x",
    "vehicle_y": "y",
    "vehicle_speed": "speed",
    "vehicle_pos": "relative_position",
    "vehicle_lane": SUMO_LANE,
    "vehicle_edge": "edge_id",  # mesoscopic output has edges, not lanes
    "vehicle_slope": "road_grade",  # degrees in SUMO; converted to a grade later
    "vehicle_type": "vehicle_type",
    "vehicle_acceleration": "realized_accel",
    "vehicle_odometer": "distance",
    "vehicle_leaderID": "leader_id",
    "vehicle_leaderGap": "headway",
    "vehicle_leaderSpeed": SUMO_LEADER_SPEED,
}

_GZIP_MAGIC = b"\x1f\x8b"
_PARQUET_MAGIC = b"PAR1"
_SNIFF_BYTES = 1 << 17  # room for a provenance line (at most 64 KiB) before the header
_DELIMITERS = (",", ";", "\t")

#: Errors of decoding a submitter's file: damaged gzip (``zlib.error``; ``gzip.BadGzipFile`` and
#: pyarrow's ``CompressedInputStream`` raise ``OSError``; a truncated stream ``EOFError``), text that
#: is not UTF-8, malformed XML, a CSV pyarrow cannot parse.
DECODE_ERRORS: tuple[type[BaseException], ...] = (
    zlib.error, EOFError, OSError, UnicodeDecodeError, ET.ParseError, expat.ExpatError, pa.ArrowInvalid)


def decode_problem(exc: BaseException) -> str:
    """What a ``DECODE_ERRORS`` error says about the file, for a submitter."""
    if isinstance(exc, ET.ParseError | expat.ExpatError):
        return f"not well-formed XML ({exc})"
    if isinstance(exc, zlib.error | EOFError | gzip.BadGzipFile):
        return f"not a readable gzip file ({exc})"
    if isinstance(exc, UnicodeDecodeError):
        return f"not UTF-8 text ({exc})"
    return f"the file cannot be read: {exc}"


@dataclass(frozen=True)
class ReadLimits:
    """How much of a file the readers take before rejecting it (``PipelineSettings``).

    Every limit is checked while the file streams, so a file that breaks one is rejected after
    reading at most about one chunk past it. The messages name the setting and its value.

    Attributes:
        max_line_bytes: [bytes] longest CSV line (newline not counted); for XML, the most bytes
            read without a complete element.
        max_decompressed_bytes: [bytes] most bytes read from the file after decompression.
        max_columns: [columns] most columns of a CSV header or Parquet schema, or attributes
            (plus the time) of a SUMO XML vehicle.
        max_rows: [rows] most data rows (``<vehicle>`` records of SUMO XML).
        max_vehicles: [vehicles] most distinct vehicle ids (checked by the validator).
        max_xml_depth: [elements] deepest element nesting of an XML file.
        max_time_steps: [elements] most elements other than vehicle records (``<timestep>``
            mostly) of an XML file.
        max_run_s: [s] longest the run may take from the start of its reading (0: no limit);
            the reader checks it between chunks, the handler interrupts the KPI queries at it.
    """

    max_line_bytes: int = MAX_LINE_BYTES
    max_decompressed_bytes: int = MAX_DECOMPRESSED_BYTES
    max_columns: int = MAX_COLUMNS
    max_rows: int = MAX_ROWS
    max_vehicles: int = MAX_VEHICLES
    max_xml_depth: int = MAX_XML_DEPTH
    max_time_steps: int = MAX_TIME_STEPS
    max_run_s: float = MAX_RUN_S

    @classmethod
    def of(cls, settings: PipelineSettings | None) -> ReadLimits:
        """The limits of ``settings``; the defaults when there are none."""
        if settings is None:
            return cls()
        return cls(**{f.name: getattr(settings, f.name) for f in fields(cls)})

    def deadline(self) -> float | None:
        """When a run whose reading starts now has spent ``max_run_s`` (``time.monotonic``); None
        without a budget."""
        return time.monotonic() + self.max_run_s if self.max_run_s > 0 else None


class LimitExceeded(TrajectoryError):
    """The file breaks a :class:`ReadLimits` limit: the submitter's to fix, so a rejection."""

    def __init__(self, file: str, message: str, row: int | None = None, column: str | None = None) -> None:
        super().__init__(f"{file}: {message}", [Problem(message, file, row, column)])


def over_time(file: str, limits: ReadLimits, rows: int | None = None) -> LimitExceeded:
    """The run took longer than ``max_run_s``: stopped, and rejected."""
    where = f" (stopped after {rows:,} rows)" if rows else ""
    return LimitExceeded(file, f"processing took longer than max_run_s = {limits.max_run_s:g} s{where}; nothing of "
                               "the run is kept: split it into shorter runs, or ask the operator to raise the limit")


def too_large(file: str, limits: ReadLimits) -> LimitExceeded:
    return LimitExceeded(file, f"holds more than max_decompressed_bytes = {limits.max_decompressed_bytes} bytes "
                               "(after decompression)")


def too_many_columns(file: str, count: int, limits: ReadLimits, first_extra: str | None = None) -> LimitExceeded:
    return LimitExceeded(file, f"has {count} columns, more than max_columns = {limits.max_columns}",
                         column=first_extra)


def too_many_rows(file: str, limits: ReadLimits, count: int | None = None) -> LimitExceeded:
    """``count`` rows when the file says how many it has (Parquet), else stopped at the first one too many."""
    if count is not None:
        return LimitExceeded(file, f"has {count} data rows, more than max_rows = {limits.max_rows}")
    return LimitExceeded(file, f"has more than max_rows = {limits.max_rows} data rows", row=limits.max_rows + 1)


def _element_too_long(file: str, limits: ReadLimits) -> LimitExceeded:
    return LimitExceeded(file, "an XML element (or the text between two) is longer than "
                               f"max_line_bytes = {limits.max_line_bytes} bytes")


class CountingReader:
    """A binary file that raises :class:`LimitExceeded` past ``max_decompressed_bytes``."""

    def __init__(self, f: BinaryIO, file: str, limits: ReadLimits) -> None:
        self._f, self._file, self._limits = f, file, limits
        self.total = 0

    def read(self, n: int = -1) -> bytes:
        data = self._f.read(n)
        self.total += len(data)
        if self.total > self._limits.max_decompressed_bytes:
            raise too_large(self._file, self._limits)
        return data


#: [bytes] fed to expat at a time: the most an XML element can grow past ``max_line_bytes``
#: before the check between two feeds sees it.
XML_BLOCK_BYTES = 1 << 16
#: One SUMO ``<vehicle>``: the time of its ``<timestep>`` (None outside one) and its attributes.
FcdRecord = tuple[str | None, dict[str, str]]


class _FcdHandlers:
    """expat callbacks that collect ``<vehicle>`` records and enforce the XML limits."""

    def __init__(self, parser, file: str, limits: ReadLimits) -> None:
        self._parser, self._file, self._limits = parser, file, limits
        self.depth = 0
        self.root: str | None = None
        self.time: str | None = None
        self.records: list[FcdRecord] = []
        self.count = 0  # <vehicle> records so far
        self.others = 0  # elements other than <vehicle> so far
        self.last_event = 0  # [bytes] offset of the latest element start or end
        parser.StartElementHandler = self.start
        parser.EndElementHandler = self.end
        parser.StartDoctypeDeclHandler = self.doctype
        parser.EntityDeclHandler = self.entity
        parser.ExternalEntityRefHandler = self.external

    def _where(self) -> str:
        return f"line {self._parser.CurrentLineNumber}, column {self._parser.CurrentColumnNumber + 1}"

    def _event(self) -> None:
        at = self._parser.CurrentByteIndex
        if at - self.last_event > self._limits.max_line_bytes:
            raise _element_too_long(self._file, self._limits)
        self.last_event = at

    def start(self, tag: str, attrs: dict[str, str]) -> None:
        self._event()
        self.depth += 1
        if tag != "vehicle":
            self.others += 1
            if self.others > self._limits.max_time_steps:  # empty time steps cost time too, without rows
                raise LimitExceeded(self._file, f"<{tag}> at {self._where()}: more than max_time_steps = "
                                                f"{self._limits.max_time_steps} <timestep> (or other non-vehicle) "
                                                "elements")
        if self.depth > self._limits.max_xml_depth:
            raise LimitExceeded(self._file, f"<{tag}> at {self._where()} is nested {self.depth} elements deep, "
                                            f"more than max_xml_depth = {self._limits.max_xml_depth}")
        if self.root is None:
            self.root = tag
            if tag != "fcd-export":
                message = f"XML root <{tag}> is not SUMO FCD output (<fcd-export>)"
                raise TrajectoryError(f"{self._file}: {message}", [Problem(message, self._file)])
        elif tag == "timestep":
            self.time = attrs.get("time")
        elif tag == "vehicle":
            self.count += 1
            if self.count > self._limits.max_rows:
                raise too_many_rows(self._file, self._limits)
            self.records.append((self.time, attrs))

    def end(self, tag: str) -> None:
        self._event()
        self.depth -= 1

    def doctype(self, name: str, *_: object) -> None:
        message = (f"a DOCTYPE declaration (<!DOCTYPE {name}>) at {self._where()}: SUMO FCD XML has none, and "
                   "document type and entity declarations are refused (entities can expand without bound or "
                   "read other files)")
        raise TrajectoryError(f"{self._file}: {message}", [Problem(message, self._file)])

    def entity(self, name: str, *_: object) -> None:
        message = f"an entity declaration ({name!r}) at {self._where()}: entity declarations are refused"
        raise TrajectoryError(f"{self._file}: {message}", [Problem(message, self._file)])

    def external(self, context: str | None, base: str | None, system_id: str | None, public_id: str | None) -> int:
        message = f"a reference to an external entity ({system_id!r}) at {self._where()}: never fetched, refused"
        raise TrajectoryError(f"{self._file}: {message}", [Problem(message, self._file)])


def fcd_records(path: Path, compression: str | None, limits: ReadLimits) -> Iterator[list[FcdRecord]]:
    """The ``<vehicle>`` records of a SUMO FCD XML file, in file order, a batch per block read.

    Memory holds one block and its records; nothing of the document is kept.

    Raises:
        TrajectoryError: a root other than ``<fcd-export>``, or a DOCTYPE / entity declaration.
        LimitExceeded: past ``max_xml_depth``, ``max_rows``, ``max_line_bytes`` (one element) or
            ``max_decompressed_bytes``.
        xml.parsers.expat.ExpatError, zlib.error, EOFError, OSError: not well-formed XML or
            damaged gzip (``DECODE_ERRORS``).
    """
    file = path.name
    parser = expat.ParserCreate()
    parser.SetParamEntityParsing(expat.XML_PARAM_ENTITY_PARSING_NEVER)
    handlers = _FcdHandlers(parser, file, limits)
    with _open(path, compression) as f:
        counted = CountingReader(f, file, limits)
        while True:
            block = counted.read(XML_BLOCK_BYTES)
            parser.Parse(block, not block)
            if counted.total - handlers.last_event > limits.max_line_bytes:
                raise _element_too_long(file, limits)
            if handlers.records:
                yield handlers.records
                handlers.records = []
            if not block:
                return


@dataclass(frozen=True)
class SourceSpec:
    """What a file is and how to read it.

    Attributes:
        path: the file.
        fmt: one of ``FORMATS``.
        compression: ``"gzip"`` or None.
        delimiter: CSV field separator (SUMO writes ``;``); unused for other formats.
        renames: source column name → contract column name, for the columns that are read.
        ignored: source columns that are not part of the contract.
        limits: what the readers take before rejecting the file.
    """

    path: Path
    fmt: str
    compression: str | None = None
    delimiter: str = ","
    renames: dict[str, str] = field(default_factory=dict)
    ignored: tuple[str, ...] = ()
    limits: ReadLimits = field(default_factory=ReadLimits)

    @property
    def is_sumo(self) -> bool:
        return self.fmt in SUMO_FORMATS

    @property
    def source_names(self) -> dict[str, str]:
        """Contract column → the name the submitter used, for error messages."""
        return {canon: src for src, canon in self.renames.items()}


def _fail(path: Path, message: str, column: str | None = None) -> TrajectoryError:
    return TrajectoryError(f"{path.name}: {message}", [Problem(message, file=path.name, column=column)])


def _container_from_name(path: Path) -> str | None:
    name = path.name.lower()
    for suffix, container in ((".csv", CSV), (".csv.gz", CSV), (".txt", CSV), (".parquet", PARQUET),
                              (".pq", PARQUET), (".xml", "xml"), (".xml.gz", "xml")):
        if name.endswith(suffix):
            return container
    return None


def _head(path: Path) -> tuple[bytes, str | None]:
    """The first bytes of the file, decompressed, and the compression found."""
    with open(path, "rb") as f:
        magic = f.read(4)
    if magic[:2] == _GZIP_MAGIC:
        with gzip.open(path, "rb") as g:
            try:
                return g.read(_SNIFF_BYTES), "gzip"
            except DECODE_ERRORS as exc:
                raise _fail(path, decode_problem(exc)) from exc
    with open(path, "rb") as f:
        return f.read(_SNIFF_BYTES), None


def _csv_header(path: Path, head: bytes) -> tuple[list[str], str]:
    text = head.decode("utf-8", errors="replace").lstrip("\ufeff")
    # Leading "#" lines are comments: a provenance line (wavebench.core.provenance) or notes.
    lines = [line for line in text.splitlines() if not line.startswith("#")]
    first = lines[0] if lines and text.strip() else ""
    if not first.strip():
        raise _fail(path, "the file is empty: no header and no data rows")
    delimiter = max(_DELIMITERS, key=first.count)
    names = [n.strip().strip('"') for n in first.split(delimiter)]
    return names, delimiter


def _open(path: Path, compression: str | None):
    return gzip.open(path, "rb") if compression == "gzip" else open(path, "rb")


def _xml_attributes(path: Path, compression: str | None, limits: ReadLimits) -> list[str]:
    """Attributes of the first ``<vehicle>`` record; SUMO writes the same set for every vehicle.

    Raises:
        TrajectoryError: not well-formed XML or damaged gzip, a root other than ``<fcd-export>``,
            a DOCTYPE, or no vehicle; ``LimitExceeded`` past ``limits``.
    """
    records = fcd_records(path, compression, limits)
    try:
        for batch in records:
            return list(batch[0][1])
    except DECODE_ERRORS as exc:
        raise _fail(path, decode_problem(exc)) from exc
    finally:
        records.close()
    raise _fail(path, "the file has no vehicle records (no data rows)")


def _renames(path: Path, names: list[str], sumo: bool) -> tuple[dict[str, str], tuple[str, ...]]:
    """Map source names onto the contract and refuse a column given twice (e.g. time and time_step)."""
    renames: dict[str, str] = {}
    ignored: list[str] = []
    seen: dict[str, str] = {}
    for name in names:
        if sumo:
            canon = FCD_RENAMES.get(name)
        else:
            canon = name if name in contract.BY_NAME else contract.ALIASES.get(name)
        if canon is None:
            ignored.append(name)
            continue
        if canon in seen:
            raise _fail(path, f"columns {seen[canon]!r} and {name!r} both give {canon!r}", column=name)
        seen[canon] = name
        renames[name] = canon
    if sumo and SUMO_LANE in seen and "edge_id" in seen:
        # SUMO writes an (empty) vehicle_edge column next to the lane; the lane is the truth.
        del renames[seen["edge_id"]]
        ignored.append(seen["edge_id"])
    return renames, tuple(ignored)


def detect(path: Path, fmt: str | None = None, limits: ReadLimits | None = None) -> SourceSpec:
    """Work out how to read ``path``.

    Args:
        path: the trajectory file.
        fmt: force one of ``FORMATS`` (or ``FORMAT_ALIASES``) instead of sniffing the dialect.
        limits: what the readers may take (kept in the spec); the defaults when None.

    Returns:
        The source spec, with the column mapping.

    Raises:
        TrajectoryError: the file is empty, unreadable or of no format we read.
    """
    path = Path(path)
    limits = limits or ReadLimits()
    fmt = FORMAT_ALIASES.get(fmt, fmt) if fmt is not None else None
    if fmt is not None and fmt not in FORMATS:
        raise _fail(path, f"unknown format {fmt!r}; expected one of {', '.join(FORMATS)}")
    if not path.is_file():
        raise _fail(path, "no such file")
    if path.stat().st_size == 0:
        raise _fail(path, "the file is empty: no header and no data rows")
    head, compression = _head(path)
    stripped = head.lstrip(b"\xef\xbb\xbf \t\r\n")
    by_magic = PARQUET if head[:4] == _PARQUET_MAGIC else "xml" if stripped[:1] == b"<" else CSV
    if fmt is not None:
        container = {FCD_XML: "xml", FCD_CSV: CSV, FCD_PARQUET: PARQUET}.get(fmt, fmt)
    else:
        by_name = _container_from_name(path)
        if by_name is not None and by_name != by_magic:
            raise _fail(path, f"the name says {by_name} but the content looks like {by_magic}")
        container = by_magic

    if container == PARQUET:
        if compression:
            raise _fail(path, "a gzip-compressed Parquet file; Parquet compresses itself, upload it as is")
        try:
            meta = pq.read_metadata(path)
            names = meta.schema.to_arrow_schema().names
        except Exception as exc:  # pyarrow raises several types for a damaged footer
            raise _fail(path, f"not a readable Parquet file ({exc})") from exc
        # Leaf columns count too: one struct column can hide thousands.
        width = max(len(names), meta.num_columns)
        if width > limits.max_columns:
            extra = names[limits.max_columns] if len(names) > limits.max_columns else None
            raise too_many_columns(path.name, width, limits, extra)
        if meta.num_rows > limits.max_rows:  # the footer says so: refused before a row is read
            raise too_many_rows(path.name, limits, meta.num_rows)
        sumo = fmt == FCD_PARQUET or (fmt is None and ("vehicle_id" in names or "timestep_time" in names))
        renames, ignored = _renames(path, names, sumo)
        return SourceSpec(path, FCD_PARQUET if sumo else PARQUET, None, ",", renames, ignored, limits)
    if container == "xml":
        attrs = _xml_attributes(path, compression, limits)
        names = ["timestep_time", *(f"vehicle_{a}" for a in attrs)]
        if len(names) > limits.max_columns:
            raise too_many_columns(path.name, len(names), limits, names[limits.max_columns])
        renames, ignored = _renames(path, names, True)
        return SourceSpec(path, FCD_XML, compression, ",", renames, ignored, limits)
    names, delimiter = _csv_header(path, head)
    if len(names) > limits.max_columns:  # the header as far as sniffed: may be longer still
        raise too_many_columns(path.name, len(names), limits, names[limits.max_columns])
    sumo = fmt == FCD_CSV or (fmt is None and ("timestep_time" in names or "vehicle_id" in names))
    renames, ignored = _renames(path, names, sumo)
    return SourceSpec(path, FCD_CSV if sumo else CSV, compression, delimiter, renames, ignored, limits)
