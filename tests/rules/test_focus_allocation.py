"""The ``focus`` allocation (beyond the paper, docs/allocation.md): every pursuer on the alive
target whose farthest pursuer is nearest, then the smallest summed distance; lowest index on ties."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from mamtp_mj.rules.allocation import allocate, allocate_from_distances, pairwise_distances
from mamtp_mj.task import Allocation


def test_focus_hand_derived_distances():
    # target 0: largest 6, sum 7; target 1: largest 5, sum 9; target 2: largest 5, sum 8
    d = np.array([[[1.0, 4.0, 3.0], [6.0, 5.0, 5.0]]])
    assert allocate_from_distances("focus", d, np.ones((1, 3), bool)).tolist() == [[2, 2]]
    # target 2 dead: target 1 (largest 5) beats target 0 (largest 6) despite the larger sum
    assert allocate_from_distances("focus", d, np.array([[True, True, False]])).tolist() == [[1, 1]]
    # policy1 (smallest mean) would pick target 0 here: focus is not POLICY1
    assert allocate_from_distances("policy1", d, np.ones((1, 3), bool)).tolist() == [[0, 0]]


def test_focus_hand_derived_positions_and_ties():
    # pursuers at (0, 0) and (6, 0); targets at (3, 4) (5, 5 away) and (3, -4) (the same): a tie
    # in both keys goes to the lowest index; (0, 3) is 3 and 6.71 away: largest 6.71 > 5
    p = np.array([[[0.0, 0.0], [6.0, 0.0]]] * 2)
    t = np.array([[[0.0, 3.0], [3.0, 4.0], [3.0, -4.0]]] * 2)
    alive = np.array([[True, True, True], [True, False, True]])
    assert allocate("focus", p, t, alive).tolist() == [[1, 1], [2, 2]]
    assert allocate(Allocation.FOCUS, p, t, np.zeros((2, 3), bool)).tolist() == [[-1, -1]] * 2


def test_focus_is_batched_like_one_environment_at_a_time():
    rng = np.random.default_rng(5)
    p, t = rng.uniform(-5, 5, (64, 4, 2)), rng.uniform(-5, 5, (64, 3, 2))
    alive = rng.random((64, 3)) < 0.6
    whole = allocate("focus", p, t, alive)
    for b in range(64):
        assert np.array_equal(whole[b], allocate("focus", p[b:b + 1], t[b:b + 1], alive[b:b + 1])[0])


coords = st.floats(-5.0, 5.0, allow_nan=False, allow_infinity=False)


@settings(max_examples=40, deadline=None)
@given(b=st.integers(1, 3), n=st.integers(1, 6), m=st.integers(1, 6), data=st.data())
def test_focus_one_alive_target_of_least_largest_distance(b, n, m, data):
    xy = np.array(data.draw(st.lists(coords, min_size=2 * b * (n + m), max_size=2 * b * (n + m))))
    p, t = xy[: 2 * b * n].reshape(b, n, 2), xy[2 * b * n :].reshape(b, m, 2)
    alive = np.array(data.draw(st.lists(st.booleans(), min_size=b * m, max_size=b * m))).reshape(b, m)
    out = allocate("focus", p, t, alive)
    assert out.shape == (b, n) and out.dtype == np.int64
    d = pairwise_distances(p, t)
    for e in range(b):
        if not alive[e].any():
            assert np.all(out[e] == -1)
            continue
        j = int(out[e, 0])
        assert np.all(out[e] == j) and alive[e, j]  # one common alive target
        key = [(d[e, :, k].max(), d[e, :, k].sum(), k) for k in np.flatnonzero(alive[e])]
        assert (d[e, :, j].max(), d[e, :, j].sum(), j) == min(key)  # lexicographic optimum
