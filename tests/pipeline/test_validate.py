"""Validation: every problem names its file, row and column, and nothing is written on failure."""

from __future__ import annotations

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from wavebench.core.errors import Problem, TrajectoryError
from wavebench.pipeline import sources
from wavebench.pipeline.readers import convert_to_parquet, iter_trajectory
from wavebench.pipeline.validate import MAX_PROBLEMS

HEADER = "time_step,id,x,speed\n"
GOOD = "0.0,a,10,5\n0.0,b,0,5\n0.4,a,12,5\n0.4,b,2,5\n0.8,a,14,5\n0.8,b,4,5\n"


def _problems(tmp_path, text: str, name: str = "run.csv", **kw) -> list[Problem]:
    work = tmp_path / f"case_{len(list(tmp_path.iterdir()))}"
    work.mkdir()
    src = work / name
    src.write_text(text)
    dst = work / "out.parquet"
    with pytest.raises(TrajectoryError) as info:
        convert_to_parquet(src, dst, **kw)
    assert not dst.exists()
    assert [p.name for p in work.iterdir()] == [name]  # no temporary file left behind either
    err = info.value
    assert err.status == 400 and err.to_dict()["error"]["code"] == "invalid_trajectory"
    assert all(p.file == name for p in err.problems)
    return err.problems


def _where(problems: list[Problem]) -> list[tuple[int | None, str | None]]:
    return [(p.row, p.column) for p in problems]


def test_a_good_file_passes(tmp_path):
    src = tmp_path / "run.csv"
    src.write_text(HEADER + GOOD)
    report = convert_to_parquet(src, tmp_path / "out.parquet")
    assert (report.rows, report.vehicles, report.step) == (6, 2, 0.4)


def test_missing_required_columns_name_each_column(tmp_path):
    problems = _problems(tmp_path, "id,x,velocity\na,1,2\n")
    assert _where(problems) == [(None, "time_step"), (None, "speed")]
    assert "'time'" in problems[0].message  # the alias is offered as a hint


def test_empty_file_and_header_only(tmp_path):
    assert "empty" in _problems(tmp_path, "")[0].message
    problems = _problems(tmp_path, HEADER, name="header.csv")
    assert [p.message for p in problems] == ["the file has no data rows"]


def test_text_in_a_numeric_column(tmp_path):
    problems = _problems(tmp_path, HEADER + "0.0,a,10,fast\n0.0,b,abc,5\n0.4,a,12,5\n")
    assert _where(problems) == [(1, "speed"), (2, "x")]
    assert "'fast'" in problems[0].message and "not a number" in problems[0].message


def test_nan_inf_negative_speed_and_missing_values(tmp_path):
    problems = _problems(tmp_path, HEADER + "0.0,a,nan,5\n0.0,b,0,-1\n0.4,a,inf,5\n0.4,,2,5\n0.8,a,14,\n")
    assert _where(problems) == [(1, "x"), (2, "speed"), (3, "x"), (4, "id"), (5, "speed")]
    assert "negative speed -1.0" in problems[1].message
    assert [p.message for p in problems[3:]] == ["missing value", "missing value"]


def test_duplicate_vehicle_and_time(tmp_path):
    problems = _problems(tmp_path, HEADER + "0.0,a,10,5\n0.0,b,0,5\n0.0,a,10,5\n0.4,a,12,5\n0.4,b,2,5\n")
    assert _where(problems) == [(3, "id")]
    assert "'a' appears twice at time 0.0 s" in problems[0].message


def test_time_going_backwards(tmp_path):
    problems = _problems(tmp_path, HEADER + "0.0,a,10,5\n0.4,a,12,5\n0.0,b,0,5\n0.8,a,14,5\n")
    assert _where(problems) == [(3, "time_step")]
    assert "backwards" in problems[0].message


def test_inconsistent_global_step(tmp_path):
    # 0.0 -> 0.4 -> 1.0: 0.6 s is not a whole number of 0.4 s steps.
    problems = _problems(tmp_path, HEADER + "0.0,a,10,5\n0.4,a,12,5\n1.0,b,0,5\n")
    assert _where(problems) == [(3, "time_step")]
    assert "0.6 s" in problems[0].message and "0.4 s" in problems[0].message


def test_gap_while_the_road_is_empty_is_fine_but_a_vehicle_gap_is_not(tmp_path):
    src = tmp_path / "run.csv"
    src.write_text(HEADER + "0.0,a,10,5\n0.4,a,12,5\n1.6,b,0,5\n2.0,b,2,5\n")
    assert convert_to_parquet(src, tmp_path / "ok.parquet").step == 0.4
    problems = _problems(tmp_path, HEADER + "0.0,a,10,5\n0.0,b,0,5\n0.4,b,2,5\n0.8,a,14,5\n0.8,b,4,5\n",
                         name="gap.csv")
    assert _where(problems) == [(4, "time_step")]
    assert "'a'" in problems[0].message and "0.8 s apart" in problems[0].message


