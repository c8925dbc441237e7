"""Buffering the engine's per-step state into trajectory chunks.

The engine hands over, every step, the few arrays it already holds (see
:meth:`wavebench.sim.engine.Engine.rows`): identifiers as integer codes, neighbours' codes and speeds, the
gap, segment, lane, odometer, CAV flag and the command stages. The recorder copies them into
preallocated buffers and derives everything else once per chunk, over the whole chunk at once:
the time stamps, ``y``, ``road_grade`` (the scenario's grade at ``x``), ``leader_rel_speed``, ``relative_position`` and the
string columns (Arrow dictionaries over the vehicle names, segment ids and vehicle types, so no
Python string is built per row). At ~1000 rows per step the per-step Python work, not the copying,
is what costs, so the per-step part is kept to one slice assignment per array. Memory is bounded
by ``chunk_rows`` whatever the run's length.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pyarrow as pa

from wavebench.sim.engine import STAGES
from wavebench.sim.road import Road
from wavebench.sim.trajectory import TrajectoryWriter, dictionary_column

#: Buffers of integer codes (stored as int32).
_CODES = ("id", "leader_id", "follower_id", "edge_id", "lane_id", "vehicle_type")
#: Vehicle types indexed by the CAV flag.
_TYPES = pa.array(["human", "av"], pa.string())


class Recorder:
    """Collects engine rows and writes them through a :class:`TrajectoryWriter` in chunks.

    A flushed buffer is handed to the writer as it is and a fresh one allocated, so the writer
    may keep zero-copy views of it (its encoder thread still reads them after :meth:`flush`).

    Args:
        writer: an open writer.
        road: the engine's road (segment ids and starts, lane width).
        chunk_rows: rows gathered before converting and writing a chunk.
    """

    def __init__(self, writer: TrajectoryWriter, road: Road, chunk_rows: int = 200_000) -> None:
        self.writer = writer
        self.road = road
        self.edges = pa.array(list(road.edge_ids), pa.string())
        self.chunk_rows = max(1, int(chunk_rows))
        self._buffers: dict[str, np.ndarray] = {}
        self._capacity = 0
        self._rows = 0
        self._times: list[float] = []
        self._counts: list[int] = []

    def add(self, t: float, rows: dict[str, np.ndarray], names: Sequence[str]) -> None:
        """Buffer the rows of time ``t`` [s]; ``names`` maps vehicle codes to ids (it may only grow).

        Args:
            t: [s] time of the state.
            rows: :meth:`wavebench.sim.engine.Engine.rows`; 2-D arrays hold one row per vehicle column.
            names: vehicle names indexed by the codes in ``rows``.
        """
        n = rows["id"].shape[-1]
        if self._rows + n > self._capacity:
            self.flush(names)
            self._allocate(rows, max(self.chunk_rows, n))
        start, end = self._rows, self._rows + n
        for key, value in rows.items():
            self._buffers[key][..., start:end] = value
        self._rows = end
        self._times.append(t)
        self._counts.append(n)
        if self._rows >= self.chunk_rows:
            self.flush(names)

    def _allocate(self, rows: dict[str, np.ndarray], capacity: int) -> None:
        # Codes are stored as the int32 that Arrow's dictionary indices use: converted during the
        # per-step copy, which costs nothing extra, instead of once more per chunk.
        self._buffers = {key: np.empty(np.shape(value)[:-1] + (capacity,),
                                       dtype=np.int32 if key in _CODES else np.asarray(value).dtype)
                         for key, value in rows.items()}
        self._capacity = capacity

    def flush(self, names: Sequence[str]) -> None:
        """Convert and write everything buffered."""
        if not self._rows:
            return
        b = {k: buf[..., :self._rows] for k, buf in self._buffers.items()}
        road = self.road
        seg = b["edge_id"]
        headway = b["headway"]
        dictionary = pa.array(list(names), pa.string())
        cols: dict[str, np.ndarray | pa.Array] = {
            "time_step": np.repeat(np.asarray(self._times), self._counts),
            "id": dictionary_column(b["id"], dictionary),
            "x": b["x"],
            "y": b["lane_id"] * road.lane_width,
            "speed": b["speed"],
            # No leader: the engine's gap is inf, the contract's headway null.
            "headway": np.where(np.isinf(headway), np.nan, headway),
            "leader_id": dictionary_column(b["leader_id"], dictionary),
            "follower_id": dictionary_column(b["follower_id"], dictionary),
            "leader_rel_speed": b["leader_speed"] - b["speed"],
            "road_grade": road.grade.at(b["x"]),  # the scenario's profile; 0 on a flat road
            "edge_id": dictionary_column(seg, self.edges),
            "lane_id": b["lane_id"],
            "distance": b["distance"],
            "relative_position": b["x"] - road.starts[seg],
            "vehicle_type": dictionary_column(b["vehicle_type"], _TYPES),
        }
        for i, name in enumerate(STAGES):
            cols[name] = b["commands"][i]
        self.writer.write(cols)
        # The writer may hold views of these buffers until it has encoded them.
        self._buffers = {}
        self._capacity = 0
        self._rows = 0
        self._times, self._counts = [], []
