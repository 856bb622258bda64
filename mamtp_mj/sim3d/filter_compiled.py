"""The estimator's filter step (strapdown prediction, covariance propagation, RTK fusion) in a
few C calls over its quads instead of some sixty numpy operations.

Bit for bit the arithmetic of the numpy filter (:class:`~mamtp_mj.sim3d.estimator.Estimator`):
the element-wise part operation for operation in numpy's order (no fused multiply-adds), every
matrix product through the BLAS call numpy makes for it (``cblas_dgemm`` / ``cblas_dgemv`` of
the OpenBLAS bundled with numpy, with numpy's arguments: one call for a stack of quaternion
products, one per quad for the stacked 3 x 3 and 15 x 15 products), the 3 x 3 inverse through
the same LAPACK ``dgesv`` as ``np.linalg.inv``, and the three-term and four-term sums as numpy's
``einsum`` and ``linalg.norm`` add them. The sines and cosines stay numpy's (its SIMD functions
have no C equivalent): a kernel returns the half angles, numpy takes their sine and cosine, a
second kernel finishes the rotation. :func:`compiled_filter` checks the kernels against the
numpy filter on random states when first built; where they cannot be built or differ, it
returns None and numpy runs.
"""

from __future__ import annotations

import ctypes
import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from mamtp_mj.sim3d.exact_kernel import address, exact_library, numpy_blas_function

