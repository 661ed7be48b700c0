"""Linearised sweeps: directional derivatives of the optimality conditions along a direction.

One forward and one backward sweep give the directional derivative of the discretised
optimality conditions with respect to ``(U, x0, t)`` at a base point ``(U, X, LMD)``:

    dX_0 = dx0
    dX_{i+1} = dX_i + dtau (f_x dX_i + f_z dZ_i + f_t tdot_i) + ddtau f_i       + cs zeta RX_i
    dL_N     = phi_xx dX_N + phi_xt tdot_N                                     + cs zeta RL_N
    dL_i     = dL_{i+1} + dtau (H_xx dX_i + H_xz dZ_i + f_x' dL_{i+1} + H_xt tdot_i)
               + ddtau H_x,i                                                   + cs zeta RL_i
    G_i      = H_zx dX_i + H_zz dZ_i + f_z' dL_{i+1} + H_zt tdot_i               + cu zeta RU_i

with ``tdot_i = s (1 + i T'/N)`` and ``ddtau = s T'/N`` (``s = 1`` includes the explicit time
dependence, ``s = 0`` leaves it out). Single shooting uses ``cs = 0`` (``X``, ``LMD`` follow
from ``U``); multiple shooting carries the residuals ``RX`` (state), ``RL`` (costate), ``RU``
(``H_z``) of its independent ``X``, ``LMD`` and, with ``condense``, eliminates the dummy inputs
and multipliers ``w`` stage by stage from their own rows ``G_i[w] = 0``, so the output and the
Krylov space hold only the inputs ``u``.

``mode`` 0 (exact) uses the Jacobian blocks of :func:`linearize` (generated second derivatives);
``mode`` 1 (finite differences) re-evaluates the first-order kernels at the base point moved by
``h`` along the direction (the Jacobian of ``w``'s rows, needed to condense, by differences too).
"""

import math

from numba import njit

from spacempc._jit import FASTMATH

from .problem import (
    NU,
    NUC,
    NW,
    NX,
    f,
    ft,
    fu,
    fx,
    hu,
    hut,
    hxhu,
    hxt,
    hxu,
    hxx,
    huu,
    phix,
    phixt,
    phixx,
)

NWS = max(NW, 1)  # keep array shapes non-degenerate when a problem has no dummies/multipliers


@njit(cache=True)
def workspace_size(N):
    """Length of the flat float workspace :func:`carve` cuts into views."""
    per_stage = 2 * NX * NX + 2 * NX * NUC + NUC * NUC + 6 * NX + 2 * NUC + NWS * NWS
    return N * per_stage + NX * NX + 6 * NX + 2 * NUC + NWS * 3 + NWS * NWS


@njit(cache=True)
def carve(W, N):
    """Views of the workspace: Jacobian blocks, base values, residuals, condensation inverses,
    and the number of entries used (equal to :func:`workspace_size`)."""
    o = 0
    JFX = W[o:o + N * NX * NX].reshape((N, NX, NX))
    o += N * NX * NX
    JFU = W[o:o + N * NX * NUC].reshape((N, NX, NUC))
    o += N * NX * NUC
    JHXX = W[o:o + N * NX * NX].reshape((N, NX, NX))
    o += N * NX * NX
    JHXU = W[o:o + N * NX * NUC].reshape((N, NX, NUC))
    o += N * NX * NUC
    JHUU = W[o:o + N * NUC * NUC].reshape((N, NUC, NUC))
    o += N * NUC * NUC
    JFT = W[o:o + N * NX].reshape((N, NX))
    o += N * NX
    JHXT = W[o:o + N * NX].reshape((N, NX))
    o += N * NX
    JHUT = W[o:o + N * NUC].reshape((N, NUC))
    o += N * NUC
    FI = W[o:o + N * NX].reshape((N, NX))
    o += N * NX
    HXI = W[o:o + N * NX].reshape((N, NX))
    o += N * NX
    RU = W[o:o + N * NUC].reshape((N, NUC))
    o += N * NUC
    RX = W[o:o + N * NX].reshape((N, NX))
    o += N * NX
    RL = W[o:o + (N + 1) * NX].reshape((N + 1, NX))
    o += (N + 1) * NX
    WINV = W[o:o + N * NWS * NWS].reshape((N, NWS, NWS))
    o += N * NWS * NWS
    PXX = W[o:o + NX * NX].reshape((NX, NX))
    o += NX * NX
    PXT = W[o:o + NX]
    o += NX
    PX = W[o:o + NX]
    o += NX
    tmpx = W[o:o + NX]
    o += NX
    tmpx2 = W[o:o + NX]
    o += NX
    tmpx3 = W[o:o + NX]
    o += NX
    tmpz = W[o:o + NUC]
    o += NUC
    tmpz2 = W[o:o + NUC]
    o += NUC
    tmpw = W[o:o + NWS * 3].reshape((3, NWS))
    o += NWS * 3
    Hww = W[o:o + NWS * NWS].reshape((NWS, NWS))
    o += NWS * NWS
    views = (JFX, JFU, JHXX, JHXU, JHUU, JFT, JHXT, JHUT, FI, HXI, RU, RX, RL, WINV, PXX, PXT, PX, tmpx, tmpx2, tmpz, tmpz2, tmpw, Hww, tmpx3)
    return views, o


