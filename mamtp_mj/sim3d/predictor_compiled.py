"""The estimator's output predictor (:meth:`Estimator._predicted`) in one C call over its quads.

The estimate at every IMU tick carries the filter state forward with the IMU samples since the
last filter step: two small matrix-vector products per quad and a dozen element-wise
operations, which numpy runs as some twenty array operations per tick. This is the same
arithmetic bit for bit: the element-wise part operation for operation in numpy's order
(compiled without fused multiply-adds), the products through the very BLAS function numpy
calls for them (``cblas_dgemv`` of the OpenBLAS bundled with numpy: numpy's stacked 3 x 3
products are BLAS's, and no order of plain products gives them in every case), and the
quaternion's squared norm as numpy's ``einsum`` sums it. The kernel is checked against the
numpy predictor on random states when it is first built; where it cannot be built, or the check
fails, :func:`compiled_predictor` returns None and numpy runs. :func:`compiled_yaw` computes
the estimate's headings likewise (``arctan2``'s arguments in C, ``arctan2`` numpy's).
"""

from __future__ import annotations

import ctypes
import functools
from collections.abc import Callable

import numpy as np

from mamtp_mj.sim3d.exact_kernel import address, exact_kernel, numpy_blas_function

_SOURCE = r"""
typedef void (*gemv_t)(int, int, int64_t, int64_t, double, const double*, int64_t,
                       const double*, int64_t, double, double*, int64_t);
enum { ROW_MAJOR = 101, NO_TRANS = 111 };

/* out[r] (13 values) for quad q = rows[r] (r < n; rows NULL: q = r): the state carried forward
   over k[q / per_env] samples (k NULL: k_all), as Estimator._predicted computes it; with no
   sample (0) the state as it is, as Estimator._unpredicted gives it. */
void mamtp_predict(void* gemv_fn, int n, const int64_t* rows, const int64_t* k, int64_t k_all,
                   int per_env, double dt, const double* imu_sum, const double* bias,
                   const double* rot, const double* qvec, const double* g, const double* pos,
                   const double* vel, const double* quat, const double* last_gyro,
                   double* out) {
  gemv_t gemv = (gemv_t)gemv_fn;
  for (int r = 0; r < n; r++) {
    long q = rows ? (long)rows[r] : r;
    int64_t kq = k ? k[q / per_env] : k_all;
    double* o = out + 13 * r;
    if (kq == 0) {
      for (int j = 0; j < 3; j++) {
        o[j] = pos[3 * q + j];
        o[7 + j] = vel[3 * q + j];
        o[10 + j] = last_gyro[3 * q + j] - bias[6 * q + j];
      }
      for (int j = 0; j < 4; j++) o[3 + j] = quat[4 * q + j];
      continue;
    }
    double kd = (double)kq;
    double tau = kd * dt, inv_k = 1.0 / kd, half_tau = 0.5 * tau;
    double mean[6], acc[3], dq[4];
    for (int j = 0; j < 6; j++) mean[j] = imu_sum[6 * q + j] * inv_k - bias[6 * q + j];
    gemv(ROW_MAJOR, NO_TRANS, 3, 3, 1.0, rot + 9 * q, 3, mean + 3, 1, 0.0, acc, 1);
    gemv(ROW_MAJOR, NO_TRANS, 4, 3, 1.0, qvec + 12 * q, 3, mean, 1, 0.0, dq, 1);
    for (int j = 0; j < 3; j++) {
      double a = acc[j] + g[j], v0 = vel[3 * q + j];
      double v = v0 + a * tau;
      o[j] = pos[3 * q + j] + (v0 + v) * half_tau;
      o[7 + j] = v;
      o[10 + j] = last_gyro[3 * q + j] - bias[6 * q + j];
    }
    double qn[4];
    for (int j = 0; j < 4; j++) qn[j] = quat[4 * q + j] + dq[j] * half_tau;
    double norm = sqrt((qn[0] * qn[0] + qn[2] * qn[2]) + (qn[1] * qn[1] + qn[3] * qn[3]));
    for (int j = 0; j < 4; j++) o[3 + j] = qn[j] / norm;
  }
}
/* quat_yaw's arguments of arctan2 for the rows rows[0..n) of states [., 13]: y = 2 (w z + x y),
   x = 1 - 2 (y^2 + z^2) */
void mamtp_yaw_terms(int n, const int64_t* rows, const double* state, double* y, double* x) {
  for (int r = 0; r < n; r++) {
    const double* q = state + 13 * rows[r] + 3;
    y[r] = 2.0 * (q[0] * q[3] + q[1] * q[2]);
    x[r] = 1.0 - 2.0 * (q[2] * q[2] + q[3] * q[3]);
  }
}
"""

