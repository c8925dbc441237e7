"""A run's tables over HTTP when the pipeline runs on S3 + SQS (a moto server), not the embedded store:
``GET /api/v1/runs/{id}/tables/{name}`` as Parquet, CSV and JSON, each the table stored in the bucket."""

from __future__ import annotations

import importlib.util
import io
import math
import sys
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
import pytest
from trajectories import road_wave, write

from wavebench.pipeline.records import RunMetadata
from wavebench.web.paths import API_PREFIX

SCENARIO = "highway-1lane-v1"
TABLE = "vehicle_metrics"


def _serving():
    """``serving`` of tests/web/conftest.py (a conftest cannot be imported by name under importlib mode)."""
    path = Path(__file__).with_name("conftest.py")
    spec = importlib.util.spec_from_file_location("exports_s3_web_conftest", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module.serving


@dataclass
class OnS3:
    url: str
    run_id: str
    pipeline: object
    s3: object
    bucket: str


@pytest.fixture(scope="module")
def on_s3(moto_endpoint, tmp_path_factory, worker_tools) -> Iterator[OnS3]:
    from wavebench.pipeline.factories import s3_client
    from wavebench.pipeline.service import create_pipeline
    from wavebench.web.app import create_app
    from wavebench.web.settings import WebSettings

    name = f"wb-exports-{uuid.uuid4().hex[:8]}"
    tmp = tmp_path_factory.mktemp("exports-s3")
    settings, _ = worker_tools.provisioned(WebSettings(
        data_dir=tmp / "data", store="s3", bucket=name, s3_endpoint_url=moto_endpoint,
        queue_url=f"{moto_endpoint}/000000000000/{name}", reproduce=False, wait_time_s=1, poll_interval_s=0.05,
        run_consumer=False), visibility_timeout_s=30)
    run_file = write(road_wave(SCENARIO, amplitude=2.0, spacing=60.0), tmp / "run.parquet")
    pipeline = create_pipeline(settings)
    try:
        with Path(run_file).open("rb") as fh:
            run = pipeline.submit(fh, RunMetadata(scenario_id=SCENARIO, controller="idm", filename="run.parquet",
                                                  engine="numpy"))
        pipeline.process_pending(timeout_s=120)
        record = pipeline.get_run(run.run_id)
        assert record.status == "done", record.reasons
        with _serving()(create_app(settings, pipeline=pipeline)) as url:
            yield OnS3(url=url, run_id=run.run_id, pipeline=pipeline, s3=s3_client(settings), bucket=name)
    finally:
        pipeline.close()


def test_the_results_are_in_the_bucket(on_s3) -> None:
    keys = [o["Key"] for o in on_s3.s3.list_objects_v2(Bucket=on_s3.bucket, Prefix=f"results/{TABLE}/")
            .get("Contents", [])]
    assert any(f"run={on_s3.run_id}/" in k and k.endswith(f"/{TABLE}.parquet") for k in keys), keys


def _get(on_s3, fmt: str) -> httpx.Response:
    answer = httpx.get(f"{on_s3.url}{API_PREFIX}/runs/{on_s3.run_id}/tables/{TABLE}", params={"format": fmt},
                       timeout=60)
    assert answer.status_code == 200, answer.text
    return answer


def test_parquet_from_s3_is_the_stored_table(on_s3) -> None:
    answer = _get(on_s3, "parquet")
    assert answer.headers["content-type"] == "application/vnd.apache.parquet"
    assert answer.headers["content-disposition"] == f'attachment; filename="{on_s3.run_id}-{TABLE}.parquet"'
    stored = on_s3.pipeline.read_table(on_s3.run_id, TABLE)
    assert stored.num_rows > 0
    assert pq.read_table(io.BytesIO(answer.content)).equals(stored)


def _close(want, got) -> bool:
    if want is None or (isinstance(want, float) and math.isnan(want)):
        return got is None or (isinstance(got, float) and math.isnan(got))
    if isinstance(want, float):
        return got is not None and math.isclose(want, got, rel_tol=1e-12, abs_tol=1e-300)
    return want == got


def test_csv_from_s3_holds_the_stored_rows(on_s3) -> None:
    answer = _get(on_s3, "csv")
    assert answer.headers["content-type"] == "text/csv; charset=utf-8"
    stored = on_s3.pipeline.read_table(on_s3.run_id, TABLE)
    parsed = pacsv.read_csv(io.BytesIO(answer.content),
                            convert_options=pacsv.ConvertOptions(column_types=stored.schema, strings_can_be_null=True,
                                                                 quoted_strings_can_be_null=False))
    assert parsed.column_names == stored.column_names and parsed.num_rows == stored.num_rows
    for column in stored.column_names:
        pairs = zip(stored.column(column).to_pylist(), parsed.column(column).to_pylist(), strict=True)
        assert all(_close(w, g) for w, g in pairs), column


def test_json_from_s3_holds_the_stored_rows(on_s3) -> None:
    answer = _get(on_s3, "json")
    assert answer.headers["content-type"] == "application/json"
    stored = on_s3.pipeline.read_table(on_s3.run_id, TABLE)
    columns = [pc.if_else(pc.is_finite(c), c, pa.scalar(None, c.type)) if pa.types.is_floating(c.type) else c
               for c in stored.columns]
    assert answer.json() == pa.table(columns, names=stored.column_names).to_pylist()
