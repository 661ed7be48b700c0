"""Linearised sweeps: exact directional derivatives of the optimality conditions.

One forward and one backward sweep give the directional derivative of the discretised
optimality conditions with respect to ``(U, x0, t)`` at a point ``(U, X, LMD)``:

    dX_0 = dx0
    dX_{i+1} = dX_i + dtau df_i + ddtau f_i                   + cs zeta RX_i
    dL_N     = d(phi_x)_N                                      + cs zeta RL_N
    dL_i     = dL_{i+1} + dtau d(H_x)_i + ddtau H_x,i          + cs zeta RL_i
    G_i      = d(H_z)_i                                        + cu zeta RU_i

where ``d(.)_i`` is the derivative of the kernel at stage ``i`` along
``(tdot_i, dX_i, dz_i, dL_{i+1})`` (the generated directional-derivative kernels ``f_dir``,
``hxhu_dir``, ``phix_dir``), ``tdot_i = s (1 + i T'/N)`` and ``ddtau = s T'/N`` (``s = 1``
includes the explicit time dependence and the growth of the horizon, ``s = 0`` leaves them
out). Single shooting has no residual terms (``X``, ``LMD`` follow from ``U``); multiple
shooting carries the residuals ``RX`` (states), ``RL`` (costates) and ``RU`` (``H_z``) of its
independent ``X``, ``LMD`` (:mod:`multiple`).

The sweeps run at points whose stage cache ``K`` (:mod:`shooting`) is already filled: by
``F_store`` in single shooting, by the residuals in multiple shooting. Implicit models then call
kernels that load each stage's factorisation of the mass matrix, accelerations and
``sin``/``cos`` pairs instead of computing them: the forcing sweeps (:func:`sweep`,
:func:`sweep_single_exact`, :func:`store_and_sweep`) call ``f_dir_store``, which also stores
the stage's residual Jacobian ``R_w``, and the GMRES products (:func:`sweep_product`)
``f_dir_kept``, which reads it; both leave the accelerations' direction ``da`` for
``hxhu_dir_kept`` in the backward half. So a product must follow a forcing sweep at the same
point. Explicit models (``NK = 0``) call ``f_dir`` and ``hxhu_dir``. The finite-difference variants need none of this:
they difference ``F`` or ``G`` as a whole.
"""

from numba import njit

from spacempc._jit import FASTMATH

from . import problem as _problem
from .problem import NUC, NX, f_dir, hxhu_dir, phix, phix_dir
from .shooting import f_keep, hxhu_kept
from .views import mat, row, seg

NK = getattr(_problem, "NK", 0)

if NK > 0:
    from .problem import f_dir_kept, f_dir_store, hxhu_dir_kept
else:  # explicit dynamics: nothing to load

    @njit(cache=True, fastmath=FASTMATH, inline="always")
    def f_dir_store(t, x, u, p, dt, dx, dz, keep, out):
        f_dir(t, x, u, p, dt, dx, dz, out)

    @njit(cache=True, fastmath=FASTMATH, inline="always")
    def f_dir_kept(t, x, u, p, dt, dx, dz, keep, out):
        f_dir(t, x, u, p, dt, dx, dz, out)

    @njit(cache=True, fastmath=FASTMATH, inline="always")
    def hxhu_dir_kept(t, x, u, lmd, p, dt, dx, dz, dl, keep, hx, hu):
        hxhu_dir(t, x, u, lmd, p, dt, dx, dz, dl, hx, hu)


def workspace_size(N):
    """Length of the flat float workspace that :func:`carve` cuts into views (plain Python: the
    controller sizes its buffer with it, and a compile costs a first run ~0.1 s)."""
    return N * (4 * NX + NUC) + 5 * NX


@njit(cache=True, inline="always")
def carve(W, N):
    """Views ``(FI, HXI, RU, RX, RL, PX, tx)`` of the workspace (``f_i``, ``H_x,i``, ``H_z,i``,
    the residuals, ``phi_x``, three scratch state vectors) and the number of entries used
    (= :func:`workspace_size`). The views are borrowed (:mod:`views`): they live no longer than
    ``W`` (called from Python, keep ``W`` alive while using them)."""
    o = 0
    FI = mat(W, o, N, NX)
    o += N * NX
    HXI = mat(W, o, N, NX)
    o += N * NX
    RU = mat(W, o, N, NUC)
    o += N * NUC
    RX = mat(W, o, N, NX)
    o += N * NX
    RL = mat(W, o, N + 1, NX)
    o += (N + 1) * NX
    PX = seg(W, o, NX)
    o += NX
    tx = mat(W, o, 3, NX)
    o += 3 * NX
    return (FI, HXI, RU, RX, RL, PX, tx), o


