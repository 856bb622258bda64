"""The safety layer (mamtp_mj.sim3d.safety, docs/safety.md): the filter's invariants against
an optimisation oracle, batched = single, and in MuJoCo two head-on quads and a crowded arena."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog, minimize

from mamtp_mj.episode import Frame
from mamtp_mj.sim3d import safety
from mamtp_mj.sim3d.pursuit3d import Pursuit3D
from mamtp_mj.sim3d.quadrotors import Quadrotors, SimConfig
from mamtp_mj.sim3d.tick_compiled import compiled_tick_inputs
from mamtp_mj.task import TaskConfig

PARAMS = safety.CbfParams()
FILTER = safety.cbf_filter(PARAMS)
coord = st.floats(-3.0, 3.0, allow_nan=False)
speed = st.floats(-1.5, 1.5, allow_nan=False)


def _arrays(draw, n: int, lo: float = -3.0, hi: float = 3.0) -> np.ndarray:
    return np.array(draw(st.lists(st.floats(lo, hi, allow_nan=False), min_size=2 * n,
                                  max_size=2 * n))).reshape(n, 2)


@st.composite
def fleets(draw, max_n: int = 5):
    n = draw(st.integers(2, max_n))
    return _arrays(draw, n, -1.5, 1.5), _arrays(draw, n, -1.5, 1.5), _arrays(draw, n, -1.5, 1.5)


# ---- the filter function ----
@given(st.integers(2, 6), st.integers(0, 10_000))
@settings(max_examples=40, deadline=None)
def test_quads_farther_apart_than_reach_keep_their_command_bit_for_bit(n, seed):
    rng = np.random.default_rng(seed)
    pos = np.stack([np.arange(n) * (PARAMS.reach + 0.01), rng.normal(0, 0.001, n)], axis=1)
    vel, cmd = rng.normal(0, 2, (n, 2)), rng.normal(0, 2, (n, 2))
    # head-on at 3 m/s: inside reach this pair would be constrained
    assert np.array_equal(FILTER(pos, vel, cmd), cmd)


@given(fleets())
@settings(max_examples=80, deadline=None)
def test_a_quad_whose_half_planes_hold_keeps_its_command_exactly(fleet):
    pos, vel, cmd = fleet
    g, c, near = safety.half_planes(pos, vel, PARAMS)
    holds = np.all((np.sum(g * cmd[:, None], axis=-1) <= c) | ~near, axis=1)
    out = FILTER(pos, vel, cmd)
    assert np.array_equal(out[holds], cmd[holds])


@given(fleets())
@settings(max_examples=80, deadline=None)
def test_after_filtering_every_feasible_quad_satisfies_its_constraints(fleet):
    pos, vel, cmd = fleet
    g, c, near = safety.half_planes(pos, vel, PARAMS)
    _, feasible = safety.project_half_planes(cmd, g, c, near)
    out = FILTER(pos, vel, cmd)
    slack = np.sum(g * out[:, None], axis=-1) - c
    assert np.all((slack[feasible] <= 1e-7) | ~near[feasible])
    assert np.array_equal(out[~feasible], np.zeros_like(out[~feasible]))  # brake


def _oracle(x: np.ndarray, g: np.ndarray, c: np.ndarray) -> tuple[bool, np.ndarray | None]:
    """Feasibility by linprog, the projection by SLSQP, started from the feasible point
    nearest ``x`` in the L1 norm (another linprog: a start far out in a thin wedge of nearly
    parallel edges would not converge)."""
    eye = np.eye(2)
    a_ub = np.block([[g, np.zeros((len(c), 2))], [eye, -eye], [-eye, -eye]])
    b_ub = np.concatenate([c, x, -x])
    lp = linprog(np.r_[0.0, 0.0, 1.0, 1.0], A_ub=a_ub, b_ub=b_ub,
                 bounds=[(None, None)] * 2 + [(0, None)] * 2, method="highs")
    if lp.status != 0:
        return False, None
    cons = [{"type": "ineq", "fun": lambda y, k=k: c[k] - g[k] @ y, "jac": lambda y, k=k: -g[k]}
            for k in range(len(c))]
    res = minimize(lambda y: np.sum((y - x) ** 2), lp.x[:2], jac=lambda y: 2 * (y - x),
                   constraints=cons, method="SLSQP", options={"ftol": 1e-14, "maxiter": 500})
    return True, res.x


@given(st.integers(1, 3), st.integers(0, 100_000))
@settings(max_examples=150, deadline=None)
def test_projection_is_the_smallest_change_as_an_optimiser_finds_it(k, seed):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(k, 2))
    g = a / np.linalg.norm(a, axis=1, keepdims=True)
    c, x = rng.normal(size=k), rng.normal(0, 2, 2)
    y, feasible = safety.project_half_planes(x, g, c, np.ones(k, dtype=bool))
    ok, y_ref = _oracle(x, g, c)
    assert feasible == ok
    if ok:
        assert np.all(g @ y - c <= 1e-7)
        assert np.sum((y - x) ** 2) <= np.sum((y_ref - x) ** 2) + 1e-7
        np.testing.assert_allclose(y, y_ref, atol=1e-4)


@given(st.lists(fleets(max_n=4).filter(lambda f: len(f[0]) == 4), min_size=2, max_size=5))
@settings(max_examples=30, deadline=None)
def test_batched_arenas_give_each_arenas_own_result_bit_for_bit(arenas):
    pos, vel, cmd = (np.stack([a[k] for a in arenas]) for k in range(3))
    batched = FILTER(pos, vel, cmd)
    for b, (p, v, u) in enumerate(arenas):
        assert np.array_equal(batched[b], FILTER(p, v, u))


# ---- the compiled filter: the numpy filter's arithmetic, bit for bit ----
@st.composite
def crowds(draw):
    """B arenas of n quads packed within 2 m (most pairs within reach), some coincident."""
    b, n, seed = draw(st.integers(1, 4)), draw(st.integers(2, 9)), draw(st.integers(0, 2**31))
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-1.0, 1.0, (b, n, 2))
    if draw(st.booleans()):
        pos[:, -1] = pos[:, 0]  # two quads at one point
    vel, cmd, pull = (rng.normal(0.0, 1.5, (b, n, 2)) for _ in range(3))
    return pos, vel, cmd, pull


@given(crowds(), st.sampled_from([PARAMS, safety.CbfParams(tau=0.2, max_speed=1.5),
                                  safety.CbfParams(distance=0.5, gamma=1.0, max_speed=0.8)]),
       st.booleans())
@settings(max_examples=150, deadline=None)
def test_the_compiled_filter_is_the_numpy_filter_bit_for_bit(crowd, params, with_pull):
    pos, vel, cmd, pull = crowd
    args = (pos, vel, cmd, pull) if with_pull else (pos, vel, cmd)
    fast, slow = safety.cbf_filter(params), safety.cbf_filter(params, compiled=False)
    assert fast is not slow and fast.__module__.endswith("safety_compiled")
    got, want = fast(*args), slow(*args)
    assert np.array_equal(got, want) and np.array_equal(np.signbit(got), np.signbit(want))
    assert np.array_equal(fast(*(a[0] for a in args)), want[0])  # no batch axis


def test_the_compiled_filter_changes_what_the_numpy_one_changes_in_a_crowd():
    """A crowded 9-quad arena: the filter acts (some commands change, one quad brakes), and
    the compiled filter gives the numpy one's commands."""
    pos = np.array([[0.0, 0.0], [0.35, 0.0], [0.0, 0.35], [0.36, 0.36], [3.0, 3.0],
                    [-0.3, 0.1], [0.1, -0.32], [-2.0, 1.0], [0.0, 0.0]])
    vel = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, -1.0], [-1.0, -1.0], [0.0, 0.0],
                    [1.0, 0.0], [0.0, 1.0], [0.5, 0.5], [0.0, 0.0]])
    cmd = vel * 1.5
    params = safety.CbfParams(max_speed=1.5)
    want = safety.cbf_filter(params, compiled=False)(pos, vel, cmd)
    assert np.any(want != cmd) and np.any(np.all(want == 0.0, axis=-1) & np.any(cmd != 0, -1))
    assert np.array_equal(safety.cbf_filter(params)(pos, vel, cmd), want)


