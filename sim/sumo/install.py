"""Whether SUMO is installed here, and the one error and hint when it is not.

libsumo is imported only when a run needs it (:func:`require_libsumo`): it is an optional, heavy
dependency (``pip install wavebench[sumo]``), and importing it prints a warning we hush first.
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