@njit(cache=True, fastmath=FASTMATH)
def sweep(dz, dx0, s, Tdot, T, cu, cs, zeta, t, U, X, LMD, K, p, ws, dX, dL, out):
    """Directional derivative of the optimality conditions along ``(dz, dx0, s)`` (module
    docstring): fills ``dX``, ``dL`` and ``out`` (``G`` over every stage row)."""
    FI, HXI, RU, RX, RL, tx = ws[0], ws[1], ws[2], ws[3], ws[4], ws[6]
    tx1, tx2 = tx[0], tx[1]
    N = FI.shape[0]
    dtau = T / N
    ddtau = s * Tdot / N
    czs = cs * zeta
    cz = cu * zeta
    for j in range(NX):
        dX[0, j] = dx0[j]
    for i in range(N):
        tdot = s * (1.0 + i * Tdot / N)
        f_dir_store(t + i * dtau, row(X, i), seg(U, i * NUC, NUC), p, tdot, row(dX, i), seg(dz, i * NUC, NUC), row(K, i),
                   tx1)
        for j in range(NX):
            dX[i + 1, j] = dX[i, j] + dtau * tx1[j] + ddtau * FI[i, j] + czs * RX[i, j]
    phix_dir(t + T, row(X, N), p, s * (1.0 + Tdot), row(dX, N), row(dL, N))
    for j in range(NX):
        dL[N, j] += czs * RL[N, j]
    for i in range(N - 1, -1, -1):
        tdot = s * (1.0 + i * Tdot / N)
        hxhu_dir_kept(t + i * dtau, row(X, i), seg(U, i * NUC, NUC), row(LMD, i + 1), p, tdot, row(dX, i),
                      seg(dz, i * NUC, NUC), row(dL, i + 1), row(K, i), tx2, seg(out, i * NUC, NUC))
        for k in range(NUC):
            out[i * NUC + k] += cz * RU[i, k]
        for j in range(NX):
            dL[i, j] = dL[i + 1, j] + dtau * tx2[j] + ddtau * HXI[i, j] + czs * RL[i, j]


@njit(cache=True, fastmath=FASTMATH)
def sweep_single_exact(dz, dx0, s, Tdot, T, cu, zeta, t, U, X, LMD, K, p, ws, dX, dL, out):
    """:func:`sweep` without the residual terms (``cs = 0``): single shooting, where ``X`` and
    ``LMD`` follow from ``U``, and every product of GMRES (no forcing, so the residual terms
    vanish in multiple shooting too). The update calls its two specialisations,
    :func:`store_and_sweep` (the forcing, with the prediction) and :func:`sweep_product`; this
    general form is their reference in the tests."""
    FI, HXI, RU, tx = ws[0], ws[1], ws[2], ws[6]
    tx1, tx2 = tx[0], tx[1]
    N = FI.shape[0]
    dtau = T / N
    ddtau = s * Tdot / N
    for j in range(NX):
        dX[0, j] = dx0[j]
    for i in range(N):
        ti = t + i * dtau
        tdot = s * (1.0 + i * Tdot / N)
        f_dir_store(ti, row(X, i), seg(U, i * NUC, NUC), p, tdot, row(dX, i), seg(dz, i * NUC, NUC), row(K, i), tx1)
        for j in range(NX):
            dX[i + 1, j] = dX[i, j] + dtau * tx1[j] + ddtau * FI[i, j]
    phix_dir(t + T, row(X, N), p, s * (1.0 + Tdot), row(dX, N), row(dL, N))
    cz = cu * zeta
    for i in range(N - 1, -1, -1):
        ti = t + i * dtau
        tdot = s * (1.0 + i * Tdot / N)
        hxhu_dir_kept(ti, row(X, i), seg(U, i * NUC, NUC), row(LMD, i + 1), p, tdot, row(dX, i),
                      seg(dz, i * NUC, NUC), row(dL, i + 1), row(K, i), tx2, seg(out, i * NUC, NUC))
        if cz != 0.0:
            for k in range(NUC):
                out[i * NUC + k] += cz * RU[i, k]
        for j in range(NX):
            dL[i, j] = dL[i + 1, j] + dtau * tx2[j] + ddtau * HXI[i, j]