def test_a_bad_name_is_one_line_naming_it_and_the_choices():
    with pytest.raises(ValueError, match=r"^safety='cfb' is not allowed: one of off, cbf, cbf100$"):
        SimConfig(safety="cfb")
    assert safety.make_filter("off", TaskConfig()) is None


# ---- in MuJoCo ----
def _head_on(name: str, offset: float, steps: int = 15) -> float:
    """Two pursuers 2 m apart flying at each other (APF off, no turn), ``offset`` m off the
    line; the least distance of their true centres over every physics step (m)."""
    task = TaskConfig(n_pursuers=2, n_evaders=1, apf=False, relative_speed=0.8)
    dists: list[float] = []
    quads: Quadrotors | None = None

    def hook() -> None:
        s = quads.true_state(0)
        dists.append(float(np.linalg.norm(s[0, :2] - s[1, :2])))

    quads = Quadrotors(task, 1, "rtk", SimConfig(safety=name), on_frame=hook)
    frame = Frame(p_pos=np.array([[[-1.0, offset], [1.0, -offset]]]),
                  p_head=np.array([[0.0, np.pi]]), e_pos=np.array([[[0.0, 4.0]]]),
                  e_alive=np.array([[True]]), eta=np.array([[1.0]]),
                  assignment=np.array([[0, 0]]), fresh=np.array([True]),
                  active=np.array([True]))
    quads.reset(np.array([0]), frame, [np.random.default_rng(0)])
    for _ in range(steps):
        motion = quads.advance(frame, np.zeros((1, 2)), None)
        frame.p_pos[:], frame.p_head[:], frame.e_pos[:] = motion.p_pos, motion.p_head, motion.e_pos
        frame.fresh[:] = False
        assert not motion.crashed.any()
    return min(dists)


