"""The IMU noise in C (mamtp_mj.sim3d.noise_compiled): numpy's block bit for bit, and a suite's
measurements the same with and without the compiled block and addition."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mamtp_mj.sim3d import sensors
from mamtp_mj.sim3d.sensors import SensorSuite, TrueState, sensor_preset


def _numpy_block(z, walk, white, bias):
    run = np.cumsum(z[:, :, 6:] * walk, axis=0) + bias
    return run[-1], run, z[:, :, :6] * white + run


@given(st.integers(1, 40), st.integers(1, 7), st.integers(0, 2**31))
@settings(max_examples=60, deadline=None)
def test_the_compiled_noise_block_is_numpys_bit_for_bit(t, n, seed):
    fill = sensors._noise_block()
    assert fill is not None
    rng = np.random.default_rng(seed)
    z = rng.standard_normal((t, n, 12))
    z[0, 0, 6] = -0.0  # a signed zero where the running sum starts
    walk, white = rng.uniform(0, 1e-3, 6), rng.uniform(0, 0.1, 6)
    bias = rng.normal(size=(n, 6)) * 0.01
    want = _numpy_block(z, walk, white, bias)
    got = (bias.copy(), np.empty((t, n, 6)), np.empty((t, n, 6)))
    fill(z, walk, white, *got)
    for a, b in zip(got, want, strict=True):
        assert np.array_equal(a, b) and np.array_equal(np.signbit(a), np.signbit(b))


@pytest.mark.parametrize("numpy_parts", [("_noise_block",), ("_noise_add",),
                                         ("_noise_block", "_noise_add")])
def test_a_suite_measures_the_same_with_numpy(monkeypatch, numpy_parts):
    """Two environments, 600 ticks (three blocks of noise), one restarted midway (the
    schedules part): the same measurements with numpy's block or addition or both."""
    rng = np.random.default_rng(1)
    truths = [TrueState(*(rng.normal(size=(6, 3)) for _ in range(3)), rng.normal(size=(6, 3)),
                        rng.normal(size=(6, 3))) for _ in range(600)]

    def measure():
        suite = SensorSuite(sensor_preset("rtk"), 3, [4, 5], num_envs=2)
        out = []
        for i, truth in enumerate(truths):
            if i == 300:
                suite.reset([9], [1])
            out.append(suite.sample(truth).imu)
        return out

    compiled = measure()
    for name in numpy_parts:
        monkeypatch.setattr(sensors, name, lambda: None)
    assert all(np.array_equal(a, b) for a, b in zip(compiled, measure(), strict=True))