_SOURCE = r"""
typedef void (*gemm_t)(int, int, int, int64_t, int64_t, int64_t, double, const double*, int64_t,
                       const double*, int64_t, double, double*, int64_t);
typedef void (*gemv_t)(int, int, int64_t, int64_t, double, const double*, int64_t,
                       const double*, int64_t, double, double*, int64_t);
typedef void (*gesv_t)(const int64_t*, const int64_t*, double*, const int64_t*, int64_t*,
                       double*, const int64_t*, int64_t*);
enum { ROW = 101, COL = 102, NT = 111, TR = 112 };

typedef struct { gemm_t gemm; gemv_t gemv; gesv_t gesv; } blas_t;

/* numpy's a @ b for 2-D a [m, k] (contiguous) and b [k, n] (contiguous): gemm, or gemv for
   one row (numpy's vector @ matrix case) */
static void mat2d(const blas_t* b, int64_t m, int64_t n, int64_t k, const double* a,
                  const double* t, double* out) {
  if (m == 1) b->gemv(ROW, TR, k, n, 1.0, t, n, a, 1, 0.0, out, 1);
  else b->gemm(ROW, NT, NT, m, n, k, 1.0, a, k, t, n, 0.0, out, n);
}

/* numpy's stacked a @ x for a [3, 3] and a vector x [3] (matrix @ vector: gemv) */
static void mat3_vec(const blas_t* b, const double* a, const double* x, double* out) {
  b->gemv(COL, TR, 3, 3, 1.0, a, 3, x, 1, 0.0, out, 1);
}

/* quat_to_mat over m quaternions q [m, 4] -> out [m, 9]: (q q^T flattened) @ table [16, 9] */
static void quat_to_mat(const blas_t* b, int m, const double* q, const double* table,
                        double* outer, double* out) {
  for (int r = 0; r < m; r++)
    for (int j = 0; j < 4; j++)
      for (int k = 0; k < 4; k++) outer[16 * r + 4 * j + k] = q[4 * r + j] * q[4 * r + k];
  mat2d(b, m, 9, 16, outer, table, out);
}

static void skew3(const double* v, double* out) {  /* skew(v), numpy's zeros and signs */
  for (int j = 0; j < 9; j++) out[j] = 0.0;
  out[1] = v[2] * -1.0; out[2] = v[1] * 1.0; out[3] = v[2] * 1.0;
  out[5] = v[0] * -1.0; out[6] = v[1] * -1.0; out[7] = v[0] * 1.0;
}

/* the rows' quaternions [m, 4] gathered */
static void gather(int m, const int64_t* rows, const double* src, int width, double* dst) {
  for (int r = 0; r < m; r++) {
    long q = rows ? (long)rows[r] : r;
    for (int j = 0; j < width; j++) dst[width * r + j] = src[width * q + j];
  }
}

/* the rotation vector's angle and half angle, einsum's order (x^2 + z^2) + y^2 */
static void angles(const double* r, double* angle, double* half) {
  double a = sqrt((r[0] * r[0] + r[2] * r[2]) + r[1] * r[1]);
  *angle = a;
  *half = 0.5 * a;
}

/* Estimator._predict up to the rotation: quads rows[0..m) (NULL: 0..m), k[r] samples each */
void mamtp_filter_predict(void* gemm, void* gemv, int m, const int64_t* rows, const double* k,
                          double dt, const double* g, const double* table, double* imu_sum,
                          const double* bias, double* pos, double* vel, const double* quat,
                          double* cov_wf, double* rot, double* rvec, double* angle,
                          double* half) {
  blas_t b = {(gemm_t)gemm, (gemv_t)gemv, 0};
  double* q = malloc(sizeof(double) * 20 * (size_t)m);
  gather(m, rows, quat, 4, q);
  quat_to_mat(&b, m, q, table, q + 4 * m, rot);
  for (int r = 0; r < m; r++) {
    long i = rows ? (long)rows[r] : r;
    double span = k[r] * dt, mean[6], wx[9], wxf[3], fc[3], acc[3];
    for (int j = 0; j < 6; j++) {
      mean[j] = imu_sum[6 * i + j] / k[r];
      imu_sum[6 * i + j] = 0.0;
      mean[j] = mean[j] - bias[6 * i + j];
    }
    skew3(mean, wx);
    mat3_vec(&b, wx, mean + 3, wxf);
    double hs = 0.5 * span, hss = hs * span;
    for (int j = 0; j < 3; j++) fc[j] = mean[3 + j] + hs * wxf[j];
    mat3_vec(&b, rot + 9 * r, fc, acc);
    for (int j = 0; j < 3; j++) {
      double a = acc[j] + g[j], v = vel[3 * i + j];
      pos[3 * i + j] = pos[3 * i + j] + (v * span + hss * a);
      vel[3 * i + j] = v + a * span;
      rvec[3 * r + j] = mean[j] * span;
    }
    for (int j = 0; j < 6; j++) cov_wf[6 * i + j] = cov_wf[6 * i + j] + mean[j] * span;
    angles(rvec + 3 * r, angle + r, half + r);
  }
  free(q);
}

/* quat[rows] = normalized quat[rows] * rotvec_to_quat(rvec), the half angles' cos and sin
   given; norm_seq: linalg.norm's order (else einsum's) */
void mamtp_filter_rotate(void* gemm, void* gemv, int m, const int64_t* rows,
                         const double* table, const double* rvec, const double* angle,
                         const double* c, const double* s, int norm_seq, double* quat) {
  blas_t b = {(gemm_t)gemm, (gemv_t)gemv, 0};
  double* outer = malloc(sizeof(double) * 20 * (size_t)m);
  double* prod = outer + 16 * m;
  for (int r = 0; r < m; r++) {
    long i = rows ? (long)rows[r] : r;
    double dq[4], ratio = angle[r] > 1e-12 ? s[r] / angle[r] : 0.5;
    dq[0] = c[r];
    for (int j = 0; j < 3; j++) dq[1 + j] = rvec[3 * r + j] * ratio;
    for (int j = 0; j < 4; j++)
      for (int l = 0; l < 4; l++) outer[16 * r + 4 * j + l] = quat[4 * i + j] * dq[l];
  }
  mat2d(&b, m, 4, 16, outer, table, prod);
  for (int r = 0; r < m; r++) {
    long i = rows ? (long)rows[r] : r;
    double* p = prod + 4 * r;
    double n2 = norm_seq ? ((p[0] * p[0] + p[1] * p[1]) + p[2] * p[2]) + p[3] * p[3]
                         : (p[0] * p[0] + p[2] * p[2]) + (p[1] * p[1] + p[3] * p[3]);
    double norm = sqrt(n2);
    for (int j = 0; j < 4; j++) quat[4 * i + j] = p[j] / norm;
  }
  free(outer);
}

/* Estimator._propagate_cov's arithmetic (_propagated_cov) for the rows over span[r] s; rot
   [m, 9] of the rows, or NULL (then quat_to_mat of their quat, one product for all) */
void mamtp_filter_cov(void* gemm, void* gemv, int m, const int64_t* rows, const double* span,
                      const double* rot_in, const double* table, const double* quat,
                      double* cov_wf, double* cov, const double* q_density) {
  blas_t b = {(gemm_t)gemm, (gemv_t)gemv, 0};
  double* rot_own = 0;
  const double* rot = rot_in;
  if (!rot) {
    rot_own = malloc(sizeof(double) * 29 * (size_t)m);
    gather(m, rows, quat, 4, rot_own + 9 * m);
    quat_to_mat(&b, m, rot_own + 9 * m, table, rot_own + 13 * m, rot_own);
    rot = rot_own;
  }
  double fdt[225], phi[225], tmp[225], sk[9], rs[9], mean[6];
  for (int r = 0; r < m; r++) {
    long i = rows ? (long)rows[r] : r;
    double sp = span[r], ns = -sp;
    const double* R = rot + 9 * r;
    for (int j = 0; j < 6; j++) mean[j] = cov_wf[6 * i + j] / sp;
    for (int j = 0; j < 225; j++) fdt[j] = 0.0;
    for (int a = 0; a < 3; a++)
      for (int c = 0; c < 3; c++) {
        fdt[15 * a + 3 + c] = (a == c ? 1.0 : 0.0) * sp;
        fdt[15 * (6 + a) + 9 + c] = (a == c ? -1.0 : -0.0) * sp;
      }
    skew3(mean + 3, sk);
    b.gemm(ROW, NT, NT, 3, 3, 3, 1.0, R, 3, sk, 3, 0.0, rs, 3);
    skew3(mean, sk);
    for (int a = 0; a < 3; a++)
      for (int c = 0; c < 3; c++) {
        fdt[15 * (3 + a) + 6 + c] = rs[3 * a + c] * ns;
        fdt[15 * (3 + a) + 12 + c] = R[3 * a + c] * ns;
        fdt[15 * (6 + a) + 6 + c] = sk[3 * a + c] * ns;
      }
    b.gemm(ROW, NT, NT, 15, 15, 15, 1.0, fdt, 15, fdt, 15, 0.0, phi, 15);
    for (int j = 0; j < 225; j++) phi[j] = phi[j] * 0.5 + fdt[j];
    for (int j = 0; j < 15; j++) phi[16 * j] = phi[16 * j] + 1.0;
    double* P = cov + 225 * i;
    b.gemm(ROW, NT, NT, 15, 15, 15, 1.0, phi, 15, P, 15, 0.0, tmp, 15);
    b.gemm(ROW, NT, TR, 15, 15, 15, 1.0, tmp, 15, phi, 15, 0.0, P, 15);
    for (int j = 0; j < 15; j++) P[16 * j] = P[16 * j] + q_density[j] * sp;
    for (int j = 0; j < 6; j++) cov_wf[6 * i + j] = 0.0;
  }
  free(rot_own);
}

/* _kalman_update and the correction of the rows (pos, vel, their history [h, n_quads, 3],
   biases) for fixes age[r] s old with residual [m, 3]; the attitude's rotation vector and its
   angles out for mamtp_filter_rotate. Returns 1, changing nothing, for a singular matrix. */
int mamtp_filter_fuse(void* gemm, void* gesv, int m, const int64_t* rows, const double* age,
                      const double* r_meas, const double* residual, double* cov, double* pos,
                      double* vel, double* hist_pos, double* hist_vel, int h, int n_quads,
                      double* bias, double* rvec, double* angle, double* half) {
  blas_t b = {(gemm_t)gemm, 0, (gesv_t)gesv};
  double* inv = malloc(sizeof(double) * 54 * (size_t)m);
  double* pht = inv + 9 * m;
  for (int r = 0; r < m; r++) {
    long i = rows ? (long)rows[r] : r;
    const double* P = cov + 225 * i;
    double* H = pht + 45 * r;
    double a = age[r], s[9], lhs[9];
    for (int j = 0; j < 15; j++)
      for (int c = 0; c < 3; c++) H[3 * j + c] = P[15 * j + c] - a * P[15 * j + 3 + c];
    for (int j = 0; j < 3; j++)
      for (int c = 0; c < 3; c++) s[3 * j + c] = (H[3 * j + c] - a * H[3 * (3 + j) + c]) + r_meas[3 * j + c];
    int64_t n3 = 3, piv[3], info = 0;
    for (int j = 0; j < 3; j++)
      for (int c = 0; c < 3; c++) {
        lhs[3 * c + j] = s[3 * j + c];
        inv[9 * r + 3 * c + j] = j == c ? 1.0 : 0.0;
      }
    b.gesv(&n3, &n3, lhs, &n3, piv, inv + 9 * r, &n3, &info);
    if (info > 0) { free(inv); return 1; }
  }
  double gain[45], gr[45], ikh[225], t1[225], t2[225], t3[225], dx[15];
  for (int r = 0; r < m; r++) {
    long i = rows ? (long)rows[r] : r;
    double* P = cov + 225 * i;
    double a = age[r], iv[9];
    for (int j = 0; j < 3; j++)
      for (int c = 0; c < 3; c++) iv[3 * j + c] = inv[9 * r + 3 * c + j];
    b.gemm(ROW, NT, NT, 15, 3, 3, 1.0, pht + 45 * r, 3, iv, 3, 0.0, gain, 3);
    const double* e = residual + 3 * r;
    for (int j = 0; j < 15; j++)
      dx[j] = (gain[3 * j] * e[0] + gain[3 * j + 2] * e[2]) + gain[3 * j + 1] * e[1];
    for (int j = 0; j < 225; j++) ikh[j] = 0.0;
    for (int j = 0; j < 15; j++) ikh[16 * j] = 1.0;
    for (int j = 0; j < 15; j++)
      for (int c = 0; c < 3; c++) {
        ikh[15 * j + c] = ikh[15 * j + c] - gain[3 * j + c];
        ikh[15 * j + 3 + c] = ikh[15 * j + 3 + c] + a * gain[3 * j + c];
      }
    b.gemm(ROW, NT, NT, 15, 15, 15, 1.0, ikh, 15, P, 15, 0.0, t1, 15);
    b.gemm(ROW, NT, TR, 15, 15, 15, 1.0, t1, 15, ikh, 15, 0.0, t2, 15);
    b.gemm(ROW, NT, NT, 15, 3, 3, 1.0, gain, 3, r_meas, 3, 0.0, gr, 3);
    b.gemm(ROW, NT, TR, 15, 15, 3, 1.0, gr, 3, gain, 3, 0.0, t3, 15);
    for (int j = 0; j < 225; j++) t1[j] = t2[j] + t3[j];
    for (int j = 0; j < 15; j++)
      for (int c = 0; c < 15; c++) P[15 * j + c] = 0.5 * (t1[15 * j + c] + t1[15 * c + j]);
    for (int j = 0; j < 3; j++) {
      pos[3 * i + j] = pos[3 * i + j] + dx[j];
      vel[3 * i + j] = vel[3 * i + j] + dx[3 + j];
      for (int t = 0; t < h; t++) {
        long at = (long)t * n_quads + i;
        hist_pos[3 * at + j] = hist_pos[3 * at + j] + dx[j];
        hist_vel[3 * at + j] = hist_vel[3 * at + j] + dx[3 + j];
      }
      rvec[3 * r + j] = dx[6 + j];
    }
    for (int j = 0; j < 6; j++) bias[6 * i + j] = bias[6 * i + j] + dx[9 + j];
    angles(rvec + 3 * r, angle + r, half + r);
  }
  free(inv);
  return 0;
}

/* the output predictor's R(q) [rows, 9] and q * (0, e_x|e_y|e_z) [rows, 12] */
void mamtp_filter_outputs(void* gemm, void* gemv, int m, const int64_t* rows,
                          const double* rot_table, const double* qvec_table, const double* quat,
                          double* rot, double* qvec) {
  blas_t b = {(gemm_t)gemm, (gemv_t)gemv, 0};
  double* q = malloc(sizeof(double) * 42 * (size_t)m);
  double* out = q + 4 * m;
  gather(m, rows, quat, 4, q);
  quat_to_mat(&b, m, q, rot_table, out + 21 * m, out);
  mat2d(&b, m, 12, 4, q, qvec_table, out + 9 * m);
  for (int r = 0; r < m; r++) {
    long i = rows ? (long)rows[r] : r;
    for (int j = 0; j < 9; j++) rot[9 * i + j] = out[9 * r + j];
    for (int j = 0; j < 12; j++) qvec[12 * i + j] = out[9 * m + 12 * r + j];
  }
  free(q);
}
"""

