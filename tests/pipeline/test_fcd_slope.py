"""SUMO FCD uploaded as it is: its ``slope`` (degrees) becomes ``road_grade`` (rise over run).

SUMO runs on its own here (the ``sumo`` binary, SUMO's own car-following) on the network our
backend builds for ``hill-1lane-v1``, and writes default FCD output, which carries ``slope``.
SUMO's slope is the angle of the chord from the vehicle's back to its front (5 m long), so the
expected grade is ``(z(x) - z(x - 5)) / 5``. Tolerance 2e-4: XML FCD rounds positions to 0.01 m
and the slope to 0.01 deg (1.7e-4 of grade at most, 0.9e-4 on average); Parquet keeps doubles,
so 1e-6 there (SUMO's x is a point of its 3-D lane geometry, which it scales by a length that
differs from the run along x by 0.05 % on the slopes: differences of 1e-9 appear).
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import duckdb
import numpy as np
import pyarrow.parquet as pq
import pytest
import sumo

from wavebench.core.scenarios import elevation_at, get_scenario, grade_at
from wavebench.pipeline.provenance import scenario_fit
from wavebench.pipeline.readers import convert_to_parquet
from wavebench.sim.sumo.network import build_network

pytestmark = pytest.mark.sumo

HILL = "hill-1lane-v1"
SUMO = Path(sumo.SUMO_HOME) / "bin" / "sumo"
ROUTES = """<routes>
  <vType id="human" carFollowModel="IDM" accel="1.3" decel="2" length="5" minGap="1"/>
  <route id="r" edges="approach uphill crest downhill exit bottleneck"/>
  <flow id="human" type="human" route="r" begin="0" end="60" period="3" departSpeed="24.1"/>
</routes>"""


@pytest.fixture(scope="module")
def fcd(tmp_path_factory) -> dict[str, Path]:
    work = tmp_path_factory.mktemp("fcd-hill")
    net = build_network(get_scenario(HILL), work / "net")
    (work / "routes.xml").write_text(ROUTES)
    out = {}
    for fmt in ("xml", "parquet"):
        out[fmt] = work / f"fcd.{fmt}"
        subprocess.run([str(SUMO), "-n", str(net.path), "-r", "routes.xml", "--step-length", "0.4", "--end", "110",
                        "--no-step-log", "--fcd-output", out[fmt].name], cwd=work, check=True, capture_output=True,
                       timeout=60)
    return out


@pytest.mark.parametrize(("fmt", "atol"), [("xml", 2e-4), ("parquet", 1e-6)])
def test_fcd_slope_becomes_the_grade_and_fits_the_hill(fcd, tmp_path, fmt, atol) -> None:
    hill = get_scenario(HILL)
    dst = tmp_path / "hill.parquet"
    report = convert_to_parquet(fcd[fmt], dst)
    assert report.format == f"sumo-fcd-{fmt}"
    d = pq.read_table(dst).to_pandas()
    x = d.x.to_numpy()
    chord = (elevation_at(hill, x) - elevation_at(hill, x - 5.0)) / 5.0
    np.testing.assert_allclose(d.road_grade, chord, rtol=0, atol=atol)
    uphill, downhill = grade_at(hill, x - 5.0) == 0.03, grade_at(hill, x - 5.0) == -0.03
    assert uphill.sum() > 200 and downhill.sum() > 200
    assert np.allclose(d.road_grade[uphill & (grade_at(hill, x) == 0.03)], 0.03, atol=atol)
    assert np.allclose(d.road_grade[downhill & (grade_at(hill, x) == -0.03)], -0.03, atol=atol)
    with duckdb.connect() as con:
        assert scenario_fit(con, str(dst), hill, report.step, dst.name) == []
