"""Target allocation (docs/design.md §5): POLICY3 against brute force, validity, hand-derived cases."""

from __future__ import annotations

import math
from itertools import product

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linear_sum_assignment
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import maximum_bipartite_matching

import mamtp_mj.rules.allocation as alloc
from mamtp_mj.rules.allocation import (
    allocate,
    allocate_from_distances,
    assignment_cost,
    assignment_cost_from_distances,
    brute_force_policy3,
    brute_force_policy3_from_distances,
    count_valid_maps,
    pairwise_distances,
    policy3_exact,
    valid_maps,
)
from mamtp_mj.task import Allocation

STRATEGIES = [a.value for a in Allocation]
RTOL = 1e-9  # float summation only


def _instances(rng, b, n, m, grid):
    """Positions on an integer grid of side ``grid`` (many ties) or real-valued (grid=0)."""
    if grid:
        p = rng.integers(0, grid, (b, n, 2)).astype(float)
        t = rng.integers(0, grid, (b, m, 2)).astype(float)
    else:
        p = rng.uniform(-1.75, 1.75, (b, n, 2))
        t = rng.uniform(-5.0, 5.0, (b, m, 2))
    alive = rng.random((b, m)) < rng.uniform(0.3, 1.0, (b, 1))
    alive[0] = True  # at least one environment with every target alive
    return p, t, alive


def _assert_valid(assign, alive, strategy):
    """Only alive targets; -1 exactly where none is alive; one-to-one / surjective / injective."""
    b, n = assign.shape
    for e in range(b):
        a = int(alive[e].sum())
        if a == 0:
            assert np.all(assign[e] == -1)
            continue
        assert np.all(assign[e] >= 0) and np.all(alive[e][assign[e]])
        used = set(assign[e].tolist())
        if strategy in ("policy1", "focus"):
            assert len(used) == 1  # one common target
        elif n <= a:
            assert len(used) == n  # injective (one-to-one when n == a)
        else:
            assert used == set(np.flatnonzero(alive[e]).tolist())  # surjective


def _assert_same_objective(x_cost, y_cost):
    np.testing.assert_array_equal(x_cost[0], y_cost[0])  # a max is one of the distances: exact
    np.testing.assert_allclose(x_cost[1], y_cost[1], rtol=RTOL, atol=0.0)


# ---------------------------------------------------------------- POLICY3 versus brute force


SOLVER_SETTINGS = [  # (descent steps, lower bound first, power, enumerate): every code path
    (3, True, 64, 400),  # the defaults: tiny cases enumerate, the rest policy3_exact
    (3, True, 64, 0),  # policy3_exact for every case
    (0, True, 64, 0),  # straight to bisection
    (1, False, 1, 0),  # plain min-sum upper bound, one descent step
    (3, False, 64, 0),
]


def _configure(monkeypatch, descent, low_first, power, enumerate_work):
    monkeypatch.setattr(alloc, "_DESCENT_STEPS", descent)
    monkeypatch.setattr(alloc, "_LOWER_BOUND_FIRST", low_first)
    monkeypatch.setattr(alloc, "_POWER", power)
    monkeypatch.setattr(alloc, "_ENUMERATE_WORK", enumerate_work)


@pytest.mark.parametrize("setting", SOLVER_SETTINGS)
def test_policy3_equals_brute_force_every_n_m(monkeypatch, setting):
    """Every (n, m) in 1..7 x 1..7, ties (integer grids) and real positions, random alive masks."""
    _configure(monkeypatch, *setting)
    rng = np.random.default_rng(sum(setting))
    count = 0
    for n, m in product(range(1, 8), range(1, 8)):
        for grid in (3, 6, 0):
            p, t, alive = _instances(rng, 12, n, m, grid)
            x = allocate("policy3", p, t, alive)
            y = brute_force_policy3(p, t, alive)
            _assert_valid(x, alive, "policy3")
            _assert_same_objective(assignment_cost(p, t, x), assignment_cost(p, t, y))
            count += len(p)
    assert count == 49 * 3 * 12  # 1764 instances per setting, 7056 with policy3_exact alone


@pytest.mark.parametrize("setting", SOLVER_SETTINGS[1:])
def test_policy3_exact_with_weak_lower_bound_equals_brute_force(monkeypatch, setting):
    """Integer costs (heavy ties, zeros) and a weak bound (0): descent and bisection decide."""
    _configure(monkeypatch, *setting)
    rng = np.random.default_rng(7)
    for n, m in product(range(2, 7), range(2, 7)):
        d = rng.integers(0, 6, (30, n, m)).astype(float)
        alive = np.ones((30, m), dtype=bool)
        y = brute_force_policy3_from_distances(d, alive)
        x = np.stack([policy3_exact(de, 0.0) for de in d])
        _assert_same_objective(
            assignment_cost_from_distances(d, x), assignment_cost_from_distances(d, y)
        )


