"""The Python API: docs/python.md run block by block against a real server, and ``wavebench.kpis`` on
a file, a Table and a DataFrame of one run.

The server is the app on uvicorn over a loopback socket (tests/web/conftest.py's ``serving``) with
its queue consumer running, so the docs' ``client.submit(..., wait=True)`` is processed as on
``wavebench serve``.
"""

from __future__ import annotations

import importlib.util
import json
import math
import re
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
import pytest

import wavebench
from wavebench.core.errors import TrajectoryError

ROOT = Path(__file__).parents[1]
DOC = ROOT / "docs" / "python.md"
WEB_TESTS = Path(__file__).parent / "web"
sys.path.insert(0, str(WEB_TESTS))

from trajectories import ring_wave  # noqa: E402


def _web_conftest():
    """tests/web/conftest.py under a name of its own, for its ``serving`` helper."""
    spec = importlib.util.spec_from_file_location("python_api_web_conftest", WEB_TESTS / "conftest.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


@dataclass
class Served:
    url: str
    token: str
    pipeline: object


@pytest.fixture(scope="module")
def served(tmp_path_factory) -> Iterator[Served]:
    from wavebench.pipeline.service import create_pipeline
    from wavebench.web.app import create_app
    from wavebench.web.auth import TokenStore
    from wavebench.web.settings import WebSettings

    data = tmp_path_factory.mktemp("python-api-data")
    settings = WebSettings(data_dir=data, reproduce=False, poll_interval_s=0.05, write_limit_per_minute_token=0,
                           write_limit_per_minute_address=0)
    pipeline = create_pipeline(settings)
    token = TokenStore.in_data_dir(data).create("notebook-lab")
    try:
        with _web_conftest().serving(create_app(settings, pipeline=pipeline)) as url:
            yield Served(url=url, token=token, pipeline=pipeline)
    finally:
        pipeline.close()


def same(a, b, rel: float = 1e-9) -> bool:
    """Equal values, floats to ``rel``: DuckDB sums in parallel, so the last bits of a float
    aggregate vary from one computation of the same file to the next."""
    if isinstance(a, float) and isinstance(b, float):
        return (math.isnan(a) and math.isnan(b)) or math.isclose(a, b, rel_tol=rel, abs_tol=1e-12)
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k], rel) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(same(x, y, rel) for x, y in zip(a, b, strict=True))
    return a == b


def same_table(a: pa.Table, b: pa.Table) -> bool:
    """Same columns and rows (floats to :func:`same`'s tolerance), whatever the string types and the
    order of the rows (a relation without ORDER BY has none)."""
    def rows(t: pa.Table) -> list[dict]:
        return sorted(t.to_pylist(), key=lambda r: [(v is None, round(v, 6) if isinstance(v, float) and math.isfinite(v)
                                                     else str(v)) for v in r.values()])
    return a.column_names == b.column_names and same(rows(a), rows(b))


def python_blocks(text: str) -> list[str]:
    """The ```python fenced blocks of a Markdown text, in order."""
    return re.findall(r"^```python\n(.*?)^```$", text, flags=re.DOTALL | re.MULTILINE)


def test_the_docs_run_as_written(served, tmp_path, monkeypatch) -> None:
    blocks = python_blocks(DOC.read_text())
    assert len(blocks) >= 8
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("WAVEBENCH_URL", served.url)
    monkeypatch.setenv("WAVEBENCH_TOKEN", served.token)
    ns: dict = {"__name__": "docs_python_md"}
    for i, block in enumerate(blocks, 1):
        exec(compile(block, f"{DOC.name}, python block {i}", "exec"), ns)  # noqa: S102 - the doc is ours

    # What the doc promises, checked on what it left behind.
    assert isinstance(ns["smooth"], pa.Table) and ns["smooth"].num_rows > 0
    assert ns["result"].summary["scenario_id"] == "ring-22-v1"  # from the table's provenance
    assert ns["result"].fleet_mpg > ns["before"].fleet_mpg  # FollowerStopper smooths the wave
    assert same(ns["from_file"].summary, ns["from_frame"].summary)
    assert len(ns["finer"].metrics_by_time) > len(ns["from_frame"].metrics_by_time)
    written = ns["written"]
    assert set(written) == {*ns["result"].names, "summary"} and all(p.is_file() for p in written.values())
    assert json.loads(written["summary"].read_text())["fuel_economy_mpg"] == ns["result"].summary["fuel_economy_mpg"]
    run = ns["run"]
    assert run["status"] == "done", run["reasons"]
    # The server computed what the notebook did: same file, same scenario, same queries.
    local = ns["from_file"].tables
    for name, frame in ns["tables"].items():
        assert same_table(pa.Table.from_pandas(frame, preserve_index=False), local[name]), name
    assert set(ns["files"]) == set(run["tables"])
    assert all(p.suffix == ".csv" and p.resolve().parent == (tmp_path / "downloaded").resolve() for p in ns["files"].values())
    csv_metrics = pacsv.read_csv(ns["files"]["vehicle_metrics"])
    assert csv_metrics.column("vehicle_group").to_pylist() == local["vehicle_metrics"].column("vehicle_group").to_pylist()
    board = ns["board"]
    assert list(board["controller"]) == ["follower-stopper"] and board["fuel_economy_mpg.value"].iloc[0] == (
        pytest.approx(run["summary"]["fuel_economy_mpg"]["fleet-mix-v1"], rel=1e-9))
    assert list(ns["runs"]["run_id"]) == [run["run_id"]]


