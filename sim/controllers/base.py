"""What every CAV controller sees and returns, and the registry that names them.

A controller is called once per step with the :class:`Observation` of all vehicles it controls
(arrays, one entry per vehicle) and returns their commanded acceleration [m/s^2] before noise and
fail-safe. Engines (numpy and SUMO) apply the fail-safe and record all four command stages.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from wavebench.sim.controllers.plugins import load_plugin
from wavebench.sim.params import params_from_overrides


@dataclass(frozen=True)
class Observation:
    """The controlled vehicles' view at one step; arrays share one shape ``(n,)``.

    Attributes:
        t: [s] simulation time.
        dt: [s] step length.
        vid: stable integer id of each vehicle (for controllers that keep memory per vehicle).
        gap: [m] bumper-to-bumper gap to the leader; ``inf`` without a leader.
        v: [m/s] own speed.
        v_lead: [m/s] leader speed; equal to ``v`` without a leader.
        has_leader: whether a leader exists.
        speed_limit: [m/s] speed limit where the vehicle is.
    """

    t: float
    dt: float
    vid: np.ndarray
    gap: np.ndarray
    v: np.ndarray
    v_lead: np.ndarray
    has_leader: np.ndarray
    speed_limit: np.ndarray

    @property
    def dv(self) -> np.ndarray:
        """[m/s] leader speed minus own speed."""
        return self.v_lead - self.v


class Controller:
    """Base class: subclasses set ``Params`` (a frozen dataclass) and implement :meth:`accel`."""

    name: ClassVar[str] = ""
    Params: ClassVar[type] = type(None)
    reference: ClassVar[str] = ""

    def __init__(self, params: Any = None) -> None:
        self.params = params if params is not None else self.Params()

    def reset(self) -> None:
        """Forget per-vehicle memory before a new run (stateless controllers need nothing)."""

    def accel(self, obs: Observation) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError


CONTROLLERS: dict[str, type[Controller]] = {}


def register_controller(name: str) -> Callable[[type[Controller]], type[Controller]]:
    """Class decorator registering a controller under ``name`` (the ``--controller`` value)."""

    def deco(cls: type[Controller]) -> type[Controller]:
        if name in CONTROLLERS:
            raise ValueError(f"controller {name!r} is already registered")
        cls.name = name
        CONTROLLERS[name] = cls
        return cls

    return deco


def make_controller(name: str, overrides: Mapping[str, Any] | None = None) -> Controller:
    """Instantiate the registered controller ``name`` with parameter overrides (``--param K=V``).

    ``name`` may also be ``SOURCE:NAME`` where SOURCE is a plugin file or module
    (``my_ctrl.py:gentle``, ``mypkg.ctrl:gentle``): the plugin is loaded first, then NAME is looked
    up among the registered controllers, or else taken as a Controller subclass in the plugin.
    """
    cls = CONTROLLERS.get(name)
    if cls is None and ":" in name:
        source, _, attr = name.rpartition(":")
        module = load_plugin(source)
        found = getattr(module, attr, None)
        cls = CONTROLLERS.get(attr) or (
            found if isinstance(found, type) and issubclass(found, Controller) else None)
    if cls is None:
        known = ", ".join(sorted(CONTROLLERS))
        raise KeyError(f"unknown controller {name!r}; known controllers: {known}")
    return cls(params_from_overrides(cls.Params, overrides or {}))
