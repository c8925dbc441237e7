"""The vectorised numpy traffic engine: one scenario, vehicles as arrays.

One call of :meth:`Engine.step` advances every vehicle by ``scenario.dt``:

1. lane changes (MOBIL, :mod:`wavebench.sim.lanechange`) on multi-lane roads, decided on the current state
   every ``mobil.interval`` seconds (three steps by default);
2. commands: humans from the registered car-following model with the anticipated speed limit as
   desired speed (:mod:`wavebench.sim.road`), CAVs from their controller (``wavebench.sim.controllers``);
3. the four command stages: raw, raw + Gaussian noise (:mod:`wavebench.sim.noise`), and both after the
   fail-safes (:mod:`wavebench.sim.failsafe`); the noisy fail-safe command is the one applied;
4. ballistic integration (:mod:`wavebench.sim.kinematics`);
5. on a road: vehicles past the downstream end leave, queued demand enters upstream
   (:mod:`wavebench.sim.inflow`).

Trajectory rows describe the state at time ``t`` together with the commands that brought the
vehicle there (the step that ended at ``t``), so ``realized_accel`` is ``(speed - previous
speed) / dt`` as the contract says, and all five acceleration columns refer to the same interval.
A vehicle's first row (ring start, insertion) has no commands.
"""

from __future__ import annotations

import types
from dataclasses import dataclass, fields

import numpy as np

from wavebench.core.scenarios import Scenario
from wavebench.sim.car_following import ModelSpec, get_model
from wavebench.sim.controllers.base import Controller, Observation
from wavebench.sim.failsafe import SafetyBounds, bound_accel, is_safe_pair, safe_accel
from wavebench.sim.inflow import Inflow
from wavebench.sim.kinematics import ballistic_step
from wavebench.sim.lanechange import LANE_STRIDE, LaneNeighbours, MobilParams, lane_changes
from wavebench.sim.noise import HUMAN_NOISE_STD, accel_noise, make_rng
from wavebench.sim.penetration import cav_mask
from wavebench.sim.road import Road

#: Rows of :attr:`Engine.cmd`: the four command stages, then the realised acceleration.
STAGES = (
    "target_accel_no_noise_no_failsafe",
    "target_accel_with_noise_no_failsafe",
    "target_accel_no_noise_with_failsafe",
    "target_accel_with_noise_with_failsafe",
    "realized_accel",
)


@dataclass(frozen=True)
class EngineParams:
    """Engine settings that are not part of a scenario (``--param engine.NAME=VALUE``).

    Attributes:
        noise_std: [m/s^2] std of the Gaussian noise on human accelerations (seed paper: 0.1).
        cav_noise_std: [m/s^2] std of the noise on CAV accelerations (0: CAVs act exactly).
        ring_perturbation: [m] initial ring positions are shifted by up to this much, uniformly.
        anticipation_decel: [m/s^2] braking humans plan for a lower speed limit ahead.
        insert_decel: [m/s^2] a vehicle enters only if it need not brake harder than this.
        cav_lane_change: 1 lets CAVs change lanes with MOBIL, 0 keeps them in their lane.
        inflow_jitter: [-] relative spread of inflow headways (see :mod:`wavebench.sim.inflow`).
    """

    noise_std: float = HUMAN_NOISE_STD  # [m/s^2]
    cav_noise_std: float = 0.0  # [m/s^2]
    ring_perturbation: float = 0.5  # [m]
    anticipation_decel: float = 1.0  # [m/s^2]
    insert_decel: float = 2.0  # [m/s^2]
    cav_lane_change: int = 0  # [-] flag
    inflow_jitter: float = 0.5  # [-] in [0, 1)

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"EngineParams.{f.name} must be a finite number >= 0, got {value!r}")
        for name in ("anticipation_decel", "insert_decel"):
            if getattr(self, name) <= 0:
                raise ValueError(f"EngineParams.{name} must be > 0 m/s^2, got {getattr(self, name)!r}")


