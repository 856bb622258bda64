"""A block of the IMU's noise (:meth:`SensorSuite._refill`) from its normal draws in one C
call: the bias random walk (a running sum over the block's ticks, as ``np.cumsum`` adds it, one
tick after the other), its offset by the bias before the block, and the white noise on top, in
numpy's order without fused multiply-adds, so bit for bit numpy's block (tested). The draws
themselves stay numpy's (the stream of every seed is unchanged). Where the kernel cannot be
compiled, :func:`compiled_noise_block` returns None and numpy runs. :func:`compiled_noise_add`
adds a tick's rows of the blocks to the IMU samples of every environment in one call.
"""

from __future__ import annotations

import ctypes
from collections.abc import Callable

import numpy as np

from mamtp_mj.sim3d.exact_kernel import address, exact_kernel

_SOURCE = r"""
/* z [t, n, 12] draws; walk, white [6]; bias [n, 6] in (the bias before) and out (after);
   bias_block, block [t, n, 6] out */
void mamtp_noise_block(int t, int n, const double* z, const double* walk, const double* white,
                       double* bias, double* bias_block, double* block) {
  double* sum = malloc(sizeof(double) * 6 * (size_t)n);
  for (int i = 0; i < t; i++)
    for (int q = 0; q < n; q++)
      for (int j = 0; j < 6; j++) {
        const double* zi = z + 12 * ((long)i * n + q);
        double x = zi[6 + j] * walk[j];
        double s = i == 0 ? x : sum[6 * q + j] + x;
        sum[6 * q + j] = s;
        long at = 6 * ((long)i * n + q) + j;
        bias_block[at] = s + bias[6 * q + j];
        block[at] = zi[j] * white[j] + bias_block[at];
      }
  for (int j = 0; j < 6 * n; j++) bias[j] = bias_block[6 * (long)(t - 1) * n + j];
  free(sum);
}

/* imu [nb n, 6] += block [nb, t, n, 6] at row[b] of each environment b (none where -1) */
void mamtp_noise_add(int nb, int t, int n, const int64_t* row, const double* block,
                     double* imu) {
  for (int b = 0; b < nb; b++) {
    if (row[b] < 0) continue;
    const double* src = block + 6 * (((long)b * t + row[b]) * n);
    double* dst = imu + 6 * (long)b * n;
    for (int j = 0; j < 6 * n; j++) dst[j] = dst[j] + src[j];
  }
}
"""

NoiseAdd = Callable[[np.ndarray, np.ndarray, np.ndarray], None]
NoiseBlock = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray],
                      None]


def compiled_noise_block() -> NoiseBlock | None:
    """``fill(z, walk, white, bias, bias_block, block)``: the arrays of one environment
    (C-contiguous float64; ``bias`` updated in place), or None where the kernel cannot be
    compiled."""
    fn = exact_kernel("mamtp_noise_block", _SOURCE,
                      [ctypes.c_int, ctypes.c_int, *[ctypes.c_void_p] * 6], None,
                      "the IMU noise blocks", "drawing them with numpy")
    if fn is None:
        return None

    def fill(z: np.ndarray, walk: np.ndarray, white: np.ndarray, bias: np.ndarray,
             bias_block: np.ndarray, block: np.ndarray) -> None:
        t, n = z.shape[0], z.shape[1]
        fn(t, n, address(z), address(walk), address(white), address(bias),
           address(bias_block), address(block))

    return fill


def compiled_noise_add() -> NoiseAdd | None:
    """``add(block, row, imu)``: ``imu`` [B n, 6] plus each environment's noise row ``row[b]``
    (int64 [B]; -1: none) of ``block`` [B, T, n, 6], in place, as numpy adds it; None where the
    kernel cannot be compiled."""
    fn = exact_kernel("mamtp_noise_add", _SOURCE, [ctypes.c_int] * 3 + [ctypes.c_void_p] * 3,
                      None, "the IMU noise", "adding it with numpy")
    if fn is None:
        return None

    def add(block: np.ndarray, row: np.ndarray, imu: np.ndarray) -> None:
        nb, t, n = block.shape[0], block.shape[1], block.shape[2]
        fn(nb, t, n, address(row), address(block), address(imu))

    return add
