"""Lane changing with MOBIL (Kesting, Treiber & Helbing 2007), vectorised over all vehicles.

MOBIL ("minimizing overall braking induced by lane changes") lets a driver ``c`` move to an
adjacent lane when

- *safety*: its new follower ``n`` would not have to brake harder than ``b_safe``
  (``a_n' >= -b_safe``), and the fail-safe rule of :mod:`wavebench.sim.failsafe` holds for both new pairs
  (``c`` behind its new leader, ``n`` behind ``c``), so the no-collision guarantee survives;
- *incentive*: ``a_c' - a_c + p [(a_n' - a_n) + (a_o' - a_o)] > a_th (+ a_bias to the left,
  - a_bias to the right)``, with ``o`` the old follower and primes the accelerations after the
  change, all from the lane-change model (the human car-following model).

Every vehicle's would-be leader and follower in the target lane come from one ``np.searchsorted``
of its position into the positions sorted per lane. To keep simultaneous decisions consistent,
even steps consider only changes to the left and odd steps only changes to the right: two
vehicles can then never merge into the same gap from opposite sides, and vehicles moving together
in one direction keep their safe order. A vehicle that changed lane waits ``cooldown`` seconds
before it may change again, which stops it flickering between two equally good lanes.

Drivers decide every ``interval`` seconds (1.2 s, three steps of 0.4 s), not at every step: a
lane change is a deliberate manoeuvre, and lane-change models in practice re-evaluate on that
time scale. The left/right alternation then runs over decisions, so each direction comes up
every ``2 * interval`` seconds.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields

import numpy as np

from wavebench.sim.failsafe import SafetyBounds, is_safe_pair

#: ``accel(idx, gap, v, dv)``: the lane-change model's acceleration [m/s^2] for vehicles ``idx``.
AccelOf = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]

#: Sort-key stride per lane [m]; larger than any road, so keys sort by lane, then position.
LANE_STRIDE = 1.0e6


@dataclass(frozen=True)
class MobilParams:
    """MOBIL parameters (Kesting, Treiber & Helbing 2007; defaults from their highway examples).

    Attributes:
        politeness: [-] weight ``p`` of the other drivers' advantage (0 selfish, 1 altruistic).
        threshold: [m/s^2] ``a_th``, the least advantage worth a change.
        b_safe: [m/s^2] the hardest braking a change may impose on the new follower.
        right_bias: [m/s^2] ``a_bias`` favouring the right lane (0 = symmetric rules).
        cooldown: [s] time after a change before the same vehicle may change again.
        interval: [s] time between two lane-change decisions (rounded to whole steps, at least one).
    """

    politeness: float = 0.2  # [-] p
    threshold: float = 0.2  # [m/s^2] a_th
    b_safe: float = 4.0  # [m/s^2] safe braking
    right_bias: float = 0.0  # [m/s^2] keep-right bias
    cooldown: float = 4.0  # [s] between two changes of one vehicle
    interval: float = 1.2  # [s] between two decisions

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"MobilParams.{f.name} must be a finite number >= 0, got {value!r}")
        if self.b_safe <= 0:
            raise ValueError(f"MobilParams.b_safe must be > 0 m/s^2, got {self.b_safe!r}")


@dataclass
class LaneNeighbours:
    """Who is ahead of and behind whom, in the same lane (indices into the vehicle arrays, -1: none).

    Attributes:
        order: vehicle indices sorted by (lane, position).
        keys: the sorted keys ``lane * LANE_STRIDE + x``.
        lead: index of each vehicle's leader.
        foll: index of each vehicle's follower.
        gap: [m] bumper-to-bumper gap to the leader, ``inf`` without one.
    """

    order: np.ndarray
    keys: np.ndarray
    lead: np.ndarray
    foll: np.ndarray
    gap: np.ndarray


def pick(values: np.ndarray, idx: np.ndarray, missing: float) -> np.ndarray:
    """``values[idx]`` with ``missing`` where ``idx`` is -1."""
    out = values[np.maximum(idx, 0)]
    return np.where(idx >= 0, out, missing)


def lane_changes(
    x: np.ndarray,
    v: np.ndarray,
    lane: np.ndarray,
    nb: LaneNeighbours,
    eligible: np.ndarray,
    direction: int,
    lanes: int,
    vehicle_length: float,
    accel_now: np.ndarray,
    accel_of: AccelOf,
    params: MobilParams,
    bounds: SafetyBounds,
) -> np.ndarray:
    """Indices of the vehicles that change lane by ``direction`` (+1 left, -1 right) this step.

    Args:
        x: [m] positions (front bumper).
        v: [m/s] speeds.
        lane: lane index per vehicle.
        nb: current neighbours (same lane).
        eligible: vehicles allowed to change now (cooldown passed, allowed type).
        direction: +1 (to the left) or -1 (to the right).
        lanes: number of lanes.
        vehicle_length: [m].
        accel_now: [m/s^2] every vehicle's lane-change-model acceleration behind its current leader.
        accel_of: the lane-change model for a subset of vehicles.
        params: MOBIL parameters.
        bounds: fail-safe bounds used for the hard safety check.
    """
    # A lane exists beyond the current one in this direction.
    cand = np.flatnonzero(eligible & ((lane < lanes - 1) if direction > 0 else (lane > 0)))
    if cand.size == 0:
        return cand
    n = x.size
    tgt = lane[cand] + direction
    pos = np.searchsorted(nb.keys, tgt * LANE_STRIDE + x[cand])
    ahead = nb.order[np.minimum(pos, n - 1)]
    new_lead = np.where((pos < n) & (lane[ahead] == tgt), ahead, -1)
    behind = nb.order[np.maximum(pos - 1, 0)]
    new_foll = np.where((pos >= 1) & (lane[behind] == tgt), behind, -1)

    # Index -1 (no such vehicle) picks the appended sentinel: a leader infinitely far ahead, a
    # follower infinitely far behind, speed 0 (as pick() with those defaults).
    x_ahead, x_behind, v_or_0 = np.append(x, np.inf), np.append(x, -np.inf), np.append(v, 0.0)
    xc, vc = x[cand], v[cand]
    gap_c = x_ahead[new_lead] - xc - vehicle_length
    v_nl = np.where(new_lead >= 0, v_or_0[new_lead], vc)
    gap_n = xc - x_behind[new_foll] - vehicle_length
    v_nf = v_or_0[new_foll]
    has_nf = new_foll >= 0
    # Hard safety first: it is cheap and rules out most candidates in dense traffic.
    safe = is_safe_pair(gap_c, vc, v_nl, bounds) & (~has_nf | is_safe_pair(gap_n, v_nf, vc, bounds))
    if not safe.any():
        return cand[:0]
    cand, new_foll, has_nf = cand[safe], new_foll[safe], has_nf[safe]
    gap_c, vc, v_nl, gap_n, v_nf = gap_c[safe], vc[safe], v_nl[safe], gap_n[safe], v_nf[safe]

    old_foll = nb.foll[cand]
    has_of = old_foll >= 0
    of_idx = np.maximum(old_foll, 0)
    old_lead = nb.lead[cand]
    v_of = v[of_idx]
    gap_o = x_ahead[old_lead] - x[of_idx] - vehicle_length
    v_ol = np.where(old_lead >= 0, v_or_0[old_lead], v_of)
    nf_idx = np.maximum(new_foll, 0)

    # One model call for the three new situations (ego, new follower, old follower): each call
    # costs a fixed dozen numpy operations, which dominate at a few hundred candidates.
    k = cand.size
    a_new = accel_of(
        np.concatenate((cand, nf_idx, of_idx)),
        np.concatenate((gap_c, np.where(has_nf, gap_n, np.inf), np.where(has_of, gap_o, np.inf))),
        np.concatenate((vc, v_nf, v_of)),
        np.concatenate((v_nl - vc, vc - v_nf, v_ol - v_of)),
    )
    a_c_new = a_new[:k]
    a_n_new = np.where(has_nf, a_new[k:2 * k], 0.0)
    a_n_old = np.where(has_nf, accel_now[nf_idx], 0.0)
    a_o_new = np.where(has_of, a_new[2 * k:], 0.0)
    a_o_old = np.where(has_of, accel_now[of_idx], 0.0)

    gain = a_c_new - accel_now[cand] + params.politeness * ((a_n_new - a_n_old) + (a_o_new - a_o_old))
    hurdle = params.threshold + (params.right_bias if direction > 0 else -params.right_bias)
    return cand[(a_n_new >= -params.b_safe) & (gain > hurdle)]
