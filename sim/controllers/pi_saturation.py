"""PI controller with saturation: drive at the traffic's own average speed, open a buffer gap.

Stern et al. 2018, "Dissipation of stop-and-go waves via control of autonomous vehicles: Field
experiments", Transportation Research Part C 89, 205-221, section 3.2. The vehicle estimates the
average speed of the flow ahead by averaging its *own* speed over a long window (it follows that
flow, so the two averages agree), aims slightly above it when the gap is large so as not to fall
behind, and blends this target with the leader's speed when the gap gets short:

- ``U`` = mean own speed over the last ``window`` seconds,
- ``v_target = U + v_catch * clip((gap - g_l) / (g_u - g_l), 0, 1)``,
- ``dx_s = max(dx_s_gain * closing_speed, dx_s_min)``: the gap below which it follows the leader,
- ``alpha = clip((gap - dx_s) / gamma, 0, 1)``, ``beta = 1 - alpha / 2``,
- ``v_cmd <- beta (alpha v_target + (1 - alpha) v_lead) + (1 - beta) v_cmd``: a first-order
  filter on the command (the integral part), stronger when the gap is large,
- ``accel = clip((v_cmd - v) / dt, -decel, accel)``.

Our readings of the published description, documented here because they matter: the safety
distance grows with the *closing* speed ``max(v - v_lead, 0)`` (braking earlier when approaching);
the filter state of a newly seen vehicle starts at its current speed (not 0, which would slam on
the brakes at insertion); and ``v_target`` is capped by the local speed limit.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from wavebench.sim.controllers.base import Controller, Observation, register_controller


@dataclass(frozen=True)
class PISaturationParams:
    """PI-with-saturation parameters (Stern et al. 2018, section 3.2); bounds as FollowerStopper's."""

    window: float = 38.0  # [s] averaging window of the own-speed history
    g_l: float = 7.0  # [m] gap below which no catch-up speed is added
    g_u: float = 30.0  # [m] gap above which the full catch-up speed is added
    v_catch: float = 1.0  # [m/s] catch-up speed added to the average at large gaps
    gamma: float = 2.0  # [m] width of the gap ramp from following to target speed
    dx_s_min: float = 4.0  # [m] smallest safety distance
    dx_s_gain: float = 2.0  # [s] safety distance per m/s of closing speed
    accel: float = 1.5  # [m/s^2] largest commanded acceleration
    decel: float = 3.0  # [m/s^2] largest commanded deceleration (positive number)

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            may_be_zero = f.name in ("v_catch", "dx_s_min", "dx_s_gain")
            ok = isinstance(value, int | float) and np.isfinite(value) and (value >= 0 if may_be_zero else value > 0)
            if not ok:
                bound = ">= 0" if may_be_zero else "> 0"
                raise ValueError(f"PISaturationParams.{f.name} must be a finite number {bound}, got {value!r}")
        if not self.g_u > self.g_l:
            raise ValueError(f"PISaturationParams.g_u must be > g_l (got g_l={self.g_l}, g_u={self.g_u})")


@register_controller("pi-saturation")
class PISaturation(Controller):
    """PI with saturation (Stern et al. 2018), with memory per vehicle id.

    The speed history and the filtered command live in arrays indexed by ``obs.vid`` (grown by
    doubling as larger ids appear), so one instance serves every CAV of a run, or of a batch of
    runs as long as ids are unique across the batch. The window holds ``round(window / dt)``
    samples, fixed at the first call; a vehicle seen fewer times averages what it has.
    """

    Params = PISaturationParams
    reference = "Stern et al. 2018, Transportation Research Part C 89:205-221, section 3.2"

    def __init__(self, params: PISaturationParams | None = None) -> None:
        super().__init__(params)
        self.reset()

    def reset(self) -> None:
        self._dt: float | None = None
        self._history = np.zeros((0, 1))  # [m/s] ring buffer of own speeds, one row per vid
        self._seen = np.zeros(0, dtype=np.int64)  # samples written per vid
        self._v_cmd = np.zeros(0)  # [m/s] filter state per vid

    def _grow(self, n_ids: int, dt: float) -> None:
        if self._dt is None:
            self._dt = dt
            samples = max(1, round(self.params.window / dt))
            self._history = np.zeros((0, samples))
        elif abs(dt - self._dt) > 1e-12:
            raise ValueError(f"pi-saturation: step changed from {self._dt} s to {dt} s; call reset() first")
        have = self._seen.size
        if n_ids <= have:
            return
        size = max(n_ids, 2 * have, 64)
        extra = size - have
        self._history = np.vstack([self._history, np.zeros((extra, self._history.shape[1]))])
        self._seen = np.concatenate([self._seen, np.zeros(extra, dtype=np.int64)])
        self._v_cmd = np.concatenate([self._v_cmd, np.zeros(extra)])

    def accel(self, obs: Observation) -> np.ndarray:
        p = self.params
        vid = np.asarray(obs.vid, dtype=np.intp)
        v = np.asarray(obs.v, dtype=float)
        if vid.size == 0:
            return np.zeros(0)
        if vid.min() < 0:
            raise ValueError("pi-saturation: vehicle ids must be >= 0")
        if np.unique(vid).size != vid.size:
            raise ValueError("pi-saturation: vehicle ids must be unique within one call")
        self._grow(int(vid.max()) + 1, float(obs.dt))
        samples = self._history.shape[1]

        first = self._seen[vid] == 0
        self._v_cmd[vid[first]] = v[first]
        self._history[vid, self._seen[vid] % samples] = v
        self._seen[vid] += 1
        mean_speed = self._history[vid].sum(axis=1) / np.minimum(self._seen[vid], samples)

        gap = np.asarray(obs.gap, dtype=float)
        v_lead = np.asarray(obs.v_lead, dtype=float)
        catch_up = np.clip((gap - p.g_l) / (p.g_u - p.g_l), 0.0, 1.0)
        v_target = np.minimum(mean_speed + p.v_catch * catch_up, obs.speed_limit)
        safety = np.maximum(p.dx_s_gain * np.maximum(v - v_lead, 0.0), p.dx_s_min)
        alpha = np.clip((gap - safety) / p.gamma, 0.0, 1.0)
        beta = 1.0 - 0.5 * alpha
        v_cmd = beta * (alpha * v_target + (1.0 - alpha) * v_lead) + (1.0 - beta) * self._v_cmd[vid]
        self._v_cmd[vid] = v_cmd
        return np.clip((v_cmd - v) / obs.dt, -p.decel, p.accel)