@njit(cache=True, fastmath=FASTMATH)
def invert_small(A, out, n):
    """``out = inv(A[:n, :n])`` by Gauss–Jordan with partial pivoting (``A`` is overwritten);
    ``False`` if singular."""
    M = A
    for i in range(n):
        for j in range(n):
            out[i, j] = 1.0 if i == j else 0.0
    for c in range(n):
        piv = c
        best = abs(M[c, c])
        for r in range(c + 1, n):
            if abs(M[r, c]) > best:
                best = abs(M[r, c])
                piv = r
        if best == 0.0 or not math.isfinite(best):
            return False
        if piv != c:
            for j in range(n):
                M[c, j], M[piv, j] = M[piv, j], M[c, j]
                out[c, j], out[piv, j] = out[piv, j], out[c, j]
        inv = 1.0 / M[c, c]
        for j in range(n):
            M[c, j] *= inv
            out[c, j] *= inv
        for r in range(n):
            if r != c:
                fac = M[r, c]
                if fac != 0.0:
                    for j in range(n):
                        M[r, j] -= fac * M[c, j]
                        out[r, j] -= fac * out[c, j]
    return True


@njit(cache=True, fastmath=FASTMATH)
def base_values(t, T, U, X, LMD, p, ws, multiple):
    """At the base point: ``f_i``, ``H_x,i``, ``H_z,i`` (= F), ``phi_x``; with ``multiple`` also
    the residuals of the state and costate equations of independent ``X``, ``LMD``."""
    FI, HXI, RU, RX, RL, PX = ws[8], ws[9], ws[10], ws[11], ws[12], ws[16]
    N = FI.shape[0]
    dtau = T / N
    for i in range(N):
        ti = t + i * dtau
        z = U[i * NUC:(i + 1) * NUC]
        f(ti, X[i], z, p, FI[i])
        hxhu(ti, X[i], z, LMD[i + 1], p, HXI[i], RU[i])
    phix(t + T, X[N], p, PX)
    if multiple:
        for i in range(N):
            for j in range(NX):
                RX[i, j] = X[i, j] + dtau * FI[i, j] - X[i + 1, j]
                RL[i, j] = LMD[i + 1, j] + dtau * HXI[i, j] - LMD[i, j]
        for j in range(NX):
            RL[N, j] = PX[j] - LMD[N, j]
    else:
        for i in range(N):
            for j in range(NX):
                RX[i, j] = 0.0
                RL[i, j] = 0.0
        for j in range(NX):
            RL[N, j] = 0.0