def test_the_doc_blocks_are_found() -> None:
    text = "a\n```python\nx = 1\n```\n```sh\nls\n```\n```python\ny = 2\n```\n"
    assert python_blocks(text) == ["x = 1\n", "y = 2\n"]


@pytest.fixture(scope="module")
def ring(tmp_path_factory) -> tuple[pa.Table, Path, wavebench.Kpis]:
    """A ring run without provenance: as a Table, as a CSV file, and its KPIs from the Table."""
    table = ring_wave(amplitude=2.0, n_av=2)
    path = tmp_path_factory.mktemp("ring") / "ring.csv"
    pacsv.write_csv(table, path)
    return table, path, wavebench.kpis(table, scenario="ring-22-v1")


def test_kpis_of_a_file_a_table_and_a_frame_are_identical(ring, tmp_path) -> None:
    table, csv_path, from_table = ring
    parquet_path = tmp_path / "ring.parquet"
    pq.write_table(table, parquet_path)
    assert from_table.fleet_mpg is not None and from_table.summary["vehicles_counted"] == 22
    for data in (csv_path, str(parquet_path), table.to_pandas()):
        other = wavebench.kpis(data, scenario="ring-22-v1")
        assert same(other.summary, from_table.summary), type(data)
        assert other.names == from_table.names
        assert all(same_table(other.tables[n], from_table.tables[n]) for n in from_table.names), type(data)


def test_kpis_without_a_scenario_measure_the_whole_run(ring) -> None:
    table, _, scenario = ring
    whole = wavebench.kpis(table)
    assert whole.summary["scenario_id"] is None and whole.summary["window"]["warmup_s"] == 0
    assert scenario.summary["window"]["warmup_s"] > 0
    assert not same(whole.summary["fuel_economy_mpg"], scenario.summary["fuel_economy_mpg"])


def test_kpis_object_gives_tables_as_frames_and_a_readable_repr(ring) -> None:
    result = ring[2]
    frame = result.vehicle_metrics
    assert list(frame.columns) == result.tables["vehicle_metrics"].column_names
    assert set(result.to_pandas()) == set(result.names)
    assert "vehicle_metrics" in dir(result)
    with pytest.raises(AttributeError, match="no_such_table"):
        result.no_such_table  # noqa: B018
    with pytest.raises(KeyError, match="tables: run_extent"):
        result.table("no_such_table")
    text, page = repr(result), result._repr_html_()
    assert "ring-22-v1" in text and f"{result.fleet_mpg:,.2f}" in text
    assert "<table>" in page and "ring-22-v1" in page


def test_kpis_refuse_bad_data_naming_the_column(ring) -> None:
    frame = ring[0].drop_columns(["speed"]).to_pandas()
    with pytest.raises(TrajectoryError) as caught:
        wavebench.kpis(frame, scenario="ring-22-v1")
    assert "speed" in {p.column for p in caught.value.problems}
    with pytest.raises(FileNotFoundError):
        wavebench.kpis("no-such-file.parquet")


def test_simulate_returns_the_trajectory_with_its_provenance(tmp_path) -> None:
    table = wavebench.simulate("ring-22-v1", "follower-stopper", params={"v_des": 4}, duration=20.0, seed=3)
    again = wavebench.simulate("ring-22-v1", "follower-stopper", params={"v_des": 4}, duration=20.0, seed=3)
    times = pc.unique(table["time_step"])
    assert table.equals(again) and table.num_rows == 22 * len(times) and pc.max(times).as_py() == pytest.approx(20.0)
    record = json.loads(table.schema.metadata[b"wavebench.run"])
    assert (record["scenario_id"], record["controller"], record["seed"]) == ("ring-22-v1", "follower-stopper", 3)
    info = wavebench.simulate("ring-22-v1", duration=20.0, out=tmp_path / "t.parquet")
    assert info.out == tmp_path / "t.parquet" and pq.read_metadata(info.out).num_rows == info.rows > 0


@pytest.mark.parametrize("argv", [["-c", "import wavebench"], ["-m", "wavebench.cli", "--help"]])
def test_import_and_help_load_no_pandas_duckdb_or_arrow(argv) -> None:
    found = subprocess.run([sys.executable, "-X", "importtime", *argv], capture_output=True, text=True, cwd=ROOT,
                           timeout=60, check=True)
    loaded = {line.rsplit("|", 1)[-1].strip().split(".")[0] for line in found.stderr.splitlines() if "|" in line}
    assert "wavebench" in loaded
    assert not loaded & {"pandas", "duckdb", "pyarrow", "numpy"}, loaded & {"pandas", "duckdb", "pyarrow", "numpy"}
