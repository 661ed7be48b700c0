"""One continuation/GMRES update and one Newton–GMRES step, bound to the problem's kernels.

Settings vector ``cfg``: ``(T_f, alpha, h, zeta, dt, breakdown_tol)``.
Work arrays: ``X``, ``LMD`` ``(N+1, NX)``; ``V`` ``(kmax+1, n)``; ``Hm`` ``(kmax+1, kmax)``;
``vecs`` ``(5, n)`` = (F0, Uw, Fw, Utmp, w) in :func:`update`; ``small`` ``(4, kmax+1)`` = (cs, sn, g, y);
``xs`` ``(3, NX)`` = (dx, x1, fbuf); ``K`` ``(N, NK)`` the stage cache of :mod:`shooting`.
``n = N * NUC``.
"""

import math

from numba import njit

from spacempc._jit import FASTMATH

from spacempc.solver.gmres import arnoldi_givens, gmres_combine, gmres_start

from .linear import carve, store_and_sweep, sweep_product
from .problem import NUC, NV, NX, f, hvv
from .shooting import NK, F
from .views import cube, flat, mat, plane, row, seg


@njit(cache=True)
def horizon_length(t, T_f, alpha):
    """T(t) = T_f (1 - exp(-alpha t)) for alpha > 0, else T_f."""
    if alpha > 0.0:
        return T_f * (1.0 - math.exp(-alpha * t))
    return T_f


@njit(cache=True)
def horizon_rate(t, T_f, alpha):
    """dT/dt of :func:`horizon_length`, 1 (s/s)."""
    if alpha > 0.0:
        return T_f * alpha * math.exp(-alpha * t)
    return 0.0


@njit(cache=True)
def all_finite(a):
    for i in range(a.shape[0]):
        if not math.isfinite(a[i]):
            return False
    return True


@njit(cache=True)
def max_abs(a):
    """``max |a|`` over a vector (:func:`views.flat` of a matrix); ``inf`` if any entry is not
    finite."""
    m = 0.0
    for i in range(a.shape[0]):
        v = abs(a[i])
        if not math.isfinite(v):
            return math.inf
        if v > m:
            m = v
    return m


@njit(cache=True, fastmath=FASTMATH)
def dummy_curvature(t, T, U, X, LMD, p, out):
    """``(min d2H/dv^2, fraction of stages with some d2H/dv^2 < 0)`` over the horizon, at the
    prediction ``(X, LMD)`` of ``U``. A negative value means a stage sits at a maximum in a
    dummy input (a spurious stationary point of the dummy-input form). ``(inf, 0)`` for
    problems without dummies."""
    N = U.shape[0] // NUC
    dtau = T / N
    m = math.inf
    bad = 0
    if NV == 0:
        return m, 0.0
    for i in range(N):
        hvv(t + i * dtau, row(X, i), seg(U, i * NUC, NUC), row(LMD, i + 1), p, out)
        neg = False
        for a in range(NV):
            if out[a] < m or not math.isfinite(out[a]):
                m = out[a]
            if out[a] < 0.0:
                neg = True
        if neg:
            bad += 1
    return m, bad / N


@njit(cache=True)
def norm(a):
    s = 0.0
    for i in range(a.shape[0]):
        s += a[i] * a[i]
    return math.sqrt(s)


HEAD = 10  # buffer header: cfg (6 entries), kmax, workspace length, N, number of parameters


