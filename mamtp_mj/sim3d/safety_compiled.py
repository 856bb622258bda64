"""The ``cbf`` filter of :mod:`mamtp_mj.sim3d.safety` in one C call over every arena.

The numpy filter forms each quad's half-planes and candidates with some forty array operations
per call; at 100 Hz over 9 pursuers and 32 arenas that cost a tenth of a batched evaluation,
most of it the operations' own overhead. This is the same arithmetic, operation for operation
and in the same order (compiled without contraction into fused multiply-adds), so its output
is the numpy filter's bit for bit (tested on random and crowded fleets). It is compiled at
first use (:mod:`mamtp_mj.sim3d.exact_kernel`); where it cannot be, :func:`compiled_cbf`
returns None and the numpy filter runs.
"""

from __future__ import annotations

import ctypes
import math
from collections.abc import Callable

import numpy as np

from mamtp_mj.sim3d.exact_kernel import exact_kernel

_SOURCE = r"""
/* prm: distance, brake, gamma, tau, reach, max_speed (inf: none), tol */
static void half_planes(int n, const double* pos, const double* vel, const double* pull,
                        const double* prm, double* g, double* c, unsigned char* near) {
  double distance = prm[0], brake = prm[1], gamma = prm[2], tau = prm[3], reach = prm[4];
  for (int i = 0; i < n; i++) {
    for (int j = 0; j < n; j++) {
      int k = i * n + j;
      double dp0 = pos[2 * i] - pos[2 * j], dp1 = pos[2 * i + 1] - pos[2 * j + 1];
      double dv0 = vel[2 * i] - vel[2 * j], dv1 = vel[2 * i + 1] - vel[2 * j + 1];
      double d = sqrt(dp0 * dp0 + dp1 * dp1);
      int is_near = (d < reach) && i != j;
      double safe_d = is_near ? np_max(d, 1e-9) : 1.0;
      double u0, u1;
      if (d > 1e-9) { u0 = dp0 / safe_d; u1 = dp1 / safe_d; }
      else { u0 = (double)((i > j) - (i < j)); u1 = 0.0; }
      near[k] = (unsigned char)is_near;
      g[2 * k] = -u0;
      g[2 * k + 1] = -u1;
      if (!is_near) { c[k] = 1.0; continue; }
      double closing = u0 * dv0 + u1 * dv1;
      double room = sqrt((4.0 * brake) * np_max(safe_d - distance, 1e-4));
      double h = room + closing;
      double beta = gamma * h + (2.0 * brake) * closing / room
                    + ((dv0 * dv0 + dv1 * dv1) - closing * closing) / safe_d;
      double ck = (0.5 * tau) * beta - (u0 * vel[2 * i] + u1 * vel[2 * i + 1]);
      if (pull) ck = ck + tau * (u0 * pull[2 * i] + u1 * pull[2 * i + 1]);
      c[k] = ck;
    }
  }
}

/* y satisfies every constrained half-plane of row i (within tol) */
static int holds(double y0, double y1, const double* g, const double* c, const int* on,
                 int m, double tol) {
  for (int q = 0; q < m; q++) {
    int k = on[q];
    if (!((y0 * g[2 * k] + y1 * g[2 * k + 1]) - c[k] <= tol)) return 0;
  }
  return 1;
}

/* the nearest feasible candidate to x of quad i (an edge, then each corner, in order);
   returns 0 (infeasible) or 1 and writes y */
static int project(double x0, double x1, const double* g, const double* c, const double* slack,
                   const int* on, int m, double tol, double* y) {
  double best = INFINITY, b0 = x0, b1 = x1;
  int found = 0;
  for (int q = 0; q < m; q++) {  /* one edge: x moved onto line k */
    int k = on[q];
    double v = np_max(slack[k], 0.0);
    double e0 = x0 - v * g[2 * k], e1 = x1 - v * g[2 * k + 1];
    if (!(slack[k] > 0) || !holds(e0, e1, g, c, on, m, tol)) continue;
    double d0 = e0 - x0, d1 = e1 - x1, dist = d0 * d0 + d1 * d1;
    if (!found || dist < best) { best = dist; b0 = e0; b1 = e1; found = 1; }
  }
  for (int q = 0; q < m; q++) {  /* two edges: the corner of lines k and l */
    int k = on[q];
    double gk0 = g[2 * k], gk1 = g[2 * k + 1], ck = c[k];
    for (int r = 0; r < m; r++) {
      int l = on[r];
      double gl0 = g[2 * l], gl1 = g[2 * l + 1], cl = c[l];
      double det = gk0 * gl1 - gk1 * gl0;
      if (!(fabs(det) > 1e-9)) continue;
      double p0 = (ck * gl1 - cl * gk1) / det, p1 = (gk0 * cl - gl0 * ck) / det;
      if (!holds(p0, p1, g, c, on, m, tol)) continue;
      double d0 = p0 - x0, d1 = p1 - x1, dist = d0 * d0 + d1 * d1;
      if (!found || dist < best) { best = dist; b0 = p0; b1 = p1; found = 1; }
    }
  }
  y[0] = b0;
  y[1] = b1;
  return found;
}

/* The filter over `groups` arenas of n quads: pos, vel, cmd, pull (or NULL) [groups, n, 2];
   out [groups, n, 2]. Returns 0, or -1 when out of memory. */
int mamtp_cbf(int groups, int n, const double* pos, const double* vel, const double* cmd,
              const double* pull, const double* prm, double* out) {
  double tol = prm[6], vmax = prm[5];
  double* g = malloc(sizeof(double) * 4 * n * n);
  unsigned char* near = malloc(n * n);
  int* on = malloc(sizeof(int) * n);
  if (!g || !near || !on) { free(g); free(near); free(on); return -1; }
  double *c = g + 2 * n * n, *slack = g + 3 * n * n;
  for (int a = 0; a < groups; a++) {
    long o = (long)a * n * 2;
    half_planes(n, pos + o, vel + o, pull ? pull + o : NULL, prm, g, c, near);
    for (int i = 0; i < n; i++) {
      double x0 = cmd[o + 2 * i], x1 = cmd[o + 2 * i + 1], y[2] = {x0, x1};
      const double* gi = g + 2 * i * n;
      const double* ci = c + i * n;
      double* si = slack + i * n;
      int m = 0, inside = 1;
      for (int k = 0; k < n; k++) {
        si[k] = (gi[2 * k] * x0 + gi[2 * k + 1] * x1) - ci[k];
        if (near[i * n + k]) {
          on[m++] = k;
          if (!(si[k] <= tol)) inside = 0;
        }
      }
      if (!inside && !project(x0, x1, gi, ci, si, on, m, tol, y)) {
        y[0] = 0.0;  /* infeasible: brake */
        y[1] = 0.0;
      }
      if (!inside && isfinite(vmax)) {  /* a changed command at most vmax */
        double speed = sqrt(y[0] * y[0] + y[1] * y[1]);
        double scale = np_min(1.0, vmax / np_max(speed, 1e-12));
        if ((y[0] != x0 || y[1] != x1) && scale < 1.0) { y[0] = y[0] * scale; y[1] = y[1] * scale; }
      }
      out[o + 2 * i] = y[0];
      out[o + 2 * i + 1] = y[1];
    }
  }
  free(g); free(near); free(on);
  return 0;
}
"""

