"""Entries over seeds: means, intervals, paired and Welch differences and rank bands, checked by hand.

Every expected number is computed here from the rows with the textbook formulas (sample standard
deviation, Student-t quantile, Welch–Satterthwaite degrees of freedom), independently of
``wavebench.core.stats``.
"""

from __future__ import annotations

import math

import pytest
from scipy.stats import t as student_t

from wavebench.core import stats
from wavebench.pipeline.entries import rank_entries


def _row(entry, seed, mpg, thr, speed, *, baseline=False, stale=False, run=None):
    return {"run_id": run or f"r-{entry}-{seed}", "entry_id": entry, "seed": seed, "scenario_id": "ring-22-v1",
            "distribution_id": "fleet-mix-v1", "controller": entry, "params": {}, "penetration": 0.05,
            "engine": "numpy", "submitter": "lab", "is_baseline": baseline, "stale": stale,
            "fuel_economy_mpg": mpg, "throughput_veh_per_hour": thr, "avg_speed_m_per_s": speed,
            "measured_penetration": 0.05}


BASE = [_row("B", 0, 16.0, 2000.0, 10.0, baseline=True), _row("B", 1, 16.3, 2010.0, 10.2),
        _row("B", 2, 16.6, 1990.0, 9.8)]
A = [_row("A", 0, 19.0, 1800.0, 9.5), _row("A", 1, 19.4, 1780.0, 9.7), _row("A", 2, 19.5, 1830.0, 9.4)]
C = [_row("C", 5, 19.3, 2000.0, 10.0), _row("C", 6, 19.6, 2020.0, 10.1)]
D = [_row("D", 9, 17.0, 2005.0, 10.1)]
STALE = [_row("A", 3, 30.0, 2000.0, 10.0, stale=True)]


def _sd(xs):
    m = sum(xs) / len(xs)
    return math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1))


@pytest.fixture(scope="module")
def ranked():
    return rank_entries(BASE + A + C + D + STALE)


def _entry(ranked, entry_id):
    return next(e for e in ranked["entries"] if e["entry_id"] == entry_id)


def test_mean_and_t_interval(ranked):
    a = _entry(ranked, "A")["fuel_economy_mpg"]
    xs = [19.0, 19.4, 19.5]
    mean = sum(xs) / 3
    h = student_t.ppf(0.975, 2) * _sd(xs) / math.sqrt(3)
    assert a["n"] == 3 and a["value"] == pytest.approx(mean, abs=1e-12)
    assert (a["low"], a["high"]) == (pytest.approx(mean - h, abs=1e-12), pytest.approx(mean + h, abs=1e-12))


def test_one_seed_shows_no_interval(ranked):
    d = _entry(ranked, "D")["fuel_economy_mpg"]
    assert d["value"] == 17.0 and d["low"] is None and d["high"] is None and d["n"] == 1


def test_paired_difference_when_the_baseline_has_the_seeds(ranked):
    change = _entry(ranked, "A")["mpg_change_pct"]
    d = [19.0 - 16.0, 19.4 - 16.3, 19.5 - 16.6]
    base = (16.0 + 16.3 + 16.6) / 3
    h = student_t.ppf(0.975, 2) * _sd(d) / math.sqrt(3)
    md = sum(d) / 3
    assert change["method"] == "paired"
    assert change["value"] == pytest.approx(100 * md / base, abs=1e-9)
    assert change["low"] == pytest.approx(100 * (md - h) / base, abs=1e-9)
    assert change["high"] == pytest.approx(100 * (md + h) / base, abs=1e-9)
    # mpg change is 100 (mpg / base - 1); fuel saved is 100 (1 - base / mpg), from the same means.
    mean = (19.0 + 19.4 + 19.5) / 3
    assert change["value"] == pytest.approx(100 * (mean / base - 1), abs=1e-9)
    saved = _entry(ranked, "A")["fuel_saved_pct"]
    assert saved["value"] == pytest.approx(100 * (1 - base / mean), abs=1e-9)
    assert saved["low"] == pytest.approx(100 * (1 - 1 / (1 + (md - h) / base)), abs=1e-9)


