"""Vehicle distributions: which energy model each vehicle of a run is assigned, with versioned ids.

- ``fleet-mix-v1``: human vehicles split over the five classes of the seed paper's Table 1
  (compact sedan 23.59 %, midsize sedan 32.92 %, midsize SUV 17.56 %, light-duty pickup 10.32 %,
  class 3 pickup-and-delivery truck 15.61 %); automated vehicles (type ``av``) are the 2019 RAV4,
  the consortium's controller vehicle; vehicles of type ``truck`` are class 8 tractor-trailers
  (the paper has no heavy trucks; the tractor-trailer is the only heavy-duty model).
- ``all-<class>``: every vehicle, CAVs included, is that class, so the KPI isolates the effect
  of the driving on one vehicle type.
- every other family's distributions, read from its file, with ids ending in ``@<family>``:
  ``fleet-mix@pfm-v2`` (Table 1 shares on the 2023 classes, class 4 PND truck in the place of
  class 3, CAVs the midsize SUV) and ``all-<class>@pfm-v2``.

Assignment is a pure function of the vehicle id, identical in every process and on every machine
(no ``hash()``): the id is split into its non-digit skeleton and its digit groups, the skeleton is
hashed with BLAKE2b to an offset, and each digit group n_i moves the point by n_i * alpha_i
(mod 1), with alpha_i quadratic irrationals (the golden ratio first). Ids that simulators write
(``human_0``, ``human_1``, ... or SUMO's ``flow_00.0``, ``flow_00.1``, ...) therefore form Kronecker
sequences, whose class counts are within a few vehicles of the target shares: within 1 percentage
point from 1000 vehicles up. Ids without counters (uuids) fall back to the hash alone, i.e. shares
with binomial scatter (about +-1.5 pp at 1000 vehicles).
"""

from __future__ import annotations

import hashlib
import math
import re
from functools import lru_cache
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from wavebench.energy.families import REGISTRY, VehicleDistribution

#: Vehicle types of the trajectory contract (``vehicle_type`` column).
VEHICLE_TYPES = ("human", "av", "truck")

_TWO_64 = 1 << 64
_DIGITS = re.compile(r"[0-9]+")  # ASCII digits only, whatever the locale


def _frac_sqrt(n: int) -> int:
    """floor(frac(sqrt(n)) * 2^64), exactly, by integer square root."""
    return math.isqrt(n << 128) % _TWO_64


#: Per-digit-group steps alpha_i as 64-bit fixed point: the golden ratio's fraction, then the
#: fractions of sqrt(2), sqrt(3), ...; all badly approximable, so each sequence is well spread.
_STEPS: tuple[int, ...] = ((math.isqrt(5 << 128) - _TWO_64) // 2,) + tuple(_frac_sqrt(n) for n in (2, 3, 7, 11, 13, 17, 19))


@lru_cache(maxsize=1 << 16)
def vehicle_unit(vehicle_id: str) -> float:
    """The vehicle's stable position u in [0, 1) that the distributions cut by cumulative share."""
    offset = int.from_bytes(
        hashlib.blake2b(_DIGITS.sub("#", vehicle_id).encode("utf-8"), digest_size=8, person=b"wavebench-fleet").digest(),
        "big",
    )
    for i, group in enumerate(_DIGITS.findall(vehicle_id)):
        # The last 19 digits are plenty for a counter and keep absurdly long groups cheap.
        offset += int(group[-19:]) * _STEPS[i % len(_STEPS)]
    return ((offset % _TWO_64) >> 11) / float(1 << 53)


#: The distribution a leaderboard ranks by unless told otherwise: the paper's Table 1 fleet mix.
DEFAULT_DISTRIBUTION = "fleet-mix-v1"

#: Every registered distribution by id, ``fleet-mix-v1`` first, then each family's own.
DISTRIBUTIONS: dict[str, VehicleDistribution] = REGISTRY.distributions
DISTRIBUTION_IDS: tuple[str, ...] = tuple(DISTRIBUTIONS)


class UnknownDistribution(KeyError):
    """A distribution id that is not registered; the message lists the known ids."""

    def __str__(self) -> str:
        return str(self.args[0])


def get_distribution(distribution_id: str) -> VehicleDistribution:
    """The registered distribution with this id.

    Raises:
        UnknownDistribution: a KeyError whose message lists the known ids.
    """
    try:
        return DISTRIBUTIONS[distribution_id]
    except (KeyError, TypeError):
        raise UnknownDistribution(
            f"unknown vehicle distribution {distribution_id!r}; known ids: {', '.join(DISTRIBUTION_IDS)}"
        ) from None


def vehicle_units(vehicle_ids: Any) -> np.ndarray:
    """``vehicle_unit`` of each id (float64 array); computed once per distinct id.

    Raises:
        ValueError: when an id is null.
    """
    ids = _string_array(vehicle_ids)
    if ids.null_count:
        raise ValueError("vehicle ids must not be null")
    encoded = pc.dictionary_encode(ids)
    units = np.array([vehicle_unit(s) for s in encoded.dictionary.to_pylist()], dtype=float)
    return units[encoded.indices.to_numpy(zero_copy_only=False)]


def _string_array(values: Any) -> pa.Array:
    if isinstance(values, pa.ChunkedArray):
        values = values.combine_chunks()
    if not isinstance(values, pa.Array):
        values = pa.array(np.asarray(values, dtype=object).ravel())
    if pa.types.is_dictionary(values.type):
        values = values.cast(values.type.value_type)
    return values if pa.types.is_string(values.type) else values.cast(pa.string())


def assign_models(distribution_id: str, vehicle_ids: Any, vehicle_types: Any) -> np.ndarray:
    """Energy model id (object array of str) for each vehicle under a distribution.

    Args:
        distribution_id: a registered distribution id.
        vehicle_ids: one id per vehicle (or per row; the same id always gets the same model).
        vehicle_types: ``human``, ``av`` or ``truck`` per vehicle, or one type for all.

    Raises:
        UnknownDistribution: for an unknown distribution id.
        ValueError: for a vehicle type outside ``VEHICLE_TYPES``, a null id, or mismatched lengths.
    """
    dist = get_distribution(distribution_id)
    ids = _string_array(vehicle_ids)
    types = _string_array(vehicle_types)
    if len(types) == 1 and len(ids) != 1:
        types = pa.repeat(types[0], len(ids))
    if len(types) != len(ids):
        raise ValueError(f"assign_models: {len(ids)} vehicle ids but {len(types)} vehicle types")
    type_values = pa.array(VEHICLE_TYPES, type=pa.string())
    unknown = pc.invert(pc.fill_null(pc.is_in(types, value_set=type_values), False))
    if pc.any(unknown).as_py():
        bad = pc.unique(pc.filter(types, unknown)).to_pylist()
        raise ValueError(f"assign_models: unknown vehicle type(s) {', '.join(map(repr, bad))}; "
                         f"known types: {', '.join(VEHICLE_TYPES)}")
    kind = pc.index_in(types, value_set=type_values).to_numpy(zero_copy_only=False)
    if ids.null_count:
        raise ValueError("assign_models: vehicle ids must not be null")
    out = np.array([None, dist.av, dist.truck], dtype=object)[kind]
    human = kind == 0
    if human.any():
        out[human] = dist.model_for_unit(vehicle_units(ids.filter(pa.array(human))))
    return out
