"""Intervals over seeds: a mean with its Student-t interval, and changes against a baseline.

The leaderboard's entries and the paper study both summarise several seeds of one configuration
with these functions, so a number means the same wherever it is shown (``docs/kpis.md``, "Entries
and intervals"):

- :func:`mean_interval`: mean of n values and its two-sided ``level`` Student-t interval,
  ``mean ± t(1 - (1 - level)/2, n - 1) · s / sqrt(n)``; no interval for n = 1.
- :func:`difference`: the difference of an entry's mean and the baseline's, with its interval:
  *paired by seed* when the baseline has a value for every seed of the entry (the t interval of
  the per-seed differences, n - 1 degrees of freedom), otherwise *Welch* (standard error
  ``sqrt(s1²/n1 + s2²/n2)``, Welch–Satterthwaite degrees of freedom; a side with one value
  contributes no variance). No interval when neither applies (n = 1 unpaired, or no variance at all).
- :func:`relative_change`: ``100 (x / base - 1)`` [%] from a difference: the interval of the
  difference divided by the baseline mean, which is taken as the reference (exact for the
  paired and the one-seed-baseline cases' reference; to first order otherwise).
- :func:`percent_change`: both steps at once, with the baseline mean over the seeds the
  difference was taken on.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache

from scipy.special import stdtrit

#: Confidence level of every interval shown.
LEVEL = 0.95


@lru_cache(maxsize=4096)
def t_quantile(df: float, level: float = LEVEL) -> float:
    """Two-sided Student-t critical value: ``t(1 - (1 - level) / 2, df)`` (scipy's inverse of the
    t distribution function; the ufunc, not ``scipy.stats.t.ppf``, whose argument checks cost 100×)."""
    return float(stdtrit(df, 1.0 - (1.0 - level) / 2.0))


@dataclass(frozen=True)
class Interval:
    """An estimate with its confidence interval.

    Attributes:
        value: the estimate (a mean, or a difference of means).
        low: lower end of the interval; None when there is none (one seed).
        high: upper end; None likewise.
        n: values behind the estimate (seeds; for a difference, the entry's).
        method: ``"t"`` (one mean), ``"paired"``, ``"welch"``, or ``"none"``.
    """

    value: float
    low: float | None
    high: float | None
    n: int
    method: str

    @property
    def half_width(self) -> float | None:
        return None if self.low is None else (self.high - self.low) / 2.0

    def contains(self, x: float) -> bool:
        """Whether ``x`` lies strictly inside the interval (False without one)."""
        return self.low is not None and self.low < x < self.high

    def bounds(self) -> tuple[float, float]:
        """(low, high), or the point itself when there is no interval."""
        return (self.value, self.value) if self.low is None else (self.low, self.high)

    def overlaps(self, other: Interval) -> bool:
        """Whether the two intervals (a point for one without) share any value."""
        a, b = self.bounds(), other.bounds()
        return a[0] <= b[1] and b[0] <= a[1]

    def to_dict(self) -> dict:
        return {"value": self.value, "low": self.low, "high": self.high, "n": self.n, "method": self.method}


def _mean_sd(values: Sequence[float]) -> tuple[float, float, int]:
    n = len(values)
    mean = math.fsum(values) / n
    var = math.fsum((v - mean) ** 2 for v in values) / (n - 1) if n > 1 else 0.0
    return mean, math.sqrt(var), n


def mean_interval(values: Sequence[float], level: float = LEVEL) -> Interval:
    """Mean and Student-t interval of ``values`` (no interval for a single value).

    Raises:
        ValueError: for no values or a value that is not finite.
    """
    values = [float(v) for v in values]
    if not values:
        raise ValueError("no values")
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"values must be finite: {values}")
    mean, sd, n = _mean_sd(values)
    if n < 2:
        return Interval(mean, None, None, n, "none")
    h = t_quantile(n - 1, level) * sd / math.sqrt(n)
    return Interval(mean, mean - h, mean + h, n, "t")


def difference(values: Mapping[object, float], base: Mapping[object, float], level: float = LEVEL) -> Interval:
    """Mean of ``values`` minus mean of ``base``, each keyed by seed, with its interval.

    Paired when every key of ``values`` is in ``base`` and there are two or more; the paired
    difference is then ``mean(values) - mean(base over the same seeds)``. Welch otherwise.
    """
    if not values or not base:
        raise ValueError("a difference needs values on both sides")
    keys = list(values)
    if len(keys) >= 2 and all(k in base for k in keys):
        d = [float(values[k]) - float(base[k]) for k in keys]
        mean, sd, n = _mean_sd(d)
        h = t_quantile(n - 1, level) * sd / math.sqrt(n)
        return Interval(mean, mean - h, mean + h, n, "paired")
    m1, s1, n1 = _mean_sd([float(v) for v in values.values()])
    m2, s2, n2 = _mean_sd([float(v) for v in base.values()])
    diff = m1 - m2
    v1 = s1 * s1 / n1 if n1 > 1 else 0.0
    v2 = s2 * s2 / n2 if n2 > 1 else 0.0
    if v1 + v2 == 0.0:
        return Interval(diff, None, None, n1, "none")
    terms = [(v, n) for v, n in ((v1, n1), (v2, n2)) if v > 0]
    df = (v1 + v2) ** 2 / sum(v * v / (n - 1) for v, n in terms)
    h = t_quantile(df, level) * math.sqrt(v1 + v2)
    return Interval(diff, diff - h, diff + h, n1, "welch")


def relative_change(diff: Interval, base_mean: float) -> Interval:
    """``100 (x / base - 1)`` [%] with the interval of ``diff`` scaled by the baseline mean."""
    if base_mean == 0 or not math.isfinite(base_mean):
        raise ValueError(f"baseline mean must be finite and non-zero, got {base_mean}")

    def scale(x: float | None) -> float | None:
        return None if x is None else 100.0 * x / base_mean

    return Interval(scale(diff.value), scale(diff.low), scale(diff.high), diff.n, diff.method)


def percent_change(values: Mapping[object, float], base: Mapping[object, float],
                   level: float = LEVEL) -> Interval | None:
    """``100 (x̄ / b̄ - 1)`` [%] of ``values`` against ``base`` (each keyed by seed), with its interval.

    The :func:`difference` of the means scaled by the baseline's mean over the seeds it was taken
    on: the paired seeds when it is paired, every baseline seed for Welch, so the value is exactly
    ``100 (x̄ / b̄ - 1)`` of the means compared. None without values on either side or with a zero
    baseline mean. The leaderboard's entries and the paper study both compare through this.
    """
    if not values or not base:
        return None
    diff = difference(values, base, level)
    reference = [float(base[k]) for k in values] if diff.method == "paired" else [float(v) for v in base.values()]
    base_mean = math.fsum(reference) / len(reference)
    if base_mean == 0 or not math.isfinite(base_mean):
        return None
    return relative_change(diff, base_mean)


def saved_from_change(change: Interval) -> Interval:
    """Fuel saved per mile ``100 (1 - base / mpg)`` [%] from the mpg change ``100 (mpg / base - 1)`` [%].

    ``saved = 100 (1 - 1 / (1 + change / 100))`` increases with the change, so the interval's ends
    map to the saved interval's ends.
    """
    def saved(c: float | None) -> float | None:
        if c is None:
            return None
        ratio = 1.0 + c / 100.0
        return 100.0 * (1.0 - 1.0 / ratio) if ratio > 0 else None  # mpg <= 0: no fuel figure

    return Interval(saved(change.value), saved(change.low), saved(change.high), change.n, change.method)
