"""SUMO backend: the standard scenarios on SUMO, with our car-following applied through libsumo.

SUMO builds the network (netconvert), inserts vehicles, changes lanes (LC2013) and moves them;
every step we set each vehicle's next speed from our human model, the CAV controller and the
fail-safe, and write the contract trajectory. See ``docs/sumo.md``.

SUMO is an optional dependency: ``pip install wavebench[sumo]``. :func:`available` tells whether
it is installed; :func:`run` raises :class:`SumoUnavailable` when it is not.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
from typing import Any

from wavebench.core.errors import WavebenchError

INSTALL_HINT = "pip install wavebench[sumo]"


class SumoUnavailable(WavebenchError):
    """libsumo (or the SUMO binaries) is not installed."""

    status, code = 501, "sumo_unavailable"


def available() -> bool:
    """Whether libsumo, sumolib and the SUMO binaries are importable."""
    return all(importlib.util.find_spec(name) is not None for name in ("libsumo", "sumolib", "sumo"))


def require_libsumo() -> Any:
    """The ``libsumo`` module; raises :class:`SumoUnavailable` with the install hint if missing."""
    if not available():
        raise SumoUnavailable(f"the SUMO backend needs libsumo, sumolib and eclipse-sumo: {INSTALL_HINT}")
    # libsumo warns at import that its pyarrow build differs from ours; harmless, so hushed.
    os.environ.setdefault("LIBSUMO_AS_TRACI", "quiet")
    return importlib.import_module("libsumo")


def run(*args: Any, **kwargs: Any) -> Any:
    """Run a scenario on SUMO; see :func:`sim.sumo.backend.run` for the arguments."""
    from wavebench.sim.sumo.backend import run as _run

    return _run(*args, **kwargs)


__all__ = ["INSTALL_HINT", "SumoUnavailable", "available", "require_libsumo", "run"]
