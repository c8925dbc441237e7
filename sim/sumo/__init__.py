"""SUMO backend: the standard scenarios on SUMO, with our car-following applied through libsumo.

SUMO builds the network (netconvert), inserts vehicles, changes lanes (LC2013) and moves them;
every step we set each vehicle's next speed from our human model, the CAV controller and the
fail-safe, and write the contract trajectory. See ``docs/sumo.md``.

SUMO is an optional dependency: ``pip install wavebench[sumo]``. :func:`available` tells whether
it is installed; :func:`run` raises :class:`SumoUnavailable` when it is not.
"""

from wavebench.sim.sumo.backend import run
from wavebench.sim.sumo.install import INSTALL_HINT, SumoUnavailable, available, require_libsumo

__all__ = ["INSTALL_HINT", "SumoUnavailable", "available", "require_libsumo", "run"]
