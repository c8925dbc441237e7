"""FollowerStopper: a piecewise-linear speed command between three gap thresholds.

Stern et al. 2018, "Dissipation of stop-and-go waves via control of autonomous vehicles: Field
experiments", Transportation Research Part C 89, 205-221. The vehicle drives at ``v_des`` when the
gap is large, follows the leader's speed when close, and stops when too close; the thresholds grow
with the square of the closing speed so that it starts braking earlier when approaching fast.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from wavebench.sim.controllers.base import Controller, Observation, register_controller


@dataclass(frozen=True)
class FollowerStopperParams:
    """FollowerStopper parameters (Stern et al. 2018, section 3.1).

    ``accel`` and ``decel`` bound the command that tracks ``v_cmd`` within one step; they are ours
    (the paper's vehicle tracked a speed set-point through its own cruise control), chosen as the
    comfortable bounds of an adaptive cruise control.
    """

    v_des: float = 5.0  # [m/s] desired speed when the gap is large (paper study: 3-7 m/s)
    dx10: float = 4.5  # [m] stop threshold at zero closing speed
    dx20: float = 5.25  # [m] follow threshold at zero closing speed
    dx30: float = 6.0  # [m] free-driving threshold at zero closing speed
    d1: float = 1.5  # [m/s^2] deceleration behind the stop threshold's growth
    d2: float = 1.0  # [m/s^2] deceleration behind the follow threshold's growth
    d3: float = 0.5  # [m/s^2] deceleration behind the free-driving threshold's growth
    accel: float = 1.5  # [m/s^2] largest commanded acceleration
    decel: float = 3.0  # [m/s^2] largest commanded deceleration (positive number)

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            lowest_ok = 0.0 if f.name == "v_des" else np.nextafter(0.0, 1.0)
            if not (isinstance(value, int | float) and np.isfinite(value) and value >= lowest_ok):
                bound = ">= 0" if f.name == "v_des" else "> 0"
                raise ValueError(f"FollowerStopperParams.{f.name} must be a finite number {bound}, got {value!r}")
        if not self.dx10 < self.dx20 < self.dx30:
            raise ValueError(
                f"FollowerStopperParams.dx20 must lie strictly between dx10 and dx30 "
                f"(got dx10={self.dx10}, dx20={self.dx20}, dx30={self.dx30})"
            )
        if not self.d1 >= self.d2 >= self.d3:
            # dx_k0 grow in k while d_k shrink, so the thresholds stay ordered for any closing speed.
            raise ValueError(f"FollowerStopperParams.d2 must satisfy d1 >= d2 >= d3 "
                             f"(got d1={self.d1}, d2={self.d2}, d3={self.d3})")


def thresholds(v: np.ndarray, v_lead: np.ndarray, p: FollowerStopperParams) -> tuple[np.ndarray, ...]:
    """The three gap thresholds ``dx_k = dx_k0 + (dv-)^2 / (2 d_k)`` [m], ``dv- = min(v_lead - v, 0)``."""
    closing_sq = np.minimum(np.asarray(v_lead, float) - np.asarray(v, float), 0.0) ** 2
    return (p.dx10 + closing_sq / (2 * p.d1), p.dx20 + closing_sq / (2 * p.d2), p.dx30 + closing_sq / (2 * p.d3))


def region(gap: np.ndarray, v: np.ndarray, v_lead: np.ndarray, p: FollowerStopperParams) -> np.ndarray:
    """Which of the four regions each vehicle is in: 1 stop, 2 follow, 3 blend, 4 free (``int8``)."""
    dx1, dx2, dx3 = thresholds(v, v_lead, p)
    gap = np.asarray(gap, float)
    return np.select([gap <= dx1, gap <= dx2, gap <= dx3], [1, 2, 3], 4).astype(np.int8)


def command_speed(gap: np.ndarray, v: np.ndarray, v_lead: np.ndarray, has_leader: np.ndarray,
                  p: FollowerStopperParams, v_des: np.ndarray | float | None = None) -> np.ndarray:
    """The commanded speed v_cmd [m/s] of Stern et al. 2018, eq. (3).

    Args:
        gap: [m] gap to the leader (``inf`` without one).
        v: [m/s] own speed.
        v_lead: [m/s] leader speed.
        has_leader: vehicles without a leader get ``v_des``.
        p: parameters.
        v_des: [m/s] desired speed overriding ``p.v_des`` (e.g. capped by the speed limit).
    """
    gap = np.asarray(gap, float)
    v_des = np.broadcast_to(np.asarray(p.v_des if v_des is None else v_des, float), gap.shape)
    dx1, dx2, dx3 = thresholds(v, v_lead, p)
    v_tilde = np.minimum(np.maximum(np.asarray(v_lead, float), 0.0), v_des)
    with np.errstate(invalid="ignore"):  # inf gaps produce nan in unused branches only
        follow = v_tilde * (gap - dx1) / (dx2 - dx1)
        blend = v_tilde + (v_des - v_tilde) * (gap - dx2) / (dx3 - dx2)
    v_cmd = np.select([gap <= dx1, gap <= dx2, gap <= dx3], [0.0, follow, blend], v_des)
    return np.where(np.asarray(has_leader, bool), v_cmd, v_des)


@register_controller("follower-stopper")
class FollowerStopper(Controller):
    """FollowerStopper (Stern et al. 2018): track ``v_cmd`` within one step, bounded acceleration.

    ``accel = clip((v_cmd - v) / dt, -decel, accel)``. ``v_des`` is capped by the local speed
    limit so the controller never asks for more than the road allows.
    """

    Params = FollowerStopperParams
    reference = "Stern et al. 2018, Transportation Research Part C 89:205-221"

    def accel(self, obs: Observation) -> np.ndarray:
        p = self.params
        v_des = np.minimum(p.v_des, obs.speed_limit)
        v_cmd = command_speed(obs.gap, obs.v, obs.v_lead, obs.has_leader, p, v_des)
        return np.clip((v_cmd - obs.v) / obs.dt, -p.decel, p.accel)