@njit(cache=True, fastmath=FASTMATH)
def store_and_sweep(dz, dx0, Tdot, T, zeta, t, x0, U, X, LMD, K, p, ws, dX, dL, out):
    """:func:`shooting.F_store` at ``(U, x0, t)`` and :func:`sweep_single_exact` along
    ``(dz, dx0, s = 1)`` with ``cu = 1`` in one forward and one backward pass (the single/exact
    update's forcing): each stage's kernel and its directional derivative one after the other,
    at a point and a stage cache that are already in hand. Fills ``X``, ``LMD``, ``K``, ``RU``
    (``ws[2]``, ``H_z``), ``dX``, ``dL`` and ``out``; the values are those of the two calls in
    turn (``FI``, ``HXI`` stay in scratch: nothing after the forcing reads them)."""
    RU, tx = ws[2], ws[6]
    tx1, tx2, fi = tx[0], tx[1], tx[2]
    N = RU.shape[0]
    dtau = T / N
    ddtau = Tdot / N
    for j in range(NX):
        X[0, j] = x0[j]
        dX[0, j] = dx0[j]
    for i in range(N):
        ti = t + i * dtau
        tdot = 1.0 + i * Tdot / N
        xi, ui, ki = row(X, i), seg(U, i * NUC, NUC), row(K, i)
        f_keep(ti, xi, ui, p, fi, ki)
        f_dir_store(ti, xi, ui, p, tdot, row(dX, i), seg(dz, i * NUC, NUC), ki, tx1)
        for j in range(NX):
            X[i + 1, j] = X[i, j] + dtau * fi[j]
            dX[i + 1, j] = dX[i, j] + dtau * tx1[j] + ddtau * fi[j]
    phix(t + T, row(X, N), p, row(LMD, N))
    phix_dir(t + T, row(X, N), p, 1.0 + Tdot, row(dX, N), row(dL, N))
    for i in range(N - 1, -1, -1):
        ti = t + i * dtau
        tdot = 1.0 + i * Tdot / N
        xi, ui, ki, li = row(X, i), seg(U, i * NUC, NUC), row(K, i), row(LMD, i + 1)
        hxhu_kept(ti, xi, ui, li, p, ki, fi, row(RU, i))
        hxhu_dir_kept(ti, xi, ui, li, p, tdot, row(dX, i), seg(dz, i * NUC, NUC), row(dL, i + 1), ki, tx2,
                      seg(out, i * NUC, NUC))
        for k in range(NUC):
            out[i * NUC + k] += zeta * RU[i, k]
        for j in range(NX):
            LMD[i, j] = LMD[i + 1, j] + dtau * fi[j]
            dL[i, j] = dL[i + 1, j] + dtau * tx2[j] + ddtau * fi[j]


@njit(cache=True, fastmath=FASTMATH)
def sweep_product(dz, T, t, U, X, LMD, K, p, ws, dX, dL, out):
    """:func:`sweep_single_exact` along ``(dz, dx0 = 0, s = 0)`` with ``cu = 0``: a product of
    GMRES, in single and multiple shooting. With no time direction and no forcing, the terms in
    ``ddtau``, ``tdot`` and ``RU`` are zero and are left out, so a product reads only the
    stages' kernel inputs. The values are those of :func:`sweep_single_exact` up to rounding: the
    compiler may fuse the remaining multiply-adds differently (last-bit differences; every
    compile of this function still gives the same bits)."""
    N = ws[0].shape[0]
    tx = ws[6]
    tx1, tx2 = tx[0], tx[1]
    dtau = T / N
    for j in range(NX):
        dX[0, j] = 0.0
    for i in range(N):
        f_dir_kept(t + i * dtau, row(X, i), seg(U, i * NUC, NUC), p, 0.0, row(dX, i), seg(dz, i * NUC, NUC), row(K, i),
                   tx1)
        for j in range(NX):
            dX[i + 1, j] = dX[i, j] + dtau * tx1[j]
    phix_dir(t + T, row(X, N), p, 0.0, row(dX, N), row(dL, N))
    for i in range(N - 1, -1, -1):
        hxhu_dir_kept(t + i * dtau, row(X, i), seg(U, i * NUC, NUC), row(LMD, i + 1), p, 0.0, row(dX, i),
                      seg(dz, i * NUC, NUC), row(dL, i + 1), row(K, i), tx2, seg(out, i * NUC, NUC))
        for j in range(NX):
            dL[i, j] = dL[i + 1, j] + dtau * tx2[j]