@pytest.mark.parametrize("offset", [0.0, pytest.param(0.05, marks=pytest.mark.slow)])
def test_two_quads_commanded_head_on_never_come_within_the_collision_distance(offset):
    task = TaskConfig()
    assert _head_on("off", offset) < task.body_diameter  # without the layer they collide
    assert _head_on("cbf", offset) > task.body_diameter
    # inside the step, with the lag modelled, the pair keeps the safety distance itself
    assert _head_on("cbf100", offset) > safety.CbfParams().distance - 0.03


def _crowd(seed: int, steps: int, name: str = "cbf") -> tuple[float, bool]:
    """A random policy, 9 pursuers starting in the 1.75 m disc, APF off, the filter ``name``:
    the least true distance of two pursuers over every physics step (m), and whether the
    filter's constraints were feasible at every policy step (``cbf``)."""
    task = TaskConfig(n_pursuers=9, n_evaders=9, max_steps=steps, apf=False)
    n, iu = task.n_pursuers, np.triu_indices(task.n_pursuers, 1)
    least = [np.inf]

    def hook(env: Pursuit3D) -> None:
        xy = env.true_state(0)[:n, :2]
        least[0] = min(least[0], float(np.linalg.norm(xy[iu[0]] - xy[iu[1]], axis=-1).min()))

    env = Pursuit3D(task, seed=[seed], sim=SimConfig(safety=name), frame_hook=hook)
    inner, params = env.quads.safety, safety.CbfParams(distance=task.body_diameter + 0.1)
    feasible = [True]

    def watched(pos: np.ndarray, vel: np.ndarray, cmd: np.ndarray) -> np.ndarray:
        g, c, near = safety.half_planes(pos, vel, params)
        feasible[0] &= bool(safety.project_half_planes(cmd, g, c, near)[1].all())
        return inner(pos, vel, cmd)

    if inner is not None:
        env.quads.safety = watched
    env.reset()
    rng = np.random.default_rng(seed)
    while env.active[0]:
        env.step(rng.uniform(-1, 1, (1, n)))
    return least[0], feasible[0]


CROWD_SEEDS = [0, pytest.param(1, marks=pytest.mark.slow), pytest.param(4, marks=pytest.mark.slow)]


@pytest.mark.parametrize("seed", CROWD_SEEDS)
def test_a_random_policy_in_a_crowded_9v9_arena_never_collides_while_feasible(seed):
    least, feasible = _crowd(seed, steps=40)
    assert feasible  # feasible throughout (else the episode would prove nothing)
    assert least > TaskConfig().body_diameter


@pytest.mark.parametrize("seed", [0, pytest.param(1, marks=pytest.mark.slow)])
def test_cbf100_keeps_the_crowded_9v9_arena_apart(seed):
    least, feasible = _crowd(seed, steps=40, name="cbf100")
    assert feasible
    assert least > TaskConfig().body_diameter


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 4])
def test_without_the_layer_the_same_crowded_episodes_collide(seed):
    assert _crowd(seed, steps=40, name="off")[0] < TaskConfig().body_diameter


