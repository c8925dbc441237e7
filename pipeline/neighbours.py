"""Leader, follower and gap of every sample, from the positions of the vehicles around it.

Formats such as SUMO's FCD output do not say who follows whom. Within one time step, the vehicles
of one lane of one edge, sorted by position, form a queue: each vehicle's leader is the next one
downstream, its follower the next one upstream. The gap is bumper to bumper: the leader's
position minus ours minus the leader's length, positions being front bumpers (as in SUMO and in
our engine). A vehicle at the head of its edge's lane has no leader here even if one waits on
the next edge: lanes are matched by edge, not followed across junctions. A file that names each
sample's leader (SUMO with ``--fcd-output.max-leader-distance``, which follows the route across
edges) is taken at its word instead: :func:`leader_rows` finds each leader's own row and
:func:`followers_of` turns the relation round.

All vehicles of a time step must be in one call; ``wavebench.pipeline.readers`` hands over whole steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

#: Vehicle length assumed for gaps when the format does not give it [m] (SUMO's default
#: passenger car and the predecessor's vehicles).
DEFAULT_VEHICLE_LENGTH_M = 5.0


@dataclass
class SampleNeighbours:
    """Per row, in the input's order.

    Attributes:
        leader_id: id of the vehicle ahead in the same edge and lane, null when none.
        follower_id: id of the vehicle behind, null when none.
        headway: bumper-to-bumper gap to the leader [m], NaN when none.
        leader_rel_speed: leader speed minus own speed [m/s], NaN when none.
    """

    leader_id: pa.Array
    follower_id: pa.Array
    headway: np.ndarray
    leader_rel_speed: np.ndarray


def _codes(values: pa.Array) -> np.ndarray:
    return pc.dictionary_encode(values.fill_null("")).indices.to_numpy(zero_copy_only=False)


def _by_queue_then_position(queue: np.ndarray, position: np.ndarray) -> np.ndarray:
    """Row order by queue, then position, ties in input order (as ``np.lexsort``, faster).

    numpy sorts complex numbers by real part, then imaginary part; one stable sort of
    ``queue + i * position`` is about twice as fast as the two passes of ``np.lexsort``. Queue
    numbers are exact in a float64 below 2**53; beyond that the two-pass sort is used.
    """
    if not len(queue) or queue.max() >= 2**53:
        return np.lexsort((position, queue))
    key = np.empty(len(queue), dtype=np.complex128)
    key.real = queue
    key.imag = position
    return np.argsort(key, kind="stable")


def derive_neighbours(tick: np.ndarray, edge: pa.Array, lane: np.ndarray, position: np.ndarray,
                      speed: np.ndarray, ids: pa.Array,
                      vehicle_length: float = DEFAULT_VEHICLE_LENGTH_M) -> SampleNeighbours:
    """Leader and follower of every row from positions in the same (time, edge, lane).

    Args:
        tick: time per row [0.01 s]; every row of each time stamp must be present.
        edge: edge id per row.
        lane: lane index per row.
        position: front-bumper position along the edge [m].
        speed: [m/s].
        ids: vehicle id per row.
        vehicle_length: [m] length of every leader, for the bumper-to-bumper gap.

    Returns:
        The neighbours of every row.
    """
    n = len(tick)
    edge_code = _codes(edge)
    # One integer per (time, edge, lane) queue: a two-key sort is much cheaper than four keys.
    lanes = np.asarray(lane, dtype=np.int64)
    lane_span = int(lanes.max(initial=0)) + 1
    edge_span = int(edge_code.max(initial=0)) + 1
    ticks = tick.astype(np.int64)
    queue = ((ticks - ticks.min(initial=0)) * edge_span + edge_code) * lane_span + lanes
    order = _by_queue_then_position(queue, position)
    sorted_queue = queue[order]
    same = sorted_queue[1:] == sorted_queue[:-1]
    # In sorted order the leader of k is k + 1 and the follower k - 1, inside one queue.
    lead = np.full(n, -1, dtype=np.int64)
    follow = np.full(n, -1, dtype=np.int64)
    lead[order[:-1][same]] = order[1:][same]
    follow[order[1:][same]] = order[:-1][same]
    has = lead >= 0
    li = np.where(has, lead, 0)
    headway = np.where(has, position[li] - position - vehicle_length, np.nan)
    rel = np.where(has, speed[li] - speed, np.nan)
    leader_id = ids.take(pa.array(lead, mask=~has))
    follower_id = ids.take(pa.array(follow, mask=follow < 0))
    return SampleNeighbours(leader_id, follower_id, headway, rel)


def leader_rows(tick: np.ndarray, ids: pa.Array, leader_ids: pa.Array) -> np.ndarray:
    """Per row, the row of its leader at the same time stamp; -1 without a leader or when the
    leader has no row then (a vehicle outside the recorded set).

    Args:
        tick: time per row [0.01 s]; every row of each time stamp must be present.
        ids: vehicle id per row.
        leader_ids: the leader's id per row, null when none.
    """
    n = len(tick)
    if not n:
        return np.empty(0, dtype=np.int64)
    both = pc.dictionary_encode(pa.concat_arrays([ids.cast(pa.string()), leader_ids.cast(pa.string())]))
    codes = both.indices.to_numpy(zero_copy_only=False)  # a float array when leaders are null
    has = leader_ids.is_valid().to_numpy(zero_copy_only=False)
    span = len(both.dictionary) + 1
    ticks = tick.astype(np.int64) - int(tick.min())
    own = ticks * span + codes[:n].astype(np.int64)
    wanted = ticks * span + np.where(has, np.nan_to_num(codes[n:], nan=0), 0).astype(np.int64)
    order = np.argsort(own, kind="stable")
    at = np.minimum(np.searchsorted(own[order], wanted), n - 1)
    found = has & (own[order][at] == wanted)
    return np.where(found, order[at], -1)


def followers_of(ids: pa.Array, leader_row: np.ndarray, headway: np.ndarray) -> pa.Array:
    """Per row, the vehicle that has it as leader: the nearest one (smallest gap) when several do,
    as where two lanes merge; null when none.

    Args:
        ids: vehicle id per row.
        leader_row: :func:`leader_rows`.
        headway: gap to the leader per row [m] (NaN counts as farthest).
    """
    n = len(leader_row)
    follower = np.full(n, -1, dtype=np.int64)
    rows = np.flatnonzero(leader_row >= 0)
    if len(rows):
        gap = np.nan_to_num(np.asarray(headway, dtype=float)[rows], nan=np.inf)
        by_leader = rows[np.lexsort((gap, leader_row[rows]))]
        leaders = leader_row[by_leader]
        first = np.ones(len(by_leader), dtype=bool)
        first[1:] = leaders[1:] != leaders[:-1]
        follower[leaders[first]] = by_leader[first]
    return ids.take(pa.array(follower, mask=follower < 0))


def split_sumo_lanes(lanes: pa.Array) -> tuple[pa.Array, np.ndarray]:
    """SUMO lane ids (``edge_2``, internal ``:node_0_1``) → edge id and lane index.

    Args:
        lanes: SUMO lane id per row.

    Returns:
        Edge id per row and lane index per row (0 = rightmost, SUMO's numbering too).
    """
    encoded = pc.dictionary_encode(lanes.fill_null(""))
    edges, indices = [], []
    for lane in encoded.dictionary.to_pylist():
        edge, _, index = lane.rpartition("_")
        if edge and index.isdigit():
            edges.append(edge)
            indices.append(int(index))
        else:  # not a lane id: keep it as the edge, lane 0
            edges.append(lane)
            indices.append(0)
    codes = encoded.indices
    return (pa.array(edges, pa.string()).take(codes),
            np.asarray(indices, dtype=np.int64)[codes.to_numpy(zero_copy_only=False)])
