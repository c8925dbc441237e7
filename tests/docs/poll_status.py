"""Wait, bounded, until a bucket holds ``--expect`` run status objects and every one says done.

Usage: ``python poll_status.py ENDPOINT BUCKET EXPECT TIMEOUT_S``. Prints one JSON line per run
(``{"run_id", "status", "reasons"}``) once all are done; exit 1 with the last states otherwise.
The docs' bucket recipes end with a waiter for the status object; a run is done a moment later.
"""

from __future__ import annotations

import json
import sys
import time

import boto3


def main(endpoint: str, bucket: str, expect: int, timeout_s: float) -> int:
    s3 = boto3.client("s3", endpoint_url=endpoint, region_name="us-east-1")
    deadline = time.monotonic() + timeout_s
    states: dict[str, dict] = {}
    while True:
        listing = s3.list_objects_v2(Bucket=bucket, Prefix="status/").get("Contents", [])
        states = {o["Key"]: json.loads(s3.get_object(Bucket=bucket, Key=o["Key"])["Body"].read()) for o in listing}
        settled = [s for s in states.values() if s.get("status") in ("done", "rejected", "failed")]
        if len(states) >= expect and len(settled) == len(states):
            break
        if time.monotonic() > deadline:
            print(f"not settled after {timeout_s} s: {json.dumps(states)[:3000]}", file=sys.stderr)
            return 1
        time.sleep(0.2)  # a poll interval: the worker writes the object when it is done
    for s in states.values():
        print(json.dumps({"run_id": s.get("run_id"), "status": s.get("status"), "reasons": s.get("reasons")}))
    return 0 if all(s.get("status") == "done" for s in states.values()) else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4])))
