"""Hostile trajectory files: each case is one a tester used to make a run fail, hang or eat memory.

Files are generated here, small on disk; the limits they break are set low where the default
would need a large file.
"""

from __future__ import annotations

import gzip
import json
import resource
import time
import zlib
from pathlib import Path

import pytest

from wavebench.core.errors import TrajectoryError
from wavebench.pipeline import keys
from wavebench.pipeline.formats import ReadLimits
from wavebench.pipeline.handlers import process_run
from wavebench.pipeline.readers import convert_to_parquet
from wavebench.pipeline.records import RunMetadata
from wavebench.pipeline.service import create_pipeline
from wavebench.pipeline.settings import MAX_LINE_BYTES

HEADER = b"time,id,x,speed\n"


def rows(n: int) -> bytes:
    return HEADER + b"".join(b"%0.1f,human_0,%d.0,1.0\n" % (i * 0.1, i) for i in range(n))


def one_line_gz(path: Path, line_bytes: int) -> Path:
    """A gzip CSV of one line of ``line_bytes``: a header running on in digits, compressed piecewise."""
    comp = zlib.compressobj(9, zlib.DEFLATED, 16 + zlib.MAX_WBITS)
    piece = b"1" * (1 << 20)
    with open(path, "wb") as f:
        f.write(comp.compress(b"time,id,x,speed,"))
        for _ in range(line_bytes >> 20):
            f.write(comp.compress(piece))
        f.write(comp.flush())
    return path


def reasons(path: Path, **kw) -> list[str]:
    with pytest.raises(TrajectoryError) as info:
        convert_to_parquet(path, path.with_name("out.parquet"), **kw)
    return [str(p) for p in info.value.problems]


def test_a_512_mib_line_from_half_a_mebibyte_of_gzip_is_rejected_at_once(tmp_path) -> None:
    # Why: this file took 17 s CPU and +1 GiB RSS, the line being re-joined on every 8 MiB read.
    path = one_line_gz(tmp_path / "run.csv.gz", 512 << 20)
    assert path.stat().st_size < 1 << 20
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.process_time()
    found = reasons(path)
    cpu = time.process_time() - t0
    grown_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before
    assert found == [f"run.csv.gz: line 1 is longer than max_line_bytes = {MAX_LINE_BYTES} bytes"]
    assert cpu < 1.0
    assert grown_kib < 200 * 1024


def test_a_long_line_inside_one_block_is_named_with_its_number(tmp_path) -> None:
    # Why: the cap must hold for a line that fits in one read block, not only for one spanning reads.
    path = tmp_path / "run.csv"
    path.write_bytes(rows(3) + b"0.3,human_0," + b"9" * 5000 + b",1.0\n" + b"0.4,human_0,4.0,1.0\n")
    assert reasons(path, limits=ReadLimits(max_line_bytes=1024)) == [
        "run.csv: line 5 is longer than max_line_bytes = 1024 bytes"]


def test_the_last_line_without_a_newline_is_capped_too(tmp_path) -> None:
    # Why: the tail after the last newline is carried, and was never checked.
    path = tmp_path / "run.csv"
    path.write_bytes(rows(2) + b"7" * 3000)
    assert reasons(path, limits=ReadLimits(max_line_bytes=1024)) == [
        "run.csv: line 4 is longer than max_line_bytes = 1024 bytes"]


def test_lines_at_the_cap_pass(tmp_path) -> None:
    # Why: the cap is "longer than", so a file of lines at exactly the cap is not rejected.
    path = tmp_path / "run.csv"
    lines = [b"time,id,x,speed,note"]
    for t in (b"0.0", b"0.1"):  # two time steps: a run of one instant is rejected for that
        pad = t + b",human_0,0.0,1.0,"
        lines.append(pad + b"n" * (1024 - len(pad)))
    path.write_bytes(b"\n".join(lines) + b"\n")
    assert convert_to_parquet(path, tmp_path / "out.parquet", limits=ReadLimits(max_line_bytes=1024)).rows == 2


def test_a_gzip_bomb_of_short_lines_stops_at_max_decompressed_bytes(tmp_path) -> None:
    # Why: the decompressed size was unbounded; a bomb of valid-looking rows ran until the disk filled.
    path = tmp_path / "bomb.csv.gz"
    path.write_bytes(gzip.compress(rows(200_000)))
    found = reasons(path, limits=ReadLimits(max_decompressed_bytes=1 << 20))
    assert found == [f"bomb.csv.gz: holds more than max_decompressed_bytes = {1 << 20} bytes (after decompression)"]