_GEMV = "scipy_cblas_dgemv64_"  # numpy's wheels: scipy-openblas, 64-bit integers


Predictor = Callable[..., np.ndarray]


@functools.cache
def _kernel() -> tuple[ctypes._CFuncPtr, int] | None:
    """The compiled kernel and numpy's dgemv address, or None."""
    gemv = numpy_blas_function(_GEMV)
    if gemv is None:
        return None
    fn = exact_kernel("mamtp_predict", _SOURCE,
                      [ctypes.c_void_p, ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p,
                       ctypes.c_int64, ctypes.c_int, ctypes.c_double, *[ctypes.c_void_p] * 10],
                      None,
                      "the output predictor", "predicting with numpy")
    if fn is None:
        return None
    return fn, gemv


def compiled_predictor(check: Callable[[Predictor], bool]) -> Predictor | None:
    """``predict(k, dt, rows, arrays, per_env=1) -> out [rows, 13]``, or None where the kernel
    cannot be built or ``check(predict)`` (a comparison with the numpy predictor) fails. ``k``:
    an int, or an int64 array with one count per ``per_env`` quads (0: no sample, the state
    as it is); ``rows``: quad indices, or None for all; ``arrays``: the estimator's imu_sum,
    imu_bias, rot, qvec, g, pos, vel, quat, last_gyro (C-contiguous float64)."""
    kernel = _kernel()
    if kernel is None:
        return None
    fn, gemv = kernel
    last: list[tuple[tuple[np.ndarray, ...], list[int]]] = [((), [])]

    def addresses(arrays: tuple[np.ndarray, ...]) -> list[int]:
        """The arrays' data addresses, read again only when they are other arrays (an
        estimator passes the same ones at every tick: a read costs about a microsecond)."""
        held, addr = last[0]
        if len(held) != len(arrays) or any(a is not b for a, b in zip(arrays, held, strict=True)):
            addr = [address(a) for a in arrays]
            last[0] = (arrays, addr)
        return addr

    def predict(k: int | np.ndarray, dt: float, rows: np.ndarray | None,
                arrays: tuple[np.ndarray, ...], per_env: int = 1) -> np.ndarray:
        n = arrays[7].shape[0] if rows is None else len(rows)
        out = np.empty((n, 13))
        k_arr = None if isinstance(k, int) else np.ascontiguousarray(k, dtype=np.int64)
        fn(gemv, n, None if rows is None else address(rows),
           None if k_arr is None else address(k_arr), k if k_arr is None else 0, per_env, dt,
           *addresses(arrays), address(out))
        return out

    return predict if check(predict) else None


def compiled_yaw() -> Callable[[np.ndarray, np.ndarray], np.ndarray] | None:
    """``yaw(state, rows) -> [len(rows)]``: :func:`~mamtp_mj.sim3d.sensors.quat_yaw` of the
    quaternions of ``state`` [N, 13] (C-contiguous) in the rows ``rows`` (int64), the arguments
    of ``arctan2`` in one C call and ``arctan2`` numpy's; None where it cannot be compiled."""
    fn = exact_kernel("mamtp_yaw_terms", _SOURCE, [ctypes.c_int, *[ctypes.c_void_p] * 4], None,
                      "the estimated headings", "computing them with numpy")
    if fn is None:
        return None

    def yaw(state: np.ndarray, rows: np.ndarray) -> np.ndarray:
        y, x = np.empty(len(rows)), np.empty(len(rows))
        fn(len(rows), address(rows), address(state), address(y), address(x))
        return np.arctan2(y, x)

    return yaw
