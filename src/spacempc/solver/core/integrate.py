"""Classic RK4 of the problem's dynamics over a piecewise-constant input profile (the plant).

Bound to the problem's ``f`` like the rest of the core, so numba caches it on disk with the
kernels and a simulation pays no compilation after the first run.
"""

import numpy as np
from numba import njit

from spacempc._jit import FASTMATH

from .problem import NX, f


@njit(cache=True, fastmath=FASTMATH)
def rk4(t, x, profile, dt_seg, substeps, p):
    """State after ``profile.shape[0]`` segments of length ``dt_seg`` (s), each integrated by
    ``substeps`` RK4 steps with the segment's input held."""
    k1 = np.empty(NX)
    k2 = np.empty(NX)
    k3 = np.empty(NX)
    k4 = np.empty(NX)
    xt = np.empty(NX)
    xc = x.copy()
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
    return xc