def test_an_xml_element_longer_than_the_cap_is_rejected(tmp_path) -> None:
    # Why: expat buffers one element whole; a 100 MiB attribute was held in memory.
    path = tmp_path / "fcd.xml"
    path.write_bytes(b'<fcd-export><timestep time="0.00"><vehicle id="' + b"v" * 300_000 + b'" x="0"/>'
                     b"</timestep></fcd-export>")
    found = reasons(path, limits=ReadLimits(max_line_bytes=64 * 1024))
    assert found == ["fcd.xml: an XML element (or the text between two) is longer than "
                     f"max_line_bytes = {64 * 1024} bytes"]


def _damaged(data: bytes, start: int) -> bytes:
    out = bytearray(data)
    for i in range(start, start + 60):
        out[i] ^= 0x55
    return bytes(out)


XML = b"<fcd-export>" + b"".join(
    b'<timestep time="%d.00"><vehicle id="human_0" x="%d" y="0" speed="1" lane="e_0" pos="%d"/></timestep>'
    % (i, i, i) for i in range(3000)) + b"</fcd-export>"


@pytest.mark.parametrize(("name", "data"), [
    # Why: zlib.error from a damaged deflate stream was not caught: the run failed five times.
    ("header.csv.gz", _damaged(gzip.compress(rows(2000)), 12)),
    # Why: the damage lies past the 128 KiB the format sniffer reads: pyarrow's stream raises OSError.
    ("late.csv.gz", gzip.compress(rows(40_000))[:-5000] + b"\x00" * 5000),
    # Why: only ET.ParseError was caught for XML; gzip's errors under iterparse escaped.
    ("fcd.xml.gz", _damaged(gzip.compress(XML), 300)),
    ("cut.xml.gz", gzip.compress(XML)[:2000]),
    # Why: text that is not UTF-8 must be the file's problem, not ours.
    ("latin.csv", HEADER + b"0.0,h\xe9\xff,0.0,1.0\n"),
])
def test_undecodable_files_are_rejections_naming_the_file(tmp_path, name, data) -> None:
    path = tmp_path / name
    path.write_bytes(data)
    found = reasons(path)
    assert found and all(r.startswith(f"{name}: ") for r in found), found


def test_a_damaged_gzip_upload_is_rejected_by_the_handler_and_on_reprocess(local_settings) -> None:
    # Why: the handler read the provenance line through gzip without catching zlib.error: "failed",
    # retried five times and dead-lettered; a forced reprocess raised the same error.
    pipeline = create_pipeline(local_settings)
    try:
        layout = keys.RunKeys("ring-22-v1", "damaged1")
        pipeline.store.put_bytes(layout.trajectory("run.csv.gz"), _damaged(gzip.compress(rows(2000)), 12))
        pipeline.store.put_bytes(layout.metadata, json.dumps(
            {"scenario_id": "ring-22-v1", "controller": "idm", "filename": "run.csv.gz"}).encode())
        for force in (False, True):
            assert process_run(layout.scenario_id, layout.run_id, pipeline.deps, force=force) == "rejected"
        run = pipeline.get_run(layout.run_id)
        assert run.status == "rejected"
        # The provenance read meets the damage first and names the file and zlib's words.
        assert [r["file"] for r in run.reasons] == ["run.csv.gz"]
        assert "not readable" in run.reasons[0]["message"] and "invalid code lengths set" in run.reasons[0]["message"]
    finally:
        pipeline.close()


def test_the_handler_never_uses_the_clients_file_name_as_a_path(local_settings, ring_csv) -> None:
    # Why: metadata written straight into the bucket may carry any name; it became a path on disk.
    pipeline = create_pipeline(local_settings)
    try:
        name = "x" * 300 + ".csv"
        with open(ring_csv, "rb") as f:
            record = pipeline.submit(f, RunMetadata(scenario_id="ring-22-v1", controller="idm", filename=name,
                                                    engine="numpy"))
        pipeline.process_pending(60)
        run = pipeline.get_run(record.run_id)
        assert run.status == "done", run.reasons
        assert keys.trajectory_suffix(name) == ".csv"
    finally:
        pipeline.close()
