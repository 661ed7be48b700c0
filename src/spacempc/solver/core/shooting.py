"""Single shooting: the optimality function F(U, x, t) of the discretised OCP (SPEC §5).

``U`` is flat ``(N * NUC,)``: stage ``i`` is ``U[i*NUC:(i+1)*NUC] = (u_i, v_i, mu_i)``.
Work arrays ``X`` and ``LMD`` are ``(N + 1, NX)``: predicted states and costates.

``K`` ``(N, NK)`` is the stage cache of implicit dynamics (the paper's eq. 1, see
:mod:`spacempc._implicit`): the forward sweep's ``f_keep`` leaves in row ``i`` what stage ``i``
computed at ``(t_i, x_i, u_i)`` (the factorisation of the mass matrix, the accelerations, the
``sin``/``cos`` pairs) and the backward sweep's ``hxhu_kept`` at the same point loads it instead
of computing it again. Explicit problems have ``NK = 0`` and call ``f`` and ``hxhu``.
"""

from numba import njit

from spacempc._jit import FASTMATH

from . import problem as _problem
from .problem import NUC, NX, f, hxhu, phix
from .views import row, seg

NK = getattr(_problem, "NK", 0)

if NK > 0:
    from .problem import f_keep, hxhu_kept
else:

    @njit(cache=True, fastmath=FASTMATH, inline="always")
    def f_keep(t, x, u, p, out, keep):
        f(t, x, u, p, out)

    @njit(cache=True, fastmath=FASTMATH, inline="always")
    def hxhu_kept(t, x, u, lmd, p, keep, hx, hu):
        hxhu(t, x, u, lmd, p, hx, hu)


@njit(cache=True, fastmath=FASTMATH)
def F(U, x0, t, T, p, X, LMD, K, fbuf, out):
    """Write F(U, x0, t) into ``out`` for horizon length ``T``; ``X``, ``LMD`` (and ``K``) are
    filled too.

    x_{i+1} = x_i + dtau f(x_i, u_i, t_i);  lmd_N = phi_x(x_N);
    lmd_i = lmd_{i+1} + dtau H_x(x_i, u_i, lmd_{i+1}, t_i);  F_i = H_u(x_i, u_i, lmd_{i+1}, t_i).
    """
    N = U.shape[0] // NUC
    dtau = T / N
    for j in range(NX):
        X[0, j] = x0[j]
    for i in range(N):
        ti = t + i * dtau
        f_keep(ti, row(X, i), seg(U, i * NUC, NUC), p, fbuf, row(K, i))
        for j in range(NX):
            X[i + 1, j] = X[i, j] + dtau * fbuf[j]
    phix(t + T, row(X, N), p, row(LMD, N))
    for i in range(N - 1, -1, -1):
        ti = t + i * dtau
        hxhu_kept(ti, row(X, i), seg(U, i * NUC, NUC), row(LMD, i + 1), p, row(K, i), fbuf, seg(out, i * NUC, NUC))
        for j in range(NX):
            LMD[i, j] = LMD[i + 1, j] + dtau * fbuf[j]


@njit(cache=True, fastmath=FASTMATH)
def F_store(U, x0, t, T, p, X, LMD, K, FI, HXI, out):
    """:func:`F`, also keeping ``f`` and ``H_x`` of every stage (``FI``, ``HXI``: ``(N, NX)``)
    for the linearised sweeps. single/exact's update takes it in one pass with its forcing sweep
    (:func:`linear.store_and_sweep`); this two-pass form is the reference the tests hold that
    pass to."""
    N = U.shape[0] // NUC
    dtau = T / N
    for j in range(NX):
        X[0, j] = x0[j]
    for i in range(N):
        ti = t + i * dtau
        f_keep(ti, row(X, i), seg(U, i * NUC, NUC), p, row(FI, i), row(K, i))
        for j in range(NX):
            X[i + 1, j] = X[i, j] + dtau * FI[i, j]
    phix(t + T, row(X, N), p, row(LMD, N))
    for i in range(N - 1, -1, -1):
        ti = t + i * dtau
        hxhu_kept(ti, row(X, i), seg(U, i * NUC, NUC), row(LMD, i + 1), p, row(K, i), row(HXI, i),
                  seg(out, i * NUC, NUC))
        for j in range(NX):
            LMD[i, j] = LMD[i + 1, j] + dtau * HXI[i, j]
