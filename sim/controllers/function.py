"""Controllers written as one vectorised function: the shortest way to add your own.

::

    @register_function_controller("gentle", GentleParams)
    def gentle(obs, params):
        return params.k * (obs.v_lead - obs.v)

wraps ``gentle`` into a :class:`~wavebench.sim.controllers.base.Controller` subclass registered under
``"gentle"``, so ``make_controller("gentle", {"k": "0.3"})`` and ``--controller gentle --param
k=0.3`` work. The function gets the :class:`~sim.controllers.base.Observation` of all controlled
vehicles and returns their accelerations [m/s^2] (an array of shape ``(n,)`` or a scalar).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from wavebench.sim.controllers.base import Controller, Observation, register_controller

ControllerFn = Callable[[Observation, object], np.ndarray]


@dataclass(frozen=True)
class NoParams:
    """Parameters of a controller that has none."""


class FunctionController(Controller):
    """Base of the classes :func:`register_function_controller` creates; calls ``function``."""

    function: ControllerFn

    def accel(self, obs: Observation) -> np.ndarray:
        out = np.asarray(type(self).function(obs, self.params), dtype=float)
        try:
            return np.array(np.broadcast_to(out, np.shape(obs.v)), dtype=float)
        except ValueError:
            raise ValueError(
                f"controller {self.name!r} returned shape {out.shape} for {np.shape(obs.v)[0]} vehicles"
            ) from None


def register_function_controller(name: str, params: type = NoParams,
                                 reference: str = "") -> Callable[[ControllerFn], ControllerFn]:
    """Decorator registering ``f(obs, params) -> accel`` as the controller ``name``.

    Args:
        name: the ``--controller`` value.
        params: frozen dataclass of its parameters (defaults required); none by default.
        reference: where the control law comes from, shown in listings.

    Returns:
        A decorator that returns the function unchanged, so it can still be called directly.
    """

    def deco(fn: ControllerFn) -> ControllerFn:
        cls = type(
            f"{fn.__name__}_controller",
            (FunctionController,),
            {"Params": params, "reference": reference, "function": staticmethod(fn),
             "__doc__": fn.__doc__, "__module__": fn.__module__},
        )
        register_controller(name)(cls)
        return fn

    return deco