@njit(cache=True, inline="always")
def scratch(S):
    """Views of the flat buffer ``S`` of a controller:
    ``(cfg, U, dU, p, xl, XU, LMDU, X, LMD, V, Hm, vecs, small, xs, D, W, K)``.

    ``U``, ``dU`` ``(N NUC,)`` are the solution and its rate, ``p`` the parameter values,
    ``xl`` ``(NX,)`` the state of the last update (:func:`keep_state`), ``XU``, ``LMDU`` ``(N+1, NX)`` the state and costate unknowns of multiple shooting; the rest
    is scratch (shapes in the module docstring; ``D`` ``(2, N+1, NX)``, ``W`` the linear-sweep
    workspace, ``K`` ``(N, NK)`` the stage cache of :mod:`shooting`). The grid ``N``, ``kmax``
    and the sizes of ``W`` and ``p`` are read from the header.

    One buffer instead of sixteen arrays keeps the compiled entries' argument lists at
    ``(t, x, S)``: numba unboxes every array argument of a call from Python (a memory block
    each, ~0.1 us), and counts references on the arrays it unboxed wherever the update passes
    or slices them. The views are borrowed (:mod:`views`): they live only inside the compiled
    update that carved them, and ``S`` is its argument. The Python side holds numpy views of
    the same layout (:func:`spacempc.solver.cgmres.scratch_views`)."""
    kmax = int(S[6])
    nw = int(S[7])
    N = int(S[8])
    npar = int(S[9])
    nk = N * NUC  # GMRES runs over every stage row, single and multiple shooting
    cfg = seg(S, 0, 6)
    o = HEAD
    U = seg(S, o, nk)
    o += nk
    dU = seg(S, o, nk)
    o += nk
    p = seg(S, o, npar)
    o += npar
    xl = seg(S, o, NX)
    o += NX
    XU = mat(S, o, N + 1, NX)
    o += (N + 1) * NX
    LMDU = mat(S, o, N + 1, NX)
    o += (N + 1) * NX
    X = mat(S, o, N + 1, NX)
    o += (N + 1) * NX
    LMD = mat(S, o, N + 1, NX)
    o += (N + 1) * NX
    V = mat(S, o, kmax + 1, nk)
    o += (kmax + 1) * nk
    Hm = mat(S, o, kmax + 1, kmax)
    o += (kmax + 1) * kmax
    vecs = mat(S, o, 5, nk)
    o += 5 * nk
    small = mat(S, o, 4, kmax + 1)
    o += 4 * (kmax + 1)
    xs = mat(S, o, 3, NX)
    o += 3 * NX
    D = cube(S, o, 2, N + 1, NX)
    o += 2 * (N + 1) * NX
    W = seg(S, o, nw)
    o += nw
    K = mat(S, o, N, NK)
    return cfg, U, dU, p, xl, XU, LMDU, X, LMD, V, Hm, vecs, small, xs, D, W, K


@njit(cache=True, inline="always")
def keep_state(x, xl, out):
    """Copy the state ``x`` of an update that used it (``out[1] >= 0``) into the buffer's slot
    ``xl``; returns ``out``. The controller's last state is then a copy that Python did not have
    to allocate."""
    if out[1] >= 0:
        for j in range(NX):
            xl[j] = x[j]
    return out


@njit(cache=True, fastmath=FASTMATH, inline="always")
def krylov_solve(U, xs_, ts, Ts, Fbase, r, h, p, X, LMD, K, V, Hm, vecs, small, fbuf, tol, out):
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
    beta = gmres_start(r, V, g)
    if beta == 0.0:
        return 0
    m = 0
    inv_h = 1.0 / h
    for k in range(kmax):
        for i in range(n):
            Utmp[i] = U[i] + h * V[k, i]
        F(Utmp, xs_, ts, Ts, p, X, LMD, K, fbuf, w)
        for i in range(n):
            w[i] = (w[i] - Fbase[i]) * inv_h
        m = k + 1
        if arnoldi_givens(V, Hm, cs, sn, g, k, w, tol * beta):
            break
    gmres_combine(V, Hm, g, m, y, out)
    return m