def test_welch_difference_when_seeds_differ(ranked):
    change = _entry(ranked, "C")["mpg_change_pct"]
    x, b = [19.3, 19.6], [16.0, 16.3, 16.6]
    v1, v2 = _sd(x) ** 2 / 2, _sd(b) ** 2 / 3
    df = (v1 + v2) ** 2 / (v1**2 / 1 + v2**2 / 2)
    diff = sum(x) / 2 - sum(b) / 3
    h = student_t.ppf(0.975, df) * math.sqrt(v1 + v2)
    base = sum(b) / 3
    assert change["method"] == "welch"
    assert change["value"] == pytest.approx(100 * diff / base, abs=1e-9)
    assert change["low"] == pytest.approx(100 * (diff - h) / base, abs=1e-9)
    assert change["high"] == pytest.approx(100 * (diff + h) / base, abs=1e-9)


def test_one_seed_against_a_baseline_with_spread_uses_the_baseline_variance(ranked):
    change = _entry(ranked, "D")["mpg_change_pct"]
    b = [16.0, 16.3, 16.6]
    h = student_t.ppf(0.975, 2) * _sd(b) / math.sqrt(3)
    base = sum(b) / 3
    assert change["method"] == "welch"
    assert change["low"] == pytest.approx(100 * (17.0 - base - h) / base, abs=1e-9)


def test_rank_bands_follow_overlapping_intervals(ranked):
    order = [(e["entry_id"], e["rank"], e["band_label"]) for e in ranked["entries"]]
    # C (19.45, wide: two seeds) overlaps A (19.3); D (17.0, no interval) lies above A's interval's
    # reach and starts a band; the baseline B (16.3 ± 0.75) reaches D's 17.0.
    assert order == [("C", 1, "1\u20132"), ("A", 2, "1\u20132"), ("D", 3, "3\u20134"), ("B", 4, "3\u20134")]


def test_flags_are_decided_on_the_mean_and_marked_uncertain(ranked):
    a = _entry(ranked, "A")
    d = [1800 - 2000, 1780 - 2010, 1830 - 1990]
    base = 2000.0
    mean = 100 * sum(d) / 3 / base
    h = 100 * student_t.ppf(0.975, 2) * _sd(d) / math.sqrt(3) / base
    assert mean > -10 and mean - h < -10 < mean + h
    assert a["inflow_drop"] is False and a["inflow_drop_uncertain"] is True
    assert a["speed_drop"] is False and a["speed_drop_uncertain"] is False


def test_stale_runs_are_not_ranked_but_listed(ranked):
    assert [r["run_id"] for r in ranked["awaiting"]] == ["r-A-3"]
    assert _entry(ranked, "A")["n"] == 3 and 3 not in _entry(ranked, "A")["seeds"]
    assert ranked["baseline_entry_id"] == "B"
    assert _entry(ranked, "B")["mpg_change_pct"]["value"] == 0.0


def test_without_a_baseline_there_are_no_changes():
    out = rank_entries(A + C)
    assert out["baseline_entry_id"] is None
    assert all(e["mpg_change_pct"] is None and e["inflow_drop"] is None for e in out["entries"])


def test_stats_refuse_what_they_cannot_summarise():
    with pytest.raises(ValueError):
        stats.mean_interval([])
    with pytest.raises(ValueError):
        stats.mean_interval([1.0, float("nan")])
    assert stats.difference({0: 1.0}, {1: 2.0}).low is None  # one value each side: no variance known


def test_a_paired_change_is_against_the_baseline_mean_over_the_same_seeds():
    # The baseline has a fourth seed the entry lacks: pairing uses seeds 0-2, and so does the reference.
    out = rank_entries(BASE + [_row("B", 3, 18.0, 2000.0, 10.0)] + A)
    change = _entry(out, "A")["mpg_change_pct"]
    paired_base = (16.0 + 16.3 + 16.6) / 3
    mean = (19.0 + 19.4 + 19.5) / 3
    assert change["method"] == "paired"
    assert change["value"] == pytest.approx(100 * (mean / paired_base - 1), abs=1e-9)
