"""Object stores: the local directory store and S3 (moto over HTTP) behave alike."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow as pa
import pytest

from wavebench.core.errors import NotFound
from wavebench.pipeline import events, keys
from wavebench.pipeline.store import LocalStore, S3Store


@pytest.fixture(params=["local", "s3"])
def store(request, tmp_path: Path):
    if request.param == "local":
        return LocalStore(tmp_path / "bucket", "wb-local")
    from wavebench.pipeline.factories import s3_client

    settings = request.getfixturevalue("s3_settings")
    return S3Store(s3_client(settings), settings.bucket)


def test_put_get_list_delete(store, tmp_path: Path) -> None:
    layout = keys.RunKeys("ring-22-v1", "r1")
    info = store.put_bytes(layout.metadata, b'{"a": 1}')
    assert info.size == 8 and info.etag
    src = tmp_path / "t.csv"
    src.write_bytes(b"time,id\n" * 1000)
    store.put_file(layout.trajectory("my run.CSV"), src)
    listed = [o.key for o in store.list(layout.raw_prefix)]
    assert listed == [layout.metadata, layout.raw_prefix + "trajectory.csv"]
    assert store.get_bytes(layout.raw_prefix + "trajectory.csv") == src.read_bytes()
    assert store.head(layout.metadata).etag == info.etag
    assert store.list_prefixes("raw/") == ["raw/scenario=ring-22-v1/"]
    assert store.delete_prefix(layout.raw_prefix) == 2
    assert list(store.list(layout.raw_prefix)) == []
    with pytest.raises(NotFound):
        store.get_bytes(layout.metadata)


def test_parquet_round_trip(store) -> None:
    table = pa.table({"a": [1, 2, 3], "b": ["x", "y", None]})
    key = keys.RunKeys("ring-22-v1", "r2").result("hist_speed", "pfm-v1", "kpi-abc")
    assert key == "results/hist_speed/scenario=ring-22-v1/run=r2/energy=pfm-v1/query=kpi-abc/hist_speed.parquet"
    store.write_parquet(key, table)
    assert store.read_parquet(key).equals(table)


def test_local_store_emits_s3_shaped_events_for_raw_keys_only(tmp_path: Path) -> None:
    seen: list[dict] = []
    store = LocalStore(tmp_path / "b", "wb-local", notify=seen.append)
    store.put_bytes("raw/scenario=ring-22-v1/run=r 1/trajectory.csv", b"abc")
    store.put_bytes("status/run=r1.json", b"{}")
    assert len(seen) == 1
    record = seen[0]["Records"][0]
    assert record["eventName"] == "ObjectCreated:Put" and record["eventSource"] == "aws:s3"
    assert record["s3"]["bucket"]["name"] == "wb-local"
    # AWS's encoding: '/' and '=' escaped, spaces as '+'.
    assert record["s3"]["object"]["key"] == "raw%2Fscenario%3Dring-22-v1%2Frun%3Dr+1%2Ftrajectory.csv"
    assert record["s3"]["object"]["size"] == 3
    assert record["s3"]["object"]["eTag"] == '"900150983cd24fb0d6963f7d28e17f72"'  # md5("abc")
    refs = list(events.iter_objects(json.loads(json.dumps(seen[0]))))
    assert [r.key for r in refs] == ["raw/scenario=ring-22-v1/run=r 1/trajectory.csv"]


def test_local_store_writes_atomically_and_rejects_escaping_keys(tmp_path: Path) -> None:
    store = LocalStore(tmp_path / "b", "wb-local")

    def boom(_w) -> None:
        raise RuntimeError("disk gone")

    with pytest.raises(RuntimeError):
        store._commit("results/x/part.parquet", boom)
    assert list(store.list("")) == []
    assert not any(p.name.startswith(".tmp-") for p in (tmp_path / "b").rglob("*"))
    for bad in ("../x", "a//b", "/abs", "a/../../b"):
        with pytest.raises(ValueError, match="invalid object key"):
            store.put_bytes(bad, b"")


def test_keys_parse_and_refuse_unsafe_segments() -> None:
    assert keys.parse_raw_key("raw/scenario=i210-5lane-v1/run=r9/metadata.json") == ("i210-5lane-v1", "r9", "metadata.json")
    assert keys.parse_raw_key("results/x/scenario=a/run=b/c") is None
    assert keys.parse_raw_key("raw/scenario=../run=b/c") is None
    assert keys.trajectory_suffix("Run.FCD.XML.gz") == ".xml.gz"
    assert keys.trajectory_suffix("noext") == ".bin"
    with pytest.raises(ValueError, match="run id"):
        keys.RunKeys("ring-22-v1", "a/b")