@pytest.mark.parametrize("n, m", [(8, 8), (9, 9), (8, 4), (5, 9)])
def test_policy3_equals_brute_force_larger_teams(n, m):
    rng = np.random.default_rng(n * 10 + m)
    p, t, _ = _instances(rng, 3, n, m, 5)
    alive = np.ones((3, m), dtype=bool)
    x = allocate("policy3", p, t, alive)
    y = brute_force_policy3(p, t, alive, max_maps=400_000)
    _assert_same_objective(assignment_cost(p, t, x), assignment_cost(p, t, y))


def _oracle_square(d):
    """Independent exact oracle for n == a: linear scan of thresholds with a perfect-matching
    test (scipy.sparse.csgraph), then min-sum with the edges above the threshold forbidden."""
    n = d.shape[0]
    for thr in np.unique(d):
        graph = csr_matrix((d <= thr).astype(np.int8))
        match = maximum_bipartite_matching(graph, perm_type="column")
        if np.all(match >= 0):
            _, col = linear_sum_assignment(np.where(d <= thr, d, 1e9))
            return d[np.arange(n), col].max(), d[np.arange(n), col].sum()
    raise AssertionError("no perfect matching")


def test_policy3_twenty_by_twenty_against_independent_oracle():
    rng = np.random.default_rng(20)
    p, t, _ = _instances(rng, 6, 20, 20, 8)
    d = pairwise_distances(p, t)
    x = allocate("policy3", p, t, np.ones((6, 20), dtype=bool))
    top, total = assignment_cost(p, t, x)
    for e in range(6):
        o_top, o_total = _oracle_square(d[e])
        assert top[e] == o_top
        assert math.isclose(total[e], o_total, rel_tol=RTOL)


def test_policy3_hand_cases_from_paper_figure4():
    # Figure 4, POLICY3: (a,a; b,b) costs (7, 3), (a,b; b,a) costs (6, 8): max 7 < 8.
    d = np.array([[[7.0, 6.0], [8.0, 3.0]]])
    assert allocate_from_distances("policy3", d, np.ones((1, 2), bool)).tolist() == [[0, 1]]
    # max first: identity sums 8 (max 8), the swap sums 11 (max 6) -> the swap.
    d = np.array([[[0.0, 6.0], [5.0, 8.0]]])
    assert allocate_from_distances("policy3", d, np.ones((1, 2), bool)).tolist() == [[1, 0]]
    # equal max 5, the sum decides: identity 10, swap 6.
    d = np.array([[[5.0, 5.0], [1.0, 5.0]]])
    assert allocate_from_distances("policy3", d, np.ones((1, 2), bool)).tolist() == [[1, 0]]
    # n > a: both targets covered, the map (0, 0, 1) has max 3 (pursuer 2 to target 1), sum 6.
    d = np.array([[[1.0, 9.0], [2.0, 9.0], [9.0, 3.0]]])
    assert allocate_from_distances("policy3", d, np.ones((1, 2), bool)).tolist() == [[0, 0, 1]]
    # n < a: pursuer 1 takes target 0 (1), pursuer 0 target 1 (2): max 2; dead target 2 unused.
    d = np.array([[[1.0, 2.0, 0.0], [1.0, 9.0, 9.0]]])
    alive = np.array([[True, True, False]])
    assert allocate_from_distances("policy3", d, alive).tolist() == [[1, 0]]


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(1, 6),
    m=st.integers(1, 6),
    seed=st.integers(0, 2**32 - 1),
)
def test_policy3_objective_invariant_under_relabelling(n, m, seed):
    rng = np.random.default_rng(seed)
    p, t, alive = _instances(rng, 4, n, m, 4)
    base = assignment_cost(p, t, allocate("policy3", p, t, alive))
    pi, tj = rng.permutation(n), rng.permutation(m)
    p2, t2, a2 = p[:, pi], t[:, tj], alive[:, tj]
    _assert_same_objective(assignment_cost(p2, t2, allocate("policy3", p2, t2, a2)), base)


# ---------------------------------------------------------------- validity, all strategies

coords = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False, width=32)