@given(fleets(max_n=3))
@settings(max_examples=60, deadline=None)
def test_the_filter_on_two_or_three_quads_is_each_quads_projection(fleet):
    """Each quad's filtered command is the nearest point of its half-planes, as SLSQP finds it."""
    pos, vel, cmd = fleet
    g, c, near = safety.half_planes(pos, vel, PARAMS)
    out = FILTER(pos, vel, cmd)
    for i in range(len(pos)):
        rows = near[i]
        if not rows.any():
            assert np.array_equal(out[i], cmd[i])
            continue
        ok, ref = _oracle(cmd[i], g[i][rows], c[i][rows])
        if not ok:
            assert np.array_equal(out[i], [0.0, 0.0])
            continue
        scale = max(1.0, float(np.abs(out[i]).max()))  # a thin wedge puts the point far out
        assert np.all(g[i][rows] @ out[i] - c[i][rows] <= 1e-9 * scale)
        if np.all(g[i][rows] @ ref - c[i][rows] <= 1e-7 * scale):  # SLSQP converged
            assert np.sum((out[i] - cmd[i]) ** 2) <= np.sum((ref - cmd[i]) ** 2) * (1 + 1e-9) + 1e-9
            np.testing.assert_allclose(out[i], ref, atol=1e-4 * scale)


def test_a_thin_wedge_far_out_is_projected_onto_its_corner():
    """Two nearly parallel half-planes of quad 0 (a pair 0.11 m apart, closing): the feasible
    set is a thin wedge whose tip lies 3.6e7 m/s out; the filter returns its corner exactly
    (both constraints tight), where SLSQP stops short of feasibility."""
    pos = np.array([[0.0, 0.0], [5.96046448e-08, -1.09375e-01], [0.0, 1.0]])
    vel = np.array([[0.0, 0.0], [0.8125, 1.0], [0.0, 0.0]])
    g, c, near = safety.half_planes(pos, vel, PARAMS)
    out = FILTER(pos, vel, np.zeros((3, 2)))
    slack = g[0][near[0]] @ out[0] - c[0][near[0]]
    assert out[0, 0] < -3e7 and np.all(np.abs(slack) <= 1e-9 * abs(out[0, 0]))


@pytest.mark.parametrize("name", ["off", "cbf", "cbf100"])
def test_the_3d_summary_names_the_filter(name):
    from mamtp_mj.evaluation.eval3d import evaluate_3d

    task = TaskConfig(max_steps=2)
    out = evaluate_3d(task, lambda obs: np.zeros(obs.shape[:-1]), 1, sim=SimConfig(safety=name),
                      workers=1)
    assert out["safety"] == name
    assert evaluate_3d(task, lambda obs: np.zeros(obs.shape[:-1]), 1, workers=1)["safety"] == \
        safety.DEFAULT


@pytest.mark.parametrize("name", ["cbf", pytest.param("cbf100", marks=pytest.mark.slow)])
def test_episodes_where_the_layer_never_acts_are_those_flown_without_it(name):
    """``safety_steps`` counts the policy steps whose commands the layer changed; an episode
    with none is, record for record, the episode flown with ``off`` (the layer returns the
    commands bit for bit), and ``off`` never counts one."""
    from mamtp_mj.evaluation.eval3d import run_episodes_3d_ids, summarize_3d
    from mamtp_mj.evaluation.scripted import pure_pursuit_policy

    task = TaskConfig(n_pursuers=4, n_evaders=4, relative_speed=0.8, max_steps=60,
                      observe_rates=False)
    policy = pure_pursuit_policy(task)
    runs = {s: run_episodes_3d_ids(task, policy, range(6), seed=1, batch=6,
                                      sim=SimConfig(safety=s)) for s in (name, "off")}
    engaged = [e for e, r in enumerate(runs[name]) if r["safety_steps"] > 0]
    assert 0 < len(engaged) < 6  # both kinds of episode happened
    assert all(r["safety_steps"] == 0 for r in runs["off"])
    for e, r in enumerate(runs[name]):
        if r["safety_steps"] == 0:
            assert r == runs["off"][e]
    assert summarize_3d(runs[name])["safety_engaged_rate"] == len(engaged) / 6


