"""Agreement of the ranking across energy models: does an entry win under one model only?

A scenario's leaderboard ranks entries by mean fleet mpg under one vehicle distribution. Here the
order under the reference distribution (``fleet-mix-v1``, the default) is compared with the order
under each other registered distribution by Kendall's rank correlation (tau-b, which counts ties
on either side; ``scipy.stats.kendalltau``): 1 when both order the entries alike, -1 when one
reverses the other, about 0 when they are unrelated. Only the entries with a mean fleet mpg under
both distributions are compared, and tau needs at least :data:`MIN_ENTRIES` of them.

Each row also names the best entry under the other distribution among those compared and says
whether it is the reference's best among the same entries (``same_top``). A per-class
distribution (``all-<class>``) makes every vehicle, CAVs included, that one class: its order
shows only the effect of the driving on that vehicle type, not on a mixed fleet.
(``docs/kpis.md``, "Agreement across energy models".)
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Mapping
from typing import Any

from wavebench.energy.distributions import DEFAULT_DISTRIBUTION
from wavebench.energy.families import REGISTRY, Registry, VehicleDistribution

#: The distribution every other one is compared with.
REFERENCE = DEFAULT_DISTRIBUTION

#: Fewest entries, with a value under both distributions, that tau is computed for.
MIN_ENTRIES = 3


def _finite(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def best(means: Mapping[str, float]) -> str | None:
    """The entry with the highest mean (ties to the smaller id, as the leaderboard breaks them)."""
    return min(means, key=lambda e: (-means[e], e)) if means else None


def compare(reference: Mapping[str, float], other: Mapping[str, float]) -> dict[str, Any]:
    """Kendall's tau-b between two orders of entries, over the entries both have.

    Args:
        reference: ``{entry_id: mean fleet mpg}`` under the reference distribution.
        other: the same under the other distribution.

    Returns:
        ``tau`` and its two-sided ``p_value`` (None, with a ``reason``, for fewer than
        :data:`MIN_ENTRIES` entries or when every entry ties under one of the two), ``n_entries``
        compared, ``top_entry_id`` (the best of them under ``other``) and ``same_top`` (whether it
        is also their best under ``reference``; None when no entry is compared).
    """
    common = sorted(set(reference) & set(other))
    top = best({e: other[e] for e in common})
    out: dict[str, Any] = {"tau": None, "p_value": None, "n_entries": len(common), "top_entry_id": top,
                           "same_top": None if top is None else top == best({e: reference[e] for e in common}),
                           "reason": None}
    if len(common) < MIN_ENTRIES:
        out["reason"] = (f"{len(common)} entr{'y' if len(common) == 1 else 'ies'} with a fleet mpg under both "
                         f"distributions; tau needs at least {MIN_ENTRIES}")
        return out
    # scipy.stats takes about 0.8 s to import: only a leaderboard render needs it, not every process
    from scipy.stats import kendalltau

    result = kendalltau([reference[e] for e in common], [other[e] for e in common])
    tau, p_value = float(result.statistic), float(result.pvalue)
    if not math.isfinite(tau):
        out["reason"] = "every entry ties under one of the two distributions: there is no order to compare"
        return out
    out["tau"], out["p_value"] = tau, p_value if math.isfinite(p_value) else None
    return out


def compared_distributions(registry: Registry = REGISTRY) -> list[VehicleDistribution]:
    """Every registered distribution in the order the agreement lists them: each family's fleet
    mix first (families in registry order), then the families' other distributions (the per-class
    ones), each family's in its declared order."""
    families = list(registry.families.values())
    return [f.fleet_distribution for f in families] + [d for f in families for d in f.distributions[1:]]


def agreement(means: Mapping[str, Mapping[str, float]], reference: str = REFERENCE,
              registry: Registry = REGISTRY) -> dict[str, Any]:
    """The agreement of the order under ``reference`` with the order under every other distribution.

    Args:
        means: ``{distribution_id: {entry_id: mean fleet mpg}}`` (:func:`scenario_means`); a
            distribution missing here compares no entries.
        reference: the distribution the others are compared with.
        registry: where the distributions, their families and fleet mixes come from.

    Returns:
        ``{"reference", "reference_top_entry_id", "rows"}``; each row is :func:`compare`'s answer
        with ``distribution_id``, ``family_id``, ``title`` and ``is_fleet_mix``, in the order of
        :func:`compared_distributions`, the reference left out.
    """
    base = means.get(reference, {})
    rows = []
    for dist in compared_distributions(registry):
        if dist.id == reference:
            continue
        rows.append({"distribution_id": dist.id, "family_id": dist.family, "title": dist.title,
                     "is_fleet_mix": dist.id == registry.families[dist.family].fleet_distribution.id,
                     **compare(base, means.get(dist.id, {}))})
    return {"reference": reference, "reference_top_entry_id": best(base), "rows": rows}


def scenario_means(catalog, scenario_id: str, registry: Registry = REGISTRY) -> dict[str, dict[str, float]]:
    """Each entry's mean fleet mpg over its current runs, under every compared distribution: what
    each distribution's leaderboard ranks by.

    One catalog query for all distributions (:meth:`~wavebench.pipeline.catalog.Catalog.fleet_mpg_values`,
    which reads the copies of entry id and fleet mpg kept beside each KPI row: about 20 ms for 500
    runs under 15 distributions, against 60 ms to pull the same two values out of the rows' JSON).
    Runs of older energy or query versions and values that are not finite are left out, as the
    leaderboard leaves them out; an entry is keyed as :func:`wavebench.pipeline.entries.rank_entries`
    keys it (its ``entry_id``, else its run id).

    Returns:
        ``{distribution_id: {entry_id: mean}}``, every compared distribution present.
    """
    values: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    for distribution_id, entry_id, mpg in catalog.fleet_mpg_values(scenario_id):
        if _finite(mpg):
            values[distribution_id][entry_id].append(float(mpg))
    return {d.id: {e: math.fsum(v) / len(v) for e, v in values.get(d.id, {}).items()}
            for d in compared_distributions(registry)}


def scenario_agreement(catalog, scenario_id: str, reference: str = REFERENCE,
                       registry: Registry = REGISTRY) -> dict[str, Any]:
    """:func:`agreement` of one scenario's entries (:func:`scenario_means`); the leaderboard's cache
    keeps the answer until the catalog changes, so this runs once per rendered ranking."""
    return agreement(scenario_means(catalog, scenario_id, registry), reference, registry)
