"""Fixtures of the doc-block tests: the input files some blocks take as given, and the stand-in for a
deployed AWS stack (a moto server with the bucket, queue and dead-letter queue of docs/aws.md, and a
``wavebench worker`` consuming it)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import threading
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from docblocks import ROOT  # noqa: E402


@dataclass
class Inputs:
    """Files a block starts from, made once: ``ring.parquet`` / ``ring.csv`` (a ring run with
    FollowerStopper v_des=4 and its provenance), ``human.csv`` (the all-human ring), ``data`` (a data directory holding that run,
    processed) with ``run_id``, and ``my-family.json`` (a family file: the packaged pfm-v2 under
    another id)."""

    root: Path
    run_id: str

    def copy(self, name: str, to: Path) -> None:
        src = self.root / name
        if src.is_dir():
            shutil.copytree(src, to)
        else:
            to.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src, to)


def _family_file(path: Path) -> None:
    doc = json.loads((ROOT / "energy" / "data" / "families" / "pfm-v2.json").read_text())
    text = json.dumps(doc).replace("pfm-v2", "my-family")  # its ids: my-family/<class>, fleet-mix@my-family
    doc = json.loads(text)
    doc["form"] = "pfm-v2"
    path.write_text(json.dumps(doc, indent=1))


def make_inputs(root: Path) -> Inputs:
    import wavebench
    from wavebench.pipeline.records import RunMetadata
    from wavebench.pipeline.service import create_pipeline
    from wavebench.pipeline.settings import PipelineSettings

    for name, controller, params in (("ring.parquet", "follower-stopper", {"v_des": 4}),
                                     ("ring.csv", "follower-stopper", {"v_des": 4}), ("human.csv", None, None)):
        assert wavebench.simulate("ring-22-v1", controller, params=params, out=root / name).rows > 0
    # The per-sample results too (store_trajectories), which docs/aws.md's Athena table `trajectories` reads.
    pipeline = create_pipeline(PipelineSettings(data_dir=root / "data", reproduce=False, store_trajectories=True))
    try:
        with (root / "ring.parquet").open("rb") as fh:
            run = pipeline.submit(fh, RunMetadata(scenario_id="ring-22-v1", controller="follower-stopper",
                                                       filename="ring.parquet", submitter="alice"))
        pipeline.process_pending(timeout_s=120)
        assert pipeline.get_run(run.run_id).status == "done", pipeline.get_run(run.run_id).reasons
    finally:
        pipeline.close()
    _family_file(root / "my-family.json")
    (root / "my-families").mkdir()
    shutil.copyfile(root / "my-family.json", root / "my-families" / "my-family.json")
    return Inputs(root=root, run_id=run.run_id)


class LazyInputs:
    """:class:`Inputs`, made on the first :meth:`get` (from any thread, once): the doc-block jobs that need
    none start while they are made."""

    def __init__(self, root: Path) -> None:
        self._root, self._lock, self._made = root, threading.Lock(), None

    def get(self) -> Inputs:
        with self._lock:
            if self._made is None:
                self._made = make_inputs(self._root)
            return self._made


@pytest.fixture(scope="session")
def lazy_inputs(tmp_path_factory) -> LazyInputs:
    return LazyInputs(tmp_path_factory.mktemp("doc-inputs"))


@pytest.fixture(scope="session")
def inputs(lazy_inputs) -> Inputs:
    return lazy_inputs.get()


@dataclass
class Deployed:
    """What docs/aws.md's deployed stack gives a reader: the endpoint (moto, for AWS), the bucket
    of the docs' example name, its queue and dead-letter queue, a worker consuming the queue."""

    endpoint: str
    bucket: str
    queue_url: str
    dlq_url: str


@pytest.fixture(scope="module")
def deployed(moto_endpoint, tmp_path_factory, worker_tools) -> Iterator[Deployed]:
    from wavebench.pipeline.settings import PipelineSettings

    bucket = "wavebench-runs-123456789012"  # docs/aws.md's example name, on this moto server only
    queue = f"wavebench-runs-{uuid.uuid4().hex[:8]}"
    settings, res = worker_tools.provisioned(PipelineSettings(
        data_dir=tmp_path_factory.mktemp("deployed-worker"), store="s3", bucket=bucket, s3_endpoint_url=moto_endpoint,
        queue_url=f"{moto_endpoint}/000000000000/{queue}", wait_time_s=1, poll_interval_s=0.1, reproduce=False),
        visibility_timeout_s=60)
    log = tmp_path_factory.mktemp("deployed-log") / "worker.log"
    with log.open("w") as out:
        worker = subprocess.Popen(worker_tools.command(), env=worker_tools.env(settings),
                                  stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        yield Deployed(endpoint=moto_endpoint, bucket=bucket, queue_url=res.queue_url, dlq_url=res.dlq_url)
    finally:
        worker.terminate()
        try:
            worker.wait(timeout=30)
        except subprocess.TimeoutExpired:
            worker.kill()
            worker.wait(timeout=30)