_P = ctypes.c_void_p
_ARGS = {
    "mamtp_filter_predict": ([_P, _P, ctypes.c_int, _P, _P, ctypes.c_double, *[_P] * 12], None),
    "mamtp_filter_rotate": ([_P, _P, ctypes.c_int, *[_P] * 6, ctypes.c_int, _P], None),
    "mamtp_filter_cov": ([_P, _P, ctypes.c_int, *[_P] * 8], None),
    "mamtp_filter_fuse": ([_P, _P, ctypes.c_int, *[_P] * 9, ctypes.c_int, ctypes.c_int,
                           *[_P] * 4], ctypes.c_int),
    "mamtp_filter_outputs": ([_P, _P, ctypes.c_int, *[_P] * 6], None),
}


def _addr(a: np.ndarray | None) -> int | None:
    return None if a is None else address(a)


@dataclass(frozen=True)
class FilterKernels:
    """The compiled filter step: each method does what the numpy estimator does to the quads
    ``rows`` (int64 indices, or None for all) of its arrays, in place; the arrays are the
    estimator's own (C-contiguous float64). Rotations come back as (rotation vectors [m, 3],
    angles [m], half angles [m]) for :meth:`rotate`."""

    fns: dict[str, Any]
    gemm: int
    gemv: int
    gesv: int
    rot_table: np.ndarray
    qmul_table: np.ndarray
    qvec_table: np.ndarray

    def predict(self, rows: np.ndarray | None, k: np.ndarray, dt: float, g: np.ndarray,
                imu_sum: np.ndarray, bias: np.ndarray, pos: np.ndarray, vel: np.ndarray,
                quat: np.ndarray, cov_wf: np.ndarray
                ) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Strapdown integration over ``k`` [m] samples each (float64); returns R(q) of the
        rows before it ([m, 3, 3]) and the rotation for :meth:`rotate`."""
        m = len(k)
        rot, rvec, angle, half = np.empty((m, 3, 3)), np.empty((m, 3)), np.empty(m), np.empty(m)
        self.fns["mamtp_filter_predict"](
            self.gemm, self.gemv, m, _addr(rows), address(k), dt, address(g),
            address(self.rot_table), address(imu_sum), address(bias), address(pos),
            address(vel), address(quat), address(cov_wf), address(rot),
            address(rvec), address(angle), address(half))
        return rot, (rvec, angle, half)

    def rotate(self, rows: np.ndarray | None, rotation: tuple[np.ndarray, np.ndarray, np.ndarray],
               quat: np.ndarray, norm_seq: bool) -> None:
        """``quat[rows]`` times the rotation, renormalized (``norm_seq``: as ``linalg.norm``
        sums, else as ``einsum``); the half angles' cosine and sine are numpy's."""
        rvec, angle, half = rotation
        c, s = np.cos(half), np.sin(half)
        self.fns["mamtp_filter_rotate"](
            self.gemm, self.gemv, len(angle), _addr(rows), address(self.qmul_table),
            address(rvec), address(angle), address(c), address(s), int(norm_seq),
            address(quat))

    def propagate(self, rows: np.ndarray | None, span: np.ndarray, rot: np.ndarray | None,
                  quat: np.ndarray, cov_wf: np.ndarray, cov: np.ndarray,
                  q_density: np.ndarray) -> None:
        """Covariance propagation over ``span`` [m] s each (``rot``: R(q) of the rows, or None
        for that of ``quat``)."""
        rot = None if rot is None else np.ascontiguousarray(rot)
        self.fns["mamtp_filter_cov"](
            self.gemm, self.gemv, len(span), _addr(rows), address(span), _addr(rot),
            address(self.rot_table), address(quat), address(cov_wf), address(cov),
            address(q_density))

    def fuse(self, rows: np.ndarray | None, age: np.ndarray, r_meas: np.ndarray,
             residual: np.ndarray, cov: np.ndarray, pos: np.ndarray, vel: np.ndarray,
             hist_pos: np.ndarray, hist_vel: np.ndarray, bias: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The Kalman update of fixes ``age`` [m] s old and its correction of the rows but the
        attitude's (returned for :meth:`rotate`); raises ``LinAlgError``, changing nothing,
        where a matrix is singular."""
        m = len(age)
        rvec, angle, half = np.empty((m, 3)), np.empty(m), np.empty(m)
        residual = np.ascontiguousarray(residual)
        failed = self.fns["mamtp_filter_fuse"](
            self.gemm, self.gesv, m, _addr(rows), address(age), address(r_meas),
            address(residual), address(cov), address(pos), address(vel),
            address(hist_pos), address(hist_vel), hist_pos.shape[0], hist_pos.shape[1],
            address(bias), address(rvec), address(angle), address(half))
        if failed:
            raise np.linalg.LinAlgError("Singular matrix")
        return rvec, angle, half

    def outputs(self, rows: np.ndarray | None, quat: np.ndarray, rot: np.ndarray,
                qvec: np.ndarray) -> None:
        """The output predictor's ``rot`` [N, 3, 3] and ``qvec`` [N, 4, 3] of the rows."""
        m = quat.shape[0] if rows is None else len(rows)
        self.fns["mamtp_filter_outputs"](
            self.gemm, self.gemv, m, _addr(rows), address(self.rot_table),
            address(self.qvec_table), address(quat), address(rot), address(qvec))


