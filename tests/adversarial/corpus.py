"""The adversarial corpus: hostile uploads, each generated here and named with why it exists.

No file of the corpus is committed: each :class:`Case` builds its bytes when asked. A case says
what the service must answer: a refusal at upload (:class:`Refused`: a 4xx, nothing stored) or an
accepted upload whose run is rejected when processed (:class:`Rejected`: results never stored),
and words its message must hold, so that a rejection names the limit or rule, the file and,
where there is one, the row and column. The limits broken are those of ``conftest.LIMITS``.
"""

from __future__ import annotations

import gzip
import io
from collections.abc import Callable
from dataclasses import dataclass, field

import pyarrow as pa
import pyarrow.parquet as pq

SCENARIO = "highway-1lane-v1"

#: Input limits of the test service: small, so each corpus file that breaks one stays small.
LIMITS = {
    "max_upload_bytes": 2 * 1024 * 1024,
    "max_line_bytes": 4096,
    "max_decompressed_bytes": 16 * 1024 * 1024,
    "max_filename_chars": 255,
    "max_columns": 32,
    "max_rows": 60_000,
    "max_vehicles": 400,
    "max_time_steps": 40_000,
    "max_xml_depth": 8,
}


HEADER = "time_step,id,x,speed\n"


@dataclass(frozen=True)
class Refused:
    """Refused at upload with ``status``; the error message holds every text of ``says``."""

    status: int
    says: tuple[str, ...]


@dataclass(frozen=True)
class Rejected:
    """Accepted (202), then rejected when processed.

    Attributes:
        says: texts the first reason's message must hold.
        row: the reason's row, when the problem has one.
        column: the reason's column, when the problem has one.
        never: texts no reason may hold (what an entity would have read, e.g. /etc/passwd).
    """

    says: tuple[str, ...]
    row: int | None = None
    column: str | None = None
    never: tuple[str, ...] = ()


@dataclass(frozen=True)
class Case:
    """One hostile upload.

    Attributes:
        name: the case's id in test reports.
        why: what the case is there to catch.
        filename: the name the upload gives the file.
        build: the file's bytes.
        expect: :class:`Refused` or :class:`Rejected`.
        query: for a raw-body upload: its query parameters (the file name among them); None
            sends multipart.
        handmade: build the multipart body by hand, so the file name goes out byte for byte
            (httpx would percent-encode a NUL).
    """

    name: str
    why: str
    filename: str
    build: Callable[[], bytes]
    expect: Refused | Rejected
    query: dict[str, str] | None = field(default=None)
    handmade: bool = False


# -- builders --------------------------------------------------------------------------------------


def csv_rows(steps: int, vehicles: int, *, dt: float = 0.4, speed: str = "10.0") -> str:
    """A valid-looking run: ``vehicles`` vehicles 20 m apart for ``steps`` steps, in time order."""
    out = []
    for k in range(steps):
        t = round(k * dt, 2)
        out.extend(f"{t},human_{i},{i * 20 + k * 4.0},{speed}\n" for i in range(vehicles))
    return "".join(out)


def csv(steps: int = 3, vehicles: int = 2, **kw) -> bytes:
    return (HEADER + csv_rows(steps, vehicles, **kw)).encode()


def parquet(table: pa.Table) -> bytes:
    buf = io.BytesIO()
    pq.write_table(table, buf)
    return buf.getvalue()


