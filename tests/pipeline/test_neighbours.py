"""Leaders and followers from positions, and from leaders a file names, on hand-built steps."""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from wavebench.pipeline.neighbours import derive_neighbours, followers_of, leader_rows

# Two time stamps [0.01 s]. At t=0 on edge "e", lane 0: a (10 m) behind b (30 m); c alone in lane 1.
# At t=40: a and b again, and d on the next edge "f", which the queues of "e" cannot see.
TICK = np.array([0, 0, 0, 40, 40, 40])
IDS = pa.array(["a", "b", "c", "a", "b", "d"])
EDGE = pa.array(["e", "e", "e", "e", "e", "f"])
LANE = np.array([0, 0, 1, 0, 0, 0])
POS = np.array([10.0, 30.0, 12.0, 20.0, 238.0, 4.0])
SPEED = np.array([10.0, 12.0, 9.0, 10.0, 11.0, 8.0])


def test_queues_per_edge_and_lane():
    nb = derive_neighbours(TICK, EDGE, LANE, POS, SPEED, IDS, vehicle_length=5.0)
    assert nb.leader_id.to_pylist() == ["b", None, None, "b", None, None]
    assert nb.follower_id.to_pylist() == [None, "a", None, None, "a", None]
    np.testing.assert_allclose(nb.headway, [15.0, np.nan, np.nan, 213.0, np.nan, np.nan])
    np.testing.assert_allclose(nb.leader_rel_speed, [2.0, np.nan, np.nan, 1.0, np.nan, np.nan])


def test_named_leaders_find_their_rows_at_the_same_time():
    # b's leader at t=40 is d on the next edge; c names a leader "z" that has no row; a at t=0
    # names d, which is not on the road then.
    named = pa.array(["b", None, "z", "b", "d", None])
    assert leader_rows(TICK, IDS, named).tolist() == [1, -1, -1, 4, 5, -1]
    assert leader_rows(TICK, IDS, pa.array(["d", None, None, None, None, None])).tolist() == [-1] * 6
    assert leader_rows(np.array([], dtype=np.int64), pa.array([], pa.string()), pa.array([], pa.string())).size == 0


def test_followers_turn_named_leaders_round_nearest_first():
    # At t=0 both a and c name b (two lanes merging into one): the nearer, c, is b's follower.
    named = pa.array(["b", None, "b", "b", "d", None])
    rows = leader_rows(TICK, IDS, named)
    headway = np.array([15.0, np.nan, 9.5, 213.0, 10.0, np.nan])
    assert followers_of(IDS, rows, headway).to_pylist() == [None, "c", None, None, "a", "b"]
    # An unknown gap counts as the farthest.
    headway[2] = np.nan
    assert followers_of(IDS, rows, headway).to_pylist() == [None, "a", None, None, "a", "b"]
