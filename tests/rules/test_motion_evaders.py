"""Pursuer motion (APF, border, heading), evader paths and target reassignment of the 2D model
(docs/design.md §3 and §5), with hand-derived values and hypothesis properties.

Default task numbers used in the derivations: R = 5 m, R_i = body_diameter = 0.2 m (body radius
0.1 m, so the usable disc has radius 4.9 m), D_cz = 0.14 R = 0.7 m, gamma = 1/2, alpha = 1,
beta = 0.3, v_p = 1.16 m/s, dt = 0.1 s, w_max = pi * 0.1 = pi/10 rad per step.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import mamtp_mj.episode as episode_module
from mamtp_mj.rules.evaders import (
    EVADER_PATHS,
    evader_start,
    evader_step,
    path_radii,
    path_rule,
    repulsive_direction,
)
from mamtp_mj.rules.motion import (
    apf_repulsion,
    clamp_to_arena,
    pursuer_velocity,
    step_heading,
    wrap_angle,
)
from mamtp_mj.sim2d.pursuit2d import Pursuit2D
from mamtp_mj.task import EvaderPath, TaskConfig

TASK = TaskConfig(n_pursuers=3, n_evaders=3)
coords = st.floats(-4.9, 4.9, allow_nan=False)
angles = st.floats(-10.0, 10.0, allow_nan=False)


# ----------------------------------------------------------------------------- APF (Eq. 8)


def test_task_numbers_used_in_the_derivations():
    assert TASK.avoid_radius == pytest.approx(0.7)
    assert TASK.body_diameter == pytest.approx(0.2)
    assert (TASK.apf_gamma, TASK.apf_alpha, TASK.apf_beta) == (0.5, 1.0, 0.3)
    assert TASK.max_turn_per_step == pytest.approx(math.pi / 10)


def test_apf_repulsion_pair_within_dcz_and_third_beyond():
    # p0 = (0, 0), p1 = (0.45, 0): d = 0.45 <= 0.7, weight (0.7 - 0.45) / (0.7 - 0.2) = 0.5;
    # the unit vector from 1 to 0 is (-1, 0), so e_0 = (-0.5, 0) and e_1 = (+0.5, 0).
    # p2 = (0, -0.8): 0.8 m from p0 and sqrt(0.45^2 + 0.8^2) = 0.918 m from p1, both > D_cz,
    # so it neither feels nor exerts any repulsion.
    pos = np.array([[0.0, 0.0], [0.45, 0.0], [0.0, -0.8]])
    e = apf_repulsion(pos, TASK)
    np.testing.assert_allclose(e, [[-0.5, 0.0], [0.5, 0.0], [0.0, 0.0]], atol=1e-12)


def test_apf_repulsion_rotated_pair_and_two_neighbours_sum():
    # pair at 30 degrees: p1 = 0.45 (cos 30, sin 30): e_0 = 0.5 * (-cos 30, -sin 30)
    c, s = math.cos(math.pi / 6), math.sin(math.pi / 6)
    e = apf_repulsion(np.array([[0.0, 0.0], [0.45 * c, 0.45 * s]]), TASK)
    np.testing.assert_allclose(e, [[-0.5 * c, -0.5 * s], [0.5 * c, 0.5 * s]], atol=1e-12)
    # p0 = 0, p1 = (0.45, 0) -> (-0.5, 0); p2 = (0, 0.325): weight (0.7 - 0.325) / 0.5 = 0.75
    # along (0, -1) -> (0, -0.75); e_0 = (-0.5, -0.75)
    e = apf_repulsion(np.array([[0.0, 0.0], [0.45, 0.0], [0.0, 0.325]]), TASK)
    np.testing.assert_allclose(e[0], [-0.5, -0.75], atol=1e-12)


def test_apf_repulsion_exactly_at_dcz_is_zero_and_just_inside_is_small():
    e = apf_repulsion(np.array([[0.0, 0.0], [0.7, 0.0]]), TASK)
    np.testing.assert_array_equal(e, np.zeros((2, 2)))
    # d = 0.69: weight 0.01 / 0.5 = 0.02
    e = apf_repulsion(np.array([[0.0, 0.0], [0.69, 0.0]]), TASK)
    np.testing.assert_allclose(e, [[-0.02, 0.0], [0.02, 0.0]], atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(pos=arrays(np.float64, (2, 4, 2), elements=st.floats(-1.0, 1.0, allow_nan=False)))
def test_apf_repulsion_is_pairwise_antisymmetric(pos):
    # weights are symmetric in (i, j) and the unit vectors antisymmetric: the forces of each
    # environment sum to zero (Newton's third law), and every weight is in [0, D_cz / (D_cz - R_i)]
    e = apf_repulsion(pos, TASK)
    np.testing.assert_allclose(e.sum(axis=-2), 0.0, atol=1e-9)
    bound = 3 * TASK.avoid_radius / (TASK.avoid_radius - TASK.body_diameter)
    assert np.all(np.linalg.norm(e, axis=-1) <= bound + 1e-9)


# ------------------------------------------------------------------- velocity (Eq. 9, 10)


def test_velocity_without_apf_is_the_unicycle_heading():
    task = TASK.replace(n_pursuers=2, apf=False)
    pos = np.array([[0.0, 0.0], [0.45, 0.0]])  # close pair: no APF means no repulsion either
    heading = np.array([0.3, -2.0])
    v = pursuer_velocity(pos, heading, np.array([[3.0, 3.0], [-1.0, 2.0]]), task)
    expected = 1.16 * np.stack([np.cos(heading), np.sin(heading)], -1)
    np.testing.assert_allclose(v, expected, rtol=0, atol=1e-15)


def test_velocity_with_apf_by_hand():
    task = TASK.replace(n_pursuers=2, n_evaders=2)
    pos = np.array([[0.0, 0.0], [0.45, 0.0]])  # e_01 = (-0.5, 0), e_10 = (+0.5, 0)
    heading = np.array([0.0, math.pi / 2])  # A_q: (1, 0) and (0, 1)
    # pursuer 0 target (0, 2): e_T = (0, 1);
    #   0.5 (1, 0) + 1 (-0.5, 0) + 0.3 (0, 1) = (0, 0.3) -> unit (0, 1)
    # pursuer 1 target (0.45, 0) + 2.5 (0.6, 0.8) = (1.95, 2.0): e_T = (0.6, 0.8);
    #   0.5 (0, 1) + (0.5, 0) + 0.3 (0.6, 0.8) = (0.68, 0.74), norm sqrt(1.01)
    target = np.array([[0.0, 2.0], [1.95, 2.0]])
    v = pursuer_velocity(pos, heading, target, task)
    expected = 1.16 * np.array([[0.0, 1.0], [0.68 / math.sqrt(1.01), 0.74 / math.sqrt(1.01)]])
    np.testing.assert_allclose(v, expected, atol=1e-12)
    # without a target pursuer 1 drops e_T: 0.5 (0, 1) + (0.5, 0) -> (1, 1) / sqrt 2
    v = pursuer_velocity(pos, heading, target, task, has_target=np.array([True, False]))
    np.testing.assert_allclose(v[1], 1.16 * np.array([1.0, 1.0]) / math.sqrt(2), atol=1e-12)
    np.testing.assert_allclose(v[0], expected[0], atol=1e-12)


def test_repulsion_at_other_positions_changes_only_e_ij_by_hand():
    # pursuers 1.0 m apart (beyond D_cz) feel no repulsion: pursuer 0 flies its heading (0, 1).
    # Repelled from predicted positions 0.5 m apart: weight (0.7 - 0.5) / 0.5 = 0.4, so
    # 0.5 (0, 1) + 0.4 (-1, 0) = (-0.4, 0.5), unit (-0.4, 0.5) / sqrt(0.41). No target term.
    task = TASK.replace(n_pursuers=2, n_evaders=2)
    pos = np.array([[0.0, 0.0], [1.0, 0.0]])
    heading = np.array([math.pi / 2, math.pi])
    no_target = np.array([False, False])
    v = pursuer_velocity(pos, heading, np.zeros((2, 2)), task, no_target)
    np.testing.assert_allclose(v[0], [0.0, 1.16], atol=1e-12)
    np.testing.assert_array_equal(
        pursuer_velocity(pos, heading, np.zeros((2, 2)), task, no_target, repulse_pos=pos), v)
    ahead = np.array([[0.25, 0.0], [0.75, 0.0]])
    v = pursuer_velocity(pos, heading, np.zeros((2, 2)), task, no_target, repulse_pos=ahead)
    np.testing.assert_allclose(v[0], 1.16 * np.array([-0.4, 0.5]) / math.sqrt(0.41), atol=1e-12)
    # the target term still points from the pursuer's own position, not the predicted one
    target = np.array([[0.0, 2.0], [0.0, 2.0]])
    v_t = pursuer_velocity(pos, heading, target, task, repulse_pos=ahead)
    # 0.5 (0, 1) + 0.4 (-1, 0) + 0.3 (0, 1) = (-0.4, 0.8)
    np.testing.assert_allclose(v_t[0], 1.16 * np.array([-0.4, 0.8]) / math.sqrt(0.8), atol=1e-12)


def test_velocity_degenerate_tie_falls_back_on_the_heading():
    # pursuer 0 at 0 heading 0 with no target: 0.5 (1, 0) + (-0.5, 0) = 0 (up to rounding);
    # the direction is then the heading, at full speed
    task = TASK.replace(n_pursuers=2, n_evaders=2)
    pos = np.array([[0.0, 0.0], [0.45, 0.0]])
    v = pursuer_velocity(pos, np.array([0.0, 0.0]), np.zeros((2, 2)), task,
                         has_target=np.array([False, False]))
    np.testing.assert_allclose(v[0], [1.16, 0.0], atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(
    pos=arrays(np.float64, (2, 4, 2), elements=st.floats(-1.5, 1.5, allow_nan=False)),
    heading=arrays(np.float64, (2, 4), elements=angles),
    target=arrays(np.float64, (2, 4, 2), elements=coords),
    has_target=arrays(np.bool_, (2, 4)),
    apf=st.booleans(),
    speed=st.floats(0.1, 10.0),
)
def test_speed_is_exactly_pursuer_speed(pos, heading, target, has_target, apf, speed):
    task = TASK.replace(n_pursuers=4, apf=apf, pursuer_speed=speed)
    v = pursuer_velocity(pos, heading, target, task, has_target=has_target)
    np.testing.assert_allclose(np.linalg.norm(v, axis=-1), speed, rtol=1e-12)


# ----------------------------------------------------------------------- border, heading


def test_clamp_to_arena_projects_outside_points_and_keeps_inside_ones():
    # (6, 8) has radius 10 > 4.9: projected to 4.9 (0.6, 0.8) = (2.94, 3.92)
    pos = np.array([[6.0, 8.0], [1.0, -2.0], [4.9, 0.0], [0.0, -4.95]])
    out = clamp_to_arena(pos, TASK)
    np.testing.assert_allclose(out[0], [2.94, 3.92], atol=1e-12)
    np.testing.assert_array_equal(out[1:3], pos[1:3])  # inside and on the limit: untouched
    np.testing.assert_allclose(out[3], [0.0, -4.9], atol=1e-12)


@settings(max_examples=50, deadline=None)
@given(pos=arrays(np.float64, (5, 2), elements=st.floats(-20.0, 20.0, allow_nan=False)))
def test_clamp_to_arena_is_a_radial_projection(pos):
    out = clamp_to_arena(pos, TASK)
    r, r_out = np.linalg.norm(pos, axis=-1), np.linalg.norm(out, axis=-1)
    inside = r <= 4.9
    np.testing.assert_array_equal(out[inside], pos[inside])
    np.testing.assert_allclose(r_out[~inside], 4.9, rtol=1e-12)
    # same direction: the cross product vanishes and the dot product is positive
    cross = pos[:, 0] * out[:, 1] - pos[:, 1] * out[:, 0]
    np.testing.assert_allclose(cross, 0.0, atol=1e-9)
    assert np.all(np.sum(pos * out, axis=-1)[~inside] > 0)


def test_step_heading_hand_cases():
    w = math.pi / 10
    heading = np.array([0.0, math.pi - 0.1, -math.pi + 0.1, 1.0, 1.0])
    action = np.array([0.5, 1.0, -1.0, 5.0, -7.0])
    # 0 + 0.5 w; pi - 0.1 + w wraps to -pi + w - 0.1; -pi + 0.1 - w wraps to pi - w + 0.1;
    # actions 5 and -7 clip to +1 and -1
    expected = [0.5 * w, -math.pi + w - 0.1, math.pi - w + 0.1, 1.0 + w, 1.0 - w]
    np.testing.assert_allclose(step_heading(heading, action, TASK), expected, atol=1e-12)
    # -pi itself is written as +pi
    assert step_heading(np.array([-math.pi + w]), np.array([-1.0]), TASK)[0] == math.pi


@settings(max_examples=80, deadline=None)
@given(heading=arrays(np.float64, 6, elements=angles),
       action=arrays(np.float64, 6, elements=st.floats(-5.0, 5.0, allow_nan=False)))
def test_step_heading_wraps_and_clips(heading, action):
    out = step_heading(heading, action, TASK)
    assert np.all(out > -math.pi) and np.all(out <= math.pi)
    change = wrap_angle(out - heading)
    np.testing.assert_allclose(change, np.clip(action, -1, 1) * TASK.max_turn_per_step,
                               atol=1e-9)


# ------------------------------------------------------------------- evader paths (Eq. 4)


def test_repulsive_direction_by_hand():
    # R = 5. Evader (1, 0) m -> e = (0.2, 0); pursuer (1, -1) m -> (0.2, -0.2).
    # Pursuer term: diff (0, 0.2), d^2 = 0.04 -> (0, 5).
    # Border: |e| = 0.2, d_w = 0.8, unit inward (-1, 0): eta (-1, 0) / 0.8 = eta (-1.25, 0).
    # eta = 1: (-1.25, 5) = 1.25 (-1, 4) -> (-1, 4) / sqrt 17
    # eta = 2: (-2.5, 5) = 2.5 (-1, 2)  -> (-1, 2) / sqrt 5
    e_pos = np.array([[1.0, 0.0], [1.0, 0.0]])
    p_pos = np.array([[1.0, -1.0]])
    d = repulsive_direction(e_pos, p_pos, np.array([1.0, 2.0]), TASK)
    np.testing.assert_allclose(d[0], np.array([-1.0, 4.0]) / math.sqrt(17), atol=1e-12)
    np.testing.assert_allclose(d[1], np.array([-1.0, 2.0]) / math.sqrt(5), atol=1e-12)


def test_repulsive_direction_two_pursuers_by_hand():
    # evader at 0 (no border term: |e| = 0 gives a zero inward vector); pursuers at (1, 0) m and
    # (0, 2) m -> (0.2, 0) and (0, 0.4): (-0.2, 0) / 0.04 + (0, -0.4) / 0.16 = (-5, -2.5)
    # -> (-2, -1) / sqrt 5
    d = repulsive_direction(np.zeros((1, 2)), np.array([[1.0, 0.0], [0.0, 2.0]]),
                            np.array([1.0]), TASK)
    np.testing.assert_allclose(d[0], np.array([-2.0, -1.0]) / math.sqrt(5), atol=1e-12)


@settings(max_examples=50, deadline=None)
@given(radius=arrays(np.float64, (2, 3), elements=st.floats(0.1, 4.89)),
       angle=arrays(np.float64, (2, 3), elements=st.floats(-math.pi, math.pi)),
       p_pos=arrays(np.float64, (2, 4, 2), elements=coords),
       eta=arrays(np.float64, (2, 3), elements=st.floats(0.5, 1.5)))
def test_repulsive_direction_is_a_unit_vector(radius, angle, p_pos, eta):
    # away from the centre (where the border term vanishes) and from the pursuers (where the
    # field is singular) the force is nonzero, and its direction has unit length
    e_pos = radius[..., None] * np.stack([np.cos(angle), np.sin(angle)], -1)
    assume(np.min(np.linalg.norm(e_pos[:, :, None] - p_pos[:, None], axis=-1)) > 0.01)
    d = repulsive_direction(e_pos, p_pos, eta, TASK)
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0, rtol=1e-9)


@settings(max_examples=50, deadline=None)
@given(angle=arrays(np.float64, 3, elements=st.floats(-math.pi, math.pi)),
       p_pos=arrays(np.float64, (3, 2), elements=st.floats(-1.2, 1.2, allow_nan=False)),
       eta=arrays(np.float64, 3, elements=st.floats(0.5, 1.5)))
def test_evader_near_border_far_from_pursuers_is_pushed_inward(angle, p_pos, eta):
    # evaders at 0.97 R, pursuers within |p| <= 1.7 m = 0.34 R: each pursuer term is at most
    # 1 / (0.97 - 0.34) = 1.6 in normalized length (4.8 for three), the border term at least
    # 0.5 / 0.03 = 16.7 inward, so the radial component of the direction is negative
    e_pos = 0.97 * 5.0 * np.stack([np.cos(angle), np.sin(angle)], -1)
    d = repulsive_direction(e_pos, p_pos, eta, TASK)
    assert np.all(np.sum(d * e_pos, axis=-1) < 0)


def test_path_radii():
    circle = TASK.replace(evader_path="circle", n_evaders=4)
    np.testing.assert_allclose(path_radii(circle), [4.5] * 4)  # 0.9 R
    conc = TASK.replace(evader_path="concentric", n_evaders=5)
    np.testing.assert_allclose(path_radii(conc), [2.5, 3.0, 3.5, 4.0, 4.5])  # 0.5 R .. 0.9 R
    one = TASK.replace(evader_path="concentric", n_evaders=1)
    np.testing.assert_allclose(path_radii(one), [4.5])


@settings(max_examples=50, deadline=None)
@given(path=st.sampled_from(["circle", "concentric"]), m=st.integers(1, 5),
       sign=st.sampled_from([1, -1]), rel=st.floats(0.1, 3.0),
       angle=arrays(np.float64, 5, elements=st.floats(-math.pi, math.pi)))
def test_circle_paths_keep_radius_and_move_one_arc_step(path, m, sign, rel, angle):
    task = TASK.replace(evader_path=path, n_evaders=m, evader_turn_sign=sign,
                        relative_speed=rel)
    radii = path_radii(task)
    a0 = angle[:m]
    e0 = (radii[:, None] * np.stack([np.cos(a0), np.sin(a0)], -1))[None]  # [1, m, 2]
    p = np.zeros((1, 3, 2))
    e1 = evader_step(e0, np.ones((1, m), bool), p, np.ones((1, m)), task)
    np.testing.assert_allclose(np.linalg.norm(e1, axis=-1)[0], radii, rtol=1e-12)
    # signed angle advanced = sign * v_e dt / r: an arc of length v_e dt in the sign direction
    turned = wrap_angle(np.arctan2(e1[0, :, 1], e1[0, :, 0]) - a0)
    np.testing.assert_allclose(turned, sign * 1.16 * rel * 0.1 / radii, atol=1e-9)


def test_circle_step_by_hand():
    # r = 4.5 m, v_e dt = 1.16 * 0.1 = 0.116 m: from angle 0 to 0.116 / 4.5 rad,
    # clockwise to -0.116 / 4.5
    for sign in (1, -1):
        task = TASK.replace(evader_path="circle", n_evaders=1, evader_turn_sign=sign)
        e1 = evader_step(np.array([[4.5, 0.0]]), np.array([True]), np.zeros((3, 2)),
                         np.ones(1), task)
        a = sign * 0.116 / 4.5
        np.testing.assert_allclose(e1[0], [4.5 * math.cos(a), 4.5 * math.sin(a)], atol=1e-12)


def test_repulsive_step_by_hand_and_border_crossing_stays():
    task = TASK.replace(n_evaders=2)
    # evader 0 at (1, 0) with the pursuer at (1, -1), eta 1: moves 0.116 m along (-1, 4)/sqrt 17.
    # evader 1 at (4.85, 0) with eta 0 and a pursuer at (4, 0): direction (1, 0) (the second
    # pursuer at (1, -1) only tilts it: computed below), 4.85 + 0.116 > 4.9 -> stays put
    e0 = np.array([[1.0, 0.0], [4.85, 0.0]])
    p = np.array([[1.0, -1.0], [4.0, 0.0]])
    eta = np.array([1.0, 0.0])
    e1 = evader_step(e0, np.array([True, True]), p, eta, task)
    d0 = repulsive_direction(e0, p, eta, task)[0]
    np.testing.assert_allclose(e1[0], e0[0] + 0.116 * d0, atol=1e-12)
    np.testing.assert_array_equal(e1[1], e0[1])
    # with only the first pursuer the first evader's direction is the hand one
    d = repulsive_direction(e0[:1], p[:1], eta[:1], task)[0]
    np.testing.assert_allclose(d, np.array([-1.0, 4.0]) / math.sqrt(17), atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(path=st.sampled_from(["circle", "concentric", "repulsive"]),
       e_pos=arrays(np.float64, (2, 3, 2), elements=st.floats(-3.4, 3.4, allow_nan=False)),
       p_pos=arrays(np.float64, (2, 3, 2), elements=coords),
       alive=arrays(np.bool_, (2, 3)))
def test_captured_evaders_do_not_move(path, e_pos, p_pos, alive):
    task = TASK.replace(evader_path=path)
    e1 = evader_step(e_pos, alive, p_pos, np.ones((2, 3)), task)
    np.testing.assert_array_equal(e1[~alive], e_pos[~alive])
    limit = 4.9 + 1e-9
    assert np.all(np.linalg.norm(e1, axis=-1)[alive] <= limit)


@settings(max_examples=30, deadline=None)
@given(path=st.sampled_from(["circle", "concentric", "repulsive"]), m=st.integers(1, 6),
       seed=st.integers(0, 2**31))
def test_evader_start(path, m, seed):
    task = TASK.replace(evader_path=path, n_evaders=m)
    pos, eta = evader_start(task, np.random.default_rng(seed))
    assert pos.shape == (m, 2) and eta.shape == (m,)
    r = np.linalg.norm(pos, axis=-1)
    if path == "repulsive":
        assert np.all(r >= 4.0 - 1e-12) and np.all(r <= 4.9 + 1e-12)
    else:
        np.testing.assert_allclose(r, path_radii(task), rtol=1e-12)
    assert np.all(eta >= task.eta_min) and np.all(eta <= task.eta_max)


# ------------------------------------------------------------------ reassignment (docs/design.md §5)


class CountingAllocate:
    """Wraps the real ``allocate``, recording the env step count at every call."""

    def __init__(self, monkeypatch, env_ref):
        self.real = episode_module.allocate
        self.env_ref = env_ref
        self.calls: list[int] = []
        self.last: np.ndarray | None = None
        monkeypatch.setattr(episode_module, "allocate", self)

    def __call__(self, *args, **kwargs):
        env = self.env_ref[0]
        self.calls.append(-1 if env is None else int(env.steps[0]))
        self.last = self.real(*args, **kwargs)
        return self.last


@pytest.mark.parametrize("k", [1, 3, 7])
def test_reassignment_every_k_steps_absent_captures(monkeypatch, k):
    # circle evaders stay at r = 4.5 m; pursuers start within 1.75 m and move 0.116 m per step, so
    # a capture (within 0.35 m, i.e. reaching r >= 4.15 m) needs at least 21 steps: none in 20
    task = TASK.replace(evader_path="circle", reassign_every=k, allocation="policy2",
                        relative_speed=0.5)
    ref: list = [None]
    counter = CountingAllocate(monkeypatch, ref)
    env = Pursuit2D(task, num_envs=1, seed=5, auto_reset=False)
    ref[0] = env
    env.reset()
    assert counter.calls == [0]  # at reset (steps counter already 0)
    rng = np.random.default_rng(0)
    for t in range(1, 21):
        _, _, term, trunc, info = env.step(rng.uniform(-1, 1, size=(1, 3)))
        assert info["captures"][0] == 0 and not term[0] and not trunc[0]
        assert info["reassignments"][0] == t // k
        np.testing.assert_array_equal(info["assignment"], counter.last)
    assert counter.calls == [0] + list(range(k, 21, k))


def _place(env, p_pos, p_head, e_pos):
    env.p_pos[0] = p_pos
    env.p_head[0] = p_head
    env.e_pos[0] = e_pos
    env.e_alive[0] = True
    env.assignment[0] = 0


def test_capture_reassigns_at_once(monkeypatch):
    # as in test_pursuit2d: the pursuer flies from (4.2, -0.4) to (4.2, 0.4), passing 0.3 m from
    # evader 0 at (4.5, 0) mid-step (< D_cap = 0.35 m); K = 100 so only the capture reassigns
    task = TaskConfig(n_pursuers=1, n_evaders=2, apf=False, pursuer_speed=8.0,
                      evader_path="circle", relative_speed=0.01, reassign_every=100)
    ref: list = [None]
    counter = CountingAllocate(monkeypatch, ref)
    env = Pursuit2D(task, num_envs=1, seed=0, auto_reset=False)
    ref[0] = env
    env.reset()
    _place(env, [[4.2, -0.4]], [np.pi / 2], [[4.5, 0.0], [-4.5, 0.0]])
    _, _, terminated, _, info = env.step(np.zeros((1, 1)))
    assert info["captures"][0] == 1 and not terminated[0]
    assert counter.calls == [0, 1]
    assert info["reassignments"][0] == 1
    assert env.assignment[0, 0] == 1 and info["assignment"][0, 0] == 1
    # the following step (no capture, not a multiple of K) does not reassign
    _, _, _, _, info = env.step(np.zeros((1, 1)))
    assert counter.calls == [0, 1] and info["reassignments"][0] == 1


def test_capture_on_a_kth_step_counts_one_reassignment(monkeypatch):
    task = TaskConfig(n_pursuers=1, n_evaders=2, apf=False, pursuer_speed=8.0,
                      evader_path="circle", relative_speed=0.01, reassign_every=1)
    ref: list = [None]
    counter = CountingAllocate(monkeypatch, ref)
    env = Pursuit2D(task, num_envs=1, seed=0, auto_reset=False)
    ref[0] = env
    env.reset()
    _place(env, [[4.2, -0.4]], [np.pi / 2], [[4.5, 0.0], [-4.5, 0.0]])
    _, _, _, _, info = env.step(np.zeros((1, 1)))
    assert counter.calls == [0, 1] and info["reassignments"][0] == 1


@pytest.mark.parametrize("strategy", ["policy1", "policy2", "policy3", "policy3-sample"])
@pytest.mark.parametrize("team", [(2, 4), (4, 2), (3, 3)])
def test_captured_targets_are_never_assigned(strategy, team):
    n, m = team
    task = TaskConfig(n_pursuers=n, n_evaders=m, allocation=strategy, relative_speed=0.3,
                      max_steps=300, policy3_samples=30)
    env = Pursuit2D(task, num_envs=4, seed=3, auto_reset=False)
    obs = env.reset()
    captured_some = False
    for _ in range(300):
        # steer toward the assigned target: obs[..., 7] is alpha_iT / pi, w_max = pi / 10
        obs, _, _, _, info = env.step(np.clip(10.0 * obs[..., 7], -1.0, 1.0))
        asg = info["assignment"]
        for b in np.flatnonzero(env.active & env.e_alive.any(axis=1)):
            assert np.all(env.e_alive[b, asg[b]])
        captured_some |= bool((~env.e_alive[env.active]).any())
        if not env.active.any():
            break
    assert captured_some  # the check above was exercised with captured targets present


def test_every_evader_path_has_exactly_one_registry_entry():
    assert set(EVADER_PATHS) == set(EvaderPath)


def test_an_unknown_evader_path_is_one_line_naming_it():
    with pytest.raises(ValueError, match=r"unknown evader_path 'spiral'; expected one of") as info:
        path_rule("spiral")
    assert "\n" not in str(info.value)


def test_a_path_without_a_registry_entry_is_refused_not_run_as_a_circle(monkeypatch):
    """Dispatch is exhaustive: a path missing from the registry is an error, never the circle
    path (the old ``else``)."""
    monkeypatch.delitem(EVADER_PATHS, EvaderPath.CONCENTRIC)
    task = TASK.replace(evader_path="concentric", n_evaders=2)
    with pytest.raises(ValueError, match=r"unknown evader_path 'concentric'"):
        evader_step(np.zeros((2, 2)), np.ones(2, bool), np.ones((3, 2)), np.ones(2), task)


def test_a_repulsive_task_has_no_path_circle():
    with pytest.raises(ValueError, match=r"evader_path 'repulsive' has no circle"):
        path_radii(TASK.replace(evader_path="repulsive"))