@njit(cache=True, fastmath=FASTMATH, inline="always")
def update(t, x, U, dU, p, cfg, X, LMD, K, V, Hm, vecs, small, xs):
    """Advance ``U(t) -> U(t + dt)`` in place, solving ``F_U dU = -zeta F - F_x x' - F_t``
    by forward differences and GMRES warm-started at the previous ``dU``.

    With ``x1 = x + h x'``, ``t1 = t + h`` and the warm start ``Uw = U + h dU``, the forward
    difference form of the continuation is ``(F(U + h dU', x1, t1) - F(U, x, t)) / h = -zeta F``;
    GMRES solves its linearisation at the warm start, ``A z = -zeta F0 - (Fw - F0) / h`` with
    ``A v = (F(Uw + h v, x1, t1) - Fw) / h`` and ``dU' = dU + z``. The products are taken at
    ``Uw``, where ``Fw = F(Uw, x1, t1)`` is already known, not at ``(U, x1, t1)``: the two
    Jacobians differ by O(h |dU|), the order of the forward differences' own error, and the
    update needs ``kmax + 2`` evaluations of F instead of ``kmax + 3``.

    Returns ``(||F(U(t), x, t)||, Krylov vectors used, max |U(t + dt)|, max |lmd(t)|,
    min d2H/dv^2 at t, fraction of stages at a maximum in a dummy)``; a non-finite ``x``
    returns NaNs with ``-1`` iterations and leaves ``U`` untouched.
    """
    if not all_finite(x):
        return math.nan, -1, math.nan, math.nan, math.nan, math.nan
    T_f = cfg[0]
    alpha = cfg[1]
    h = cfg[2]
    zeta = cfg[3]
    dt = cfg[4]
    tol = cfg[5]
    n = U.shape[0]
    F0 = vecs[0]
    Uw = vecs[1]
    Fw = vecs[2]
    dx = xs[0]
    x1 = xs[1]
    fbuf = xs[2]
    T = horizon_length(t, T_f, alpha)
    t1 = t + h
    T1 = horizon_length(t1, T_f, alpha)
    f(t, x, U[0:NUC], p, dx)
    for j in range(NX):
        x1[j] = x[j] + h * dx[j]
    F(U, x, t, T, p, X, LMD, K, fbuf, F0)
    res = norm(F0)
    lmax = max_abs(flat(LMD))
    cmin, cfrac = dummy_curvature(t, T, U, X, LMD, p, vecs[4])
    for i in range(n):
        Uw[i] = U[i] + h * dU[i]
    F(Uw, x1, t1, T1, p, X, LMD, K, fbuf, Fw)
    # residual of the warm start, -zeta F0 - (Fw - F0) / h, written over F0
    r = F0
    inv_h = 1.0 / h
    for i in range(n):
        r[i] = -zeta * F0[i] - (Fw[i] - F0[i]) * inv_h
    m = krylov_solve(Uw, x1, t1, T1, Fw, r, h, p, X, LMD, K, V, Hm, vecs, small, fbuf, tol, dU)
    for i in range(n):
        U[i] += dt * dU[i]
    return res, m, max_abs(U), lmax, cmin, cfrac


@njit(cache=True, fastmath=FASTMATH)
def newton_step(t, x, U, p, cfg, X, LMD, K, V, Hm, vecs, small, xs):
    """One Newton–GMRES step on ``F(U, x, t) = 0`` at fixed ``(t, x)``, in place.

    Returns ``(||F|| before the step, Krylov vectors used)``.
    """
    T = horizon_length(t, cfg[0], cfg[1])
    h = cfg[2]
    n = U.shape[0]
    F0 = vecs[0]
    r = vecs[1]
    F(U, x, t, T, p, X, LMD, K, xs[2], F0)
    for i in range(n):
        r[i] = -F0[i]
    delta = vecs[2]
    for i in range(n):
        delta[i] = 0.0
    m = krylov_solve(U, x, t, T, F0, r, h, p, X, LMD, K, V, Hm, vecs, small, xs[2], cfg[5], delta)
    for i in range(n):
        U[i] += delta[i]
    return norm(F0), m


@njit(cache=True, fastmath=FASTMATH)
def residual(t, x, U, p, cfg, X, LMD, K, vecs, xs):
    """``||F(U, x, t)||`` (fills ``vecs[0]`` with F, ``X``/``LMD`` with the prediction)."""
    T = horizon_length(t, cfg[0], cfg[1])
    F(U, x, t, T, p, X, LMD, K, xs[2], vecs[0])
    return norm(vecs[0])


@njit(cache=True, fastmath=FASTMATH, inline="always")
def krylov_single_exact(r, du, V, Hm, small, vecs, ws, T, t, U, X, LMD, K, p, D, tol, XK, LK, keep):
    """``du += delta``, delta from GMRES(kmax) on ``A delta = r`` with ``A v`` the exact
    single-shooting sweep without forcing (:func:`linear.sweep_product`). With ``keep`` the
    state and costate derivatives of the ``k``-th product are kept in ``XK[k]``, ``LK[k]``
    (multiple shooting's rates), else they are scratch in ``D``. Returns the Krylov vectors
    used."""
    kmax = V.shape[0] - 1
    w = vecs[4]
    beta = gmres_start(r, V, small[2])
    if beta == 0.0:
        return 0
    m = 0
    for k in range(kmax):
        if keep:
            sweep_product(V[k], T, t, U, X, LMD, K, p, ws, plane(XK, k), plane(LK, k), w)
        else:
            sweep_product(V[k], T, t, U, X, LMD, K, p, ws, D[0], D[1], w)
        m = k + 1
        if arnoldi_givens(V, Hm, small[0], small[1], small[2], k, w, tol * beta):
            break
    gmres_combine(V, Hm, small[2], m, small[3], du)
    return m


