"""Classic RK4 of the problem's dynamics over a piecewise-constant input profile (the plant).

Bound to the problem's ``f`` like the rest of the core, so numba caches it on disk with the
kernels and a simulation pays no compilation after the first run.
"""

import numpy as np
from numba import njit

from spacempc._jit import FASTMATH

from .problem import NX, f
from .views import row


@njit(cache=True, fastmath=FASTMATH)
def rk4_into(t, x, profile, dt_seg, substeps, p, wk):
    """State after ``profile.shape[0]`` segments of length ``dt_seg`` (s), each integrated by
    ``substeps`` RK4 steps with the segment's input held, written into ``wk[5]``; ``wk`` is
    ``(6, NX)`` scratch (the stage slopes, the trial state, the result), so nothing is
    allocated in compiled code (numba's allocation routines cost a first run ~0.4 s of
    compiling)."""
    k1, k2, k3, k4, xt, xc = row(wk, 0), row(wk, 1), row(wk, 2), row(wk, 3), row(wk, 4), row(wk, 5)
    for i in range(NX):
        xc[i] = x[i]
    h = dt_seg / substeps
    for s in range(profile.shape[0]):
        u = profile[s]
        for j in range(substeps):
            tt = t + s * dt_seg + j * h
            f(tt, xc, u, p, k1)
            for i in range(NX):
                xt[i] = xc[i] + 0.5 * h * k1[i]
            f(tt + 0.5 * h, xt, u, p, k2)
            for i in range(NX):
                xt[i] = xc[i] + 0.5 * h * k2[i]
            f(tt + 0.5 * h, xt, u, p, k3)
            for i in range(NX):
                xt[i] = xc[i] + h * k3[i]
            f(tt + h, xt, u, p, k4)
            for i in range(NX):
                xc[i] += (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


def rk4(t, x, profile, dt_seg, substeps, p, wk=None):
    """:func:`rk4_into` returning a new state ``(NX,)`` (``wk``: optional ``(6, NX)`` scratch)."""
    if wk is None:
        wk = np.empty((6, NX))
    rk4_into(float(t), x, profile, float(dt_seg), int(substeps), p, wk)
    return wk[5].copy()
