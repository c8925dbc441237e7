"""Agreement of rankings across distributions: Kendall's tau-b and the winners, checked by hand.

Each tau is counted from concordant and discordant pairs here; each exact p-value from the number
of the 4! = 24 orders of four entries at least as far from "unrelated" (no ties, so scipy's exact
distribution applies).
"""

from __future__ import annotations

import math

import pytest

from wavebench.energy.families import REGISTRY
from wavebench.pipeline.agreement import (
    MIN_ENTRIES,
    REFERENCE,
    agreement,
    compare,
    compared_distributions,
    scenario_means,
)
from wavebench.pipeline.catalog import Catalog

#: Four entries, best first under the reference.
REF = {"a": 24.0, "b": 23.0, "c": 22.0, "d": 21.0}


def test_the_same_order_is_one_and_the_reversed_order_minus_one():
    same = compare(REF, {e: 0.9 * v for e, v in REF.items()})  # other numbers, same order
    assert same["tau"] == pytest.approx(1.0) and same["n_entries"] == 4 and same["reason"] is None
    assert same["p_value"] == pytest.approx(2 / 24)  # only the identity (and its reverse) are as extreme
    assert (same["top_entry_id"], same["same_top"]) == ("a", True)

    reversed_ = compare(REF, {"a": 1.0, "b": 2.0, "c": 3.0, "d": 4.0})
    assert reversed_["tau"] == pytest.approx(-1.0) and reversed_["p_value"] == pytest.approx(2 / 24)
    assert (reversed_["top_entry_id"], reversed_["same_top"]) == ("d", False)


def test_one_swap_of_four_is_two_thirds():
    swapped = compare(REF, {"a": 24.0, "b": 22.0, "c": 23.0, "d": 21.0})  # b and c change places
    # 6 pairs: 5 concordant, 1 discordant -> (5 - 1) / 6
    assert swapped["tau"] == pytest.approx(2 / 3)
    # orders with at most one discordant pair: the identity and the 3 adjacent swaps; both tails
    assert swapped["p_value"] == pytest.approx(2 * 4 / 24)
    assert swapped["same_top"] is True and swapped["top_entry_id"] == "a"


def test_ties_count_as_tau_b_does():
    tied = compare(REF, {"a": 2.0, "b": 2.0, "c": 1.0, "d": 1.0})
    # concordant 4 (a or b above c or d), discordant 0, 2 pairs tied under the other order only:
    # 4 / sqrt(6 * (6 - 2))
    assert tied["tau"] == pytest.approx(4 / math.sqrt(24))
    assert tied["top_entry_id"] == "a"  # a tie for the best goes to the smaller id, as the leaderboard's order
    flat = compare(REF, dict.fromkeys(REF, 20.0))
    assert flat["tau"] is None and flat["p_value"] is None and "tie" in flat["reason"]
    assert flat["n_entries"] == 4


def test_only_entries_under_both_count_and_fewer_than_three_give_no_tau():
    partial = compare(REF, {"d": 30.0, "c": 29.0, "x": 50.0})  # x is not ranked under the reference
    assert partial["n_entries"] == 2 < MIN_ENTRIES
    assert partial["tau"] is None and partial["p_value"] is None
    assert partial["reason"] == "2 entries with a fleet mpg under both distributions; tau needs at least 3"
    assert (partial["top_entry_id"], partial["same_top"]) == ("d", False)  # among c and d, c wins the reference
    none = compare(REF, {})
    assert none["n_entries"] == 0 and none["top_entry_id"] is None and none["same_top"] is None
    assert compare(REF, {"a": 1.0})["reason"].startswith("1 entry with")

    three = compare(REF, {"a": 3.0, "b": 1.0, "c": 2.0, "x": 9.0})
    assert three["n_entries"] == 3 and three["tau"] == pytest.approx(1 / 3)  # 2 concordant, 1 discordant


