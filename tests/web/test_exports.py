"""Results out over real sockets: a run's tables as Parquet, CSV and JSON, the leaderboard as CSV,
and spreadsheet formulas typed by a submitter neutralised in every CSV cell.

The table and leaderboard reads use the session's server (its three processed runs, read only);
the formula tests run a server of their own, whose one run was submitted over HTTP by a token
named like a formula, with a formula for controller, parameters, notes and every vehicle id.
"""

from __future__ import annotations

import csv
import importlib.util
import io
import json
import math
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
import pytest
from trajectories import road_wave
from typer.testing import CliRunner

from wavebench import exit_codes
from wavebench.cli import app
from wavebench.pipeline.service import Pipeline, create_pipeline
from wavebench.web.app import create_app
from wavebench.web.auth import TokenStore
from wavebench.web.exports import BATCH_ROWS, FORMULA_STARTS, csv_chunks, json_chunks, neutralise
from wavebench.web.paths import API_PREFIX
from wavebench.web.schemas import FLAG_COLUMNS
from wavebench.web.settings import WebSettings

SCENARIO = "highway-1lane-v1"

#: One classic payload per dangerous leading character (OWASP, "CSV injection").
PAYLOADS = {"=": "=cmd|' /C calc'!A0", "+": "+1+cmd|' /C calc'!A0", "-": "-2+3+cmd|' /C calc'!A0",
            "@": "@SUM(1+1)*cmd|' /C calc'!A0", "\t": "\t=1+1", "\r": "\r=1+1"}


