"""Loading a C kernel that repeats numpy's arithmetic bit for bit (``safety_compiled``,
``commands_compiled``, ``predictor_compiled``).

Each kernel does numpy's element-wise operations one by one in numpy's order; compiled without
contraction into fused multiply-adds (``-ffp-contract=off``) every operation rounds as numpy's
does. ``NUMPY_C`` holds the C helpers such a kernel needs (numpy's ``maximum`` and
``minimum``, which pass a NaN on). Compiled at first use and cached like the controller
(:func:`mamtp.controllers.tracking.compiled_source`).
"""

from __future__ import annotations

import ctypes
import functools
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from mamtp.controllers.tracking import compiled_source

NUMPY_C = r"""
#include <math.h>
#include <stdint.h>
#include <stdlib.h>

/* numpy's maximum / minimum (a NaN in a propagates) */
static inline double np_max(double a, double b) { return (a >= b || a != a) ? a : b; }
static inline double np_min(double a, double b) { return (a <= b || a != a) ? a : b; }
"""


def exact_library(name: str, source: str, what: str, fallback: str) -> ctypes.CDLL | None:
    """The library of ``NUMPY_C + source`` compiled without fused multiply-adds (cached as
    ``name``); None where it cannot be compiled (a warning names ``what`` and the
    ``fallback``)."""
    lib = compiled_source(name, NUMPY_C + source, ("-O2", "-ffp-contract=off"), what=what,
                          fallback=fallback)
    return None if lib is None else ctypes.CDLL(str(lib))


def exact_kernel(name: str, source: str, argtypes: Sequence[Any], restype: Any, what: str,
                 fallback: str) -> ctypes._CFuncPtr | None:
    """The C function ``name`` of :func:`exact_library` ``(name, source, ...)`` with these
    ctypes ``argtypes`` and ``restype``, or None."""
    lib = exact_library(name, source, what, fallback)
    if lib is None:
        return None
    fn = getattr(lib, name)
    fn.argtypes, fn.restype = list(argtypes), restype
    return fn


def address(a: np.ndarray) -> int:
    """The data address of a C-contiguous array for a kernel call: through the buffer protocol
    (a third of ``a.ctypes.data``'s microsecond, which adds up at 500 Hz), or ``a.ctypes.data``
    where the array exports no writable buffer (read-only, empty)."""
    try:
        return ctypes.addressof(ctypes.c_char.from_buffer(a))
    except (TypeError, ValueError, BufferError):
        return a.ctypes.data


def _numpy_blas() -> Path | None:
    """The OpenBLAS library bundled with numpy (its wheels put it beside the package, in
    ``numpy.libs`` or ``numpy/.libs``), or None (numpy built against another BLAS)."""
    here = Path(np.__file__).resolve().parent
    found = sorted(p for folder in (here.parent / "numpy.libs", here / ".libs")
                   for p in folder.glob("*openblas*") if p.is_file())
    return found[0] if found else None


@functools.cache
def numpy_blas_function(name: str) -> int | None:
    """The address of the function ``name`` (e.g. ``scipy_cblas_dgemm64_``: numpy's wheels
    bundle scipy-openblas with 64-bit integers) in numpy's own BLAS, or None. A kernel that
    calls it for a product numpy hands to BLAS gets numpy's result bit for bit (OpenBLAS picks
    its kernels for the CPU at run time, so no fixed C order of the products does)."""
    blas = _numpy_blas()
    if blas is None:
        return None
    try:
        return ctypes.cast(getattr(ctypes.CDLL(str(blas)), name), ctypes.c_void_p).value
    except (OSError, AttributeError):
        return None