def _done(catalog, run, entry, mpg, *, energy_version="e1", distributions=("fleet-mix-v1", "all-rav4-2019")):
    doc = {"run_id": run, "scenario_id": "ring-22-v1", "status": "done", "created_at": "2026-01-01T00:00:00",
           "updated_at": "2026-01-01T00:00:00", "energy_version": energy_version, "query_version": "q1"}
    rows = [{"distribution_id": d, "run_id": run, "entry_id": entry, "fuel_economy_mpg": mpg} for d in distributions]
    catalog.upsert(doc, {"scenario_id": "ring-22-v1", "entry_id": entry}, {}, rows, None)


def test_entry_means_are_over_the_current_finite_runs_as_ranked_and_survive_an_older_catalog(tmp_path):
    path = tmp_path / "catalog.sqlite"
    catalog = Catalog(path, energy_version="e1", query_version="q1")
    try:
        for run, entry, mpg in [("r1", "a", 20.0), ("r2", "a", 22.0), ("r4", "b", None), ("r5", "b", float("nan")),
                                ("r6", "c", 18.5), ("r7", None, 17.0)]:
            _done(catalog, run, entry, mpg)
        _done(catalog, "r3", "a", 90.0, energy_version="e0")  # stale: awaiting re-processing, not ranked
        expected = {"a": 21.0, "c": 18.5, "r7": 17.0}
        means = scenario_means(catalog, "ring-22-v1")
        assert means["fleet-mix-v1"] == means["all-rav4-2019"] == expected
        assert means["all-compact-sedan"] == {} and set(means) == {d.id for d in compared_distributions()}
        # A catalog written before the copies beside the rows existed gets them, filled from the rows.
        catalog._con.execute("ALTER TABLE run_kpis DROP COLUMN entry_id")
        catalog._con.execute("ALTER TABLE run_kpis DROP COLUMN fleet_mpg")
    finally:
        catalog.close()
    reopened = Catalog(path, energy_version="e1", query_version="q1")
    try:
        assert scenario_means(reopened, "ring-22-v1")["fleet-mix-v1"] == expected
    finally:
        reopened.close()


def test_rows_list_each_family_fleet_mix_first_then_the_per_class_ones():
    means = {d.id: dict(REF) for d in compared_distributions()}
    means["all-rav4-2019"] = {"a": 1.0, "b": 2.0, "c": 3.0, "d": 4.0}
    del means["all-compact-sedan"]
    found = agreement(means)
    assert found["reference"] == REFERENCE == "fleet-mix-v1" and found["reference_top_entry_id"] == "a"
    rows = found["rows"]
    families = list(REGISTRY.families.values())
    fleet = [f.fleet_distribution.id for f in families if f.fleet_distribution.id != REFERENCE]
    assert [r["distribution_id"] for r in rows[:len(fleet)]] == fleet
    assert fleet[0] == "fleet-mix@pfm-v2" and all(r["is_fleet_mix"] for r in rows[:len(fleet)])
    rest = [d.id for f in families for d in f.distributions[1:]]
    assert [r["distribution_id"] for r in rows[len(fleet):]] == rest
    assert not any(r["is_fleet_mix"] for r in rows[len(fleet):])
    assert rest[:2] == ["all-compact-sedan", "all-midsize-sedan"] and "all-compact-sedan@pfm-v2" in rest
    assert REFERENCE not in {r["distribution_id"] for r in rows} and len(rows) == len(REGISTRY.distributions) - 1
    by_id = {r["distribution_id"]: r for r in rows}
    assert by_id["fleet-mix@pfm-v2"]["family_id"] == "pfm-v2" and by_id["fleet-mix@pfm-v2"]["tau"] == pytest.approx(1)
    assert by_id["all-rav4-2019"]["tau"] == pytest.approx(-1) and by_id["all-rav4-2019"]["same_top"] is False
    assert by_id["all-compact-sedan"]["n_entries"] == 0 and by_id["all-compact-sedan"]["tau"] is None
    assert by_id["all-rav4-2019"]["title"] == REGISTRY.distributions["all-rav4-2019"].title
