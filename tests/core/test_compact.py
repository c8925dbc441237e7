"""The compact trajectory form (wavebench.core.compact): round trip, row order, limits, DuckDB view."""

from __future__ import annotations

import duckdb
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from wavebench.core import compact
from wavebench.core.trajectory import BY_NAME, DECIMALS, SCHEMA


def _table(n_vehicles: int = 40, steps: int = 60, seed: int = 0) -> pa.Table:
    """A time-major plain table with every float column noisy at full float64 resolution and nulls."""
    rng = np.random.default_rng(seed)
    n = n_vehicles * steps
    t = np.repeat(np.arange(steps) * 0.4, n_vehicles)
    ids = np.tile([f"human_{i}" for i in range(n_vehicles)], steps)
    cols: dict[str, pa.Array] = {"time_step": pa.array(np.round(t, 2)), "id": pa.array(ids)}
    for name in DECIMALS:
        if name == "time_step":
            continue
        values = rng.normal(0.0, 30.0, n) + (np.linspace(0, 2000, n) if name in ("x", "distance") else 0)
        mask = rng.random(n) < 0.1 if not BY_NAME[name].required else None
        cols[name] = pa.array(values, pa.float64(), mask=mask)
    cols["leader_id"] = pa.array(np.where(rng.random(n) < 0.1, None, ids).tolist(), pa.string())
    cols["lane_id"] = pa.array(rng.integers(0, 5, n).astype(np.int32))
    cols["edge_id"] = pa.array(["i210"] * n)
    return pa.table({f.name: cols.get(f.name, pa.nulls(n, f.type)) for f in SCHEMA}, schema=SCHEMA)


def _by_time_and_id(table: pa.Table) -> pa.Table:
    return table.sort_by([("time_step", "ascending"), ("id", "ascending")])


def test_round_trip_is_within_half_a_unit_of_the_declared_precision() -> None:
    plain = _table()
    stored = compact.encode(plain)
    assert stored.schema.field("x").type == pa.decimal32(9, 3)
    assert "distance__minus__x" in stored.column_names and "distance" not in stored.column_names
    back = compact.decode(stored, compact.footer_metadata(SCHEMA), order="time")
    assert back.schema.equals(SCHEMA)
    a, b = _by_time_and_id(plain), _by_time_and_id(back)
    for name, decimals in DECIMALS.items():
        x = a[name].to_numpy(zero_copy_only=False)
        y = b[name].to_numpy(zero_copy_only=False)
        np.testing.assert_array_equal(np.isnan(x), np.isnan(y), err_msg=name)  # nulls where they were
        # Half a unit from rounding, plus the float64 rounding of the division.
        bound = 0.5 * 10.0**-decimals * (1 + 1e-9) + 1e-12 * np.nanmax(np.abs(x))
        assert np.nanmax(np.abs(x - y)) <= bound, name
    for name in ("id", "leader_id", "lane_id", "edge_id", "vehicle_type"):
        assert a[name].equals(b[name]), name


def test_rows_go_by_vehicle_and_come_back_by_time() -> None:
    plain = _table(n_vehicles=3, steps=4)
    stored = compact.encode(plain)
    assert stored["id"].to_pylist() == ["human_0"] * 4 + ["human_1"] * 4 + ["human_2"] * 4
    back = compact.decode(stored, order="time")  # without metadata: names and types tell
    assert back["id"].to_pylist() == plain["id"].to_pylist()
    assert back["time_step"].to_pylist() == plain["time_step"].to_pylist()
    # Input in no particular order is grouped by vehicle, each in time order.
    shuffled = plain.take(np.random.default_rng(1).permutation(plain.num_rows))
    again = compact.encode(shuffled)
    ids = again["id"].to_pylist()
    assert sum(x != y for x, y in zip(ids, ids[1:], strict=False)) == 2  # three runs, one per vehicle
    times = compact.decode(again)["time_step"].to_numpy()
    assert all(np.all(np.diff(times[i * 4:(i + 1) * 4]) > 0) for i in range(3))


