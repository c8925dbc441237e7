"""Trajectory file formats: which one a file is, and how its columns map onto the contract.

Detection has two stages. The file name's extension, when it is one we know, tells the container
(``.csv``/``.csv.gz``/``.txt`` → CSV, ``.parquet``/``.pq`` → Parquet, ``.xml``/``.xml.gz`` →
XML); otherwise the first bytes do (``PAR1`` → Parquet, ``<`` → XML, anything else → CSV;
gzip compression is recognised by its magic bytes either way). The content then tells the
dialect: a CSV header or Parquet schema with ``timestep_time``/``vehicle_id`` is SUMO FCD
output, anything else is our own contract (``wavebench.core.trajectory``, aliases accepted); an XML file
must have SUMO's ``<fcd-export>`` root.
"""

from __future__ import annotations

import gzip
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow.parquet as pq

from wavebench.core import trajectory as contract
from wavebench.core.errors import Problem, TrajectoryError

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
    """

    path: Path
    fmt: str
    compression: str | None = None
    delimiter: str = ","
    renames: dict[str, str] = field(default_factory=dict)
    ignored: tuple[str, ...] = ()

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
            except (OSError, EOFError) as exc:
                raise _fail(path, f"not a readable gzip file ({exc})") from exc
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


def _xml_attributes(path: Path, compression: str | None) -> list[str]:
    """Attributes of the first ``<vehicle>`` record; SUMO writes the same set for every vehicle.

    Raises:
        TrajectoryError: not well-formed XML, a root other than ``<fcd-export>``, or no vehicle.
    """
    root = None
    with _open(path, compression) as f:
        try:
            for event, elem in ET.iterparse(f, events=("start", "end")):
                if root is None:
                    root = elem.tag
                    if root != "fcd-export":
                        raise _fail(path, f"XML root <{root}> is not SUMO FCD output (<fcd-export>)")
                elif event == "end" and elem.tag == "vehicle":
                    return list(elem.attrib)
                elif event == "end" and elem.tag == "timestep":
                    elem.clear()  # long empty warm-ups: keep memory flat while looking
        except ET.ParseError as exc:
            raise _fail(path, f"not well-formed XML ({exc})") from exc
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


def detect(path: Path, fmt: str | None = None) -> SourceSpec:
    """Work out how to read ``path``.

    Args:
        path: the trajectory file.
        fmt: force one of ``FORMATS`` (or ``FORMAT_ALIASES``) instead of sniffing the dialect.

    Returns:
        The source spec, with the column mapping.

    Raises:
        TrajectoryError: the file is empty, unreadable or of no format we read.
    """
    path = Path(path)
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
            names = pq.read_schema(path).names
        except Exception as exc:  # pyarrow raises several types for a damaged footer
            raise _fail(path, f"not a readable Parquet file ({exc})") from exc
        sumo = fmt == FCD_PARQUET or (fmt is None and ("vehicle_id" in names or "timestep_time" in names))
        renames, ignored = _renames(path, names, sumo)
        return SourceSpec(path, FCD_PARQUET if sumo else PARQUET, None, ",", renames, ignored)
    if container == "xml":
        attrs = _xml_attributes(path, compression)
        names = ["timestep_time", *(f"vehicle_{a}" for a in attrs)]
        renames, ignored = _renames(path, names, True)
        return SourceSpec(path, FCD_XML, compression, ",", renames, ignored)
    names, delimiter = _csv_header(path, head)
    sumo = fmt == FCD_CSV or (fmt is None and ("timestep_time" in names or "vehicle_id" in names))
    renames, ignored = _renames(path, names, sumo)
    return SourceSpec(path, FCD_CSV if sumo else CSV, compression, delimiter, renames, ignored)
