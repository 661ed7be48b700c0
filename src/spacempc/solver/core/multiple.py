"""Multiple shooting (Shimizu, Ohtsuka & Diehl 2009): the states ``X`` and costates ``LMD`` are
unknowns beside ``U``, with their own residuals, and their rates follow from the rate of ``U``,
so that GMRES runs over ``U`` (every stage row ``(u, v, mu)``), as in single shooting.

At the unknowns ``(U, X, LMD)`` the residuals are

    RX_i = X_i + dtau f_i - X_{i+1}          (i < N)
    RL_N = phi_x(X_N) - LMD_N
    RL_i = LMD_{i+1} + dtau H_x,i - LMD_i    (i < N)
    RU_i = H_z,i                              (the optimality function F of single shooting)

and the continuation asks each of them to decay like ``exp(-zeta t)``. The state and costate
rates are those that make the state and costate residuals obey it exactly, for a given rate of
``U``; GMRES then solves the ``U`` rows for the rate of ``U``.

With finite differences (:func:`update_fd`, Ohtsuka's and autogenu's form) this is one nonlinear
function, :func:`G`: the ``H_z`` rows along the trajectories that start from ``x0`` and keep
``c`` times the current residuals, ``c = 1 - h zeta``,

    X'_0 = x0,   X'_{i+1} = X'_i + dtau f(X'_i, U'_i) - c RX_i,
    LMD'_N = phi_x(X'_N) - c RL_N,   LMD'_i = LMD'_{i+1} + dtau H_x(X'_i, U'_i, LMD'_{i+1}) - c RL_i,

so that ``(X' - X) / h`` is the state rate along ``(U' - U) / h`` after a step ``h`` in ``t`` and
``x0``. A product of GMRES is a forward difference of ``G``, like single shooting's of ``F``:
one ``f`` and one ``(H_x, H_z)`` evaluation per stage, with the stage cache of implicit dynamics.

With exact derivatives (:func:`update_exact`) the same linear system comes from the sensitivity
sweeps of :mod:`linear`: the forcing sweep carries the residual terms, and the products are the
lean sweeps of single shooting (a product has no forcing, so its residual terms vanish).

In both, the state and costate rates along the solved rate of ``U`` are combined from what the
Krylov products already computed (their trajectories, or their derivatives), kept after the
linear-sweep workspace (:func:`trajectory_store_size`), instead of one more pass.
"""

import math

from numba import njit

from spacempc._jit import FASTMATH

from spacempc.solver.gmres import arnoldi_givens, gmres_combine, gmres_start

from .cgmres import (all_finite, dummy_curvature, horizon_length, horizon_rate, keep_state, krylov_single_exact, max_abs,
                     scratch)
from .linear import carve, sweep
from .problem import NUC, NX, f, phix
from .shooting import f_keep, hxhu_kept
from .views import cube, flat, plane, row, seg


@njit(cache=True, fastmath=FASTMATH)
def residuals(t, T, U, X, LMD, p, K, FI, HXI, RU, RX, RL, PX):
    """At the unknowns ``(U, X, LMD)``: ``f_i`` (``FI``), ``H_x,i`` (``HXI``), ``H_z,i`` (``RU``),
    ``phi_x(X_N)`` (``PX``) and the state and costate residuals ``RX``, ``RL``."""
    N = FI.shape[0]
    dtau = T / N
    for i in range(N):
        ti = t + i * dtau
        z = seg(U, i * NUC, NUC)
        f_keep(ti, row(X, i), z, p, row(FI, i), row(K, i))
        hxhu_kept(ti, row(X, i), z, row(LMD, i + 1), p, row(K, i), row(HXI, i), row(RU, i))
        for j in range(NX):
            RX[i, j] = X[i, j] + dtau * FI[i, j] - X[i + 1, j]
            RL[i, j] = LMD[i + 1, j] + dtau * HXI[i, j] - LMD[i, j]
    phix(t + T, row(X, N), p, PX)
    for j in range(NX):
        RL[N, j] = PX[j] - LMD[N, j]