def small_table(rows: int = 6, extra_columns: int = 0) -> pa.Table:
    columns = {"time_step": [round(0.4 * (k // 2), 2) for k in range(rows)],
               "id": [f"human_{k % 2}" for k in range(rows)],
               "x": [float(k) for k in range(rows)], "speed": [10.0] * rows}
    columns.update({f"extra_{j}": [0.0] * rows for j in range(extra_columns)})
    return pa.table(columns)


def fcd_xml(steps: int = 3, vehicles: int = 2, *, attrs: str = "", prolog: str = "") -> bytes:
    parts = [prolog, "<fcd-export>\n"]
    for k in range(steps):
        parts.append(f'<timestep time="{k * 0.4:.2f}">')
        parts.extend(f'<vehicle id="human_{i}" x="{i * 20 + k * 4.0}" y="0" speed="10" lane="e_0" '
                     f'pos="{i * 20 + k * 4.0}"{attrs}/>' for i in range(vehicles))
        parts.append("</timestep>\n")
    parts.append("</fcd-export>\n")
    return "".join(parts).encode()


def cut(data: bytes, fraction: float = 0.6) -> bytes:
    return data[: int(len(data) * fraction)]


def damaged(data: bytes, start: int, n: int = 40) -> bytes:
    out = bytearray(data)
    for i in range(start, min(start + n, len(out))):
        out[i] ^= 0x5A
    return bytes(out)


def nested_xml(depth: int) -> bytes:
    opening = "".join(f"<w{d}>" for d in range(depth - 3))
    closing = "".join(f"</w{d}>" for d in reversed(range(depth - 3)))
    return (f'<fcd-export><timestep time="0.00">{opening}<vehicle id="human_0" x="0" speed="1"/>{closing}'
            '</timestep></fcd-export>').encode()


BILLION_LAUGHS = ('<?xml version="1.0"?>\n<!DOCTYPE lolz [\n <!ENTITY lol "lol">\n'
                  + "".join(f' <!ENTITY lol{i} "{("&lol" + (str(i - 1) if i > 1 else "") + ";") * 10}">\n'
                            for i in range(1, 10))
                  + ']>\n<fcd-export><timestep time="0.00"><vehicle id="&lol9;" x="0" speed="1"/></timestep>'
                  '</fcd-export>\n').encode()

EXTERNAL_ENTITY = (b'<?xml version="1.0"?>\n<!DOCTYPE fcd-export [<!ENTITY leak SYSTEM "file:///etc/passwd">]>\n'
                   b'<fcd-export><timestep time="0.00"><vehicle id="&leak;" x="0" speed="1"/></timestep>'
                   b'</fcd-export>\n')

PARAMETER_ENTITY = (b'<?xml version="1.0"?>\n<!DOCTYPE x [<!ENTITY % p SYSTEM "file:///etc/passwd"> %p;]>\n'
                    b'<fcd-export/>\n')

_L = LIMITS
_ROWS = _L["max_rows"]
_VEHICLES = _L["max_vehicles"]

CASES: list[Case] = [
    # -- every bound -------------------------------------------------------------------------------
    Case("upload-over-max_upload_bytes", "a body one byte over the upload limit must be refused while it streams",
         "big.csv", lambda: b"0" * (_L["max_upload_bytes"] + 1),
         Refused(413, (f"limit of {_L['max_upload_bytes']} bytes",))),
    Case("filename-300-chars", "a 300-character name was once used as a path (over most disks' 255)",
         "r" * 296 + ".csv", csv, Refused(400, ("300 characters long", "max_filename_chars = 255"))),
    Case("filename-nul-raw", "a NUL in a name breaks paths, logs and headers",
         "", csv, Refused(400, ("control character", "U+0000")), query={"filename": "run\x00.csv"}),
    Case("filename-nul-multipart", "the same NUL, raw in the multipart Content-Disposition",
         "run\x00.csv", csv, Refused(400, ("control character", "U+0000")), handmade=True),
    Case("csv-columns-over-max_columns", "a header of thousands of columns costs parser time and error space",
         "wide.csv", lambda: (HEADER.strip() + "".join(f",c{j}" for j in range(_L["max_columns"])) + "\n"
                              + "0.0,human_0,0,1" + ",0" * _L["max_columns"] + "\n").encode(),
         Rejected((f"more than max_columns = {_L['max_columns']}",), column=f"c{_L['max_columns'] - 4}")),
    Case("parquet-columns-over-max_columns", "a Parquet schema is as wide as a header",
         "wide.parquet", lambda: parquet(small_table(extra_columns=_L["max_columns"])),
         Rejected((f"more than max_columns = {_L['max_columns']}",), column=f"extra_{_L['max_columns'] - 4}")),
    Case("xml-attributes-over-max_columns", "an FCD vehicle's attributes are its columns",
         "wide.xml", lambda: fcd_xml(attrs="".join(f' a{j}="0"' for j in range(_L["max_columns"]))),
         Rejected((f"more than max_columns = {_L['max_columns']}",))),
    Case("csv-rows-over-max_rows", "rows past the limit must stop the reading, not run to the end",
         "long.csv.gz", lambda: gzip.compress(csv(steps=_ROWS // 2 + 1, vehicles=2)),
         Rejected((f"more than max_rows = {_ROWS} lines after the header",))),
    Case("csv-blank-lines-over-max_rows", "a gzip bomb of blank lines has no rows, yet costs time to read",
         "blank.csv.gz", lambda: gzip.compress(csv() + b"\n" * (2 * _ROWS)),
         Rejected((f"more than max_rows = {_ROWS} lines after the header",))),
    Case("xml-empty-steps-over-max_rows", "a bomb of empty time steps has no rows, yet costs time to parse",
         "steps.xml.gz", lambda: gzip.compress(fcd_xml(steps=1).replace(
             b"</fcd-export>", b'<timestep time="0.40"/>' * (_L["max_time_steps"] + 1) + b"</fcd-export>")),
         Rejected((f"more than max_time_steps = {_L['max_time_steps']} <timestep>",))),
    Case("parquet-rows-over-max_rows", "a Parquet footer says its row count: refused before any row is read",
         "long.parquet", lambda: parquet(small_table(rows=_ROWS + 2)),
         Rejected((f"has {_ROWS + 2} data rows, more than max_rows = {_ROWS}",))),
    Case("xml-rows-over-max_rows", "FCD vehicles are rows: counted as the parser meets them",
         "long.xml.gz", lambda: gzip.compress(fcd_xml(steps=_ROWS // 2 + 1, vehicles=2)),
         Rejected((f"more than max_rows = {_ROWS}",), row=_ROWS + 1)),
    Case("vehicles-over-max_vehicles", "per-vehicle state grows with distinct ids",
         "crowd.csv", lambda: csv(steps=2, vehicles=_VEHICLES + 1),
         Rejected((f"more than max_vehicles = {_VEHICLES}", f"'human_{_VEHICLES}'"), row=_VEHICLES + 1,
                  column="id")),
    Case("xml-deeper-than-max_xml_depth", "a nesting bomb is refused at the first element too deep",
         "deep.xml", lambda: nested_xml(_L["max_xml_depth"] + 1),
         Rejected((f"more than max_xml_depth = {_L['max_xml_depth']}", "line 1"))),
    Case("xml-billion-laughs", "entity expansion: 10^9 'lol's from a kilobyte",
         "laughs.xml", lambda: BILLION_LAUGHS, Rejected(("DOCTYPE", "line 2"), never=("lollol",))),
    Case("xml-external-entity", "an external entity would read /etc/passwd into a vehicle id",
         "xxe.xml", lambda: EXTERNAL_ENTITY, Rejected(("DOCTYPE",), never=("root:",))),
    Case("xml-parameter-entity", "a parameter entity is fetched while the DTD is read, before any element",
         "xxe-param.xml.gz", lambda: gzip.compress(PARAMETER_ENTITY), Rejected(("DOCTYPE",), never=("root:",))),
    Case("csv-line-over-max_line_bytes", "one huge line is buffered whole by a naive reader",
         "longline.csv", lambda: csv() + b"0.8,human_0," + b"9" * (_L["max_line_bytes"] + 10) + b",1\n",
         Rejected((f"line 8 is longer than max_line_bytes = {_L['max_line_bytes']} bytes",))),
    Case("xml-element-over-max_line_bytes", "expat buffers an element whole: a giant attribute is memory",
         "longattr.xml", lambda: fcd_xml(attrs=' note="' + "n" * (3 * _L["max_line_bytes"]) + '"'),
         Rejected((f"longer than max_line_bytes = {_L['max_line_bytes']} bytes",))),
    Case("gzip-bomb-over-max_decompressed_bytes", "a gzip bomb of valid rows must stop at the limit",
         "bomb.csv.gz", lambda: gzip.compress(b"time_step,id,x,speed,note\n" + b"".join(
             b"%.1f,human_0,%d,1,%s\n" % (k * 0.4, k, b"n" * 4000) for k in range(_L["max_decompressed_bytes"] // 4000))),
         Rejected((f"more than max_decompressed_bytes = {_L['max_decompressed_bytes']} bytes",))),
    # -- degenerate runs -------------------------------------------------------------------------
    Case("one-row", "a run of one sample has no step, no acceleration, no KPI",
         "one.csv", lambda: (HEADER + "0.0,human_0,10,5\n").encode(),
         Rejected(("single time step", "MIN_TIME_STEPS = 2"), column="time_step")),
    Case("many-vehicles-one-instant", "a crowd at one instant is as degenerate as one row",
         "instant.csv", lambda: csv(steps=1, vehicles=_VEHICLES),
         Rejected(("single time step", f"over {_VEHICLES} row(s)", "MIN_TIME_STEPS = 2"), column="time_step")),
    Case("header-only", "a header without rows is an empty run",
         "header.csv", lambda: HEADER.encode(), Rejected(("no data rows",))),
    Case("empty-body", "zero bytes is not a trajectory", "empty.csv", lambda: b"", Refused(400, ("empty",))),
    # -- truncated files -------------------------------------------------------------------------
    Case("truncated-csv", "an upload cut mid-row leaves a short last row",
         "cut.csv", lambda: csv(steps=4)[:-7], Rejected(("expected 4 fields, found 3",), row=8)),
    Case("truncated-csv-gz", "a gzip stream cut short has no end-of-stream marker",
         "cut.csv.gz", lambda: cut(gzip.compress(csv(steps=2000, vehicles=5)), 0.5),
         Rejected(("not a readable gzip file", "end-of-stream marker"))),
    Case("truncated-parquet", "a Parquet file without its footer: the provenance read at upload refuses it",
         "cut.parquet", lambda: cut(parquet(small_table())), Refused(400, ("cut.parquet", "footer is not readable"))),
    Case("truncated-fcd-xml", "XML cut inside an element is not well-formed",
         "cut.xml", lambda: cut(fcd_xml(steps=20)), Rejected(("not well-formed XML",))),
    Case("truncated-xml-gz", "a gzip stream cut short: the provenance read at upload meets its end",
         "cut.xml.gz", lambda: cut(gzip.compress(fcd_xml(steps=400, vehicles=4)), 0.5),
         Refused(400, ("cut.xml.gz", "not readable", "end-of-stream marker"))),
    # -- wrong dialect ---------------------------------------------------------------------------
    Case("semicolon-rows-comma-header", "rows separated by ';' under a ',' header are one field each",
         "semi.csv", lambda: (HEADER + csv_rows(2, 2).replace(",", ";")).encode(),
         Rejected(("expected 4 fields, found 1",), row=1)),
    Case("decimal-comma-semicolon", "European CSV: ';' separators and decimal commas",
         "euro.csv", lambda: (b"time_step;id;x;speed\n0;human_0;1,5;10,0\n0,4;human_0;5,5;10,0\n"),
         Rejected(("not a number: '1,5'",), row=1, column="x")),
    Case("tab-header-comma-rows", "a tab-separated header over comma-separated rows",
         "tabs.csv", lambda: (HEADER.replace(",", "\t") + csv_rows(2, 2)).encode(),
         Rejected(("expected 4 fields, found 1",), row=1)),
    Case("non-utf8-bytes", "Latin-1 text in a vehicle id is not UTF-8",
         "latin.csv", lambda: HEADER.encode() + b"0.0,human_0,0.0,1.0\n0.4,h\xe9\xff,4.0,1.0\n",
         Rejected(("not UTF-8 text in row 2, column 'id': byte 0xe9",))),
    # -- absurd values ---------------------------------------------------------------------------
    Case("speed-1e9", "10^9 m/s is a unit mix-up or corruption, and would skew every KPI",
         "fast.csv", lambda: csv(speed="1e9"), Rejected(("above MAX_SPEED_M_S = 100 m/s",), row=1, column="speed")),
    Case("speed-negative", "speeds are magnitudes", "neg.csv", lambda: csv(speed="-3"),
         Rejected(("negative speed -3.0 m/s",), row=1, column="speed")),
    Case("speed-nan", "NaN poisons every mean", "nan.csv", lambda: csv(speed="nan"),
         Rejected(("not a finite number: nan",), row=1, column="speed")),
    Case("speed-inf", "infinity poisons every sum", "inf.csv", lambda: csv(speed="inf"),
         Rejected(("not a finite number: inf",), row=1, column="speed")),
    # -- broken containers, misnamed files ---------------------------------------------------------
    Case("corrupt-gzip-header", "a gzip magic followed by garbage: the provenance read meets zlib.error",
         "bad.csv.gz", lambda: b"\x1f\x8b\x08\x00\x00\x00\x00\x00\x00\x03" + b"\xff" * 200,
         Refused(400, ("bad.csv.gz", "not readable"))),
    Case("corrupt-xml-gz", "damage inside the deflate stream of an FCD file",
         "bad.xml.gz", lambda: damaged(gzip.compress(fcd_xml(steps=400, vehicles=4)), 200),
         Refused(400, ("bad.xml.gz", "not readable", "while decompressing"))),
    Case("csv-named-parquet", "a name that contradicts the content is refused, not guessed",
         "run.parquet", csv, Rejected(("the name says parquet but the content looks like csv",))),
    Case("parquet-named-csv", "the other way round", "run.csv", lambda: parquet(small_table()),
         Rejected(("the name says csv but the content looks like parquet",))),
    Case("xml-named-csv-gz", "XML inside a gzip named as CSV", "run.csv.gz", lambda: gzip.compress(fcd_xml()),
         Rejected(("the name says csv but the content looks like xml",))),
]


def case_ids() -> list[str]:
    return [c.name for c in CASES]
