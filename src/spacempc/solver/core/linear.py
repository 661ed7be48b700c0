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
``f_dir_kept`` and ``hxhu_dir_kept``, which load each stage's factorisation of the mass matrix,
accelerations and ``sin``/``cos`` pairs instead of computing them (the forward sweep leaves the
accelerations' direction ``da`` for the backward one); explicit models (``NK = 0``)
call ``f_dir`` and ``hxhu_dir``. The finite-difference variants need none of this:
they difference ``F`` or ``G`` as a whole.
"""

from numba import njit

from spacempc._jit import FASTMATH

from . import problem as _problem
from .problem import NUC, NX, f_dir, hxhu_dir, phix_dir
from .views import mat, row, seg

NK = getattr(_problem, "NK", 0)

if NK > 0:
    from .problem import f_dir_kept, hxhu_dir_kept
else:  # explicit dynamics: nothing to load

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
        f_dir_kept(t + i * dtau, row(X, i), seg(U, i * NUC, NUC), p, tdot, row(dX, i), seg(dz, i * NUC, NUC), row(K, i),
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
    vanish in multiple shooting too)."""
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
        f_dir_kept(ti, row(X, i), seg(U, i * NUC, NUC), p, tdot, row(dX, i), seg(dz, i * NUC, NUC), row(K, i), tx1)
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