def equilibrium_speed(model: ModelSpec, params: object, gap: float | np.ndarray, v_max: float) -> np.ndarray | float:
    """[m/s] speed at which ``model`` keeps ``gap`` [m] behind an equally fast leader (bisection).

    Vectorised: ``gap`` and the fields of ``params`` may be arrays that broadcast together (the
    batch mode solves all its parameter sets at once). Assumes the model's acceleration decreases
    with speed at a fixed gap, as every sensible car-following model's does; capped at ``v_max``.
    """
    gap = np.asarray(gap, dtype=float)
    shape = np.broadcast(gap, model.accel(gap, np.zeros_like(gap), np.zeros_like(gap), params)).shape
    gap = np.broadcast_to(gap, shape)
    lo, hi = np.zeros(shape), np.full(shape, float(v_max))
    zero = np.zeros(shape)
    free = model.accel(gap, hi, zero, params) >= 0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        faster = model.accel(gap, mid, zero, params) > 0
        lo = np.where(faster, mid, lo)
        hi = np.where(faster, hi, mid)
    out = np.where(free, float(v_max), lo)
    return float(out) if out.ndim == 0 else out


class Engine:
    """State and stepping of one run.

    Args:
        scenario: the scenario to run.
        human_model: registered car-following model name for human drivers.
        human_params: its parameters (the model's defaults if None).
        controller: CAV controller; None runs all-human traffic.
        penetration: share of CAVs (ring: by position, road: by insertion order; see
            :func:`wavebench.sim.penetration.cav_mask`). Ignored without a controller.
        seed: random seed; the same seed gives the same run bit for bit.
        params: engine settings.
        bounds: fail-safe bounds.
        mobil: lane-change parameters.
    """

    def __init__(
        self,
        scenario: Scenario,
        human_model: str = "idm",
        human_params: object = None,
        controller: Controller | None = None,
        penetration: float = 0.0,
        seed: int = 0,
        params: EngineParams | None = None,
        bounds: SafetyBounds | None = None,
        mobil: MobilParams | None = None,
    ) -> None:
        self.scenario = scenario
        self.params = params or EngineParams()
        self.bounds = bounds or SafetyBounds()
        self.mobil = mobil or MobilParams()
        self.road = Road.from_scenario(scenario, self.params.anticipation_decel)
        self.model = get_model(human_model)
        self.human_params = human_params if human_params is not None else self.model.params()
        self._human_fields = {f.name: getattr(self.human_params, f.name) for f in fields(self.human_params)}
        self._has_v0 = "v0" in self._human_fields
        # One mutable copy of the parameters whose v0 is swapped per call (cheaper than a new object).
        self._human_ns = types.SimpleNamespace(**self._human_fields)
        self.controller = controller
        self.penetration = float(penetration) if controller is not None else 0.0
        cav_mask(1, self.penetration)  # validates the range before anything runs
        if controller is not None:
            controller.reset()
        self.rng = make_rng(seed)
        self.dt = float(scenario.dt)
        self._lc_every = max(1, int(round(self.mobil.interval / self.dt)))
        self._seg: np.ndarray | None = None
        self.length = float(scenario.vehicle_length)
        self.step_index = 0
        self.lane_change_count = 0
        self.names: list[str] = []
        self._type_counts = {"human": 0, "av": 0}
        self.inflow: Inflow | None = None
        self._init_vehicles()

    # ----------------------------------------------------------------- set-up
    def _new_ids(self, cav: np.ndarray) -> np.ndarray:
        """Register names (``human_<k>``, ``av_<k>``, counted per type) and return their ids."""
        start = len(self.names)
        for is_cav in cav.tolist():
            kind = "av" if is_cav else "human"
            self.names.append(f"{kind}_{self._type_counts[kind]}")
            self._type_counts[kind] += 1
        return np.arange(start, start + cav.size, dtype=np.int64)

    def _init_vehicles(self) -> None:
        sc = self.scenario
        if self.road.ring:
            n = sc.n_vehicles
            spacing = self.road.length / n
            if spacing - self.length <= self.bounds.min_gap + 2 * self.params.ring_perturbation:
                raise ValueError(f"Scenario {sc.id!r}: {n} vehicles do not fit on {self.road.length} m")
            jitter = self.rng.uniform(-1.0, 1.0, n) * self.params.ring_perturbation
            self.x = np.arange(n) * spacing + jitter
            self.x %= self.road.length
            v_eq = equilibrium_speed(self.model, self.human_params, spacing - self.length, self.road.limits[0])
            self.v = np.full(n, v_eq)
            self.cav = cav_mask(n, self.penetration)
        else:
            self.x = np.zeros(0)
            self.v = np.zeros(0)
            self.cav = np.zeros(0, dtype=bool)
            self.inflow = Inflow(sc.lanes, sc.inflow_veh_per_hour_per_lane, sc.entry_speed, self.rng,
                                 self.params.inflow_jitter)
        n = self.x.size
        self.lane = np.zeros(n, dtype=np.int64)
        self.vid = self._new_ids(self.cav)
        self.odo = np.zeros(n)
        self.last_lc = np.full(n, -np.inf)
        self.cmd = np.full((len(STAGES), n), np.nan)
        self.t = 0.0
        self._entry_v0 = float(self.road.anticipated_limit(np.zeros(1), np.zeros(1, dtype=np.int64))[0])
        self.nb = self._neighbours()
        if self.inflow is not None:
            self.inflow.arrive(self.t)
            self.nb = self._neighbours(self._insert(self.nb.order, self.nb.keys))

    def set_state(self, x: np.ndarray, v: np.ndarray, lane: np.ndarray | None = None,
                  cav: np.ndarray | None = None) -> None:
        """Replace all vehicles by the given ones (for custom initial conditions and tests).

        Args:
            x: [m] front-bumper positions along the road.
            v: [m/s] speeds, >= 0.
            lane: lane indices (all 0 if None).
            cav: CAV flags (none if None).
        """
        x = np.asarray(x, dtype=float)
        n = x.size
        self.names, self._type_counts = [], {"human": 0, "av": 0}
        self.cav = np.zeros(n, dtype=bool) if cav is None else np.asarray(cav, dtype=bool)
        self.x = x % self.road.length if self.road.ring else x
        self._seg = None
        self.v = np.asarray(v, dtype=float).copy()
        self.lane = np.zeros(n, dtype=np.int64) if lane is None else np.asarray(lane, dtype=np.int64)
        self.vid = self._new_ids(self.cav)
        self.odo = np.zeros(n)
        self.last_lc = np.full(n, -np.inf)
        self.cmd = np.full((len(STAGES), n), np.nan)
        self.nb = self._neighbours()

    def _segments(self) -> np.ndarray:
        """Segment index of every vehicle, computed once per state (any change of ``x`` resets it)."""
        if self._seg is None:
            self._seg = self.road.segment_index(self.x)
        return self._seg

    # -------------------------------------------------------------- neighbours
    def _neighbours(self, order: np.ndarray | None = None) -> LaneNeighbours:
        """Leaders, followers and gaps; ``order`` is a known (lane, x) order (skips the sort).

        Vehicles never pass each other within a lane (the fail-safe keeps every gap positive), so
        the order after a longitudinal step is the order before it; only lane changes need a
        new sort. On the ring the cyclic order never changes at all.
        """
        n = self.x.size
        if self.road.ring:
            if order is None:
                order = np.argsort(self.x, kind="stable")
                lead = np.empty(n, dtype=np.int64)
                foll = np.empty(n, dtype=np.int64)
                lead[order] = np.roll(order, -1)
                foll[order] = np.roll(order, 1)
            else:
                lead, foll = self.nb.lead, self.nb.foll
            gap = (self.x[lead] - self.x) % self.road.length - self.length
            return LaneNeighbours(order, self.x[order], lead, foll, gap)
        if order is None:
            order = np.argsort(self.lane * LANE_STRIDE + self.x, kind="stable")
        lane_o = self.lane[order]
        keys = lane_o * LANE_STRIDE + self.x[order]
        same = lane_o[1:] == lane_o[:-1]
        behind, ahead = order[:-1][same], order[1:][same]
        lead = np.full(n, -1, dtype=np.int64)
        foll = np.full(n, -1, dtype=np.int64)
        lead[behind] = ahead
        foll[ahead] = behind
        gap = np.full(n, np.inf)
        gap[behind] = self.x[ahead] - self.x[behind] - self.length
        return LaneNeighbours(order, keys, lead, foll, gap)

    # ----------------------------------------------------------------- models
    def _human_accel(self, idx: np.ndarray | slice, gap, v, dv, v0: np.ndarray | float) -> np.ndarray:
        """The human model's acceleration for vehicles ``idx``, desiring at most ``v0[idx]``.

        A scalar ``v0`` [m/s] applies to all of them.
        """
        if self._has_v0:
            p = self._human_ns
            if isinstance(v0, float):
                p.v0 = min(self._human_fields["v0"], v0)
            else:
                p.v0 = np.minimum(self._human_fields["v0"], v0[idx])
        else:
            p = self.human_params
        return self.model.accel(gap, v, dv, p)

    def _lane_changes(self, v0: np.ndarray, accel_now: np.ndarray) -> bool:
        """Apply this step's MOBIL lane changes; True if any vehicle moved."""
        eligible = self.t - self.last_lc >= self.mobil.cooldown
        # No change in a step that may cross into the next segment: every lane change then
        # happens within one edge, as the trajectory's lane-change KPI counts them.
        reach = self.x + self.v * self.dt + 0.5 * self.bounds.max_accel * self.dt**2
        eligible &= self.road.segment_index(np.minimum(reach, np.nextafter(self.road.length, 0))) == \
            self._segments()
        if not self.params.cav_lane_change:
            eligible &= ~self.cav
        direction = 1 if (self.step_index // self._lc_every) % 2 == 0 else -1

        def accel_of(idx, gap, v, dv):
            return self._human_accel(idx, gap, v, dv, v0)

        movers = lane_changes(self.x, self.v, self.lane, self.nb, eligible, direction, self.road.lanes,
                              self.length, accel_now, accel_of, self.mobil, self.bounds)
        if movers.size == 0:
            return False
        self.lane[movers] += direction
        self.last_lc[movers] = self.t
        self.lane_change_count += int(movers.size)
        self.nb = self._neighbours()
        return True

    # ------------------------------------------------------------------- step
    def step(self) -> None:
        """Advance the run by one time step ``dt``."""
        seg = self._segments()
        limit = self.road.limits[seg]
        v0 = self.road.anticipated_limit(self.x, seg, limit)
        v_lead = np.where(self.nb.lead >= 0, self.v[self.nb.lead], self.v)
        raw = self._human_accel(slice(None), self.nb.gap, self.v, v_lead - self.v, v0)
        decide = self.step_index % self._lc_every == 0
        if decide and self.road.lanes > 1 and self.x.size > 1 and self._lane_changes(v0, raw):
            v_lead = np.where(self.nb.lead >= 0, self.v[self.nb.lead], self.v)
            raw = self._human_accel(slice(None), self.nb.gap, self.v, v_lead - self.v, v0)
        nb = self.nb
        if self.controller is not None and self.cav.any():
            c = np.flatnonzero(self.cav)
            obs = Observation(t=self.t, dt=self.dt, vid=self.vid[c], gap=nb.gap[c], v=self.v[c],
                              v_lead=v_lead[c], has_leader=nb.lead[c] >= 0, speed_limit=limit[c])
            raw[c] = np.asarray(self.controller.accel(obs), dtype=float)
        std = self.params.noise_std
        if self.params.cav_noise_std != std and self.cav.any():
            std = np.where(self.cav, self.params.cav_noise_std, std)
        # The stages are written straight into the new command array; both commands go through
        # the fail-safe in one call (rows 0-1 in, rows 2-3 out).
        cmd = np.empty((len(STAGES), raw.size))
        cmd[0] = raw
        np.add(raw, accel_noise(self.rng, std, raw.size), out=cmd[1])
        a_safe = safe_accel(nb.gap, self.v, v_lead, self.dt, self.bounds)
        cmd[2:4] = bound_accel(cmd[:2], a_safe, self.v, self.dt, self.bounds, limit)
        dx, v_new = ballistic_step(self.v, cmd[3], self.dt)
        np.subtract(v_new, self.v, out=cmd[4])
        cmd[4] /= self.dt
        self.cmd = cmd
        self.x = self.x + dx
        self._seg = None
        if self.road.ring:
            self.x %= self.road.length
        self.odo = self.odo + dx
        self.v = v_new
        self.step_index += 1
        self.t = self.step_index * self.dt
        order = nb.order
        if self.inflow is not None:
            # Only the sorted keys are needed to place newcomers: the neighbours follow once.
            order = self._outflow(order)
            self.inflow.arrive(self.t)
            order = self._insert(order, self.lane[order] * LANE_STRIDE + self.x[order])
            self.nb = self._neighbours(order)
        else:
            self.nb = self._neighbours(order)

    def _outflow(self, order: np.ndarray) -> np.ndarray:
        """Remove vehicles past the downstream end; returns ``order`` re-indexed to the survivors."""
        out = self.x >= self.road.length
        if not out.any():
            return order
        keep = ~out
        self._seg = None
        for name in ("x", "v", "lane", "vid", "cav", "odo", "last_lc"):
            setattr(self, name, getattr(self, name)[keep])
        self.cmd = self.cmd[:, keep]
        new_index = np.cumsum(keep) - 1
        return new_index[order[keep[order]]]

    def _insert(self, order: np.ndarray, keys: np.ndarray) -> np.ndarray:
        """Admit the heads of the waiting queues where safe; returns ``order`` with the newcomers.

        Args:
            order: vehicle indices sorted by (lane, x).
            keys: the sorted keys ``lane * LANE_STRIDE + x``.
        """
        lanes = self.inflow.waiting()
        if lanes.size == 0:
            return order
        n = self.x.size
        v_in = min(self.inflow.entry_speed, float(self.road.limits[0]))
        if n:
            # Where each lane's block starts in (lane, x) order: its last vehicle, the new one's slot.
            slot = np.searchsorted(keys, lanes * LANE_STRIDE - 1.0)
            last = order[np.minimum(slot, n - 1)]
            occupied = (slot < n) & (self.lane[last] == lanes)
            gap = np.where(occupied, self.x[last] - self.length, np.inf)
            v_last = np.where(occupied, self.v[last], v_in)
        else:
            slot = np.zeros(lanes.size, dtype=np.int64)
            gap = np.full(lanes.size, np.inf)
            v_last = np.full(lanes.size, v_in)
        ok = is_safe_pair(gap, v_in, v_last, self.bounds)
        if ok.any():
            # The comfort check needs the model, so it runs only where the hard check passed.
            fits = np.flatnonzero(ok)
            v_e = np.full(fits.size, v_in)
            a_entry = self._human_accel(fits, gap[fits], v_e, v_last[fits] - v_e, self._entry_v0)
            ok[fits] = a_entry >= -self.params.insert_decel
        self.inflow.admit(lanes, ok)
        k = int(ok.sum())
        if k == 0:
            return order
        first = self.inflow.inserted - k
        cav = cav_mask(np.arange(first, first + k), self.penetration)
        new = np.arange(n, n + k)
        if self._seg is not None:
            self._seg = np.concatenate((self._seg, np.zeros(k, dtype=self._seg.dtype)))
        self.x = np.concatenate((self.x, np.zeros(k)))
        self.v = np.concatenate((self.v, np.full(k, v_in)))
        self.lane = np.concatenate((self.lane, lanes[ok]))
        self.vid = np.concatenate((self.vid, self._new_ids(cav)))
        self.cav = np.concatenate((self.cav, cav))
        self.odo = np.concatenate((self.odo, np.zeros(k)))
        self.last_lc = np.concatenate((self.last_lc, np.full(k, -np.inf)))
        self.cmd = np.concatenate((self.cmd, np.full((len(STAGES), k), np.nan)), axis=1)
        # Lanes come in increasing order, so equal slots (empty lanes) keep the lane order: the
        # j-th newcomer lands at its slot plus the j newcomers placed before it.
        at = slot[ok] + np.arange(k)
        merged = np.empty(n + k, dtype=order.dtype)
        is_new = np.zeros(n + k, dtype=bool)
        is_new[at] = True
        merged[at] = new
        merged[~is_new] = order
        return merged

    # ------------------------------------------------------------------- rows
    def rows(self) -> dict[str, np.ndarray]:
        """The current state as the arrays :class:`wavebench.sim.recorder.Recorder` turns into trajectory rows.

        Identifiers are integer codes: ``id``, ``leader_id``, ``follower_id`` index :attr:`names`
        (-1 for none), ``edge_id`` indexes ``road.edge_ids``, ``vehicle_type`` is True for a CAV.
        ``headway`` is ``inf`` and ``leader_speed`` NaN without a leader; ``commands`` holds the
        rows of :data:`STAGES`. The arrays are the engine's own or fresh ones, never changed in
        place afterwards, so the recorder copies them once.
        """
        nb = self.nb
        # A neighbour index of -1 picks the appended sentinel: code -1, speed NaN.
        codes = np.append(self.vid, -1)
        speeds = np.append(self.v, np.nan)
        return {
            "id": self.vid,
            "x": self.x,
            "speed": self.v,
            "headway": nb.gap,
            "leader_id": codes[nb.lead],
            "follower_id": codes[nb.foll],
            "leader_speed": speeds[nb.lead],
            "edge_id": self._segments(),
            "lane_id": self.lane,
            "distance": self.odo,
            "vehicle_type": self.cav,
            "commands": self.cmd,
        }

    @property
    def n(self) -> int:
        """Vehicles currently on the road."""
        return int(self.x.size)

