"""Hostile upload names and nameless bodies (web/upload.py), checked without the server."""

from __future__ import annotations

import gzip

import pytest

from wavebench.core.errors import InvalidInput
from wavebench.web.upload import check_filename, sniffed_name


@pytest.mark.parametrize(("name", "says"), [
    # Why: a 300-character name was accepted and later used as a path (over the 255 limit of most disks).
    ("x" * 296 + ".csv", "300 characters long, more than max_filename_chars = 255"),
    # Why: NUL and other control characters in a name break paths, logs and headers.
    ("run\x00.csv", "a control character ('\\x00', U+0000) at position 4"),
    ("run\n.csv", "a control character ('\\n', U+000A) at position 4"),
    # Why: a separator in a name is a path, not a name.
    ("../../etc/run.csv", "a path separator ('/', U+002F) at position 3"),
    ("a\\b.csv", "a path separator ('\\\\', U+005C) at position 2"),
])
def test_bad_file_names_are_refused_with_400_naming_the_problem(name, says) -> None:
    with pytest.raises(InvalidInput) as info:
        check_filename(name, 255)
    assert info.value.status == 400
    assert says in info.value.message and info.value.problems[0].column == "filename"


def test_a_plain_name_at_the_limit_passes() -> None:
    assert check_filename("é" * 251 + ".csv", 255) == "é" * 251 + ".csv"


@pytest.mark.parametrize(("head", "name"), [
    # Why: a nameless raw Parquet body was named trajectory.csv and rejected.
    (b"PAR1\x15\x04", "trajectory.parquet"),
    (gzip.compress(b"time,id,x,speed\n"), "trajectory.csv.gz"),
    (gzip.compress(b"<?xml version='1.0'?><fcd-export/>"), "trajectory.xml.gz"),
    (b"\xef\xbb\xbf  <fcd-export>", "trajectory.xml"),
    (b"time,id,x,speed\n", "trajectory.csv"),
])
def test_a_nameless_body_is_named_from_its_first_bytes(head, name) -> None:
    assert sniffed_name(head) == name


def test_a_damaged_gzip_upload_is_refused_over_http_and_nothing_is_stored(client, server) -> None:
    """A gzip header followed by garbage: the provenance read meets zlib.error, which must be a 400."""
    before = len(list(server.data_dir.rglob("metadata.json")))
    body = b"\x1f\x8b\x08\x00\x00\x00\x00\x00\x00\x03" + b"\xff" * 200
    answer = client.post("/api/v1/runs", headers={"Authorization": f"Bearer {server.submit_token}"},
                         files={"file": ("run.csv.gz", body)}, data={"scenario_id": "highway-1lane-v1",
                                                                    "controller": "idm"})
    assert answer.status_code == 400, answer.text
    assert "run.csv.gz" in answer.json()["error"]["message"]
    assert len(list(server.data_dir.rglob("metadata.json"))) == before
    assert client.get("/healthz").status_code == 200
