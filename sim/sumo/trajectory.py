"""One SUMO step's state as the contract's columns.

The backend collects one :class:`StepRows` per step and hands its :meth:`StepRows.columns` to the
shared :class:`wavebench.sim.trajectory.TrajectoryWriter`, which streams them to Parquet or CSV in chunks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class StepRows:
    """All vehicles at one step; arrays are aligned with ``ids``.

    Attributes:
        t: [s] time of the state.
        ids: vehicle ids.
        x: [m] reference-line position (SUMO x on a road, arc length on a ring).
        y: [m] lateral offset of the lane centre from the reference line.
        speed: [m/s] speed.
        gap: [m] bumper-to-bumper gap to the leader; NaN without one.
        leader: index into ``ids`` of the leader, -1 without one.
        follower: index into ``ids`` of the follower, -1 without one.
        rel_speed: [m/s] leader speed minus own speed; NaN without a leader.
        accel_noise_failsafe: [m/s^2] the applied command (noise and fail-safe).
        accel_raw: [m/s^2] command before noise and fail-safe.
        accel_noise: [m/s^2] command with noise, before the fail-safe.
        accel_failsafe: [m/s^2] command without noise, after the fail-safe.
        realized: [m/s^2] speed change over the previous step / dt; NaN at a vehicle's first row.
        edges: SUMO edge id of each vehicle.
        lane: lane index, 0 = rightmost.
        distance: [m] odometer since insertion.
        lane_pos: [m] position along the current edge.
        is_cav: whether the vehicle is a CAV.
        grade: [-] road grade (rise over run) under each vehicle, from SUMO's slope; None on a
            flat road (written as 0).
    """

    t: float
    ids: tuple[str, ...] | list[str]
    x: np.ndarray
    y: np.ndarray
    speed: np.ndarray
    gap: np.ndarray
    leader: np.ndarray
    follower: np.ndarray
    rel_speed: np.ndarray
    accel_noise_failsafe: np.ndarray
    accel_raw: np.ndarray
    accel_noise: np.ndarray
    accel_failsafe: np.ndarray
    realized: np.ndarray
    edges: list[str]
    lane: np.ndarray
    distance: np.ndarray
    lane_pos: np.ndarray
    is_cav: np.ndarray
    grade: np.ndarray | None = None

    def columns(self) -> dict[str, np.ndarray]:
        """The step as contract columns; ``source_id`` and ``run_id`` are left out (set on upload)."""
        n = len(self.ids)
        ids = np.asarray(self.ids, dtype=object)

        def neighbour(index: np.ndarray) -> np.ndarray:
            return np.where(index >= 0, ids[np.maximum(index, 0)], None)

        return {
            "time_step": np.full(n, self.t),
            "id": ids,
            "x": self.x,
            "y": self.y,
            "speed": self.speed,
            "headway": self.gap,
            "leader_id": neighbour(self.leader),
            "follower_id": neighbour(self.follower),
            "leader_rel_speed": self.rel_speed,
            "target_accel_with_noise_with_failsafe": self.accel_noise_failsafe,
            "target_accel_no_noise_no_failsafe": self.accel_raw,
            "target_accel_with_noise_no_failsafe": self.accel_noise,
            "target_accel_no_noise_with_failsafe": self.accel_failsafe,
            "realized_accel": self.realized,
            "road_grade": np.zeros(n) if self.grade is None else self.grade,
            "edge_id": np.asarray(self.edges, dtype=object),
            "lane_id": self.lane.astype(np.int32),
            "distance": self.distance,
            "relative_position": self.lane_pos,
            "vehicle_type": np.where(self.is_cav, "av", "human").astype(object),
        }
