"""A run written straight into the bucket (no upload endpoint) is submitted when its metadata landed.

Such a metadata.json usually has no ``submitted_at``; it used to be filled with the time of each
read, so "newest first" and the leaderboard's submission column changed with every request.
"""

from __future__ import annotations

import json
import time
from datetime import UTC

from wavebench.pipeline import keys
from wavebench.pipeline.factories import s3_client
from wavebench.pipeline.service import create_pipeline
from wavebench.pipeline.worker import Worker


def test_a_run_put_in_the_bucket_without_submitted_at_keeps_the_time_its_metadata_landed(s3_settings,
                                                                                        ring_csv) -> None:
    s3 = s3_client(s3_settings)
    pipeline = create_pipeline(s3_settings)
    try:
        layout = keys.RunKeys("ring-22-v1", "bucket-1")
        s3.put_object(Bucket=s3_settings.bucket, Key=layout.metadata, Body=json.dumps(
            {"scenario_id": "ring-22-v1", "controller": "idm", "filename": ring_csv.name}).encode())
        landed = s3.head_object(Bucket=s3_settings.bucket, Key=layout.metadata)["LastModified"].astimezone(UTC)
        s3.upload_file(str(ring_csv), s3_settings.bucket, layout.trajectory(ring_csv.name))
        Worker(pipeline.queue, pipeline.deps, pipeline.settings).drain(60)
        run = pipeline.get_run("bucket-1")
        assert run.status == "done"
        assert run.metadata.submitted_at == landed
        time.sleep(1.1)  # S3 times have whole seconds: a time taken per read would now differ
        assert pipeline.get_run("bucket-1").metadata.submitted_at == landed
        assert [r["submitted_at"] for r in pipeline.leaderboard("ring-22-v1")] == [landed.isoformat()]
        other = create_pipeline(s3_settings.model_copy(update={"data_dir": s3_settings.data_dir.parent / "other"}))
        try:  # a second process, reading the bucket alone, agrees
            assert other.get_run("bucket-1").metadata.submitted_at == landed
        finally:
            other.close()
    finally:
        pipeline.close()
        s3.close()