@njit(cache=True, fastmath=FASTMATH)
def G(U, x0, t, T, p, RX, RL, c, X, LMD, K, fbuf, out):
    """Write into ``out`` the ``H_z`` rows of every stage along the trajectories ``X``, ``LMD``
    (filled here) that start from ``x0`` at ``t`` and keep ``c`` times the residuals ``RX``,
    ``RL`` (module docstring); ``T`` is the horizon length."""
    N = U.shape[0] // NUC
    dtau = T / N
    for j in range(NX):
        X[0, j] = x0[j]
    for i in range(N):
        f_keep(t + i * dtau, row(X, i), seg(U, i * NUC, NUC), p, fbuf, row(K, i))
        for j in range(NX):
            X[i + 1, j] = X[i, j] + dtau * fbuf[j] - c * RX[i, j]
    phix(t + T, row(X, N), p, row(LMD, N))
    for j in range(NX):
        LMD[N, j] -= c * RL[N, j]
    for i in range(N - 1, -1, -1):
        hxhu_kept(t + i * dtau, row(X, i), seg(U, i * NUC, NUC), row(LMD, i + 1), p, row(K, i), fbuf,
                  seg(out, i * NUC, NUC))
        for j in range(NX):
            LMD[i, j] = LMD[i + 1, j] + dtau * fbuf[j] - c * RL[i, j]


@njit(cache=True, fastmath=FASTMATH, inline="always")
def krylov_G(U, x1, t1, T1, Gbase, r, h, p, RX, RL, c, XK, LK, K, V, Hm, vecs, small, fbuf, tol, out):
    """``out += delta`` with delta from GMRES(kmax) on ``A delta = r``,
    ``A v = (G(U + h v, x1, t1) - Gbase) / h``. The trajectories of the ``k``-th product are
    kept in ``XK[k]``, ``LK[k]``. Returns the Krylov vectors used."""
    n = U.shape[0]
    kmax = V.shape[0] - 1
    Utmp = vecs[3]
    w = vecs[4]
    g = small[2]
    beta = gmres_start(r, V, g)
    if beta == 0.0:
        return 0
    m = 0
    inv_h = 1.0 / h
    for k in range(kmax):
        for i in range(n):
            Utmp[i] = U[i] + h * V[k, i]
        G(Utmp, x1, t1, T1, p, RX, RL, c, plane(XK, k), plane(LK, k), K, fbuf, w)
        for i in range(n):
            w[i] = (w[i] - Gbase[i]) * inv_h
        m = k + 1
        if arnoldi_givens(V, Hm, small[0], small[1], g, k, w, tol * beta):
            break
    gmres_combine(V, Hm, g, m, small[3], out)
    return m


def trajectory_store_size(N, kmax):
    """Entries that :func:`update_fd` and :func:`update_exact` keep after the linear-sweep
    workspace: for each of the ``kmax`` Krylov products its state and costate trajectories
    (``fd``) or derivatives (``exact``), ``2 kmax (N+1) NX``."""
    return 2 * kmax * (N + 1) * NX


@njit(cache=True, fastmath=FASTMATH, inline="always")
def _begin(t, x, U, X, LMD, p, cfg, ws, vecs, K, dx0):
    """The residuals at the unknowns, the health figures of the prediction and ``x'`` (``dx0``).
    Returns ``(T, max |lmd|, min d2H/dv^2, fraction of stages at a dummy maximum)``."""
    FI, HXI, RU, RX, RL, PX = ws[0], ws[1], ws[2], ws[3], ws[4], ws[5]
    T = horizon_length(t, cfg[0], cfg[1])
    for j in range(NX):
        X[0, j] = x[j]
    residuals(t, T, U, X, LMD, p, K, FI, HXI, RU, RX, RL, PX)
    lmax = max_abs(flat(LMD))
    cmin, cfrac = dummy_curvature(t, T, U, X, LMD, p, vecs[4])
    f(t, x, U[0:NUC], p, dx0)
    return T, lmax, cmin, cfrac


@njit(cache=True, fastmath=FASTMATH, inline="always")
def _advance(U, dU, X, LMD, ws, D, dt):
    """Advance the unknowns by ``dt`` along their rates; returns the multiple-shooting residual
    ``sqrt(||RU||^2 + ||RX||^2 + ||RL_1..N||^2)`` of the unknowns before the advance."""
    RU, RX, RL = ws[2], ws[3], ws[4]
    N = RU.shape[0]
    res2 = 0.0
    for i in range(N):
        for k in range(NUC):
            res2 += RU[i, k] * RU[i, k]
        for j in range(NX):
            res2 += RX[i, j] * RX[i, j] + RL[i + 1, j] * RL[i + 1, j]
    for i in range(N * NUC):
        U[i] += dt * dU[i]
    for i in range(N + 1):
        for j in range(NX):
            X[i, j] += dt * D[0, i, j]
            LMD[i, j] += dt * D[1, i, j]
    return math.sqrt(res2)


