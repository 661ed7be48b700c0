"""One continuation/GMRES update and one Newton–GMRES step, bound to the problem's kernels.

Settings vector ``cfg``: ``(T_f, alpha, h, zeta, dt, breakdown_tol)``.
Work arrays: ``X``, ``LMD`` ``(N+1, NX)``; ``V`` ``(kmax+1, n)``; ``Hm`` ``(kmax+1, kmax)``;
``vecs`` ``(5, n)`` = (F0, F1, Fw, Utmp, w); ``small`` ``(4, kmax+1)`` = (cs, sn, g, y);
``xs`` ``(3, NX)`` = (dx, x1, fbuf).  ``n = N * NUC``.
"""

import math

from numba import njit

from spacempc._jit import FASTMATH

from spacempc.solver.gmres import arnoldi_givens, gmres_combine

from .problem import NUC, NX, f
from .shooting import F


@njit(cache=True)
def horizon_length(t, T_f, alpha):
    """T(t) = T_f (1 - exp(-alpha t)) for alpha > 0, else T_f."""
    if alpha > 0.0:
        return T_f * (1.0 - math.exp(-alpha * t))
    return T_f


@njit(cache=True)
def norm(a):
    s = 0.0
    for i in range(a.shape[0]):
        s += a[i] * a[i]
    return math.sqrt(s)


@njit(cache=True, fastmath=FASTMATH)
def krylov_solve(U, xs_, ts, Ts, Fbase, r, h, p, X, LMD, V, Hm, vecs, small, fbuf, tol, out):
    """``out += delta`` with delta from GMRES(kmax) on ``A delta = r``,
    ``A v = (F(U + h v, xs_, ts) - Fbase) / h``. Returns the Krylov vectors used."""
    n = U.shape[0]
    kmax = V.shape[0] - 1
    Utmp = vecs[3]
    w = vecs[4]
    cs = small[0]
    sn = small[1]
    g = small[2]
    y = small[3]
    beta = norm(r)
    if not (beta > 0.0) or not math.isfinite(beta):
        return 0
    inv = 1.0 / beta
    for i in range(n):
        V[0, i] = r[i] * inv
    g[0] = beta
    m = 0
    inv_h = 1.0 / h
    for k in range(kmax):
        for i in range(n):
            Utmp[i] = U[i] + h * V[k, i]
        F(Utmp, xs_, ts, Ts, p, X, LMD, fbuf, w)
        for i in range(n):
            w[i] = (w[i] - Fbase[i]) * inv_h
        m = k + 1
        if arnoldi_givens(V, Hm, cs, sn, g, k, w, tol * beta):
            break
    gmres_combine(V, Hm, g, m, y, out)
    return m


@njit(cache=True, fastmath=FASTMATH)
def update(t, x, U, dU, p, cfg, X, LMD, V, Hm, vecs, small, xs):
    """Advance ``U(t) -> U(t + dt)`` in place, solving ``F_U dU = -zeta F - F_x x' - F_t``
    by forward differences and GMRES warm-started at the previous ``dU``.

    Returns ``(||F(U(t), x, t)||, Krylov vectors used)``.
    """
    T_f = cfg[0]
    alpha = cfg[1]
    h = cfg[2]
    zeta = cfg[3]
    dt = cfg[4]
    tol = cfg[5]
    n = U.shape[0]
    F0 = vecs[0]
    F1 = vecs[1]
    Fw = vecs[2]
    Utmp = vecs[3]
    dx = xs[0]
    x1 = xs[1]
    fbuf = xs[2]
    T = horizon_length(t, T_f, alpha)
    t1 = t + h
    T1 = horizon_length(t1, T_f, alpha)
    f(t, x, U[0:NUC], p, dx)
    for j in range(NX):
        x1[j] = x[j] + h * dx[j]
    F(U, x, t, T, p, X, LMD, fbuf, F0)
    F(U, x1, t1, T1, p, X, LMD, fbuf, F1)
    for i in range(n):
        Utmp[i] = U[i] + h * dU[i]
    F(Utmp, x1, t1, T1, p, X, LMD, fbuf, Fw)
    # residual of the warm start: b - A dU = -zeta F0 - (Fw - F0) / h
    r = vecs[2]
    inv_h = 1.0 / h
    for i in range(n):
        r[i] = -zeta * F0[i] - (Fw[i] - F0[i]) * inv_h
    m = krylov_solve(U, x1, t1, T1, F1, r, h, p, X, LMD, V, Hm, vecs, small, fbuf, tol, dU)
    for i in range(n):
        U[i] += dt * dU[i]
    return norm(F0), m


@njit(cache=True, fastmath=FASTMATH)
def newton_step(t, x, U, p, cfg, X, LMD, V, Hm, vecs, small, xs):
    """One Newton–GMRES step on ``F(U, x, t) = 0`` at fixed ``(t, x)``, in place.

    Returns ``(||F|| before the step, Krylov vectors used)``.
    """
    T = horizon_length(t, cfg[0], cfg[1])
    h = cfg[2]
    n = U.shape[0]
    F0 = vecs[0]
    r = vecs[1]
    F(U, x, t, T, p, X, LMD, xs[2], F0)
    for i in range(n):
        r[i] = -F0[i]
    delta = vecs[2]
    for i in range(n):
        delta[i] = 0.0
    m = krylov_solve(U, x, t, T, F0, r, h, p, X, LMD, V, Hm, vecs, small, xs[2], cfg[5], delta)
    for i in range(n):
        U[i] += delta[i]
    return norm(F0), m


@njit(cache=True, fastmath=FASTMATH)
def residual(t, x, U, p, cfg, X, LMD, vecs, xs):
    """``||F(U, x, t)||`` (fills ``vecs[0]`` with F, ``X``/``LMD`` with the prediction)."""
    T = horizon_length(t, cfg[0], cfg[1])
    F(U, x, t, T, p, X, LMD, xs[2], vecs[0])
    return norm(vecs[0])
