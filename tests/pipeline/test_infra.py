"""infra/template.yaml: valid for cfn-lint and for the SAM translator (both offline), and in step
with the code (key layout, handler, Glue columns); a broken copy fails both."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pyarrow as pa
import pytest
import yaml

from wavebench.pipeline import keys
from wavebench.pipeline.kpi_columns import RUN_KPI_COLUMNS
from wavebench.pipeline.trajectories import TRAJECTORY_ENERGY_SCHEMA

TEMPLATE = Path(__file__).resolve().parents[2] / "infra" / "template.yaml"
GLUE_TYPES = {pa.float64(): "double", pa.string(): "string", pa.int32(): "int", pa.int64(): "bigint",
              pa.bool_(): "boolean"}


@pytest.fixture(autouse=True)
def _region(monkeypatch) -> None:
    # The translator fills AWS::Region from boto3's default session.
    monkeypatch.setenv("AWS_DEFAULT_REGION", "us-east-1")


class ManagedPolicies:
    """The translator asks IAM for managed policy ARNs; offline, this map answers."""

    def load(self) -> dict[str, str]:
        return {"AWSLambdaBasicExecutionRole": "arn:aws:iam::aws:policy/service-role/AWSLambdaBasicExecutionRole",
                "AWSLambdaSQSQueueExecutionRole":
                    "arn:aws:iam::aws:policy/service-role/AWSLambdaSQSQueueExecutionRole"}


def load_template() -> dict:
    return yaml.safe_load(TEMPLATE.read_text())


def translate(template: dict) -> dict:
    from samtranslator.translator.transform import transform

    packaged = copy.deepcopy(template)
    # What `sam package` does before the transform runs: local code becomes an S3 object.
    packaged["Resources"]["ProcessRunFunction"]["Properties"]["CodeUri"] = "s3://wb-artifacts/process-run.zip"
    return transform(packaged, {"BucketName": "wb-test-bucket"}, ManagedPolicies())


def lint(template: dict, tmp_path: Path) -> list:
    from cfnlint.api import ManualArgs, lint_file

    path = tmp_path / "template.yaml"
    path.write_text(yaml.safe_dump(template, sort_keys=False))
    return [m for m in lint_file(path, config=ManualArgs(regions=["us-east-1"])) if m.rule.id.startswith("E")]


def test_template_passes_cfn_lint_and_sam_translator(tmp_path: Path) -> None:
    template = load_template()
    assert lint(template, tmp_path) == []
    out = translate(template)
    resources = out["Resources"]
    (mapping,) = [r for r in resources.values() if r["Type"] == "AWS::Lambda::EventSourceMapping"]
    assert mapping["Properties"]["FunctionResponseTypes"] == ["ReportBatchItemFailures"]
    assert mapping["Properties"]["EventSourceArn"] == {"Fn::GetAtt": ["RunsQueue", "Arn"]}
    function = resources["ProcessRunFunction"]["Properties"]
    assert function["Handler"] == "wavebench.pipeline.aws_lambda.handler"
    assert function["Role"] == {"Fn::GetAtt": ["ProcessRunRole", "Arn"]}
    # No role the translator made on its own (it would carry a broad managed policy).
    assert [k for k, r in resources.items() if r["Type"] == "AWS::IAM::Role"] == ["ProcessRunRole"]


def test_wiring_matches_the_code() -> None:
    res = load_template()["Resources"]
    (notification,) = res["RunsBucket"]["Properties"]["NotificationConfiguration"]["QueueConfigurations"]
    assert notification["Filter"]["S3Key"]["Rules"] == [{"Name": "prefix", "Value": keys.RAW}]
    redrive = res["RunsQueue"]["Properties"]["RedrivePolicy"]
    assert redrive["deadLetterTargetArn"] == {"Fn::GetAtt": ["RunsDeadLetterQueue", "Arn"]}
    policy = res["RunsQueuePolicy"]["Properties"]["PolicyDocument"]["Statement"][0]
    assert policy["Principal"] == {"Service": "s3.amazonaws.com"} and policy["Action"] == "sqs:SendMessage"
    env = res["ProcessRunFunction"]["Properties"]["Environment"]["Variables"]
    assert env["WAVEBENCH_STORE"] == "s3" and env["WAVEBENCH_QUEUE_URL"] == {"Ref": "RunsQueue"}
    from wavebench.pipeline.handlers import handler  # the Handler string names a real function

    assert callable(handler)


def test_iam_is_least_privilege() -> None:
    statements = load_template()["Resources"]["ProcessRunRole"]["Properties"]["Policies"][0]["PolicyDocument"]["Statement"]
    text = json.dumps(statements)
    assert '"*"' not in text and "s3:*" not in text and "sqs:*" not in text
    actions = {a for s in statements for a in ([s["Action"]] if isinstance(s["Action"], str) else s["Action"])}
    # DeleteObject: the handler removes what it wrote for a run deleted meanwhile (never an upload).
    assert actions == {"s3:GetObject", "s3:PutObject", "s3:DeleteObject", "s3:ListBucket", "sqs:ReceiveMessage",
                       "sqs:DeleteMessage",
                       "sqs:GetQueueAttributes", "sqs:ChangeMessageVisibility", "sqs:SendMessage", "logs:CreateLogStream",
                       "logs:PutLogEvents"}
    raw = next(s for s in statements if s["Sid"] == "ReadRawUploads")
    assert raw["Action"] == "s3:GetObject"  # the function never rewrites an upload
    deleting = [s for s in statements if "s3:DeleteObject" in s["Action"]]
    assert deleting and all("/raw/" not in json.dumps(s["Resource"]) for s in deleting)


@pytest.mark.parametrize(("table", "schema"), [
    ("TrajectoriesTable", {f.name: f.type for f in TRAJECTORY_ENERGY_SCHEMA}),
    ("RunKpisTable", {c.name: c.arrow_type for c in RUN_KPI_COLUMNS}),
])
def test_glue_tables_match_the_parquet_layout(table: str, schema: dict) -> None:
    table_input = load_template()["Resources"][table]["Properties"]["TableInput"]
    columns = table_input["StorageDescriptor"]["Columns"]
    assert [(c["Name"], c["Type"]) for c in columns] == [(n, GLUE_TYPES[t]) for n, t in schema.items()]
    assert [p["Name"] for p in table_input["PartitionKeys"]] == ["scenario", "run", "energy", "query"]
    name = table_input["Name"]
    assert table_input["StorageDescriptor"]["Location"] == {"Fn::Sub": f"s3://${{BucketName}}/{keys.RESULTS}{name}/"}
    key = keys.RunKeys("ring-22-v1", "r1").result(name, "pfm-v1", "kpi-x")
    assert key == f"results/{name}/scenario=ring-22-v1/run=r1/energy=pfm-v1/query=kpi-x/{name}.parquet"


def test_broken_copies_fail(tmp_path: Path) -> None:
    from samtranslator.model.exceptions import InvalidDocumentException

    # An event type SAM does not know: the translator refuses it (cfn-lint alone lets it pass,
    # which is why both run).
    broken = load_template()
    events = broken["Resources"]["ProcessRunFunction"]["Properties"]["Events"]
    events["RunsQueueMessages"]["Type"] = "SQSQueue"
    with pytest.raises(InvalidDocumentException, match="SQSQueue|Type"):
        translate(broken)
    # A policy naming a resource that does not exist: cfn-lint refuses it.
    dangling = load_template()
    dangling["Resources"]["ProcessRunRole"]["Properties"]["Policies"][0]["PolicyDocument"]["Statement"][3][
        "Resource"] = {"Fn::GetAtt": ["NoSuchQueue", "Arn"]}
    assert any("NoSuchQueue" in m.message for m in lint(dangling, tmp_path))
