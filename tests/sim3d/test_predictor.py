"""The estimator's output predictor in C (mamtp_mj.sim3d.predictor_compiled): numpy's
predictor bit for bit, on random states and in a batched flight."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mamtp_mj.sim3d import estimator
from mamtp_mj.sim3d.sensors import quat_to_mat, quat_yaw
from mamtp_mj.task import TaskConfig


def _states(rng: np.random.Generator, n: int) -> tuple[np.ndarray, ...]:
    quat = rng.normal(size=(n, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    return (rng.normal(size=(n, 6)) * 5, rng.normal(size=(n, 6)) * 0.2, quat_to_mat(quat),
            (quat @ estimator._QVEC).reshape(-1, 4, 3), np.array([0.0, 0.0, -9.81]),
            rng.uniform(-5, 5, (n, 3)), rng.normal(size=(n, 3)) * 2, quat,
            rng.normal(size=(n, 3)))


@given(st.integers(1, 60), st.integers(0, 2**31), st.booleans(), st.booleans())
@settings(max_examples=120, deadline=None)
def test_the_compiled_predictor_is_numpys_bit_for_bit(n, seed, per_quad_k, some_rows):
    fast = estimator._fast_predictor()
    assert fast is not None  # numpy's OpenBLAS found, the kernel built and checked
    rng = np.random.default_rng(seed)
    arrays = _states(rng, n)
    k = rng.integers(1, 6, n) if per_quad_k else int(rng.integers(1, 6))
    rows = rng.permutation(n)[: rng.integers(1, n + 1)].astype(np.int64) if some_rows else None
    got = fast(k, 0.002, rows, arrays)
    want = estimator.predicted_numpy(k, 0.002, slice(None) if rows is None else rows, *arrays)
    assert np.array_equal(got, want) and np.array_equal(np.signbit(got), np.signbit(want))


@given(st.integers(1, 12), st.integers(1, 6), st.integers(0, 2**31), st.booleans())
@settings(max_examples=80, deadline=None)
def test_the_compiled_predictor_counts_per_environment(num_envs, per_env, seed, some_rows):
    """Counts per environment (some 0: just reset, the state as it is), as the estimator
    passes them."""
    n = num_envs * per_env
    rng = np.random.default_rng(seed)
    arrays = _states(rng, n)
    k = rng.integers(0, 6, num_envs)
    rows = rng.permutation(n)[: rng.integers(1, n + 1)].astype(np.int64) if some_rows else None
    got = estimator._fast_predictor()(k, 0.002, rows, arrays, per_env)
    want = _numpy_as_kernel(k, 0.002, rows, arrays, per_env)
    assert np.array_equal(got, want) and np.array_equal(np.signbit(got), np.signbit(want))


def _numpy_as_kernel(k, dt, rows, arrays, per_env=1):
    """The kernel's contract in numpy: k per ``per_env`` quads, 0 giving the state as it is."""
    sel = slice(None) if rows is None else rows
    if isinstance(k, int):
        return estimator.predicted_numpy(k, dt, sel, *arrays)
    k = np.repeat(k, per_env)
    out = estimator.predicted_numpy(np.maximum(k, 1), dt, slice(None), *arrays)
    raw = np.concatenate([arrays[5], arrays[7], arrays[6], arrays[8] - arrays[1][:, 0:3]], 1)
    out[k == 0] = raw[k == 0]
    return out[sel]


def test_a_kernel_one_ulp_off_is_refused_by_the_check():
    def off_by_one_ulp(k, dt, rows, arrays):
        out = _numpy_as_kernel(k, dt, rows, arrays)
        out[-1, 3] = np.nextafter(out[-1, 3], np.inf)
        return out

    assert estimator._agrees_with_numpy(_numpy_as_kernel)
    assert not estimator._agrees_with_numpy(off_by_one_ulp)


@pytest.mark.slow
def test_a_batched_flight_is_the_same_with_the_numpy_predictor(monkeypatch, fly_three_arenas):
    """Three 3v3 arenas, eight policy steps of random commands: the estimate and the true
    states after every step are those flown with numpy's predictor."""
    acts = np.random.default_rng(2).uniform(-1, 1, (8, 3, TaskConfig().n_pursuers))

    def record(env):
        return [env.true_states(), env.navigator.state.copy()]

    compiled = fly_three_arenas(acts, record)
    monkeypatch.setattr(estimator, "_fast_predictor", lambda: None)
    for a, b in zip(compiled, fly_three_arenas(acts, record), strict=True):
        assert np.array_equal(a, b)


@given(st.integers(1, 60), st.integers(0, 2**31))
@settings(max_examples=80, deadline=None)
def test_the_compiled_headings_are_numpys_bit_for_bit(n, seed):
    fast = estimator._fast_yaw()
    assert fast is not None
    rng = np.random.default_rng(seed)
    state = rng.normal(size=(n, 13))
    state[0, 3:7] = [0.0, -0.0, 0.0, -0.0]  # signed zeros into arctan2
    rows = rng.permutation(n)[: rng.integers(1, n + 1)].astype(np.int64)
    got, want = fast(state, rows), quat_yaw(state[rows, 3:7])
    assert np.array_equal(got, want) and np.array_equal(np.signbit(got), np.signbit(want))