@njit(cache=True, fastmath=FASTMATH, inline="always")
def _rate(out, base, W, o, m, y, cur, inv_h):
    """``out = (base + sum_k y_k (trial_k - base) - cur) / h``, with the trials ``k < m`` stored
    one after the other from entry ``o`` of ``W`` (flat vectors of ``base``'s length)."""
    nt = base.shape[0]
    for q in range(nt):
        out[q] = base[q]
    for k in range(m):
        yk = y[k]
        trial = seg(W, o + k * nt, nt)
        for q in range(nt):
            out[q] += yk * (trial[q] - base[q])
    for q in range(nt):
        out[q] = (out[q] - cur[q]) * inv_h


@njit(cache=True, fastmath=FASTMATH, inline="always")
def update_fd(t, x, U, dU, X, LMD, p, cfg, W, V, Hm, vecs, small, xs, D, Xs, Ls, K):
    """Advance the unknowns ``U``, ``X``, ``LMD`` from ``t`` to ``t + dt`` in place, by finite
    differences of :func:`G`.

    With ``x1 = x + h x'``, ``t1 = t + h`` and the warm start ``Uw = U + h dU``, GMRES solves
    ``A z = -zeta RU - (G(Uw) - RU) / h`` with ``A v = (G(Uw + h v) - G(Uw)) / h`` (all at
    ``(x1, t1)``), ``dU' = dU + z``. The state and costate rates follow from the trajectories
    that the same evaluations of ``G`` produced: with ``z = sum_k y_k v_k`` the trajectory at
    ``U + h dU' = Uw + h z`` is, to the order of the differences, ``X(Uw) + sum_k y_k (X(Uw + h
    v_k) - X(Uw))``, and the rate is its difference from ``X`` over ``h`` (likewise ``LMD``).
    That is ``kmax + 1`` evaluations of ``G`` and one of the residuals per update, the
    ``kmax + 2`` passes of single shooting. ``Xs``, ``Ls``, ``D`` are scratch (the trajectories
    of ``G(Uw)``, the rates); the products' trajectories are kept after the linear-sweep
    workspace in ``W`` (:func:`trajectory_store_size`).

    Returns ``(sqrt(||RU||^2 + ||RX||^2 + ||RL_1..N||^2), Krylov vectors used, max |U(t + dt)|,
    max |lmd(t)|, min d2H/dv^2 at t, fraction of stages at a maximum in a dummy)``; a non-finite
    ``x`` returns NaNs with ``-1`` iterations and leaves the unknowns untouched.
    """
    if not all_finite(x):
        return math.nan, -1, math.nan, math.nan, math.nan, math.nan
    h, zeta, dt = cfg[2], cfg[3], cfg[4]
    N = U.shape[0] // NUC
    n = N * NUC
    kmax = V.shape[0] - 1
    ws, o = carve(W, N)
    XK = cube(W, o, kmax, N + 1, NX)
    LK = cube(W, o + kmax * (N + 1) * NX, kmax, N + 1, NX)
    RX, RL = ws[3], ws[4]
    RUf = flat(ws[2])
    dx0, x1, fbuf = xs[0], xs[1], xs[2]
    T, lmax, cmin, cfrac = _begin(t, x, U, X, LMD, p, cfg, ws, vecs, K, dx0)
    t1 = t + h
    T1 = horizon_length(t1, cfg[0], cfg[1])
    c = 1.0 - h * zeta
    for j in range(NX):
        x1[j] = x[j] + h * dx0[j]
    r, Uw, Gw = vecs[0], vecs[1], vecs[2]
    for i in range(n):
        Uw[i] = U[i] + h * dU[i]
    G(Uw, x1, t1, T1, p, RX, RL, c, Xs, Ls, K, fbuf, Gw)
    inv_h = 1.0 / h
    for i in range(n):
        r[i] = -zeta * RUf[i] - (Gw[i] - RUf[i]) * inv_h
    m = krylov_G(Uw, x1, t1, T1, Gw, r, h, p, RX, RL, c, XK, LK, K, V, Hm, vecs, small, fbuf, cfg[5], dU)
    # the state and costate rates along the solved dU, from the products' trajectories
    nt = (N + 1) * NX
    _rate(flat(plane(D, 0)), flat(Xs), W, o, m, small[3], flat(X), inv_h)
    _rate(flat(plane(D, 1)), flat(Ls), W, o + kmax * nt, m, small[3], flat(LMD), inv_h)
    res = _advance(U, dU, X, LMD, ws, D, dt)
    return res, m, max_abs(U), lmax, cmin, cfrac


