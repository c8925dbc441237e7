"""Vehicle distributions: registry, shares within 1 pp, stability across processes, errors."""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import uuid
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from scipy import stats

from wavebench.energy.distributions import (
    DISTRIBUTION_IDS,
    DISTRIBUTIONS,
    VEHICLE_TYPES,
    VehicleDistribution,
    assign_models,
    get_distribution,
    vehicle_unit,
    vehicle_units,
)
from wavebench.energy.fuel_models import ENERGY_MODEL_IDS, ENERGY_MODELS

REPO = Path(__file__).resolve().parents[2]
RAW = json.loads((REPO / "energy" / "data" / "families" / "pfm-v1.json").read_text())
TABLE_1 = RAW["distributions"][0]["human"]
FLEET = get_distribution("fleet-mix-v1")


def counter_ids(n: int) -> dict[str, list[str]]:
    """Id patterns simulators write: counters per type, per flow, per lane, with gaps."""
    per_lane = -(-n // 5)
    return {
        "human_k": [f"human_{i}" for i in range(n)],
        "human_k from 3000": [f"human_{i}" for i in range(3000, 3000 + n)],
        "sumo flow_00.k": [f"flow_00.{i}" for i in range(n)],
        "sumo 5 flows": [f"flow_0{lane}.{i}" for lane in range(5) for i in range(per_lane)][:n],
        "lane-major k.lane": [f"flow_{i}.{lane}" for lane in range(5) for i in range(per_lane)][:n],
        "every 10th is a CAV": [f"human_{i}" for i in range(n + n // 9 + 1) if i % 10][:n],
        "veh k": [f"veh{i}" for i in range(n)],
        "human_k_lane": [f"human_{i}_{i % 5}" for i in range(n)],
    }


def worst_share_error(distribution: VehicleDistribution, ids: list[str]) -> float:
    models = assign_models(distribution.id, ids, "human")
    return max(abs(np.mean(models == m) - s) for m, s in distribution.human)


def test_registry_lists_each_family_fleet_mix_first_then_one_per_class() -> None:
    v1 = [m for m in ENERGY_MODELS.values() if m.family == "pfm-v1"]
    v2 = [m for m in ENERGY_MODELS.values() if m.family == "pfm-v2"]
    assert ("fleet-mix-v1", *(f"all-{m.vehicle_class}" for m in v1),
                                "fleet-mix@pfm-v2", *(f"all-{m.vehicle_class}@pfm-v2" for m in v2)) == DISTRIBUTION_IDS
    assert len(DISTRIBUTIONS) == 8 + 7
    # The 2023 family's ids name it, so none can be mistaken for a pfm-v1 one.
    assert all(d.id.endswith("@pfm-v2") == (d.family == "pfm-v2") for d in DISTRIBUTIONS.values())


def test_v2_fleet_mix_puts_table_1_shares_on_the_2023_classes() -> None:
    mix = get_distribution("fleet-mix@pfm-v2")
    assert dict(mix.human) == {"pfm-v2/compact-sedan": 0.2359, "pfm-v2/midsize-sedan": 0.3292,
                               "pfm-v2/midsize-suv": 0.1756, "pfm-v2/light-duty-pickup": 0.1032,
                               "pfm-v2/class4-pnd-truck": 0.1561}
    assert mix.av == "pfm-v2/midsize-suv" and mix.truck == "pfm-v2/class8-tractor-trailer"
    # The same vehicle ids land in the same share slots under both mixes.
    ids = [f"human_{i}" for i in range(300)]
    v1 = assign_models("fleet-mix-v1", ids, "human")
    v2 = assign_models("fleet-mix@pfm-v2", ids, "human")
    assert [m.replace("class3", "class4").split("/")[1] for m in v1] == [m.split("/")[1] for m in v2]


def test_fleet_mix_uses_the_paper_table_1_shares() -> None:
    assert dict(FLEET.human) == {f"pfm-v1/{cls}": share for cls, share in TABLE_1.items()}
    assert dict(FLEET.human) == {"pfm-v1/compact-sedan": 0.2359, "pfm-v1/midsize-sedan": 0.3292,
                                 "pfm-v1/midsize-suv": 0.1756, "pfm-v1/light-duty-pickup": 0.1032,
                                 "pfm-v1/class3-pnd-truck": 0.1561}
    ids = [f"av_{i}" for i in range(50)] + [f"truck_{i}" for i in range(50)]
    models = assign_models("fleet-mix-v1", ids, ["av"] * 50 + ["truck"] * 50)
    assert set(models[:50]) == {"pfm-v1/rav4-2019"} and RAW["distributions"][0]["av"] == "rav4-2019"
    assert set(models[50:]) == {"pfm-v1/class8-tractor-trailer"}


@pytest.mark.parametrize("distribution_id", DISTRIBUTION_IDS)
def test_distribution_contract(distribution_id: str) -> None:
    dist = DISTRIBUTIONS[distribution_id]
    assert dist.id == distribution_id and dist.title
    assert all(m in ENERGY_MODEL_IDS for m in (*dist.human_models, dist.av, dist.truck))
    assert dist.human_shares.sum() == pytest.approx(1.0, abs=1e-12)
    ids = [f"human_{i}" for i in range(1500)] + [f"av_{i}" for i in range(100)] + [f"truck_{i}" for i in range(50)]
    types = ["human"] * 1500 + ["av"] * 100 + ["truck"] * 50
    models = assign_models(distribution_id, ids, types)
    assert models.shape == (1650,) and models.dtype == object
    assert set(models[:1500]) == set(dist.human_models)
    assert worst_share_error(dist, ids[:1500]) <= 0.01
    assert set(models[1500:1600]) == {dist.av} and set(models[1600:]) == {dist.truck}
    if distribution_id.startswith("all-"):
        # all-<class>: every vehicle, CAVs and trucks included, is that one class.
        cls, _, family = distribution_id.removeprefix("all-").partition("@")
        assert set(models) == {f"{family or 'pfm-v1'}/{cls}"} and dist.family == (family or "pfm-v1")


@pytest.mark.parametrize("n", [1000, 2000, 5000])
@pytest.mark.parametrize("pattern", list(counter_ids(1000)))
def test_shares_within_one_percentage_point(pattern: str, n: int) -> None:
    ids = counter_ids(n)[pattern]
    assert len(set(ids)) == n
    assert worst_share_error(FLEET, ids) <= 0.01


@pytest.mark.parametrize("n", [1000, 2000, 5000])
def test_ids_without_counters_scatter_like_a_fair_draw(n: int) -> None:
    """uuids carry no counter, so only the hash is left: shares follow a multinomial draw.

    Deterministic per-id assignment cannot do better on random ids; the test checks that the
    scatter is no larger than chance (chi-square goodness of fit) rather than within 1 pp.
    """
    rnd = random.Random(n)
    ids = [str(uuid.UUID(int=rnd.getrandbits(128), version=4)) for _ in range(n)]
    models = assign_models("fleet-mix-v1", ids, "human")
    observed = [np.sum(models == m) for m in FLEET.human_models]
    assert stats.chisquare(observed, FLEET.human_shares * n).pvalue > 1e-3


def test_units_lie_in_the_unit_interval_and_follow_the_golden_ratio_per_counter() -> None:
    u = vehicle_units([f"human_{i}" for i in range(10_000)])
    assert ((u >= 0) & (u < 1)).all()
    steps = np.mod(np.diff(u), 1.0)
    np.testing.assert_allclose(steps, (5**0.5 - 1) / 2, atol=1e-12)


def test_assignment_depends_on_the_id_alone() -> None:
    ids = [f"human_{i}" for i in range(300)] + [f"flow_01.{i}" for i in range(300)]
    alone = dict(zip(ids, assign_models("fleet-mix-v1", ids, "human"), strict=True))
    shuffled = ids[::-1] + [f"other_{i}" for i in range(500)]
    together = dict(zip(shuffled, assign_models("fleet-mix-v1", shuffled, "human"), strict=True))
    assert all(together[i] == alone[i] for i in ids)
    repeated = assign_models("fleet-mix-v1", pa.array(ids * 3), pa.array(["human"] * 1800))
    assert list(repeated) == [alone[i] for i in ids * 3]


def test_pinned_assignments_do_not_change() -> None:
    """Changing the scheme changes leaderboard numbers, which needs a new distribution id."""
    assert vehicle_unit("human_0") == pytest.approx(0.3282891598868354, abs=1e-15)
    assert vehicle_unit("flow_00.123") == pytest.approx(0.19089583870082483, abs=1e-15)
    ids = ["human_0", "human_1", "human_42", "flow_00.123"]
    assert list(assign_models("fleet-mix-v1", ids, "human")) == [
        "pfm-v1/midsize-sedan", "pfm-v1/class3-pnd-truck", "pfm-v1/midsize-sedan", "pfm-v1/compact-sedan"]


def test_assignment_is_identical_in_another_process() -> None:
    ids = [f"human_{i}" for i in range(200)] + [str(uuid.UUID(int=i * 7919)) for i in range(200)]
    script = ("import json, sys; from energy.distributions import assign_models; "
              "ids = json.load(sys.stdin); print(json.dumps(list(assign_models('fleet-mix-v1', ids, 'human'))))")
    env = {**os.environ, "PYTHONHASHSEED": "12345"}  # a different str hash than this process
    done = subprocess.run([sys.executable, "-c", script], input=json.dumps(ids), capture_output=True, text=True,
                          cwd=REPO, env=env, timeout=60, check=True)
    assert json.loads(done.stdout) == list(assign_models("fleet-mix-v1", ids, "human"))


def test_bad_input_is_refused_with_a_clear_message() -> None:
    with pytest.raises(KeyError) as err:
        get_distribution("fleet-mix-v0")
    assert "fleet-mix-v0" in str(err.value) and "fleet-mix-v1, all-compact-sedan" in str(err.value)
    with pytest.raises(KeyError, match="known ids: fleet-mix-v1"):
        assign_models("all-sedans", ["human_0"], ["human"])
    with pytest.raises(ValueError, match=r"unknown vehicle type\(s\) 'car'; known types: human, av, truck"):
        assign_models("fleet-mix-v1", ["human_0", "car_1"], ["human", "car"])
    with pytest.raises(ValueError, match="must not be null"):
        assign_models("fleet-mix-v1", ["human_0", None], ["human", "human"])
    with pytest.raises(ValueError, match="2 vehicle ids but 3 vehicle types"):
        assign_models("fleet-mix-v1", ["a", "b"], ["human"] * 3)
    with pytest.raises(ValueError, match="shares must sum to 1"):
        VehicleDistribution("x-v1", "x", (("pfm-v1/rav4-2019", 0.5),), "pfm-v1/rav4-2019", "pfm-v1/rav4-2019")
    # A distribution over a class its family lacks is refused when the family file loads
    # (tests/energy/test_families.py).
    assert VEHICLE_TYPES == ("human", "av", "truck")
    assert assign_models("fleet-mix-v1", [], []).shape == (0,)