@settings(max_examples=80, deadline=None)
@given(
    strategy=st.sampled_from(STRATEGIES),
    b=st.integers(1, 3),
    n=st.integers(1, 7),
    m=st.integers(1, 7),
    data=st.data(),
)
def test_every_strategy_gives_a_valid_map(strategy, b, n, m, data):
    flat = st.lists(coords, min_size=2 * b * (n + m), max_size=2 * b * (n + m))
    xy = np.array(data.draw(flat), dtype=np.float64)
    p = xy[: 2 * b * n].reshape(b, n, 2)
    t = xy[2 * b * n :].reshape(b, m, 2)
    alive = np.array(data.draw(st.lists(st.booleans(), min_size=b * m, max_size=b * m)))
    alive = alive.reshape(b, m)
    out = allocate(strategy, p, t, alive, samples=50, rng=np.random.default_rng(0))
    assert out.dtype == np.int64 and out.shape == (b, n)
    _assert_valid(out, alive, strategy)


@pytest.mark.parametrize("strategy", STRATEGIES + [Allocation.POLICY3])
def test_no_alive_target_gives_minus_one(strategy):
    p, t, _ = _instances(np.random.default_rng(1), 3, 4, 3, 0)
    alive = np.array([[False] * 3, [True, False, False], [False] * 3])
    out = allocate(strategy, p, t, alive, rng=np.random.default_rng(0))
    assert out[0].tolist() == [-1] * 4 and out[2].tolist() == [-1] * 4
    assert out[1].tolist() == [0] * 4


# ---------------------------------------------------------------- POLICY1 and POLICY2


def _dist(px, py, tx, ty):
    dx, dy = px - tx, py - ty
    return math.sqrt(dx * dx + dy * dy)


def _ref_policy1(p, t, alive):
    """Direct reference: the alive target of smallest mean distance, lowest index on ties."""
    n = len(p)
    means = [sum(_dist(*p[i], *t[j]) for i in range(n)) / n for j in range(len(t))]
    best = min((means[j], j) for j in range(len(t)) if alive[j])
    return [best[1]] * n, means


def _ref_policy2(p, t, alive):
    """Direct reference: greedy by (distance, pursuer, target); left-overs take their nearest."""
    n, m = len(p), len(t)
    d = [[_dist(*p[i], *t[j]) for j in range(m)] for i in range(n)]
    out, taken = [-1] * n, set()
    for _, i, j in sorted((d[i][j], i, j) for i in range(n) for j in range(m) if alive[j]):
        if out[i] < 0 and j not in taken:
            out[i] = j
            taken.add(j)
    for i in range(n):
        if out[i] < 0:
            out[i] = min((d[i][j], j) for j in range(m) if alive[j])[1]
    return out


def test_policy1_and_policy2_match_direct_references():
    rng = np.random.default_rng(12)
    for n, m in product(range(1, 6), range(1, 6)):
        for grid in (3, 0):
            p, t, alive = _instances(rng, 10, n, m, grid)
            alive[:, 0] = True
            out1 = allocate("policy1", p, t, alive)
            out2 = allocate("policy2", p, t, alive)
            for e in range(len(p)):
                ref1, means = _ref_policy1(p[e], t[e], alive[e])
                # equal means may differ in the last bit between summation orders
                assert math.isclose(means[out1[e, 0]], means[ref1[0]], rel_tol=1e-12)
                assert out1[e].tolist() == [out1[e, 0]] * n
                assert out2[e].tolist() == _ref_policy2(p[e], t[e], alive[e])


def test_policy1_hand_cases():
    # Figure 4, POLICY1: evader a at 10 and 12 (mean 11), evader b at 6 and 7 (mean 6.5) -> b.
    d = np.array([[[10.0, 6.0], [12.0, 7.0]]])
    assert allocate_from_distances("policy1", d, np.ones((1, 2), bool)).tolist() == [[1, 1]]
    # positions: pursuers (0,0), (10,0); target 0 at (-1,0): mean (1 + 11)/2 = 6; target 1 at
    # (5,1): both at sqrt(26) = 5.10 -> target 1, although target 0 is pursuer 0's nearest.
    p = np.array([[[0.0, 0.0], [10.0, 0.0]]])
    t = np.array([[[-1.0, 0.0], [5.0, 1.0]]])
    assert allocate("policy1", p, t, np.ones((1, 2), bool)).tolist() == [[1, 1]]
    assert allocate("policy1", p, t, np.array([[True, False]])).tolist() == [[0, 0]]


