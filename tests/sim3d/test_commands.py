"""The command chain (mamtp_mj.sim3d.commands): the border braking's invariant, and the
compiled braking and set-points (commands_compiled) against the numpy versions, bit for bit."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from mamtp_mj.sim3d.commands import CommandChain
from mamtp_mj.sim3d.commands_compiled import compiled_brake
from mamtp_mj.task import TaskConfig

TASK = TaskConfig()
CHAIN = CommandChain(TASK, border_brake=4.0, border_lag=0.2, turn_ff_tau=0.25, evader_ff_tau=0.0)
LIMIT = TASK.arena_radius - TASK.body_radius


@st.composite
def quads(draw):
    """Positions anywhere in and somewhat beyond the arena (some at the centre), velocities."""
    n, seed = draw(st.integers(1, 40)), draw(st.integers(0, 2**31))
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-1.1, 1.1, (n, 2)) * TASK.arena_radius
    if draw(st.booleans()):
        xy[0] = 0.0  # the centre: no outward direction
    return xy, rng.normal(0.0, 2.0, (n, 2)), rng.normal(0.0, 2.0, (n, 2))


@given(quads())
@settings(max_examples=150, deadline=None)
def test_the_compiled_braking_is_the_numpy_braking_bit_for_bit(q):
    xy, now, vel = q
    fast = compiled_brake(LIMIT, CHAIN.border_lag, CHAIN.border_brake)
    assert fast is not None and CHAIN._brake is not None
    want = CHAIN.brake_at_border(xy, now, vel)
    got = fast(xy, now, vel)
    assert np.array_equal(got, want) and np.array_equal(np.signbit(got), np.signbit(want))


@given(quads())
@settings(max_examples=100, deadline=None)
def test_braking_caps_only_the_outward_speed_at_what_the_room_allows(q):
    xy, now, vel = q
    out = CHAIN.brake_at_border(xy, now, vel)
    r = np.linalg.norm(xy, axis=1)
    radial = xy / np.maximum(r, 1e-9)[:, None]
    room = np.maximum(LIMIT - r - np.maximum(np.sum(now * radial, 1), 0.0) * 0.2, 0.0)
    assert np.all(np.sum(out * radial, axis=1) <= np.sqrt(2 * 4.0 * room) + 1e-12)
    tangent = np.stack([-radial[:, 1], radial[:, 0]], axis=1)
    np.testing.assert_allclose(np.sum(out * tangent, 1), np.sum(vel * tangent, 1), atol=1e-12)
    inward = np.sum(vel * radial, axis=1) <= 0.0
    assert np.array_equal(out[inward], vel[inward])  # never touched when not going out


@given(st.integers(1, 3), st.integers(1, 4), st.integers(1, 4), st.integers(0, 2**31),
       st.floats(-0.2, 1.2), st.booleans())
@settings(max_examples=80, deadline=None)
def test_the_compiled_setpoints_are_the_numpy_setpoints_bit_for_bit(b, n, m, seed, frac, some):
    """Two steps of a chain over b environments: every field of every call, the whole fleet's
    and some environments' (``envs``), as numpy computes it."""
    task = TaskConfig(n_pursuers=n, n_evaders=m)
    rng = np.random.default_rng(seed)
    chains = [CommandChain(task, 4.0, 0.2, 0.25, 0.1, num_envs=b) for _ in range(2)]
    assert chains[0]._fused is not None
    chains[1]._fused = None
    envs = np.sort(rng.choice(b, size=int(rng.integers(1, b + 1)), replace=False)) if some \
        else None
    for _ in range(2):
        step = (rng.uniform(-4, 4, (b, n)), rng.uniform(-4, 4, (b, n)),
                rng.normal(0, 1, (b, n, 2)), rng.normal(0, 1, (b, m, 2)))
        est = (rng.uniform(-6, 6, (b * (n + m), 2)), rng.normal(0, 2, (b * (n + m), 2)),
               rng.uniform(-3, 3, (b, m)))
        got, want = [], []
        for chain, out in zip(chains, (got, want), strict=True):
            chain.begin_step(*step)
            out += [np.copy(a) for a in chain.setpoints(frac, *est, envs)]
        for a, w in zip(got, want, strict=True):
            assert np.array_equal(a, w) and np.array_equal(np.signbit(a), np.signbit(w))