def _serving():
    """``serving`` of tests/web/conftest.py (a conftest cannot be imported by name under importlib mode)."""
    path = Path(__file__).with_name("conftest.py")
    spec = importlib.util.spec_from_file_location("exports_web_conftest", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module.serving


def _table(client: httpx.Client, run_id: str, name: str, **kw) -> httpx.Response:
    return client.get(f"{API_PREFIX}/runs/{run_id}/tables/{name}", **kw)


def _missing(value: float | None) -> bool:
    return value is None or math.isnan(value)


def _null_non_finite(table: pa.Table) -> list[dict]:
    columns = [pc.if_else(pc.is_finite(c), c, pa.scalar(None, c.type)) if pa.types.is_floating(c.type) else c
               for c in table.columns]
    return pa.table(columns, names=table.column_names).to_pylist()


# --- a run's tables ------------------------------------------------------------------------------

def test_a_done_run_lists_its_tables_with_their_urls(client, server) -> None:
    run = client.get(f"{API_PREFIX}/runs/{server.seeded.smooth}").json()
    assert {"vehicle_metrics", "time_space", "trajectories", "run_kpis"} <= set(run["tables"])
    assert run["table_urls"] == {n: f"{API_PREFIX}/runs/{server.seeded.smooth}/tables/{n}" for n in run["tables"]}
    listed = client.get(f"{API_PREFIX}/compare", params={"runs": server.seeded.smooth}).json()["runs"][0]
    assert listed["table_urls"] == run["table_urls"]


def test_every_table_as_parquet_is_the_stored_table(client, server, pipeline) -> None:
    run_id = server.seeded.smooth
    for name in client.get(f"{API_PREFIX}/runs/{run_id}").json()["tables"]:
        answer = _table(client, run_id, name)  # no ?format, no Accept: Parquet
        assert answer.status_code == 200, answer.text
        assert answer.headers["content-type"] == "application/vnd.apache.parquet"
        assert answer.headers["content-disposition"] == f'attachment; filename="{run_id}-{name}.parquet"'
        assert int(answer.headers["content-length"]) == len(answer.content)
        assert pq.read_table(io.BytesIO(answer.content)).equals(pipeline.read_table(run_id, name)), name


@pytest.mark.parametrize("name", ["vehicle_metrics", "hist_mpg", "trajectories"])
def test_csv_and_json_hold_the_stored_rows(client, server, pipeline, name) -> None:
    run_id = server.seeded.smooth
    stored = pipeline.read_table(run_id, name)
    as_csv = _table(client, run_id, name, params={"format": "csv"})
    assert as_csv.status_code == 200, as_csv.text
    assert as_csv.headers["content-type"] == "text/csv; charset=utf-8"
    assert as_csv.headers["content-disposition"] == f'attachment; filename="{run_id}-{name}.csv"'
    assert "content-length" not in as_csv.headers  # streamed, a row group at a time
    parsed = pacsv.read_csv(io.BytesIO(as_csv.content),
                            convert_options=pacsv.ConvertOptions(column_types=stored.schema, strings_can_be_null=True,
                                                                    quoted_strings_can_be_null=False))
    assert parsed.column_names == stored.column_names and parsed.num_rows == stored.num_rows
    for column in stored.column_names:
        want, got = stored.column(column).to_pylist(), parsed.column(column).to_pylist()
        if pa.types.is_floating(stored.schema.field(column).type):
            assert all(_missing(w) and _missing(g) or math.isclose(w, g, rel_tol=1e-12)
                       for w, g in zip(want, got, strict=True)), column
        else:
            assert got == want, column
    if stored.num_rows > BATCH_ROWS:  # the per-sample trajectory: its JSON is checked in chunks below
        return
    as_json = _table(client, run_id, name, params={"format": "json"})
    assert as_json.status_code == 200 and as_json.headers["content-type"] == "application/json"
    assert as_json.json() == _null_non_finite(stored)


@pytest.mark.parametrize(("accept", "media"), [
    ("text/csv", "text/csv; charset=utf-8"),
    ("application/json", "application/json"),
    ("application/octet-stream", "application/vnd.apache.parquet"),
    ("application/vnd.apache.parquet", "application/vnd.apache.parquet"),
    ("text/html;q=0.9, application/json;q=0.5, text/csv;q=0.8", "text/csv; charset=utf-8"),
    ("*/*", "application/vnd.apache.parquet"),
])
def test_the_accept_header_chooses_the_format(client, server, accept, media) -> None:
    answer = _table(client, server.seeded.smooth, "vehicle_metrics", headers={"Accept": accept})
    assert answer.status_code == 200, answer.text
    assert answer.headers["content-type"] == media
    assert "Accept" in answer.headers["vary"]


def test_format_wins_over_accept(client, server) -> None:
    answer = _table(client, server.seeded.smooth, "vehicle_metrics", params={"format": "json"},
                    headers={"Accept": "text/csv"})
    assert answer.headers["content-type"] == "application/json" and isinstance(answer.json(), list)


def test_unknown_table_format_accept_and_run_are_errors_in_the_one_shape(client, server) -> None:
    run_id = server.seeded.smooth
    missing = _table(client, run_id, "no_such_table")
    assert missing.status_code == 404
    message = missing.json()["error"]["message"]
    assert "'no_such_table'" in message and "vehicle_metrics" in message  # names it, and lists the real ones
    bad_format = _table(client, run_id, "vehicle_metrics", params={"format": "xlsx"})
    assert bad_format.status_code == 400 and "'xlsx'" in bad_format.json()["error"]["message"]
    html_only = _table(client, run_id, "vehicle_metrics", headers={"Accept": "text/html"})
    assert html_only.status_code == 406, html_only.text
    assert html_only.json()["error"]["code"] == "not_acceptable"
    assert _table(client, "r00000000T000000-deadbeef", "vehicle_metrics").status_code == 404


def test_csv_of_a_table_larger_than_a_batch_comes_in_several_chunks() -> None:
    table = pa.table({"x": pa.array(range(3 * BATCH_ROWS + 5), pa.int64()),
                      "id": pa.array([f"v{i}" for i in range(3 * BATCH_ROWS + 5)])})
    chunks = list(csv_chunks(table))
    assert len(chunks) >= 3
    assert pacsv.read_csv(io.BytesIO(b"".join(chunks))).equals(table)
    assert json.loads(b"".join(json_chunks(table))) == table.to_pylist()


# --- the leaderboard as CSV ----------------------------------------------------------------------

def _csv_rows(answer: httpx.Response) -> list[dict[str, str]]:
    assert answer.status_code == 200, answer.text
    assert answer.headers["content-type"] == "text/csv; charset=utf-8"
    return list(csv.DictReader(io.StringIO(answer.text)))


def test_leaderboard_entries_csv_is_the_json_flattened(client, server) -> None:
    board = client.get(f"{API_PREFIX}/leaderboard/{SCENARIO}").json()
    answer = client.get(f"{API_PREFIX}/leaderboard/{SCENARIO}/entries.csv")
    rows = _csv_rows(answer)
    assert answer.headers["content-disposition"] == (
        f'attachment; filename="leaderboard-{SCENARIO}-fleet-mix-v1-entries.csv"')
    assert [r["entry_id"] for r in rows] == [e["entry_id"] for e in board["entries"]] and len(rows) >= 3
    for row, entry in zip(rows, board["entries"], strict=True):
        assert int(row["rank"]) == entry["rank"]
        assert float(row["fuel_economy_mpg"]) == pytest.approx(entry["fuel_economy_mpg"]["value"], rel=1e-12)
        assert json.loads(row["params"]) == entry["params"]
        assert row["distribution_id"] == "fleet-mix-v1"
    assert {"fuel_economy_mpg_low", "fuel_economy_mpg_high", "fuel_economy_mpg_n"} <= set(rows[0])
    for flag in FLAG_COLUMNS:  # a flag is one column, as in the JSON
        assert flag in rows[0] and f"{flag}_low" not in rows[0]
        assert [r[flag] for r in rows] == [{True: "True", False: "False", None: ""}[e[flag]] for e in board["entries"]]


def test_leaderboard_runs_csv_has_one_row_per_ranked_run(client, server) -> None:
    distribution = "all-midsize_suv"
    known = {d["id"] for d in client.get(f"{API_PREFIX}/distributions").json()}
    distribution = distribution if distribution in known else sorted(known)[0]
    board = client.get(f"{API_PREFIX}/leaderboard/{SCENARIO}", params={"distribution": distribution}).json()
    answer = client.get(f"{API_PREFIX}/leaderboard/{SCENARIO}/runs.csv", params={"distribution": distribution})
    rows = _csv_rows(answer)
    assert [r["run_id"] for r in rows] == [r["run_id"] for r in board["rows"]]
    assert {server.seeded.baseline, server.seeded.smooth, server.seeded.rough} <= {r["run_id"] for r in rows}
    assert {r["distribution_id"] for r in rows} == {distribution}
    assert f"-{distribution}-runs.csv" in answer.headers["content-disposition"]


def test_leaderboard_csv_of_an_unknown_scenario_or_distribution_is_404(client) -> None:
    assert client.get(f"{API_PREFIX}/leaderboard/no-such-v1/entries.csv").status_code == 404
    answer = client.get(f"{API_PREFIX}/leaderboard/{SCENARIO}/runs.csv", params={"distribution": "nope"})
    assert answer.status_code == 404 and answer.json()["error"]["code"] == "not_found"


# --- formulas typed by a submitter ---------------------------------------------------------------

@dataclass
class Hostile:
    url: str
    run_id: str
    submitter: str
    controller: str
    params: dict
    pipeline: Pipeline


@pytest.fixture(scope="module")
def hostile(tmp_path_factory) -> Iterator[Hostile]:
    data = tmp_path_factory.mktemp("exports-hostile")
    settings = WebSettings(data_dir=data, run_consumer=False, reproduce=False, poll_interval_s=0.05,
                           write_limit_per_minute_token=0, write_limit_per_minute_address=0)
    pipeline = create_pipeline(settings)
    submitter = PAYLOADS["@"]
    token = TokenStore.in_data_dir(data).create(submitter)
    table = road_wave(SCENARIO, amplitude=2.0, spacing=400.0)
    ids = pc.binary_join_element_wise(PAYLOADS["-"] + "_", table["id"], "")  # every vehicle id a formula
    table = table.set_column(table.schema.get_field_index("id"), "id", ids)
    body = io.BytesIO()
    pq.write_table(table, body)
    params = {"gain": PAYLOADS["+"], "tab": PAYLOADS["\t"], "cr": PAYLOADS["\r"]}
    try:
        with _serving()(create_app(settings, pipeline=pipeline)) as url:
            answer = httpx.post(f"{url}{API_PREFIX}/runs", headers={"Authorization": f"Bearer {token}"},
                                files={"file": ("=HYPERLINK(1).parquet", body.getvalue(), "application/octet-stream")},
                                data={"scenario_id": SCENARIO, "controller": PAYLOADS["="], "params": json.dumps(params),
                                      "notes": PAYLOADS["@"]}, timeout=60)
            assert answer.status_code == 202, answer.text
            run_id = answer.json()["run_id"]
            pipeline.process_pending(timeout_s=120)
            assert pipeline.get_run(run_id).status == "done", pipeline.get_run(run_id).reasons
            yield Hostile(url=url, run_id=run_id, submitter=submitter, controller=PAYLOADS["="], params=params,
                          pipeline=pipeline)
    finally:
        pipeline.close()


def _cells(text: str) -> list[str]:
    return [cell for row in csv.reader(io.StringIO(text, newline="")) for cell in row]


def _is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def _assert_no_formula(text: str, where: str) -> list[str]:
    cells = _cells(text)
    assert cells, where
    risky = [c for c in cells if c.startswith(FORMULA_STARTS) and not _is_number(c)]
    assert not risky, (where, risky[:5])
    return cells


def test_no_csv_cell_of_submitted_text_can_be_a_formula(hostile) -> None:
    run_id = hostile.run_id
    with httpx.Client(base_url=hostile.url, timeout=60) as c:
        runs_csv = c.get(f"{API_PREFIX}/leaderboard/{SCENARIO}/runs.csv").text
        entries_csv = c.get(f"{API_PREFIX}/leaderboard/{SCENARIO}/entries.csv").text
        kpis_csv = _table(c, run_id, "run_kpis", params={"format": "csv"}).text
        trajectory_csv = _table(c, run_id, "trajectories", params={"format": "csv"}).text
        energy_csv = _table(c, run_id, "vehicle_energy", headers={"Accept": "text/csv"}).text
        run = c.get(f"{API_PREFIX}/runs/{run_id}").json()
    for text, where in ((runs_csv, "runs.csv"), (entries_csv, "entries.csv"), (kpis_csv, "run_kpis"),
                        (trajectory_csv, "trajectories"), (energy_csv, "vehicle_energy")):
        _assert_no_formula(text, where)
    # ... and the text is all there, behind one quote: nothing dropped, nothing else changed.
    runs = list(csv.DictReader(io.StringIO(runs_csv, newline="")))
    assert [(r["run_id"], r["controller"], r["submitter"]) for r in runs] == [
        (run_id, "'" + hostile.controller, "'" + hostile.submitter)]
    assert json.loads(runs[0]["params"]) == hostile.params  # JSON text starts with "{": left alone
    entries = list(csv.DictReader(io.StringIO(entries_csv, newline="")))
    assert entries[0]["controller"] == "'" + hostile.controller
    assert json.loads(entries[0]["submitters"]) == [hostile.submitter]
    ids = {r["id"] for r in csv.DictReader(io.StringIO(trajectory_csv, newline=""))}
    assert ids and all(i.startswith("'" + PAYLOADS["-"] + "_") for i in ids)
    # JSON is data, not a spreadsheet: it hands the text back byte for byte.
    assert (run["metadata"]["controller"], run["metadata"]["submitter"]) == (hostile.controller, hostile.submitter)
    as_json = _table(httpx.Client(base_url=hostile.url), run_id, "run_kpis", params={"format": "json"}).json()
    assert {r["controller"] for r in as_json} == {hostile.controller}


def test_negative_numbers_stay_numbers() -> None:
    table = pa.table({"change_pct": [-3.5, 2.0], "label": ["-3.5", "ok"]})
    rows = list(csv.reader(io.StringIO(b"".join(csv_chunks(table)).decode())))
    assert rows == [["change_pct", "label"], ["-3.5", "'-3.5"], ["2", "ok"]]
    assert [neutralise(p) for p in PAYLOADS.values()] == ["'" + p for p in PAYLOADS.values()]
    assert neutralise("plain =") == "plain ="


# --- the command line ----------------------------------------------------------------------------

def test_download_writes_the_tables_and_reports_them_as_json(server, pipeline, tmp_path) -> None:
    run_id = server.seeded.smooth
    out = tmp_path / "results"
    result = CliRunner().invoke(app, ["download", run_id, "--table", "vehicle_metrics", "--table", "hist_mpg",
                                      "--format", "csv", "--out", str(out), "--url", server.url, "--json"])
    assert result.exit_code == exit_codes.OK, result.output
    report = json.loads(result.stdout)
    assert (report["run_id"], report["format"]) == (run_id, "csv")
    assert [(f["table"], Path(f["path"]).name) for f in report["files"]] == [
        ("vehicle_metrics", "vehicle_metrics.csv"), ("hist_mpg", "hist_mpg.csv")]
    for item in report["files"]:
        path = Path(item["path"])
        assert path.parent == out and path.stat().st_size == item["bytes"]
        assert pacsv.read_csv(path).num_rows == pipeline.read_table(run_id, item["table"]).num_rows
    everything = CliRunner().invoke(app, ["download", run_id, "--out", str(tmp_path / "all"), "--url", server.url])
    assert everything.exit_code == exit_codes.OK, everything.output
    names = sorted(p.stem for p in (tmp_path / "all").glob("*.parquet"))
    assert names == sorted(pipeline.table_names(run_id))
    assert pq.read_table(tmp_path / "all" / "time_space.parquet").equals(pipeline.read_table(run_id, "time_space"))


def test_download_fails_naming_what_is_missing(server, tmp_path) -> None:
    out = tmp_path / "none"
    unknown_table = CliRunner().invoke(app, ["download", server.seeded.smooth, "--table", "nope", "--out", str(out),
                                             "--url", server.url])
    assert unknown_table.exit_code == exit_codes.FAILED and "'nope'" in unknown_table.output
    unknown_run = CliRunner().invoke(app, ["download", "r00000000T000000-deadbeef", "--out", str(out),
                                           "--url", server.url])
    assert unknown_run.exit_code == exit_codes.FAILED and "r00000000T000000-deadbeef" in unknown_run.output
    assert not out.exists() or not any(out.iterdir())  # nothing half-written
    bad_format = CliRunner().invoke(app, ["download", server.seeded.smooth, "--format", "xlsx", "--out", str(out),
                                          "--url", server.url])
    assert bad_format.exit_code == exit_codes.USAGE
    unreachable = CliRunner().invoke(app, ["download", server.seeded.smooth, "--out", str(out),
                                           "--url", "http://127.0.0.1:9"])
    assert unreachable.exit_code == exit_codes.FAILED and "cannot reach" in unreachable.output


def test_kpis_out_writes_every_table_and_the_summary(server, pipeline, tmp_path) -> None:
    path = server.seeded.files / "smooth.parquet"
    result = CliRunner().invoke(app, ["kpis", str(path), "--scenario", SCENARIO, "--json", "--out",
                                      str(tmp_path / "k"), "--format", "csv"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    written = json.loads((tmp_path / "k" / "summary.json").read_text())
    assert written["fuel_economy_mpg"] == summary["fuel_economy_mpg"] and written["scenario_id"] == SCENARIO
    tables = {p.stem for p in (tmp_path / "k").glob("*.csv")}
    # the server stores the same KPI tables (and two of its own: the run's KPI rows and the trajectory)
    assert tables == set(pipeline.table_names(server.seeded.smooth)) - {"run_kpis", "trajectories"}
    local = pacsv.read_csv(tmp_path / "k" / "vehicle_metrics.csv")
    served = pipeline.read_table(server.seeded.smooth, "vehicle_metrics")
    assert local.column_names == served.column_names and local.num_rows == served.num_rows
    default = CliRunner().invoke(app, ["kpis", str(path), "--scenario", SCENARIO, "--out", str(tmp_path / "p")])
    assert default.exit_code == 0, default.output
    assert {p.suffix for p in (tmp_path / "p").iterdir()} == {".parquet", ".json"}
