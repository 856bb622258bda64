"""One physics step of many arenas in one C call: the loop of ``mj_step`` over the arenas'
``MjData``, each with its last control tick's thrusts, without the Python around each step.

The very ``mj_step`` of the loaded MuJoCo is called once per arena in the same order, so the
physics is the Python loop's bit for bit (tested); what goes is the per-arena cost of Python
and of the bindings (about a tenth of a batched evaluation at B = 128). The loop is compiled
at first use against the headers MuJoCo ships (cached like the controller,
``mamtp.controllers.tracking.compiled_source``); where it cannot be (no compiler, no headers)
:func:`arena_stepper` returns None and the caller keeps its Python loop.
"""

from __future__ import annotations

import ctypes
from collections.abc import Sequence
from pathlib import Path

import mujoco
import numpy as np
from mamtp.controllers.tracking import compiled_source

_SOURCE = r"""
/* MuJoCo %(version)s */
#include <string.h>
#include <mujoco/mujoco.h>

typedef void (*mj_step_t)(const mjModel*, mjData*);

static int bad_count(const mjData* d) {
  return d->warning[mjWARN_BADQPOS].number + d->warning[mjWARN_BADQVEL].number
         + d->warning[mjWARN_BADQACC].number;
}

/* Step datas[arenas[i]], i < n, once each: row b of ctrl (nu values) into its ctrl, then
   mj_step. A divergence (MuJoCo counts a bad state and resets the data, so that the time goes
   back) puts b in diverged (the count is returned); otherwise touched[b] = 1 when the step left
   contacts. With sensors, row b (nsensordata values) receives the data's sensordata. */
int mamtp_step_arenas(void* step_fn, const mjModel* m, mjData** datas, const int* arenas,
                      int n, const double* ctrl, double half_dt, unsigned char* touched,
                      int* diverged, double* sensors) {
  mj_step_t step = (mj_step_t)step_fn;
  int nu = m->nu, ns = m->nsensordata, nd = 0;
  for (int i = 0; i < n; i++) {
    int b = arenas[i];
    mjData* d = datas[b];
    const double* row = ctrl + (long)b * nu;
    for (int k = 0; k < nu; k++) d->ctrl[k] = row[k];
    double t0 = d->time;
    int bad;
    if (t0 == 0.0) {  /* first step of an episode: count the warnings */
      int w0 = bad_count(d);
      step(m, d);
      bad = bad_count(d) > w0;
    } else {
      step(m, d);
      bad = d->time < t0 + half_dt;
    }
    if (sensors) memcpy(sensors + (long)b * ns, d->sensordata, sizeof(double) * ns);
    if (bad) diverged[nd++] = b;
    else if (d->ncon) touched[b] = 1;
  }
  return nd;
}
"""


def _mujoco_library() -> Path | None:
    """The MuJoCo shared library the bindings load (beside the package), or None."""
    here = Path(mujoco.__file__).parent
    found = sorted(p for p in here.glob("libmujoco.so*") if p.is_file())
    found += sorted(here.glob("libmujoco*.dylib"))
    return found[0] if found else None


class ArenaStepper:
    """``step(arenas, half_dt)``: one ``mj_step`` of each of ``datas[b]`` for b in ``arenas``,
    each first given row b of ``ctrl`` [B, nu] (read at every call: write it in place). Returns
    the arenas that diverged, in order; ``touched`` [B] uint8 is set to 1 where a step left
    contacts (the caller reads and clears it). With ``sensors`` [B, nsensordata], row b
    receives arena b's ``sensordata`` after each of its steps (one array to read, not B)."""

    def __init__(self, lib: Path, model: mujoco.MjModel, datas: Sequence[mujoco.MjData],
                 ctrl: np.ndarray, step_fn: int, sensors: np.ndarray | None = None) -> None:
        for name, a, cols in (("ctrl", ctrl, model.nu), ("sensors", sensors, model.nsensordata)):
            if a is not None and (a.shape != (len(datas), cols) or not a.flags.c_contiguous
                                  or a.dtype != np.float64):
                raise ValueError(f"{name} of shape {a.shape}: must be C-contiguous float64 "
                                 f"[{len(datas)}, {cols}]")
        self._fn = ctypes.CDLL(str(lib)).mamtp_step_arenas
        self._fn.restype = ctypes.c_int
        self._fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p,
                             ctypes.c_int, ctypes.c_void_p, ctypes.c_double, ctypes.c_void_p,
                             ctypes.c_void_p, ctypes.c_void_p]
        self._keep = (model, list(datas), ctrl, sensors)  # the addresses below stay valid
        self._step, self._model = step_fn, model._address
        self._datas = np.array([d._address for d in datas], dtype=np.uintp)
        self._ctrl = ctrl.ctypes.data
        self._sensors = None if sensors is None else sensors.ctypes.data
        self.touched = np.zeros(len(datas), dtype=np.uint8)

    def step(self, arenas: np.ndarray, half_dt: float) -> list[int]:
        idx = np.ascontiguousarray(arenas, dtype=np.int32)
        diverged = np.empty(len(idx), dtype=np.int32)  # own buffer: shares may run in threads
        count = self._fn(self._step, self._model, self._datas.ctypes.data, idx.ctypes.data,
                         len(idx), self._ctrl, half_dt, self.touched.ctypes.data,
                         diverged.ctypes.data, self._sensors)
        return [int(b) for b in diverged[:count]]


def arena_stepper(model: mujoco.MjModel, datas: Sequence[mujoco.MjData], ctrl: np.ndarray,
                  sensors: np.ndarray | None = None) -> ArenaStepper | None:
    """An :class:`ArenaStepper` over ``datas``, or None where the loop cannot be compiled (a
    warning says why) or MuJoCo's library is not found."""
    lib_mj = _mujoco_library()
    include = Path(mujoco.__file__).parent / "include"
    if lib_mj is None or not (include / "mujoco" / "mujoco.h").is_file():
        return None
    lib = compiled_source("mamtp_step_arenas", _SOURCE % {"version": mujoco.__version__},
                          ("-O2", f"-I{include}"), what="the arenas' stepping loop",
                          fallback="stepping them from Python")
    if lib is None:
        return None
    step_fn = ctypes.cast(ctypes.CDLL(str(lib_mj)).mj_step, ctypes.c_void_p).value
    return ArenaStepper(lib, model, datas, ctrl, step_fn, sensors)
