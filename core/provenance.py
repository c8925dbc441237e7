"""Provenance of a trajectory file: the ``wavebench.run`` record every simulator writes into it.

A trajectory says by itself what produced it, so a leaderboard can group runs into entries, check a
submitter's form fields against the file and simulate the run again. The record is one JSON
object (``docs/trajectory-format.md``, "Provenance"):

- Parquet: under the key :data:`KEY` of the file footer's key-value metadata;
- CSV: a first line ``#wavebench.run <json>`` before the header (:data:`CSV_PREFIX`); readers skip
  leading lines that start with ``#``.

Other simulators may write it too; every field but ``format`` and ``scenario_id`` is optional
for them, and a field a simulator does not know is left out rather than guessed.
"""

from __future__ import annotations

import dataclasses
import gzip
import hashlib
import json
import math
import zlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq

from wavebench.core.scenarios import Scenario

#: The key in Parquet's footer metadata and the word after ``#`` in a CSV's first line.
KEY = "wavebench.run"
#: Version of the record's layout.
FORMAT = 1
#: How a CSV file's provenance line starts.
CSV_PREFIX = "#" + KEY + " "
#: Longest provenance record read [bytes]: a record is a few hundred bytes, a hostile one is not read.
MAX_BYTES = 64 * 1024

#: Fields of the record, in the order they are written, and what they hold.
FIELDS: dict[str, str] = {
    "format": "layout version of this record (1)",
    "scenario_id": "versioned scenario id, e.g. i210-5lane-v1",
    "scenario_hash": "content hash of the scenario's definition (scenario_hash)",
    "engine": "simulator: numpy, sumo, or another simulator's name",
    "engine_version": "the simulator's own version (SUMO's for the SUMO backend)",
    "wavebench_version": "wavebench version that wrote the file, when wavebench did",
    "controller": "controller name; null for the all-human baseline",
    "params": "the controller's canonical parameters: every field, defaults included [SI units]",
    "controller_source_hash": "sha256 of a user controller's source file; null for built-in controllers",
    "settings": "every other model setting: human_model and the full human, lc, failsafe and engine parameters",
    "penetration": "requested share of automated vehicles, 0..1",
    "seed": "random seed",
    "duration": "[s] simulated time",
    "dt": "[s] simulation step",
}


def _canonical(value: Any) -> Any:
    """JSON-ready value with floats normalised (so equal numbers hash equally)."""
    if isinstance(value, Mapping):
        return {str(k): _canonical(v) for k, v in sorted(value.items(), key=lambda kv: str(kv[0]))}
    if isinstance(value, (list, tuple)):
        return [_canonical(v) for v in value]
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, int):
        return value
    if isinstance(value, float):
        if not math.isfinite(value):
            return repr(value)
        return int(value) if value.is_integer() and abs(value) < 2**53 else float(repr(value))
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return _canonical(dataclasses.asdict(value))
    return str(value)


def canonical_json(value: Any) -> str:
    """Compact, key-sorted JSON in which ``5`` and ``5.0`` are written alike."""
    return json.dumps(_canonical(value), sort_keys=True, separators=(",", ":"))


def content_hash(value: Any, length: int = 16) -> str:
    """First ``length`` hex digits of the sha256 of :func:`canonical_json`."""
    return hashlib.sha256(canonical_json(value).encode()).hexdigest()[:length]


def scenario_hash(scenario: Scenario) -> str:
    """Content hash of a scenario's definition: any changed number gives another hash.

    Titles and descriptions are left out: rewording a scenario does not change the experiment.
    A flat grade profile (the default) is left out too, so the hashes of the scenarios defined
    before grade existed stay what they were; any other profile is part of the hash.
    """
    definition = dataclasses.asdict(scenario)
    for prose in ("title", "description", "tags"):
        definition.pop(prose, None)
    if scenario.grade.flat:
        definition.pop("grade", None)
    return content_hash(definition)


