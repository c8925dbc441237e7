"""IDM with relaxation (IDM+R): the human model plus a pull towards a desired speed.

``vdot = f_IDM(s, v, dv) + gamma (v_des - v)`` (Cui et al. 2017, "Stabilizing traffic flow via a
single autonomous vehicle: possibilities and limitations", IEEE Intelligent Vehicles Symposium;
studied in the seed paper, section 4, with gamma in {0.5, 1.0} 1/s and v_des from 3 to 7 m/s). The
IDM part uses the human drivers' parameters, which the seed paper assumes precisely known.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from wavebench.sim.car_following import IDMParams, idm_accel_unfloored
from wavebench.sim.controllers.base import Controller, Observation, register_controller

_IDM = IDMParams()


@dataclass(frozen=True)
class IDMRelaxationParams:
    """IDM+R parameters: the relaxation term and the IDM it is added to (seed paper defaults)."""

    gamma: float = 0.5  # [1/s] relaxation gain towards v_des (paper: 0.5 and 1.0)
    v_des: float = 5.0  # [m/s] desired speed (paper study: 3-7 m/s)
    a: float = _IDM.a  # [m/s^2] IDM maximum acceleration
    b: float = _IDM.b  # [m/s^2] IDM comfortable deceleration
    v0: float = _IDM.v0  # [m/s] IDM desired speed
    delta: float = _IDM.delta  # [-] IDM free-road exponent
    T: float = _IDM.T  # [s] IDM time headway
    s0: float = _IDM.s0  # [m] IDM jam distance

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            may_be_zero = f.name in ("gamma", "v_des")
            ok = isinstance(value, int | float) and np.isfinite(value) and (value >= 0 if may_be_zero else value > 0)
            if not ok:
                bound = ">= 0" if may_be_zero else "> 0"
                raise ValueError(f"IDMRelaxationParams.{f.name} must be a finite number {bound}, got {value!r}")

    @property
    def idm(self) -> IDMParams:
        """The IDM part as :class:`IDMParams`."""
        return IDMParams(a=self.a, b=self.b, v0=self.v0, delta=self.delta, T=self.T, s0=self.s0)


def idm_relaxation_accel(gap: np.ndarray, v: np.ndarray, dv: np.ndarray, p: IDMRelaxationParams,
                         v_des: np.ndarray | float | None = None) -> np.ndarray:
    """IDM+R acceleration [m/s^2]; ``v_des`` [m/s] overrides ``p.v_des`` when given.

    A stopped car still does not reverse (the IDM's rule), so the *sum* is floored at 0 for
    v <= 0: flooring the IDM term first would let the relaxation pull a standing car into a
    leader it is touching.
    """
    v = np.asarray(v, float)
    target = p.v_des if v_des is None else v_des
    acc = idm_accel_unfloored(gap, v, dv, p.idm) + p.gamma * (target - v)
    return np.where((v <= 0.0) & (acc < 0.0), 0.0, acc)


@register_controller("idm-relaxation")
class IDMRelaxation(Controller):
    """IDM+R (Cui et al. 2017); ``v_des`` is capped by the local speed limit."""

    Params = IDMRelaxationParams
    reference = "Cui et al. 2017, IEEE Intelligent Vehicles Symposium; seed paper section 4"

    def accel(self, obs: Observation) -> np.ndarray:
        v_des = np.minimum(self.params.v_des, obs.speed_limit)
        return idm_relaxation_accel(obs.gap, obs.v, obs.dv, self.params, v_des)