def test_policy2_hand_cases():
    # Figure 4, POLICY2: pursuer a at 3 and 5 takes evader a; pursuer b (4 and 6) gets b.
    d = np.array([[[3.0, 5.0], [4.0, 6.0]]])
    assert allocate_from_distances("policy2", d, np.ones((1, 2), bool)).tolist() == [[0, 1]]
    # n > a: (2, 0) = 1 first, then (0, 1) = 5; pursuer 1 is left over, nearest target 0.
    d = np.array([[[3.0, 5.0], [4.0, 6.0], [1.0, 9.0]]])
    assert allocate_from_distances("policy2", d, np.ones((1, 2), bool)).tolist() == [[1, 0, 0]]
    # positions: pursuers (0,0), (3,0); targets (1,0), (5,0): (0, 0) = 1, then (1, 1) = 2.
    p = np.array([[[0.0, 0.0], [3.0, 0.0]]])
    t = np.array([[[1.0, 0.0], [5.0, 0.0]]])
    assert allocate("policy2", p, t, np.ones((1, 2), bool)).tolist() == [[0, 1]]
    # target 0 dead: both pursuers go to target 1.
    assert allocate("policy2", p, t, np.array([[False, True]])).tolist() == [[1, 1]]


# ---------------------------------------------------------------- POLICY3-sample


def test_policy3_sample_reproducible_never_better_and_exact_at_3v3():
    rng = np.random.default_rng(33)
    p, t, alive = _instances(rng, 200, 3, 3, 4)
    exact = assignment_cost(p, t, allocate("policy3", p, t, alive))
    s1 = allocate("policy3-sample", p, t, alive, rng=np.random.default_rng(5))
    s2 = allocate("policy3-sample", p, t, alive, rng=np.random.default_rng(5))
    np.testing.assert_array_equal(s1, s2)
    # 3 pursuers: at most 6 valid maps, each drawn with probability >= 1/6: missing the best in
    # 500 draws has probability <= (5/6)^500 < 1e-39 per instance.
    _assert_same_objective(assignment_cost(p, t, s1), exact)


@pytest.mark.parametrize("n, m", [(7, 7), (9, 9), (9, 4), (4, 9)])
def test_policy3_sample_never_better_than_exact(n, m):
    rng = np.random.default_rng(n + 100 * m)
    p, t, alive = _instances(rng, 40, n, m, 0)
    e_top, e_sum = assignment_cost(p, t, allocate("policy3", p, t, alive))
    out = allocate("policy3-sample", p, t, alive, samples=200, rng=np.random.default_rng(1))
    _assert_valid(out, alive, "policy3-sample")
    s_top, s_sum = assignment_cost(p, t, out)
    assert np.all((s_top > e_top) | ((s_top == e_top) & (s_sum >= e_sum * (1 - RTOL))))


@pytest.mark.parametrize("n, a", [(3, 3), (2, 4), (4, 2), (3, 1), (5, 3)])
def test_policy3_sample_draws_only_valid_maps_and_reaches_every_one(n, a):
    maps = alloc._random_maps(np.random.default_rng(3), 2, 4000, n, a).reshape(-1, n)
    drawn = {tuple(r) for r in maps.tolist()}
    assert drawn == {tuple(r) for r in valid_maps(n, a).tolist()}  # 6, 12, 14, 1, 150 maps


def test_policy3_sample_needs_rng_and_positive_samples():
    p, t, alive = _instances(np.random.default_rng(0), 2, 3, 3, 0)
    with pytest.raises(ValueError, match="rng"):
        allocate("policy3-sample", p, t, alive)
    with pytest.raises(ValueError, match="samples"):
        allocate("policy3-sample", p, t, alive, samples=0, rng=np.random.default_rng(0))


# ---------------------------------------------------------------- costs, oracle, bad input


def test_assignment_cost_hand_values():
    p = np.array([[[0.0, 0.0], [0.0, 1.0]]])
    t = np.array([[[3.0, 4.0], [0.0, 2.0]]])
    top, total = assignment_cost(p, t, np.array([[0, 1]]))  # 5 and 1
    assert top.tolist() == [5.0] and total.tolist() == [6.0]
    top, total = assignment_cost(p, t, np.array([[-1, -1]]))
    assert top.tolist() == [0.0] and total.tolist() == [0.0]