SafetyFilter = Callable[..., np.ndarray]


def _as_c(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64)


def compiled_cbf(distance: float, brake: float, gamma: float, tau: float, reach: float,
                 max_speed: float, tol: float) -> SafetyFilter | None:
    """The ``cbf`` filter with these parameters (m, m/s^2, 1/s, s, m, m/s, m/s) as one C call:
    ``(pos, vel, cmd[, pull]) -> cmd'``, each [..., n, 2]; None where it cannot be compiled
    (a warning says why)."""
    fn = exact_kernel("mamtp_cbf", _SOURCE, [ctypes.c_int, ctypes.c_int, *[ctypes.c_void_p] * 6],
                      ctypes.c_int, "the cbf filter", "filtering with numpy")
    if fn is None:
        return None
    prm = np.array([distance, brake, gamma, tau, reach, max_speed, tol], dtype=np.float64)

    def apply(pos: np.ndarray, vel: np.ndarray, cmd: np.ndarray,
              pull: np.ndarray | None = None) -> np.ndarray:
        x = _as_c(cmd)
        n = x.shape[-2]
        groups = math.prod(x.shape[:-2])
        p, v = _as_c(np.broadcast_to(pos, x.shape)), _as_c(np.broadcast_to(vel, x.shape))
        u = None if pull is None else _as_c(np.broadcast_to(pull, x.shape))
        out = np.empty_like(x)
        if fn(groups, n, p.ctypes.data, v.ctypes.data, x.ctypes.data,
              None if u is None else u.ctypes.data, prm.ctypes.data, out.ctypes.data):
            raise MemoryError("the cbf filter could not allocate its work arrays")
        return out

    return apply
