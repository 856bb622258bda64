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
from collections.abc import Sequence
from typing import Any

from mamtp.controllers.tracking import compiled_source

NUMPY_C = r"""
#include <math.h>
#include <stdint.h>
#include <stdlib.h>

/* numpy's maximum / minimum (a NaN in a propagates) */
static inline double np_max(double a, double b) { return (a >= b || a != a) ? a : b; }
static inline double np_min(double a, double b) { return (a <= b || a != a) ? a : b; }
"""


def exact_kernel(name: str, source: str, argtypes: Sequence[Any], restype: Any, what: str,
                 fallback: str) -> ctypes._CFuncPtr | None:
    """The C function ``name`` of ``NUMPY_C + source`` compiled without fused multiply-adds,
    with these ctypes ``argtypes`` and ``restype``; None where it cannot be compiled (a
    warning names ``what`` and the ``fallback``)."""
    lib = compiled_source(name, NUMPY_C + source, ("-O2", "-ffp-contract=off"), what=what,
                          fallback=fallback)
    if lib is None:
        return None
    fn = getattr(ctypes.CDLL(str(lib)), name)
    fn.argtypes, fn.restype = list(argtypes), restype
    return fn