def file_hash(path: str | Path) -> str:
    """sha256 (hex) of a file's bytes: a user controller's source."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def make_record(**fields: Any) -> dict[str, Any]:
    """A provenance record with :data:`FIELDS` in order; unknown names raise ``ValueError``."""
    unknown = sorted(set(fields) - set(FIELDS))
    if unknown:
        raise ValueError(f"not provenance fields: {', '.join(unknown)}")
    record = {"format": FORMAT}
    record.update({name: _canonical(fields[name]) for name in FIELDS if name in fields and name != "format"})
    return record


def encode(record: Mapping[str, Any]) -> str:
    """The record as one line of JSON (no newline inside, as the CSV form needs)."""
    return json.dumps(_canonical(record), separators=(",", ":"))


def parquet_metadata(record: Mapping[str, Any]) -> dict[bytes, bytes]:
    """Footer key-value metadata holding the record (for ``pyarrow.parquet.ParquetWriter``)."""
    return {KEY.encode(): encode(record).encode()}


def csv_line(record: Mapping[str, Any]) -> bytes:
    """The CSV form: ``#wavebench.run {...}`` and a newline, written before the header."""
    return (CSV_PREFIX + encode(record) + "\n").encode()


class ProvenanceError(ValueError):
    """A provenance record that is present but not readable (the message says why)."""


def decode(text: str | bytes, where: str) -> dict[str, Any]:
    """Parse a record; ``where`` names its place (file and key) in the error message.

    Raises:
        ProvenanceError: not JSON, not an object, too long, or without ``scenario_id``.
    """
    if len(text) > MAX_BYTES:
        raise ProvenanceError(f"{where}: the {KEY} record is longer than {MAX_BYTES} bytes")
    try:
        record = json.loads(text)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ProvenanceError(f"{where}: the {KEY} record is not JSON ({exc})") from None
    if not isinstance(record, dict):
        raise ProvenanceError(f"{where}: the {KEY} record must be a JSON object")
    if record.get("format") != FORMAT:
        raise ProvenanceError(f"{where}: the {KEY} record has format {record.get('format')!r}; "
                              f"this version reads format {FORMAT}")
    if not isinstance(record.get("scenario_id"), str):
        raise ProvenanceError(f"{where}: the {KEY} record lacks scenario_id")
    return record


def from_parquet_metadata(metadata: Mapping[bytes, bytes] | None, where: str) -> dict[str, Any] | None:
    """The record in a Parquet footer's key-value metadata, or None when there is none."""
    if not metadata or KEY.encode() not in metadata:
        return None
    return decode(metadata[KEY.encode()], where)


def from_csv_head(head: bytes, where: str) -> dict[str, Any] | None:
    """The record on the first line of a CSV's leading bytes, or None when the line is not one."""
    head = head.removeprefix(b"\xef\xbb\xbf")
    if not head.startswith(CSV_PREFIX.encode()):
        return None
    end = head.find(b"\n")
    if end < 0:
        raise ProvenanceError(f"{where}: the {KEY} line is longer than {MAX_BYTES} bytes or has no end")
    return decode(head[len(CSV_PREFIX):end].rstrip(b"\r"), where)


def read(path: str | Path, name: str | None = None) -> dict[str, Any] | None:
    """The record of a trajectory file (Parquet, CSV or gzip CSV), or None when it carries none.

    Only the footer (Parquet) or the first line (CSV) is read, so this is cheap for any size.
    ``name`` is what messages call the file (the client's file name of a spooled upload).

    Raises:
        ProvenanceError: a record that is there but not readable.
    """
    path = Path(path)
    with path.open("rb") as fh:
        magic = fh.read(4)
    where = name or path.name
    if magic == b"PAR1":
        try:
            metadata = pq.read_metadata(path).metadata
        except Exception as exc:  # a broken footer is the readers' to report, with its details
            raise ProvenanceError(f"{where}: the Parquet footer is not readable ({exc})") from None
        return from_parquet_metadata(metadata, f"{where}, footer key {KEY!r}")
    opener = gzip.open if magic[:2] == b"\x1f\x8b" else open
    try:
        with opener(path, "rb") as fh:
            head = fh.read(MAX_BYTES + len(CSV_PREFIX) + 2)
    except (OSError, EOFError, zlib.error) as exc:  # a damaged gzip stream raises zlib.error
        raise ProvenanceError(f"{where}: not readable ({exc})") from None
    return from_csv_head(head, f"{where}, line 1")