@njit(cache=True, fastmath=FASTMATH, inline="always")
def update_single_exact(t, x, U, dU, D, p, cfg, W, V, Hm, vecs, small, xs, X, LMD, K):
    """Single shooting with exact directional derivatives: the continuation linearised by the
    sensitivity sweeps (the forcing taken with the prediction, :func:`linear.store_and_sweep`;
    the products :func:`linear.sweep_product`), GMRES over every stage row ``(u, v, mu)``, warm-started
    at the previous rate; ``X``, ``LMD`` are scratch (they follow from ``U``).

    Returns ``(||H_z||, Krylov vectors used, max |U(t + dt)|, max |lmd(t)|, min d2H/dv^2 at t,
    fraction of stages at a maximum in a dummy)``; a non-finite ``x`` returns NaNs with ``-1``
    iterations and leaves ``U`` untouched.
    """
    if not all_finite(x):
        return math.nan, -1, math.nan, math.nan, math.nan, math.nan
    zeta, dt = cfg[3], cfg[4]
    N = U.shape[0] // NUC
    n = N * NUC
    ws, _ = carve(W, N)
    RU = flat(ws[2])
    T = horizon_length(t, cfg[0], cfg[1])
    Tdot = horizon_rate(t, cfg[0], cfg[1])
    dx0 = xs[0]
    f(t, x, U[0:NUC], p, dx0)
    du, r = vecs[3], vecs[1]
    for i in range(n):
        du[i] = dU[i]
    # the prediction of U (X, LMD follow from U: no state or costate residuals) and the
    # forcing along the warm start, in one pass
    store_and_sweep(du, dx0, Tdot, T, zeta, t, x, U, X, LMD, K, p, ws, D[0], D[1], r)
    lmax = max_abs(flat(LMD))
    cmin, cfrac = dummy_curvature(t, T, U, X, LMD, p, vecs[4])
    for i in range(n):
        r[i] = -r[i]
    m = krylov_single_exact(r, du, V, Hm, small, vecs, ws, T, t, U, X, LMD, K, p, D, cfg[5], D, D, False)
    res2 = 0.0
    for i in range(n):
        res2 += RU[i] * RU[i]
        dU[i] = du[i]
        U[i] += dt * du[i]
    return math.sqrt(res2), m, max_abs(U), lmax, cmin, cfrac


@njit(cache=True, fastmath=FASTMATH)
def sync_trajectories(t, x, U, X, LMD, K, p, cfg, fbuf, out):
    """Set ``X``, ``LMD`` to the single-shooting prediction of ``U`` (multiple-shooting start)."""
    T = horizon_length(t, cfg[0], cfg[1])
    F(U, x, t, T, p, X, LMD, K, fbuf, out)
    return norm(out)


@njit(cache=True, fastmath=FASTMATH)
def step_fd(t, x, S):
    """:func:`update` on the solution, parameters and scratch carved from the controller's
    flat buffer ``S`` (:func:`scratch`)."""
    cfg, U, dU, p, xl, XU, LMDU, X, LMD, V, Hm, vecs, small, xs, D, W, K = scratch(S)
    return keep_state(x, xl, update(t, x, U, dU, p, cfg, X, LMD, K, V, Hm, vecs, small, xs))


@njit(cache=True, fastmath=FASTMATH)
def step_single_exact(t, x, S):
    """:func:`update_single_exact` on the arrays carved from ``S`` (:func:`scratch`)."""
    cfg, U, dU, p, xl, XU, LMDU, X, LMD, V, Hm, vecs, small, xs, D, W, K = scratch(S)
    return keep_state(x, xl, update_single_exact(t, x, U, dU, D, p, cfg, W, V, Hm, vecs, small, xs, X, LMD, K))