# ---- cbf100: the filter inside the step ----
@given(fleets(), st.floats(0.2, 2.0))
@settings(max_examples=60, deadline=None)
def test_a_changed_command_is_at_most_max_speed_and_an_unchanged_one_is_kept(fleet, vmax):
    pos, vel, cmd = fleet
    bounded = safety.cbf_filter(safety.CbfParams(max_speed=vmax))(pos, vel, cmd)
    free = FILTER(pos, vel, cmd)
    kept = np.all(free == cmd, axis=-1)
    assert np.array_equal(bounded[kept], cmd[kept])  # whatever its speed
    assert np.all(np.linalg.norm(bounded[~kept], axis=-1) <= vmax + 1e-12)
    slow = ~kept & (np.linalg.norm(free, axis=-1) <= vmax)
    assert np.array_equal(bounded[slow], free[slow])


@given(fleets(), st.floats(-3.0, 3.0), st.floats(-3.0, 3.0))
@settings(max_examples=60, deadline=None)
def test_a_pull_enters_the_constraint_as_tau_times_its_acceleration(fleet, ax, ay):
    """u = pull + (v_cmd - v) / tau: a pull p moves every half-plane of quad i by tau n . p."""
    pos, vel, _ = fleet
    pull = np.zeros_like(pos)
    pull[0] = (ax, ay)
    g0, c0, near0 = safety.half_planes(pos, vel, PARAMS)
    g1, c1, near1 = safety.half_planes(pos, vel, PARAMS, pull)
    assert np.array_equal(g0, g1) and np.array_equal(near0, near1)
    shift = PARAMS.tau * np.sum(-g0[0] * pull[0], axis=-1)
    np.testing.assert_allclose((c1 - c0)[0][near0[0]], shift[near0[0]], atol=1e-12)
    np.testing.assert_array_equal(c1[1:], c0[1:])


def _quads(name: str = "cbf100") -> Quadrotors:
    return Quadrotors(TaskConfig(n_pursuers=2, n_evaders=1), 1, "ideal", SimConfig(safety=name))


def test_the_prediction_follows_the_acceleration_of_the_present_tilt():
    """A quad pitched by theta about y in level flight accelerates at g tan(theta) along +x."""
    quads = _quads()
    theta, lead = 0.2, quads.tick_lead
    est = np.zeros((1, 13))
    est[0, 3:7] = [np.cos(theta / 2), 0.0, np.sin(theta / 2), 0.0]  # wxyz about +y
    est[0, 0:2], est[0, 7:9] = (1.0, -2.0), (0.5, 0.25)
    pos, vel = quads._predicted(est)
    acc = quads._gravity * np.tan(theta)
    np.testing.assert_allclose(vel[0], [0.5 + acc * lead, 0.25], atol=1e-12)
    np.testing.assert_allclose(pos[0], [1.0 + 0.5 * lead + 0.5 * acc * lead**2,
                                        -2.0 + 0.25 * lead], atol=1e-12)
    assert lead == 0.12 and _quads("cbf").tick_lead == 0.0


@pytest.mark.parametrize("err, sp, expected", [
    ((0.1, 0.0), (1.0, 0.0), "along"),  # ahead along the set-point: the softer gain
    ((0.0, 0.1), (1.0, 0.0), "across"),
    ((0.5, 0.0), (0.0, 0.0), "clipped"),  # at rest, an error beyond max_ref_error is clipped
])
def test_the_reference_pull_is_the_control_laws(err, sp, expected):
    quads = _quads()
    g = quads.controller.gains
    quads.controller.reset(np.tile(np.r_[0, 0, 1.5, 1, 0, 0, 0, np.zeros(6)], (3, 1)))
    quads.controller._batch.cmd[0, 7:9] = err  # pursuer 0's reference, the quad at 0
    pull = quads._reference_pull(np.zeros((1, 2, 2)), np.array([[sp, sp]], dtype=float))[0, 0]
    kp = g.omega_xy**2
    want = {"along": (g.along_frac * kp * 0.1, 0.0), "across": (0.0, kp * 0.1),
            "clipped": (kp * g.max_ref_error, 0.0)}[expected]
    np.testing.assert_allclose(pull, want, atol=1e-12)


