"""CAV controllers: the registry and the built-in controllers.

Importing this package registers every built-in controller: ``follower-stopper``,
``idm-relaxation`` and ``pi-saturation``. Users add their own with
:func:`register_function_controller` or :func:`register_controller` in a file loaded by
:func:`load_plugin` (see ``docs/controllers.md``).
"""

from wavebench.sim.controllers.base import (
    CONTROLLERS,
    Controller,
    Observation,
    make_controller,
    register_controller,
)
from wavebench.sim.controllers.follower_stopper import FollowerStopper, FollowerStopperParams
from wavebench.sim.controllers.function import NoParams, register_function_controller
from wavebench.sim.controllers.idm_relaxation import IDMRelaxation, IDMRelaxationParams
from wavebench.sim.controllers.pi_saturation import PISaturation, PISaturationParams
from wavebench.sim.controllers.plugins import PluginError, load_env_plugins, load_plugin

__all__ = [
    "CONTROLLERS",
    "Controller",
    "FollowerStopper",
    "FollowerStopperParams",
    "IDMRelaxation",
    "IDMRelaxationParams",
    "NoParams",
    "Observation",
    "PISaturation",
    "PISaturationParams",
    "PluginError",
    "load_env_plugins",
    "load_plugin",
    "make_controller",
    "register_controller",
    "register_function_controller",
]
