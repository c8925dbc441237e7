"""The store and queue unreachable: uploads are refused with 503 and leave nothing listed, and a
worker rides out the outage and finishes every run by itself once the endpoint is back.

A TCP forwarder between the clients and the moto server is the fault: cutting it closes its
listening socket and every connection through it (clients see refused and reset connections,
as with a stopped server), restoring it listens again on the same port, and moto keeps its
buckets and queues meanwhile.
"""

from __future__ import annotations

import contextlib
import logging
import socket
import threading
import time
from pathlib import Path

import boto3
import httpx
import pytest

from wavebench.pipeline import keys, worker
from wavebench.pipeline.service import create_pipeline
from wavebench.web.app import create_app
from wavebench.web.auth import TokenStore
from wavebench.web.paths import API_PREFIX
from wavebench.web.settings import WebSettings

from .test_e2e_moto import put_run
from .test_run_faults import serving


class Forwarder:
    """A TCP forwarder from 127.0.0.1:``port`` to ``target``, which can be cut and restored."""

    def __init__(self, target: tuple[str, int]) -> None:
        self.target = target
        probe = socket.socket()
        probe.bind(("127.0.0.1", 0))
        self.port = probe.getsockname()[1]
        probe.close()
        self._lock = threading.Lock()
        self._conns: list[socket.socket] = []
        self._listener: socket.socket | None = None
        self.restore()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def restore(self) -> None:
        listener = socket.socket()
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind(("127.0.0.1", self.port))
        listener.listen(64)
        self._listener = listener
        threading.Thread(target=self._accept, args=(listener,), daemon=True).start()

    def cut(self) -> None:
        with self._lock:
            listener, self._listener = self._listener, None
            conns, self._conns = self._conns, []
        if listener is not None:
            listener.close()
        for c in conns:
            try:
                c.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, b"\x01\x00\x00\x00\x00\x00\x00\x00")  # reset
                c.close()
            except OSError:
                pass

    def _accept(self, listener: socket.socket) -> None:
        while True:
            try:
                client, _ = listener.accept()
            except OSError:
                return  # cut
            try:
                upstream = socket.create_connection(self.target, timeout=5)
            except OSError:
                client.close()
                continue
            with self._lock:
                if self._listener is not listener:
                    client.close()
                    upstream.close()
                    return
                self._conns += [client, upstream]
            for a, b in ((client, upstream), (upstream, client)):
                threading.Thread(target=self._pipe, args=(a, b), daemon=True).start()

    @staticmethod
    def _pipe(src: socket.socket, dst: socket.socket) -> None:
        try:
            while data := src.recv(65536):
                dst.sendall(data)
        except OSError:
            pass
        finally:
            for s in (src, dst):
                with contextlib.suppress(OSError):
                    s.shutdown(socket.SHUT_RDWR)


@pytest.fixture
def forwarder(moto_endpoint: str):
    host, port = moto_endpoint.removeprefix("http://").split(":")
    fwd = Forwarder((host, int(port)))
    yield fwd
    fwd.cut()


@pytest.fixture
def via(s3_settings, forwarder):
    """The S3 settings with every call going through the forwarder."""
    moto = s3_settings.s3_endpoint_url
    return s3_settings.model_copy(update={"s3_endpoint_url": forwarder.url,
                                          "queue_url": s3_settings.queue_url.replace(moto, forwarder.url),
                                          "reproduce": False})


@pytest.fixture
def direct(s3_settings):
    """A boto3 S3 client straight to moto (never cut): what really is in the bucket."""
    client = boto3.client("s3", endpoint_url=s3_settings.s3_endpoint_url, region_name="us-east-1")
    yield client
    client.close()


def bucket_keys(s3, bucket: str) -> list[str]:
    return sorted(o["Key"] for o in s3.list_objects_v2(Bucket=bucket).get("Contents", []))


def wait_for(what, deadline_s: float, step_s: float = 0.05):
    """Poll ``what()`` until it returns something true, at most ``deadline_s`` [s]; returns it."""
    deadline = time.monotonic() + deadline_s
    while not (got := what()):
        assert time.monotonic() < deadline, f"not within {deadline_s} s"
        time.sleep(step_s)
    return got


@pytest.fixture
def web(via):
    settings = WebSettings(**(via.model_dump() | {"run_consumer": False}))
    pipeline = create_pipeline(settings)
    token = TokenStore.in_data_dir(settings.data_dir).create("admin", admin=True)
    with serving(create_app(settings, pipeline=pipeline)) as client:
        yield client, {"Authorization": f"Bearer {token}"}, pipeline
    pipeline.close()


def upload(client, headers, path: Path, **fields) -> httpx.Response:
    with path.open("rb") as f:
        return client.post(f"{API_PREFIX}/runs", headers=headers, files={"file": (path.name, f)},
                           data={"scenario_id": "ring-22-v1", "controller": "idm", **fields})


