"""Properties of the readers and the validator (pipeline/formats.py, sources.py, validate.py), by hypothesis.

* any bytes, under any accepted name, either convert or raise ``TrajectoryError``, never another
  exception, and a failed conversion leaves no output behind;
* a valid run written as CSV and as Parquet converts to the same table;
* the validator accepts every generated valid run and rejects each single corruption of one,
  naming the corrupted row and column.

Bounded and reproducible: ``derandomize`` (the same examples on every machine) and no example
database.
"""

from __future__ import annotations

import gzip
import tempfile
from pathlib import Path

import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from wavebench.core.errors import InvalidInput, TrajectoryError
from wavebench.pipeline.readers import convert_to_parquet
from wavebench.pipeline.validate import MAX_SPEED_M_S

BOUNDED = settings(max_examples=120, deadline=None, derandomize=True, database=None,
                   suppress_health_check=[HealthCheck.too_slow])
NAMES = ("run.csv", "run.csv.gz", "run.parquet", "fcd.xml", "fcd.xml.gz", "run.txt", "run.bin")

_SEEDS = (
    b"time_step,id,x,speed\n0.0,a,1,2\n0.4,a,2,2\n",
    b'<fcd-export><timestep time="0.00"><vehicle id="a" x="1" speed="2"/></timestep></fcd-export>',
    b"timestep_time;vehicle_id;vehicle_x;vehicle_speed\n0.00;a;1;2\n",
    b"PAR1",
)


def _convert(name: str, data: bytes) -> object:
    """Convert ``data`` stored as ``name``; the report, or the TrajectoryError raised."""
    with tempfile.TemporaryDirectory() as tmp:
        src, dst = Path(tmp, name), Path(tmp, "out.parquet")
        src.write_bytes(data)
        try:
            return convert_to_parquet(src, dst)
        except TrajectoryError as exc:
            assert not dst.exists()
            assert sorted(p.name for p in Path(tmp).iterdir()) == [name]  # no temporary output left
            return exc


def _mutated() -> st.SearchStrategy[bytes]:
    """Near-valid files: a seed with bytes flipped, inserted or cut, so parsers get deep."""
    @st.composite
    def build(draw) -> bytes:
        data = bytearray(draw(st.sampled_from(_SEEDS)))
        for _ in range(draw(st.integers(0, 4))):
            at = draw(st.integers(0, len(data)))
            kind = draw(st.sampled_from(("flip", "insert", "cut")))
            if kind == "flip" and at < len(data):
                data[at] = draw(st.integers(0, 255))
            elif kind == "insert":
                data[at:at] = draw(st.binary(min_size=1, max_size=8))
            else:
                del data[at:]
        return bytes(data)
    return build()


@BOUNDED
@given(name=st.sampled_from(NAMES), data=st.one_of(st.binary(max_size=2048), _mutated()),
       gzipped=st.booleans())
def test_any_bytes_either_convert_or_raise_trajectory_error(name, data, gzipped) -> None:
    if gzipped:
        data = gzip.compress(data)
    outcome = _convert(name, data)
    if isinstance(outcome, TrajectoryError):
        assert isinstance(outcome, InvalidInput) and outcome.status == 400
        assert outcome.problems and all(p.file == name for p in outcome.problems), outcome.problems
    else:
        assert outcome.rows >= 2  # an accepted run has at least two time steps


@st.composite
def trajectories(draw) -> pa.Table:
    """A valid run: 1-6 vehicles present at every one of 2-12 steps of 0.1-1.0 s."""
    vehicles = draw(st.integers(1, 6))
    steps = draw(st.integers(2, 12))
    dt = draw(st.sampled_from((0.1, 0.2, 0.4, 0.5, 1.0)))
    finite = st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False)
    speeds = st.floats(0, MAX_SPEED_M_S, allow_nan=False)
    rows = steps * vehicles
    return pa.table({
        "time_step": [round((k // vehicles) * dt, 2) for k in range(rows)],
        "id": [f"human_{k % vehicles}" for k in range(rows)],
        "x": draw(st.lists(finite, min_size=rows, max_size=rows)),
        "speed": draw(st.lists(speeds, min_size=rows, max_size=rows)),
        "lane_id": draw(st.lists(st.integers(0, 3), min_size=rows, max_size=rows)),
    })


def _as_csv(table: pa.Table, path: Path) -> Path:
    pacsv.write_csv(table, path)
    return path


@BOUNDED
@given(table=trajectories())
def test_a_valid_run_as_csv_and_as_parquet_converts_to_the_same_table(table) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        csv_src = _as_csv(table, Path(tmp, "run.csv"))
        pq_src = Path(tmp, "run.parquet")
        pq.write_table(table, pq_src)
        from_csv = convert_to_parquet(csv_src, Path(tmp, "a.parquet"))
        from_pq = convert_to_parquet(pq_src, Path(tmp, "b.parquet"))
        a, b = pq.read_table(from_csv.dst), pq.read_table(from_pq.dst)
    assert a.equals(b)
    assert a.num_rows == table.num_rows and from_csv.vehicles == from_pq.vehicles
    assert a.column("speed").to_pylist() == table.column("speed").to_pylist()


#: Single corruptions: (column, replacement text, words the problem must hold).
CORRUPTIONS = {
    "negative speed": ("speed", "-1.5", "negative speed"),
    "absurd speed": ("speed", "1e9", "MAX_SPEED_M_S"),
    "NaN speed": ("speed", "nan", "not a finite number"),
    "infinite x": ("x", "inf", "not a finite number"),
    "text in x": ("x", "abc", "not a number"),
    "missing id": ("id", "", "missing value"),
    "time off the grid": ("time_step", None, "0.01 s grid"),
    "fractional lane": ("lane_id", "1.5", "whole number"),
}


@BOUNDED
@given(table=trajectories(), corruption=st.sampled_from(sorted(CORRUPTIONS)), data=st.data())
def test_the_validator_accepts_valid_runs_and_names_each_single_corruption(table, corruption, data) -> None:
    column, text, says = CORRUPTIONS[corruption]
    row = data.draw(st.integers(0, table.num_rows - 1), label="row")
    with tempfile.TemporaryDirectory() as tmp:
        src = _as_csv(table, Path(tmp, "run.csv"))
        assert convert_to_parquet(src, Path(tmp, "ok.parquet")).rows == table.num_rows
        cells = table.to_pydict()
        if text is None:  # off the grid by 3 ms, still in time order
            text = repr(cells["time_step"][row] + 0.003)
        lines = src.read_text().splitlines()
        header = [h.strip('"') for h in lines[0].split(",")]
        fields = lines[row + 1].split(",")
        fields[header.index(column)] = text
        lines[row + 1] = ",".join(fields)
        src.write_text("\n".join(lines) + "\n")
        with pytest.raises(TrajectoryError) as info:
            convert_to_parquet(src, Path(tmp, "bad.parquet"))
        assert not Path(tmp, "bad.parquet").exists()
    named = [p for p in info.value.problems if says in p.message]
    assert named, info.value.problems
    assert (named[0].file, named[0].row, named[0].column) == ("run.csv", row + 1, column)
