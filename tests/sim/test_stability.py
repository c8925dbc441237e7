"""String stability: the paper's IDM has an unstable band; criterion and |F(i w)| agree; the CLI."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from wavebench.cli import app
from wavebench.sim.car_following import MODELS, IDMParams, OVFTLParams, equilibrium_gap
from wavebench.sim.stability import (
    alphas,
    amplification,
    analyze,
    partial_derivatives,
    plot,
    stability_lambda,
)

RING_DENSITY = 1000.0 * 22 / 230.0  # [veh/km] Sugiyama's ring


def test_paper_idm_has_an_unstable_band_containing_the_ring():
    r = analyze("idm")
    lo, hi = r.unstable_speed_range_m_per_s
    assert 0.0 < lo < hi < 30.0
    rho_lo, rho_hi = r.unstable_density_range_veh_per_km
    assert rho_lo < RING_DENSITY < rho_hi, "Sugiyama's ring must be string-unstable for the paper's IDM"
    # The edges are roots of lambda, and the density edges belong to the speed edges.
    for edge in (lo, hi):
        a1, a2, a3 = alphas("idm", np.array([edge]))
        assert abs(stability_lambda(a1, a2, a3)[0]) < 1e-7
    assert rho_hi == pytest.approx(1000.0 / (equilibrium_gap("idm", np.array([lo]))[0] + 5.0))
    # Free flow near v0 is stable (lambda > 0 on the top of the branch).
    assert np.all(r.lam[r.v > hi + 0.1] > 0)


@pytest.mark.parametrize("params", [IDMParams(T=3.0), IDMParams(a=3.0, b=3.0)])
def test_stable_parameters_have_no_band(params):
    r = analyze("idm", params)
    assert r.unstable_speed_range_m_per_s == [] and r.unstable_density_range_veh_per_km == []
    assert not r.string_unstable and np.all(r.lam >= 0)
    assert np.all(r.max_amplification <= 1.0 + 1e-12)


@pytest.mark.parametrize(("model", "params"), [
    ("idm", None), ("idm", IDMParams(T=1.5)), ("idm", IDMParams(T=3.0)), ("idm", IDMParams(a=0.7, delta=2.0)),
    ("ov-ftl", None), ("ov-ftl", OVFTLParams(alpha=1.2, beta=5.0)),
])
def test_algebraic_criterion_matches_numerical_amplification(model, params):
    r = analyze(model, params)
    clear = np.abs(r.lam) > 1e-3  # at the band edges both tests are borderline by construction
    assert clear.sum() > 300
    unstable_by_lambda = r.lam[clear] < 0
    unstable_by_gain = r.max_amplification[clear] > 1.0 + 1e-9
    np.testing.assert_array_equal(unstable_by_lambda, unstable_by_gain)


def test_amplification_formula_by_hand():
    a1, a2, a3, w = 0.3, 0.8, 0.5, 0.7
    expected = abs((a1 + a3 * 1j * w) / (a1 + a2 * 1j * w - w**2))
    assert amplification(np.array([a1]), np.array([a2]), np.array([a3]), np.array([w]))[0, 0] == pytest.approx(expected)
    # Any car-following law passes a very slow perturbation through unchanged: |F(0)| = 1.
    assert amplification(np.array([a1]), np.array([a2]), np.array([a3]), np.array([1e-9]))[0, 0] == pytest.approx(1.0)


def test_ovftl_alphas_by_hand():
    p = OVFTLParams()
    v = np.array([5.0])
    s = equilibrium_gap("ov-ftl", v, p)[0]
    a1, a2, a3 = (x[0] for x in alphas("ov-ftl", v, p))
    sech2 = 1.0 - np.tanh(s / p.d0 - 2.0) ** 2
    assert a1 == pytest.approx(p.alpha * p.v_max * sech2 / (p.d0 * (1.0 + np.tanh(2.0))))
    assert a3 == pytest.approx(p.beta / s**2)
    assert a2 == pytest.approx(p.beta / s**2 + p.alpha)


@pytest.mark.parametrize("name", sorted(MODELS))
def test_closed_form_partials_match_finite_differences(name):
    v = np.linspace(0.5, 0.95 * (30.0 if name == "idm" else 9.72), 30)
    exact = np.array(partial_derivatives(name, v))
    numeric = np.array(partial_derivatives(name, v, numerical=True))
    np.testing.assert_allclose(numeric, exact, rtol=1e-5, atol=1e-9)


def test_report_to_dict_and_validation():
    d = analyze("ov-ftl", v_grid=np.linspace(0.5, 9.5, 50)).to_dict(arrays=True)
    assert set(d) >= {"unstable_speed_range_m_per_s", "unstable_density_range_veh_per_km", "lam", "v"}
    assert len(d["v"]) == 50 and d["params"]["v_max"] == 9.72
    json.dumps(d)
    with pytest.raises(ValueError, match="v_grid"):
        analyze("idm", v_grid=np.array([5.0, 4.0]))
    with pytest.raises(ValueError, match="vehicle_length"):
        analyze("idm", vehicle_length=-1.0)


def test_plot_png_and_html(tmp_path):
    r = analyze("idm")
    png = plot(r, tmp_path / "idm.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    html = plot(r, tmp_path / "idm.html")
    text = html.read_text()
    assert "Plotly.newPlot" in text and '<script src="http' not in text, "plotly.js is embedded"


def _check_ranges(data: dict, unstable: bool) -> None:
    for key in ("unstable_speed_range_m_per_s", "unstable_density_range_veh_per_km"):
        value = data[key]
        assert isinstance(value, list)
        if unstable:
            assert len(value) == 2 and value[0] < value[1]
        else:
            assert value == []


def test_cli_json_in_process(tmp_path):
    runner = CliRunner()
    res = runner.invoke(app, ["stability", "--json"])
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout)
    _check_ranges(data, unstable=True)
    assert data["unstable_speed_range_m_per_s"] == pytest.approx(analyze("idm").unstable_speed_range_m_per_s)

    res = runner.invoke(app, ["stability", "--param", "T=3", "--json", "--plot", str(tmp_path / "s.png")])
    assert res.exit_code == 0, res.output
    _check_ranges(json.loads(res.stdout), unstable=False)
    assert (tmp_path / "s.png").stat().st_size > 0

    res = runner.invoke(app, ["stability", "--model", "ov-ftl", "-p", "beta=25"])
    assert res.exit_code == 0 and "unstable speeds" in res.stdout


@pytest.mark.parametrize(("args", "needle"), [
    (["--param", "T=fast"], "IDMParams.T"), (["--param", "T=-1"], "IDMParams.T"),
    (["--param", "tau=1"], "tau"), (["--param", "T"], "K=V"), (["--model", "gipps"], "gipps"),
])
def test_cli_bad_input_fails_clearly(args, needle):
    res = CliRunner().invoke(app, ["stability", "--json", *args])
    assert res.exit_code != 0
    assert needle in " ".join(res.output.split()), res.output


def test_cli_json_as_subprocess():
    proc = subprocess.run([sys.executable, "-m", "wavebench.cli", "stability", "--json"],
                          capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    _check_ranges(json.loads(proc.stdout), unstable=True)