@njit(cache=True, fastmath=FASTMATH)
def linearize(t, T, U, X, LMD, p, ws, mode, condense, h):
    """Jacobian blocks at the base point (mode 0), and the inverses of ``H_ww`` per stage for
    condensing (exact in mode 0, by differences of ``H_z`` in mode 1). ``False`` if singular."""
    JFX, JFU, JHXX, JHXU, JHUU, JFT, JHXT, JHUT = ws[0], ws[1], ws[2], ws[3], ws[4], ws[5], ws[6], ws[7]
    RU, WINV, PXX, PXT = ws[10], ws[13], ws[14], ws[15]
    tmpz, tmpz2 = ws[19], ws[20]
    N = JFX.shape[0]
    dtau = T / N
    ok = True
    if mode == 0:
        for i in range(N):
            ti = t + i * dtau
            z = U[i * NUC:(i + 1) * NUC]
            fx(ti, X[i], z, p, JFX[i])
            fu(ti, X[i], z, p, JFU[i])
            hxx(ti, X[i], z, LMD[i + 1], p, JHXX[i])
            hxu(ti, X[i], z, LMD[i + 1], p, JHXU[i])
            huu(ti, X[i], z, LMD[i + 1], p, JHUU[i])
            ft(ti, X[i], z, p, JFT[i])
            hxt(ti, X[i], z, LMD[i + 1], p, JHXT[i])
            hut(ti, X[i], z, LMD[i + 1], p, JHUT[i])
        phixx(t + T, X[N], p, PXX)
        phixt(t + T, X[N], p, PXT)
    if condense and NW > 0:
        Hww = ws[22]
        for i in range(N):
            ti = t + i * dtau
            if mode == 0:
                for a in range(NW):
                    for b in range(NW):
                        Hww[a, b] = JHUU[i, NU + a, NU + b]
            else:
                z = U[i * NUC:(i + 1) * NUC]
                for b in range(NW):
                    for k in range(NUC):
                        tmpz[k] = z[k]
                    tmpz[NU + b] += h
                    hu(ti, X[i], tmpz, LMD[i + 1], p, tmpz2)
                    for a in range(NW):
                        Hww[a, b] = (tmpz2[NU + a] - RU[i, NU + a]) / h
            if not invert_small(Hww, WINV[i], NW):
                ok = False
    return ok