@njit(cache=True, fastmath=FASTMATH, inline="always")
def _add_products(out, W, o, m, y):
    """``out += sum_k y_k trial_k`` over the trials ``k < m`` stored one after the other from
    entry ``o`` of ``W`` (flat vectors of ``out``'s length)."""
    nt = out.shape[0]
    for k in range(m):
        yk = y[k]
        trial = seg(W, o + k * nt, nt)
        for q in range(nt):
            out[q] += yk * trial[q]


@njit(cache=True, fastmath=FASTMATH, inline="always")
def update_exact(t, x, U, dU, X, LMD, p, cfg, W, V, Hm, vecs, small, xs, D, K):
    """:func:`update_fd` with the linear system from the exact sensitivity sweeps: the forcing
    from :func:`linear.sweep` with the residual terms, the products from single shooting's
    sweeps (a product has no forcing, hence no residual terms). The sweep is affine in its
    direction, so the state and costate rates along the solved ``dU' = dU + sum_k y_k v_k`` are
    the forcing sweep's (along ``dU``) plus ``sum_k y_k`` times the products', kept in the
    workspace after the linear-sweep part (:func:`trajectory_store_size`): ``kmax + 1`` sweeps
    per update. Same returns."""
    if not all_finite(x):
        return math.nan, -1, math.nan, math.nan, math.nan, math.nan
    zeta, dt = cfg[3], cfg[4]
    N = U.shape[0] // NUC
    n = N * NUC
    kmax = V.shape[0] - 1
    ws, o = carve(W, N)
    nt = (N + 1) * NX
    XK = cube(W, o, kmax, N + 1, NX)
    LK = cube(W, o + kmax * nt, kmax, N + 1, NX)
    dx0 = xs[0]
    T, lmax, cmin, cfrac = _begin(t, x, U, X, LMD, p, cfg, ws, vecs, K, dx0)
    Tdot = horizon_rate(t, cfg[0], cfg[1])
    r = vecs[0]
    # the forcing, and the rates along the warm start dU (into D)
    sweep(dU, dx0, 1.0, Tdot, T, 1.0, 1.0, zeta, t, U, X, LMD, K, p, ws, D[0], D[1], r)
    for i in range(n):
        r[i] = -r[i]
    m = krylov_single_exact(r, dU, V, Hm, small, vecs, ws, T, t, U, X, LMD, K, p, D, cfg[5], XK, LK, True)
    # the state and costate rates along the solved dU
    _add_products(flat(plane(D, 0)), W, o, m, small[3])
    _add_products(flat(plane(D, 1)), W, o + kmax * nt, m, small[3])
    res = _advance(U, dU, X, LMD, ws, D, dt)
    return res, m, max_abs(U), lmax, cmin, cfrac


@njit(cache=True, fastmath=FASTMATH)
def step_fd(t, x, S):
    """:func:`update_fd` on the unknowns, parameters and scratch carved from the controller's
    flat buffer ``S`` (:func:`spacempc.solver.core.cgmres.scratch`)."""
    cfg, U, dU, p, xl, X, LMD, Xs, Ls, V, Hm, vecs, small, xs, D, W, K = scratch(S)
    return keep_state(x, xl, update_fd(t, x, U, dU, X, LMD, p, cfg, W, V, Hm, vecs, small, xs, D, Xs, Ls, K))


@njit(cache=True, fastmath=FASTMATH)
def step_exact(t, x, S):
    """:func:`update_exact` on the arrays carved from ``S`` (see :func:`step_fd`)."""
    cfg, U, dU, p, xl, X, LMD, Xs, Ls, V, Hm, vecs, small, xs, D, W, K = scratch(S)
    return keep_state(x, xl, update_exact(t, x, U, dU, X, LMD, p, cfg, W, V, Hm, vecs, small, xs, D, K))