def test_an_upload_while_the_store_is_unreachable_is_a_503_and_stores_nothing(web, forwarder, direct, via,
                                                                             ring_csv) -> None:
    client, headers, pipeline = web
    forwarder.cut()
    started = time.monotonic()
    answer = upload(client, headers, ring_csv)
    took = time.monotonic() - started
    assert answer.status_code == 503, answer.text
    assert int(answer.headers["Retry-After"]) >= 1
    error = answer.json()["error"]
    assert error["code"] == "unavailable"
    assert "could not be reached" in error["message"] and "not accepted" in error["message"]
    assert took < 20, took  # botocore's bounded retries: seconds, not minutes
    print(f"503 after {took:.2f} s")
    forwarder.restore()
    assert [k for k in bucket_keys(direct, via.bucket) if not k.startswith("deleted/")] == []
    assert client.get(f"{API_PREFIX}/runs", headers=headers).json() == []
    answer = upload(client, headers, ring_csv)  # the endpoint is back: accepted
    assert answer.status_code == 202, answer.text


def test_an_upload_cut_half_way_is_undone_once_the_store_answers(web, forwarder, direct, via, ring_csv) -> None:
    client, headers, pipeline = web
    put_file = pipeline.store.put_file

    def cut_then_put(*args, **kwargs):  # metadata and queued status are stored; the trajectory is not
        forwarder.cut()
        return put_file(*args, **kwargs)

    pipeline.store.put_file = cut_then_put
    answer = upload(client, headers, ring_csv)
    pipeline.store.put_file = put_file
    assert answer.status_code == 503, answer.text
    assert "will be removed when the store answers again" in answer.json()["error"]["message"]
    assert pipeline.catalog.list() == []  # not listed here even while the store is away
    left = bucket_keys(direct, via.bucket)
    (run_id,) = {keys.parse_status_key(k) for k in left if k.startswith(keys.STATUS)}
    forwarder.restore()
    assert pipeline.recover_uploads() == [run_id]
    assert [k for k in bucket_keys(direct, via.bucket) if run_id in k and not k.startswith("deleted/")] == []
    assert client.get(f"{API_PREFIX}/runs", headers=headers).json() == []
    assert list(pipeline.pending.directory.iterdir()) == []


def test_a_worker_rides_out_an_outage_mid_run_and_recovers_by_itself(via, forwarder, direct, make_ring_csv,
                                                                      monkeypatch, caplog) -> None:
    caplog.set_level(logging.INFO, logger="wavebench.pipeline.worker")
    runs = [f"out-{k}" for k in range(3)]
    for k, run_id in enumerate(runs):
        put_run(direct, via.bucket, run_id, make_ring_csv(f"o{k}.csv", seed=k, duration_s=330.0))
    # The message in flight when the endpoint went away could not be given back (the queue was
    # away too): it returns when its lease ends, so the lease bounds the recovery.
    settings = via.model_copy(update={"max_receives": 3, "retry_delay_s": 1, "visibility_timeout_s": 30,
                                      "lease_s": 3, "max_backoff_s": 2.0})
    pipeline = create_pipeline(settings)
    compute = pipeline.deps.compute
    cuts = []

    def compute_then_cut(*args, **kwargs):  # the endpoint goes away in the middle of the first run
        result = compute(*args, **kwargs)
        if not cuts:
            cuts.append(time.monotonic())
            forwarder.cut()
        return result

    pipeline.deps.compute = compute_then_cut
    consumer = worker.Worker(pipeline.queue, pipeline.deps, settings)
    consumer.start()
    try:
        wait_for(lambda: "the store does not answer" in caplog.text, 60)
        # Out for longer than three receives' worth of retries would take without the outage check.
        wait_for(lambda: caplog.text.count("next attempt in") >= 3, 60)
        forwarder.restore()
        restored = time.monotonic()
        wait_for(lambda: {r.run_id: r.status for r in pipeline.list_runs()} == dict.fromkeys(runs, "done"), 120, 0.1)
        recovered_s = time.monotonic() - restored
        # The message the outage kept from being given back comes again when its lease ends, and
        # the consumer still running settles it: nothing is left on the queue, nothing dead.
        wait_for(lambda: pipeline.queue.counts() == {"visible": 0, "in_flight": 0, "dead": 0}, 60, 0.2)
    finally:
        consumer.stop()
        pipeline.close()
    check = create_pipeline(via.model_copy(update={"data_dir": via.data_dir.parent / "check"}))
    try:
        for run_id in runs:
            run = check.get_run(run_id)
            assert run.status == "done" and run.attempts <= 2, run
            tables = [k.split("/")[1] for k in bucket_keys(direct, via.bucket)
                      if k.startswith(keys.RESULTS) and f"/run={run_id}/" in k]
            assert len(tables) == len(set(tables)) > 10
        wait_for(lambda: check.queue.counts() == {"visible": 0, "in_flight": 0, "dead": 0}, 30, 0.2)
    finally:
        check.close()
    assert "answer again" in caplog.text
    assert f"run {runs[0]} retry in " in caplog.text or any(f"run {r} retry in " in caplog.text for r in runs)
    # Noticed within one backoff (2 s here) or the lease (3 s), plus processing the three short runs.
    assert recovered_s < 30, recovered_s
    print(f"recovered {recovered_s:.1f} s after the endpoint came back")