@functools.cache
def _kernels(tables: tuple[bytes, bytes, bytes]) -> FilterKernels | None:
    blas = {name: numpy_blas_function(name)
            for name in ("scipy_cblas_dgemm64_", "scipy_cblas_dgemv64_", "scipy_dgesv_64_")}
    if None in blas.values():
        return None
    lib = exact_library("mamtp_filter", _SOURCE, "the filter step", "filtering with numpy")
    if lib is None:
        return None
    fns = {}
    for name, (argtypes, restype) in _ARGS.items():
        fns[name] = fn = getattr(lib, name)
        fn.argtypes, fn.restype = argtypes, restype
    rot_t, qmul_t, qvec_t = (np.frombuffer(t).copy() for t in tables)
    return FilterKernels(fns, *blas.values(), rot_t, qmul_t, qvec_t)


def compiled_filter(rot_table: np.ndarray, qmul_table: np.ndarray, qvec_table: np.ndarray,
                    check: Callable[[FilterKernels], bool]) -> FilterKernels | None:
    """The compiled filter step with these product tables (``quat_to_mat``'s [16, 9],
    ``quat_mul``'s [16, 4], the predictor's [4, 12]), or None where it cannot be built or
    ``check(kernels)`` (a comparison with the numpy filter) fails."""
    tables = tuple(np.ascontiguousarray(t, dtype=np.float64).tobytes()
                   for t in (rot_table, qmul_table, qvec_table))
    kernels = _kernels(tables)
    return kernels if kernels is not None and check(kernels) else None