def test_a_difference_keeps_its_value_where_the_reference_is_null() -> None:
    plain = _table(n_vehicles=2, steps=3)
    applied = "target_accel_with_noise_with_failsafe"
    n = plain.num_rows
    plain = plain.set_column(plain.schema.get_field_index(applied), applied, pa.nulls(n, pa.float64()))
    realized = plain["realized_accel"].to_numpy(zero_copy_only=False)
    back = compact.decode(compact.encode(plain, options=compact.CompactOptions(order="time")))
    np.testing.assert_allclose(back["realized_accel"].to_numpy(zero_copy_only=False), realized, atol=5e-5)
    assert back[applied].null_count == n


def test_values_beyond_the_integers_and_non_finite_values_are_refused() -> None:
    plain = _table(n_vehicles=2, steps=2)
    index = plain.schema.get_field_index("x")
    for bad in (2e6, np.inf, np.nan):  # 2000 km does not fit 9 digits of mm
        x = plain["x"].to_numpy().copy()
        x[1] = bad
        with pytest.raises(compact.OutOfRange):
            compact.encode(plain.set_column(index, "x", pa.array(x)))
    x = plain["x"].to_numpy().copy()
    x[1] = 2e6
    wide = compact.CompactOptions(digits=18)
    back = compact.decode(compact.encode(plain.set_column(index, "x", pa.array(x)), options=wide))
    assert 2e6 in back["x"].to_pylist()


def test_parquet_file_is_recognised_and_duckdb_reads_the_plain_columns(tmp_path) -> None:
    plain = _table()
    stored = compact.encode(plain)
    path = tmp_path / "c.parquet"
    with pq.ParquetWriter(path, stored.schema, **compact.parquet_options(stored.schema)) as w:
        w.write_table(stored)
        w.add_key_value_metadata(compact.footer_metadata(SCHEMA))
    meta = pq.read_metadata(path)
    assert compact.is_compact(meta.metadata) and not compact.is_compact(None)
    assert compact.read_layout(meta.metadata)["columns"]["distance__minus__x"] == {
        "column": "distance", "decimals": 3, "minus": "x"}
    encodings = {meta.row_group(0).column(i).path_in_schema: meta.row_group(0).column(i).encodings
                 for i in range(meta.num_columns)}
    assert "DELTA_BINARY_PACKED" in encodings["x"]
    schema = pq.read_schema(path)
    assert compact.plain_schema(schema, meta.metadata).equals(SCHEMA)
    ours = compact.decode(pq.read_table(path), meta.metadata)
    with duckdb.connect() as con:
        theirs = con.sql(f"SELECT {compact.sql_select(schema)} FROM read_parquet('{path}')").to_arrow_table()
        assert con.sql(f"SELECT {compact.sql_select(SCHEMA)} FROM read_parquet('{path}')").columns[0] == "time_step"
    assert theirs.column_names == SCHEMA.names
    for name in DECIMALS:
        np.testing.assert_allclose(theirs[name].to_numpy(zero_copy_only=False),
                                   ours[name].to_numpy(zero_copy_only=False), rtol=1e-15, atol=1e-12, err_msg=name)


def test_declared_precision_covers_every_float_column() -> None:
    floats = {f.name for f in SCHEMA if pa.types.is_floating(f.type)}
    assert set(DECIMALS) == floats
    assert BY_NAME["x"].precision == pytest.approx(1e-3) and BY_NAME["time_step"].precision == pytest.approx(0.01)
    assert BY_NAME["realized_accel"].precision == pytest.approx(1e-4) and BY_NAME["id"].precision is None
    for name, ref in compact.RESIDUALS.items():
        assert DECIMALS[name] == DECIMALS[ref] and BY_NAME[name].unit == BY_NAME[ref].unit
        assert ref not in compact.RESIDUALS


@pytest.mark.parametrize("raw", [b"[]", b'{"version": 99}', b'{"version": 1, "columns": {"x": 3}}', b"{"])
def test_a_footer_record_that_is_not_one_is_refused(raw) -> None:
    with pytest.raises(ValueError):
        compact.read_layout({compact.FORMAT_KEY.encode(): raw})
