"""The command chain's border braking (:meth:`CommandChain.brake_at_border`) in one C call.

At 500 Hz over every quad of B arenas the numpy version costs a dozen array operations per
call, most of it their overhead. This is the same arithmetic, operation for operation (no
contraction into fused multiply-adds), so it gives numpy's result bit for bit (tested); where
it cannot be compiled, :func:`compiled_brake` returns None and the numpy version runs.
"""

from __future__ import annotations

import ctypes
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from mamtp_mj.sim3d.exact_kernel import address, exact_kernel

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
        fn(len(out), *(address(a) for a in arrays), address(prm), address(out))
        return out

    return brake_at_border


_SETPOINTS_SOURCE = _SOURCE + r"""
/* CommandChain._setpoints over b environments of n pursuers and m evaders (rows environment
   after environment), the turn's cosine c and sine s [b n] given: pursuers' velocity turned,
   yaw interpolated; evaders' path velocity, held yaw; every quad braked at the border; the
   turn feed-forward. scal: f, limit, lag, brake. */
void mamtp_setpoints(int b, int n, int m, const double* scal, const double* c, const double* s,
                     const double* v_p, const double* head0, const double* delta,
                     const double* rate, const double* v_e, const double* turn_lp,
                     const double* evader_yaw, const double* xy, const double* vel_now,
                     double* wanted, double* vel, double* yaw, double* yaw_rate,
                     double* acc_ff) {
  double f = scal[0];
  int all = n + m;
  for (int e = 0; e < b; e++) {
    for (int i = 0; i < n; i++) {
      long p = (long)e * n + i, q = (long)e * all + i;
      double v0 = v_p[2 * p], v1 = v_p[2 * p + 1];
      wanted[2 * q] = c[p] * v0 - s[p] * v1;
      wanted[2 * q + 1] = s[p] * v0 + c[p] * v1;
      yaw[q] = head0[p] + delta[p] * f;
      yaw_rate[q] = rate[p];
    }
    for (int i = 0; i < m; i++) {
      long r = (long)e * m + i, q = (long)e * all + n + i;
      wanted[2 * q] = v_e[2 * r];
      wanted[2 * q + 1] = v_e[2 * r + 1];
      yaw[q] = evader_yaw[r];
      yaw_rate[q] = 0.0;
    }
  }
  mamtp_brake(b * all, xy, vel_now, wanted, scal + 1, vel);
  for (long q = 0; q < (long)b * all; q++) {
    acc_ff[2 * q] = -turn_lp[q] * vel[2 * q + 1];
    acc_ff[2 * q + 1] = turn_lp[q] * vel[2 * q];
  }
}
"""


class SetpointArrays(NamedTuple):
    """What the set-points of some environments are made from (float64, C-contiguous): the
    pursuers' turn cosine and sine, 2D velocity [b n, 2], heading before the step, heading
    change and its rate [b n]; the evaders' path velocity [b, m, 2], the turn feed-forward's
    rates [b, n + m], the evaders' yaw [b, m]; the estimated positions and velocities
    [b (n + m), 2]."""

    c: np.ndarray
    s: np.ndarray
    v_p: np.ndarray
    head0: np.ndarray
    delta: np.ndarray
    rate: np.ndarray
    v_e: np.ndarray
    turn_lp: np.ndarray
    evader_yaw: np.ndarray
    xy: np.ndarray
    vel_now: np.ndarray


def compiled_setpoints(limit: float, lag: float, brake: float
                       ) -> Callable[[int, int, int, float, SetpointArrays],
                                     tuple[np.ndarray, ...]] | None:
    """``(b, n, m, f, arrays) -> (vel [b (n+m), 2], yaw, yaw_rate [b (n+m)], acc_ff
    [b (n+m), 2])``: :meth:`CommandChain._setpoints` with the border braking of
    :func:`compiled_brake` (same parameters) and the elapsed fraction ``f`` (clipped); None
    where it cannot be compiled."""
    fn = exact_kernel("mamtp_setpoints", _SETPOINTS_SOURCE,
                      [ctypes.c_int] * 3 + [ctypes.c_void_p] * 17, None, "the set-points",
                      "computing them with numpy")
    if fn is None:
        return None

    def setpoints(b: int, n: int, m: int, f: float, arrays: SetpointArrays
                  ) -> tuple[np.ndarray, ...]:
        k = b * (n + m)
        scal = np.array([f, limit, lag, brake])
        wanted, vel, acc = np.empty((k, 2)), np.empty((k, 2)), np.empty((k, 2))
        yaw, rate = np.empty(k), np.empty(k)
        held = [np.ascontiguousarray(a, dtype=np.float64) for a in arrays]  # alive for the call
        fn(b, n, m, address(scal), *(address(a) for a in held), address(wanted),
           address(vel), address(yaw), address(rate), address(acc))
        return vel, yaw, rate, acc

    return setpoints