def test_time_off_the_grid(tmp_path):
    problems = _problems(tmp_path, HEADER + "0.0,a,10,5\n0.405,a,12,5\n")
    assert _where(problems) == [(2, "time_step")] and "0.01 s grid" in problems[0].message


def test_time_with_float_noise_is_on_the_grid(tmp_path):
    src = tmp_path / "run.csv"
    src.write_text(HEADER + "0.0,a,10,5\n0.30000000000000004,a,12,5\n0.6000000000000001,a,14,5\n")
    table = pq.read_table(convert_to_parquet(src, tmp_path / "out.parquet").dst)
    assert table["time_step"].to_pylist() == [0.0, 0.3, 0.6]


def test_lane_and_vehicle_type_values(tmp_path):
    problems = _problems(tmp_path, "time,id,x,speed,lane_number,vehicle_type\n"
                                   "0.0,a,10,5,1.5,human\n0.0,b,0,5,0,bus\n0.0,c,20,5,-1,av\n")
    assert _where(problems) == [(1, "lane_number"), (2, "vehicle_type"), (3, "lane_number")]
    assert "bus" in problems[1].message


def test_csv_row_with_wrong_field_count(tmp_path):
    problems = _problems(tmp_path, HEADER + "0.0,a,10,5\n0.0,b,0\n0.4,a,12,5\n")
    assert _where(problems) == [(2, None)] and "expected 4 fields, found 3" in problems[0].message


def test_problems_are_capped(tmp_path):
    rows = "".join(f"{k * 0.4:.1f},v{k},{k},-1\n" for k in range(200))
    problems = _problems(tmp_path, HEADER + rows)
    assert len(problems) == MAX_PROBLEMS
    assert [p.row for p in problems] == list(range(1, MAX_PROBLEMS + 1))


def test_problems_across_chunks_keep_their_row_numbers(tmp_path, monkeypatch):
    monkeypatch.setattr(sources, "CSV_BLOCK_BYTES", 64)
    rows = [f"{k * 0.4:.1f},a,{k},5\n" for k in range(40)]
    rows[33] = "13.2,a,33,oops\n"
    problems = _problems(tmp_path, HEADER + "".join(rows))
    assert _where(problems) == [(34, "speed")]


def test_sumo_problems_use_sumo_names(tmp_path):
    text = ('<fcd-export>\n<timestep time="0.00">'
            '<vehicle id="h.0" x="5" y="0" speed="10" pos="5" lane="e_0" type="human" slope="0"/></timestep>'
            '<timestep time="0.50">'
            '<vehicle id="h.0" x="10" y="0" speed="-3" pos="10" lane="e_0" type="human" slope="0"/>'
            '<vehicle id="h.1" x="q" y="0" speed="3" pos="1" lane="e_0" type="human" slope="0"/>'
            '</timestep></fcd-export>\n')
    problems = _problems(tmp_path, text, name="fcd.xml")
    assert _where(problems) == [(2, "vehicle_speed"), (3, "vehicle_x")]
    csv = "timestep_time;vehicle_id;vehicle_x;vehicle_speed\n0.00;;;\n0.50;h.0;5;x\n"
    problems = _problems(tmp_path, csv, name="fcd.csv")
    assert _where(problems) == [(2, "vehicle_speed")]  # row 1 is an empty step, not a problem


def test_malformed_xml(tmp_path):
    text = '<fcd-export><timestep time="0.00"><vehicle id="a" x="1" speed="2"/></timestep><timestep time="0.5">'
    problems = _problems(tmp_path, text + "<vehicle id=", name="fcd.xml")
    assert "not well-formed XML" in problems[0].message


def test_wrong_types_in_parquet(tmp_path):
    src = tmp_path / "run.parquet"
    pq.write_table(pa.table({"time_step": [0.0, 0.4], "id": ["a", "a"], "x": ["1", "two"], "speed": [1.0, 2.0]}),
                   src)
    dst = tmp_path / "out.parquet"
    with pytest.raises(TrajectoryError) as info:
        convert_to_parquet(src, dst)
    assert _where(info.value.problems) == [(2, "x")] and not dst.exists()


def test_failure_leaves_an_existing_destination_alone_and_iter_raises(tmp_path):
    src = tmp_path / "run.csv"
    src.write_text(HEADER + GOOD + "1.2,a,16,5\n0.4,b,6,5\n")
    dst = tmp_path / "out.parquet"
    dst.write_bytes(b"previous")
    with pytest.raises(TrajectoryError):
        convert_to_parquet(src, dst)
    assert dst.read_bytes() == b"previous"
    with pytest.raises(TrajectoryError) as info:
        list(iter_trajectory(src))
    assert _where(info.value.problems) == [(8, "time_step")]