def test_cbf100_over_batched_arenas_flies_each_arena_alone():
    """Two crowded 9v9 arenas (APF off, random turns) flown together with ``cbf100`` give
    each one's true states flown alone (the tick filter is batched over arenas)."""
    task = TaskConfig(n_pursuers=9, n_evaders=9, max_steps=12, apf=False)
    rng = np.random.default_rng(3)
    acts = rng.uniform(-1, 1, (12, 2, 9))
    sim = SimConfig(safety="cbf100")
    both = Pursuit3D(task, seed=[5, 6], sim=sim, num_envs=2)
    both.reset()
    alone = [Pursuit3D(task, seed=[s], sim=sim) for s in (5, 6)]
    for env in alone:
        env.reset()
    engaged = 0
    for t in range(12):
        both.step(acts[t])
        for b, env in enumerate(alone):
            env.step(acts[t, b][None])
            np.testing.assert_allclose(both.true_states()[b], env.true_states()[0], atol=1e-9)
        engaged += int(both.quads._tick_on.any())
    assert engaged > 0  # the tick filter acted


def test_an_arena_that_ends_changes_nothing_for_the_arenas_still_flying():
    """Three crowded 9v9 arenas with ``cbf100``; arena 1 ends after three steps. From then on
    the set-points, the estimate and the tick filter are computed for the live arenas only
    (``Navigator.only_envs``): arenas 0 and 2 fly bit for bit as beside a live arena 1."""
    task = TaskConfig(n_pursuers=9, n_evaders=9, max_steps=12, apf=False)
    acts = np.random.default_rng(4).uniform(-1, 1, (10, 3, 9))
    sim = SimConfig(safety="cbf100")
    runs = [Pursuit3D(task, seed=[5, 6, 7], sim=sim, num_envs=3) for _ in range(2)]
    for env in runs:
        env.reset()
    engaged = 0
    for t in range(10):
        if t == 3:
            runs[1].active[1] = False  # as an episode that ended
        for env in runs:
            env.step(acts[t])
        full, ended = (env.true_states()[[0, 2]] for env in runs)
        assert np.array_equal(full, ended)
        assert np.array_equal(runs[0].navigator.state.reshape(3, 18, 13)[[0, 2]],
                              runs[1].navigator.state.reshape(3, 18, 13)[[0, 2]])
        assert np.array_equal(runs[0].quads.safety_steps[[0, 2]], runs[1].quads.safety_steps[[0, 2]])
        engaged += int(t > 3 and runs[1].quads._tick_on[[0, 2]].any())
    assert engaged > 0 and not runs[1].active[1]  # the filter acted after the end


@pytest.mark.parametrize("name", ["cbf100", "cbf"])  # a lead of 0.12 s, and none
@pytest.mark.parametrize("b, n", [(1, 2), (3, 3)])
def test_the_compiled_tick_inputs_are_numpys_bit_for_bit(name, b, n):
    """tick_compiled against Quadrotors._predicted and _reference_pull on random fleets (errors
    beyond max_ref_error, set-points at rest, slow and fast)."""
    quads = Quadrotors(TaskConfig(n_pursuers=n, n_evaders=1), b, "ideal", SimConfig(safety=name))
    g = quads.controller.gains
    fast = compiled_tick_inputs(quads.tick_lead, quads._gravity, g.max_ref_error, g.omega_xy,
                                g.along_frac)
    assert fast is not None
    rng = np.random.default_rng(7)
    est = rng.normal(size=(b, n, 13))
    est[..., 3:7] /= np.linalg.norm(est[..., 3:7], axis=-1, keepdims=True)
    want = rng.normal(size=(b, n, 2)) * rng.choice([0.0, 0.05, 2.0], size=(b, n, 1))
    quads.controller.reset(np.tile(np.r_[0, 0, 1.5, 1, 0, 0, 0, np.zeros(6)], (b * (n + 1), 1)))
    quads.controller._batch.cmd[:, 7:9] = rng.normal(size=(b * (n + 1), 2))  # references
    ref = quads.controller.reference.reshape(b, -1, 2)[:, :n]
    got = fast(est, ref, want)
    want_out = (*quads._predicted(est), quads._reference_pull(est[..., :2], want))
    for a, w in zip(got, want_out, strict=True):
        assert np.array_equal(a, w) and np.array_equal(np.signbit(a), np.signbit(w))
    assert not np.any(fast(est, None, want)[2])  # no reference yet: no pull
