"""The command chain's border braking (:meth:`CommandChain.brake_at_border`) in one C call.

At 500 Hz over every quad of B arenas the numpy version costs a dozen array operations per
call, most of it their overhead. This is the same arithmetic, operation for operation (no
contraction into fused multiply-adds), so it gives numpy's result bit for bit (tested); where
it cannot be compiled, :func:`compiled_brake` returns None and the numpy version runs.
"""

from __future__ import annotations

import ctypes
from collections.abc import Callable

import numpy as np

from mamtp_mj.sim3d.exact_kernel import exact_kernel

_SOURCE = r"""
/* rows q < n of xy, vel_now, vel [n, 2] -> out [n, 2]; prm: limit, lag, brake */
void mamtp_brake(int n, const double* xy, const double* vel_now, const double* vel,
                 const double* prm, double* out) {
  double limit = prm[0], lag = prm[1], two_a = 2.0 * prm[2];
  for (int q = 0; q < n; q++) {
    double x0 = xy[2 * q], x1 = xy[2 * q + 1];
    double r = sqrt(x0 * x0 + x1 * x1), rr = np_max(r, 1e-9);
    double o0 = x0 / rr, o1 = x1 / rr;
    double v0 = vel[2 * q], v1 = vel[2 * q + 1];
    double v_out = v0 * o0 + v1 * o1;
    double v_now = np_max(vel_now[2 * q] * o0 + vel_now[2 * q + 1] * o1, 0.0);
    double room = np_max((limit - r) - v_now * lag, 0.0);
    double excess = np_max(v_out - sqrt(two_a * room), 0.0);
    out[2 * q] = v0 - excess * o0;
    out[2 * q + 1] = v1 - excess * o1;
  }
}
"""


def compiled_brake(limit: float, lag: float, brake: float
                   ) -> Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray] | None:
    """``(xy, vel_now, vel) -> vel'`` [N, 2] (m, m/s) of :meth:`CommandChain.brake_at_border`
    for the usable radius ``limit`` (m), ``lag`` (s) and ``brake`` (m/s^2); None where it
    cannot be compiled (a warning says why)."""
    fn = exact_kernel("mamtp_brake", _SOURCE, [ctypes.c_int, *[ctypes.c_void_p] * 5], None,
                      "the border braking", "braking with numpy")
    if fn is None:
        return None
    prm = np.array([limit, lag, brake], dtype=np.float64)

    def brake_at_border(xy: np.ndarray, vel_now: np.ndarray, vel: np.ndarray) -> np.ndarray:
        arrays = [np.ascontiguousarray(a, dtype=np.float64) for a in (xy, vel_now, vel)]
        out = np.empty_like(arrays[2])
        fn(len(out), *(a.ctypes.data for a in arrays), prm.ctypes.data, out.ctypes.data)
        return out

    return brake_at_border
