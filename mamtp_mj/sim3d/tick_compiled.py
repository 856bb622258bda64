"""What the tick filter reads, in one C call over the pursuers of the filtered arenas: each
pursuer's estimate carried ``lead`` s ahead at the acceleration of its tilt
(:meth:`Quadrotors._predicted`) and the controller's pull toward its reference
(:meth:`Quadrotors._reference_pull`). numpy's arithmetic operation for operation (no fused
multiply-adds; the two-term norms and sums as numpy adds them), so bit for bit (tested); where
it cannot be compiled, :func:`compiled_tick_inputs` returns None and numpy runs.
"""

from __future__ import annotations

import ctypes
from collections.abc import Callable

import numpy as np

from mamtp_mj.sim3d.exact_kernel import address, exact_kernel

_SOURCE = r"""
/* m pursuers: est [m, 13] (rows of stride 13), ref [m, 2] and want [m, 2]; prm: lead,
   lead^2, gravity, max_ref_error, omega_xy^2, along_frac; out pos, vel, pull [m, 2]
   (with_pull 0: no reference, pull zero); lead <= 0: pos and vel as estimated */
void mamtp_tick_inputs(int m, const double* est, const double* ref, const double* want,
                       const double* prm, int with_pull, double* pos, double* vel,
                       double* pull) {
  double lead = prm[0], lead2 = prm[1], grav = prm[2];
  for (int i = 0; i < m; i++) {
    const double* e = est + 13 * (long)i;
    double p0 = e[0], p1 = e[1], v0 = e[7], v1 = e[8];
    if (lead <= 0) {
      pos[2 * i] = p0; pos[2 * i + 1] = p1; vel[2 * i] = v0; vel[2 * i + 1] = v1;
    } else {
      double w = e[3], x = e[4], y = e[5], z = e[6];
      double up = np_max(1.0 - 2.0 * (x * x + y * y), 0.5), gu = grav / up;
      double a0 = (2.0 * (x * z + w * y)) * gu, a1 = (2.0 * (y * z - w * x)) * gu;
      pos[2 * i] = (p0 + v0 * lead) + (0.5 * a0) * lead2;
      pos[2 * i + 1] = (p1 + v1 * lead) + (0.5 * a1) * lead2;
      vel[2 * i] = v0 + a0 * lead;
      vel[2 * i + 1] = v1 + a1 * lead;
    }
    if (!with_pull) { pull[2 * i] = 0.0; pull[2 * i + 1] = 0.0; continue; }
    double r0 = ref[2 * i] - p0, r1 = ref[2 * i + 1] - p1;
    double scale = np_min(1.0, prm[3] / np_max(sqrt(r0 * r0 + r1 * r1), 1e-9));
    r0 = r0 * scale; r1 = r1 * scale;
    double s0 = want[2 * i], s1 = want[2 * i + 1];
    double speed = sqrt(s0 * s0 + s1 * s1);
    double sm = np_max(speed, 1e-9), gain = np_min(1.0, speed / 0.1);
    double u0 = (s0 / sm) * gain, u1 = (s1 / sm) * gain;
    double dot = r0 * u0 + r1 * u1, al0 = dot * u0, al1 = dot * u1;
    pull[2 * i] = prm[4] * ((r0 - al0) + prm[5] * al0);
    pull[2 * i + 1] = prm[4] * ((r1 - al1) + prm[5] * al1);
  }
}
"""

TickInputs = Callable[[np.ndarray, np.ndarray | None, np.ndarray],
                      tuple[np.ndarray, np.ndarray, np.ndarray]]


def compiled_tick_inputs(lead: float, gravity: float, max_ref_error: float, omega_xy: float,
                         along_frac: float) -> TickInputs | None:
    """``inputs(est [..., 13], ref [..., 2] or None, want [..., 2]) -> (pos, vel, pull)``, each
    [..., 2], for a lead of ``lead`` s, ``gravity`` m/s^2 and the controller's gains; None
    where the kernel cannot be compiled."""
    fn = exact_kernel("mamtp_tick_inputs", _SOURCE,
                      [ctypes.c_int, *[ctypes.c_void_p] * 4, ctypes.c_int, *[ctypes.c_void_p] * 3],
                      None, "the tick filter's inputs", "computing them with numpy")
    if fn is None:
        return None
    prm = np.array([lead, lead**2, gravity, max_ref_error, omega_xy**2, along_frac])

    def inputs(est: np.ndarray, ref: np.ndarray | None, want: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        shape = want.shape
        e = np.ascontiguousarray(est, dtype=np.float64).reshape(-1, 13)
        w = np.ascontiguousarray(want, dtype=np.float64).reshape(-1, 2)
        r = w if ref is None else np.ascontiguousarray(ref, dtype=np.float64).reshape(-1, 2)
        pos, vel, pull = np.empty(shape), np.empty(shape), np.empty(shape)
        fn(len(e), address(e), address(r), address(w), address(prm), int(ref is not None),
           address(pos), address(vel), address(pull))
        return pos, vel, pull

    return inputs