@pytest.mark.parametrize("n, a, count", [(3, 3, 6), (2, 4, 12), (4, 3, 36), (5, 2, 30), (7, 1, 1)])
def test_valid_maps_counts(n, a, count):
    maps = valid_maps(n, a)
    assert len(maps) == count == count_valid_maps(n, a)  # hand: 3!, 4*3, S(4,3)3!, 2^5-2, 1
    assert len({tuple(r) for r in maps.tolist()}) == count


def test_brute_force_refuses_too_many_maps():
    p, t, alive = _instances(np.random.default_rng(0), 1, 9, 9, 0)
    alive[:] = True
    with pytest.raises(ValueError, match="maps"):
        brute_force_policy3(p, t, alive, max_maps=1000)


@pytest.mark.parametrize(
    "change, match",
    [
        (dict(strategy="policy4"), "strategy"),
        (dict(strategy="POLICY3-no"), "strategy"),
        (dict(p=np.zeros((2, 3, 3))), "pursuer_xy"),
        (dict(p=np.zeros((3, 2))), "pursuer_xy"),
        (dict(t=np.zeros((1, 3, 2))), "target_xy"),
        (dict(alive=np.ones((2, 4), bool)), "alive"),
        (dict(alive=np.full((2, 3), 0.5)), "alive"),
        (dict(p=np.full((2, 3, 2), np.nan)), "NaN"),
        (dict(t=np.full((2, 3, 2), np.inf)), "NaN"),
    ],
)
def test_bad_input_one_line_value_error(change, match):
    args = dict(strategy="policy3", p=np.zeros((2, 3, 2)), t=np.ones((2, 3, 2)))
    args["alive"] = np.ones((2, 3), bool)
    args.update(change)
    with pytest.raises(ValueError, match=match) as err:
        allocate(args["strategy"], args["p"], args["t"], args["alive"])
    assert "\n" not in str(err.value)


def test_integer_alive_mask_and_enum_strategy_accepted():
    p, t, _ = _instances(np.random.default_rng(2), 4, 3, 3, 0)
    alive = np.array([[1, 0, 1]] * 4)
    x = allocate(Allocation.POLICY3, p, t, alive)
    y = allocate("policy3", p, t, alive.astype(bool))
    np.testing.assert_array_equal(x, y)


def test_bench_allocation_returns_json_numbers():
    import json

    from mamtp.bench.allocation import bench_allocation

    out = bench_allocation(batch=8, repeats=1)
    keys = {"policy3_us_3v3", "policy3_us_6v6", "policy3_us_9v9", "policy3_us_20v15"}
    keys |= {"brute_force_us_3v3", "brute_force_us_6v6", "policy1_us_9v9", "policy2_us_9v9"}
    keys |= {"policy3_sample_us_9v9"}
    assert keys <= set(out)
    back = json.loads(json.dumps(out))
    assert (back.pop("batch"), back.pop("seed")) == (8, 0)  # counts stay integers ("batch": 8)
    assert type(out["batch"]) is int and '"batch": 8,' in json.dumps(out)
    assert all(isinstance(v, float) and math.isfinite(v) for v in back.values())
    assert all(back[k] > 0 for k in keys)


def test_policy3_no_allocates_as_policy3_sample():
    p, t, alive = _instances(np.random.default_rng(3), 4, 7, 7, 0)
    same = [allocate(s, p, t, alive, samples=50, rng=np.random.default_rng(9))
            for s in ("policy3-sample", "policy3-no")]
    assert np.array_equal(*same)
    with pytest.raises(ValueError, match="policy3-no needs a numpy.random.Generator"):
        allocate("policy3-no", p, t, alive)


def test_every_allocation_has_exactly_one_registry_entry():
    assert set(alloc.STRATEGIES) == set(Allocation)


@pytest.mark.parametrize("name", ["policy4", "POLICY3", "", "policy3 "])
def test_an_unknown_strategy_is_one_line_naming_it(name):
    d, al = np.ones((1, 2, 2)), np.ones((1, 2), bool)
    with pytest.raises(ValueError, match=r"unknown allocation strategy") as info:
        allocate_from_distances(name, d, al)
    assert repr(name) in str(info.value) and "\n" not in str(info.value)


def test_a_strategy_without_a_registry_entry_is_refused_not_run_as_another(monkeypatch):
    """Dispatch is exhaustive: a strategy missing from the registry is an error, never the
    sampled POLICY3 (the old ``else``)."""
    monkeypatch.delitem(alloc.STRATEGIES, Allocation.FOCUS)
    with pytest.raises(ValueError, match=r"unknown allocation strategy 'focus'"):
        allocate_from_distances("focus", np.ones((1, 2, 2)), np.ones((1, 2), bool))
