"""Create the bucket, queue, dead-letter queue and notification on an S3/SQS endpoint.

For local S3-compatible endpoints (a moto server) and first runs; on AWS the SAM template in
``infra/`` does the same. Idempotent: existing resources are reused.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

from wavebench.pipeline import keys


@dataclass(frozen=True)
class Resources:
    bucket: str
    queue_url: str
    queue_arn: str
    dlq_url: str


def provision(s3, sqs, *, bucket: str, queue_name: str = "wavebench-runs", max_receives: int = 5,
              visibility_timeout_s: int = 300, region: str = "us-east-1") -> Resources:
    """Create (or reuse) the pipeline's resources.

    Args:
        s3: boto3 S3 client.
        sqs: boto3 SQS client.
        bucket: bucket name.
        queue_name: queue name; the dead-letter queue is ``<queue_name>-dlq``.
        max_receives: receives before a message is dead-lettered (RedrivePolicy maxReceiveCount).
        visibility_timeout_s: [s] the queue's visibility timeout.
        region: region of the bucket.
    """
    try:
        if region == "us-east-1":
            s3.create_bucket(Bucket=bucket)
        else:
            s3.create_bucket(Bucket=bucket, CreateBucketConfiguration={"LocationConstraint": region})
    except (s3.exceptions.BucketAlreadyOwnedByYou, s3.exceptions.BucketAlreadyExists):
        pass
    dlq_url = sqs.create_queue(QueueName=f"{queue_name}-dlq",
                               Attributes={"MessageRetentionPeriod": "1209600"})["QueueUrl"]
    dlq_arn = sqs.get_queue_attributes(QueueUrl=dlq_url, AttributeNames=["QueueArn"])["Attributes"]["QueueArn"]
    queue_url = sqs.create_queue(QueueName=queue_name)["QueueUrl"]
    queue_arn = sqs.get_queue_attributes(QueueUrl=queue_url, AttributeNames=["QueueArn"])["Attributes"]["QueueArn"]
    policy = {"Version": "2012-10-17", "Statement": [{
        "Sid": "S3SendsObjectCreated", "Effect": "Allow", "Principal": {"Service": "s3.amazonaws.com"},
        "Action": "sqs:SendMessage", "Resource": queue_arn,
        "Condition": {"ArnLike": {"aws:SourceArn": f"arn:aws:s3:::{bucket}"}}}]}
    sqs.set_queue_attributes(QueueUrl=queue_url, Attributes={
        "VisibilityTimeout": str(visibility_timeout_s),
        "RedrivePolicy": json.dumps({"deadLetterTargetArn": dlq_arn, "maxReceiveCount": str(max_receives)}),
        "Policy": json.dumps(policy)})
    s3.put_bucket_notification_configuration(Bucket=bucket, NotificationConfiguration={
        "QueueConfigurations": [{
            "Id": "raw-objects", "QueueArn": queue_arn, "Events": ["s3:ObjectCreated:*"],
            "Filter": {"Key": {"FilterRules": [{"Name": "prefix", "Value": keys.RAW}]}}}]})
    return Resources(bucket, queue_url, queue_arn, dlq_url)
