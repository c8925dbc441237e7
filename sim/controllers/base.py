"""What every CAV controller sees and returns, and the registry that names them.

A controller is called once per step with the :class:`Observation` of all vehicles it controls
(arrays, one entry per vehicle) and returns their commanded acceleration [m/s^2] before noise and
fail-safe. Engines (numpy and SUMO) apply the fail-safe and record all four command stages.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np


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


def parse_params(params_cls: type, overrides: Mapping[str, Any]) -> Any:
    """Build ``params_cls`` from ``{"field": value}``; strings are converted to the field type.

    Raises:
        ValueError: naming an unknown field or a value that does not convert.
    """
    known = {f.name: f for f in dataclasses.fields(params_cls)}
    kwargs = {}
    for key, raw in overrides.items():
        if key not in known:
            raise ValueError(f"{params_cls.__name__} has no parameter {key!r}; known: {', '.join(known)}")
        default = getattr(params_cls(), key)
        try:
            kwargs[key] = type(default)(raw) if isinstance(raw, str) else raw
        except (TypeError, ValueError):
            raise ValueError(f"{params_cls.__name__}.{key}: cannot read {raw!r} as {type(default).__name__}") from None
    return params_cls(**kwargs)


def make_controller(name: str, overrides: Mapping[str, Any] | None = None) -> Controller:
    """Instantiate the registered controller ``name`` with parameter overrides (``--param K=V``).

    ``name`` may also be ``SOURCE:NAME`` where SOURCE is a plugin file or module
    (``my_ctrl.py:gentle``, ``mypkg.ctrl:gentle``): the plugin is loaded first, then NAME is looked
    up among the registered controllers, or else taken as a Controller subclass in the plugin.
    """
    cls = CONTROLLERS.get(name)
    if cls is None and ":" in name:
        from wavebench.sim.controllers.plugins import load_plugin  # lazy: base stays importable on its own

        source, _, attr = name.rpartition(":")
        module = load_plugin(source)
        found = getattr(module, attr, None)
        cls = CONTROLLERS.get(attr) or (
            found if isinstance(found, type) and issubclass(found, Controller) else None)
    if cls is None:
        known = ", ".join(sorted(CONTROLLERS))
        raise KeyError(f"unknown controller {name!r}; known controllers: {known}")
    return cls(parse_params(cls.Params, overrides or {}))
