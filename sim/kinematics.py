"""Ballistic integration of longitudinal motion (the seed paper's scheme, step 0.4 s).

Within one step the acceleration is constant: ``x += v dt + a dt^2 / 2``, ``v += a dt``. A
vehicle whose speed would turn negative instead stops inside the step, and its position advances
by exactly the distance it needs to stop (``v^2 / (2|a|)``), so clipping the speed never makes a
vehicle jump forward or roll backwards. The fail-safe in :mod:`wavebench.sim.failsafe` relies on that match.
"""

from __future__ import annotations

import numpy as np


def ballistic_step(v: np.ndarray, a: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """One ballistic step.

    Args:
        v: [m/s] speed at the start of the step, >= 0.
        a: [m/s^2] acceleration held during the step.
        dt: [s] step length.

    Returns:
        ``(dx, v_new)``: [m] distance travelled (>= 0) and [m/s] speed at the end (>= 0).
    """
    v_new = v + a * dt
    stops = v_new < 0.0
    dx = v * dt + 0.5 * a * dt * dt
    if stops.any():
        # Only reached with a < 0, so the division is safe where it is used.
        with np.errstate(divide="ignore", invalid="ignore"):
            dx = np.where(stops, np.square(v) / (-2.0 * a), dx)
        v_new = np.where(stops, 0.0, v_new)
    return dx, v_new