@njit(cache=True, fastmath=FASTMATH)
def sweep(dz, dx0, s, Tdot, T, cu, cs, zeta, t, U, X, LMD, p, ws, mode, condense, h, dX, dL, dZ, out):
    """Directional derivative of the optimality conditions (module docstring); fills ``dX``,
    ``dL``, ``dZ`` (the full stage direction, ``w`` rows solved when condensing) and ``out``
    (``G`` over all stage rows, or over the input rows only when condensing)."""
    JFX, JFU, JHXX, JHXU, JHUU, JFT, JHXT, JHUT = ws[0], ws[1], ws[2], ws[3], ws[4], ws[5], ws[6], ws[7]
    FI, HXI, RU, RX, RL, WINV, PXX, PXT, PX = ws[8], ws[9], ws[10], ws[11], ws[12], ws[13], ws[14], ws[15], ws[16]
    tmpx, tmpx2, tmpz, tmpz2, tmpw, tmpx3 = ws[17], ws[18], ws[19], ws[20], ws[21], ws[23]
    N = FI.shape[0]
    dtau = T / N
    ddtau = s * Tdot / N
    inv_h = 1.0 / h
    for j in range(NX):
        dX[0, j] = dx0[j]
    # ---------------------------------------------------------------- forward
    for i in range(N):
        ti = t + i * dtau
        tdot = s * (1.0 + i * Tdot / N)
        z = U[i * NUC:(i + 1) * NUC]
        if condense:
            for k in range(NU):
                dZ[i, k] = dz[i * NU + k]
            if NW > 0:
                # rhs_w = -(cu zeta RU_w + H_wx dX_i + H_wu du_i + H_wt tdot)
                rw = tmpw[0]
                if mode == 0:
                    for a in range(NW):
                        r = cu * zeta * RU[i, NU + a] + JHUT[i, NU + a] * tdot
                        for j in range(NX):
                            r += JHXU[i, j, NU + a] * dX[i, j]
                        for b in range(NU):
                            r += JHUU[i, NU + a, b] * dZ[i, b]
                        rw[a] = -r
                else:
                    for j in range(NX):
                        tmpx[j] = X[i, j] + h * dX[i, j]
                    for k in range(NUC):
                        tmpz[k] = z[k]
                    for k in range(NU):
                        tmpz[k] += h * dZ[i, k]
                    hu(ti + h * tdot, tmpx, tmpz, LMD[i + 1], p, tmpz2)
                    for a in range(NW):
                        rw[a] = -(cu * zeta * RU[i, NU + a] + (tmpz2[NU + a] - RU[i, NU + a]) * inv_h)
                for a in range(NW):
                    acc = 0.0
                    for b in range(NW):
                        acc += WINV[i, a, b] * rw[b]
                    dZ[i, NU + a] = acc
        else:
            for k in range(NUC):
                dZ[i, k] = dz[i * NUC + k]
        if mode == 0:
            for j in range(NX):
                acc = JFT[i, j] * tdot
                for k in range(NX):
                    acc += JFX[i, j, k] * dX[i, k]
                for k in range(NUC):
                    acc += JFU[i, j, k] * dZ[i, k]
                dX[i + 1, j] = dX[i, j] + dtau * acc + ddtau * FI[i, j] + cs * zeta * RX[i, j]
        else:
            for j in range(NX):
                tmpx[j] = X[i, j] + h * dX[i, j]
            for k in range(NUC):
                tmpz[k] = z[k] + h * dZ[i, k]
            f(ti + h * tdot, tmpx, tmpz, p, tmpx2)
            for j in range(NX):
                dX[i + 1, j] = dX[i, j] + dtau * (tmpx2[j] - FI[i, j]) * inv_h + ddtau * FI[i, j] + cs * zeta * RX[i, j]
    # ---------------------------------------------------------------- backward
    tdotN = s * (1.0 + Tdot)
    if mode == 0:
        for j in range(NX):
            acc = PXT[j] * tdotN
            for k in range(NX):
                acc += PXX[j, k] * dX[N, k]
            dL[N, j] = acc + cs * zeta * RL[N, j]
    else:
        for j in range(NX):
            tmpx[j] = X[N, j] + h * dX[N, j]
        phix(t + T + h * tdotN, tmpx, p, tmpx2)
        for j in range(NX):
            dL[N, j] = (tmpx2[j] - PX[j]) * inv_h + cs * zeta * RL[N, j]
    nout = NU if condense else NUC
    for i in range(N - 1, -1, -1):
        ti = t + i * dtau
        tdot = s * (1.0 + i * Tdot / N)
        if mode == 0:
            for k in range(nout):
                acc = JHUT[i, k] * tdot + cu * zeta * RU[i, k]
                for j in range(NX):
                    acc += JHXU[i, j, k] * dX[i, j] + JFU[i, j, k] * dL[i + 1, j]
                for m in range(NUC):
                    acc += JHUU[i, k, m] * dZ[i, m]
                out[i * nout + k] = acc
            for j in range(NX):
                acc = JHXT[i, j] * tdot
                for k in range(NX):
                    acc += JHXX[i, j, k] * dX[i, k] + JFX[i, k, j] * dL[i + 1, k]
                for k in range(NUC):
                    acc += JHXU[i, j, k] * dZ[i, k]
                dL[i, j] = dL[i + 1, j] + dtau * acc + ddtau * HXI[i, j] + cs * zeta * RL[i, j]
        else:
            z = U[i * NUC:(i + 1) * NUC]
            for j in range(NX):
                tmpx[j] = X[i, j] + h * dX[i, j]
                tmpx2[j] = LMD[i + 1, j] + h * dL[i + 1, j]
            for k in range(NUC):
                tmpz[k] = z[k] + h * dZ[i, k]
            hxhu(ti + h * tdot, tmpx, tmpz, tmpx2, p, tmpx3, tmpz2)
            for k in range(nout):
                out[i * nout + k] = (tmpz2[k] - RU[i, k]) * inv_h + cu * zeta * RU[i, k]
            for j in range(NX):
                dL[i, j] = dL[i + 1, j] + dtau * (tmpx3[j] - HXI[i, j]) * inv_h + ddtau * HXI[i, j] + cs * zeta * RL[i, j]
