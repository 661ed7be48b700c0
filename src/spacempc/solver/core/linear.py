"""Linearised sweeps: directional derivatives of the optimality conditions along a direction.

One forward and one backward sweep give the directional derivative of the discretised
optimality conditions with respect to ``(U, x0, t)`` at a base point ``(U, X, LMD)``:

    dX_0 = dx0
    dX_{i+1} = dX_i + dtau df_i + ddtau f_i                   + cs zeta RX_i
    dL_N     = d(phi_x)_N                                      + cs zeta RL_N
    dL_i     = dL_{i+1} + dtau d(H_x)_i + ddtau H_x,i          + cs zeta RL_i
    G_i      = d(H_z)_i                                        + cu zeta RU_i

where ``d(.)_i`` is the derivative of the kernel at stage ``i`` along
``(tdot_i, dX_i, dZ_i, dL_{i+1})``, ``tdot_i = s (1 + i T'/N)`` and ``ddtau = s T'/N``
(``s = 1`` includes the explicit time dependence and the growth of the horizon, ``s = 0``
leaves them out). Single shooting uses ``cs = 0`` (``X``, ``LMD`` follow from ``U``); multiple
shooting carries the residuals ``RX`` (states), ``RL`` (costates) and ``RU`` (``H_z``) of its
independent ``X``, ``LMD``, and with ``condense`` eliminates the dummy inputs and multipliers
``w`` stage by stage from their own rows ``G_i[w] = 0``, so that the output and the Krylov
space hold only the inputs ``u``.

``mode`` 0 (exact) calls the generated directional-derivative kernels (``f_dir``,
``hxhu_dir``, ``phix_dir``); ``mode`` 1 (finite differences) re-evaluates the first-order
kernels at the base point moved along the direction by ``h``, the step scaled up for
directions smaller than 1 (:func:`fd_step`), so that a tiny direction still moves the base
point by more than its rounding unit.
"""

import math

from numba import njit

from spacempc._jit import FASTMATH

from . import problem as _problem
from .problem import NU, NUC, NW, NX, f, f_dir, hu, huu, hxhu, hxhu_dir, phix, phix_dir
from .views import plane, row, seg

NWS = max(NW, 1)  # keeps array shapes non-degenerate for problems without dummies/multipliers
# H_w (dummy/multiplier rows of H_z) depends on the stage and p only: its directional derivative
# is H_wz dz, from the H_zz blocks of the condensation (no kernel call). Generated for explicit
# problems; assumed False where a problem module does not say (implicit dynamics).
HW_STAGE_ONLY = getattr(_problem, "HW_STAGE_ONLY", False)


@njit(cache=True)
def workspace_size(N):
    """Length of the flat float workspace that :func:`carve` cuts into views."""
    per_stage = 4 * NX + 2 * NUC + NUC * NUC + NWS * NWS + NU * NU
    return N * per_stage + 6 * NX + 3 * NUC + NWS + NWS * NWS + NU * NU


@njit(cache=True)
def carve(W, N):
    """Views of the workspace and the number of entries used (= :func:`workspace_size`)."""
    o = 0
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
    HZZ = W[o:o + N * NUC * NUC].reshape((N, NUC, NUC))
    o += N * NUC * NUC
    WINV = W[o:o + N * NWS * NWS].reshape((N, NWS, NWS))
    o += N * NWS * NWS
    PINV = W[o:o + N * NU * NU].reshape((N, NU, NU))
    o += N * NU * NU
    dZ = W[o:o + N * NUC].reshape((N, NUC))
    o += N * NUC
    PX = W[o:o + NX]
    o += NX
    tx = W[o:o + 3 * NX].reshape((3, NX))
    o += 3 * NX
    zx = W[o:o + NX]
    o += NX
    tz = W[o:o + 3 * NUC].reshape((3, NUC))
    o += 3 * NUC
    tw = W[o:o + NWS]
    o += NWS
    Hww = W[o:o + NWS * NWS].reshape((NWS, NWS))
    o += NWS * NWS
    S = W[o:o + NU * NU].reshape((NU, NU))
    o += NU * NU
    return (FI, HXI, RU, RX, RL, HZZ, WINV, PINV, dZ, PX, tx, zx, tz, tw, Hww, S), o


@njit(cache=True, fastmath=FASTMATH, inline="always")
def invert_small(M, out, n):
    """``out = inv(M[:n, :n])`` by Gauss–Jordan with partial pivoting (``M`` is overwritten);
    returns ``False`` if the matrix is singular."""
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


@njit(cache=True, inline="always")
def absmax(a, n, m):
    """``max(m, |a_0|, ..., |a_{n-1}|)``, NaN entries ignored. ``n`` is a compile-time constant
    at every call site (``NX``, ``NUC``), so the loop unrolls; two interleaved maxima halve the
    chain of dependent compares. A maximum is exact, so the order never changes the value."""
    m0 = m
    m1 = 0.0
    for j in range(0, n - 1, 2):
        v0 = abs(a[j])
        v1 = abs(a[j + 1])
        m0 = v0 if v0 > m0 else m0
        m1 = v1 if v1 > m1 else m1
    if n % 2 == 1:
        v = abs(a[n - 1])
        m0 = v if v > m0 else m0
    return m1 if m1 > m0 else m0


@njit(cache=True, inline="always")
def fd_scale(h, m):
    """The forward-difference step for a direction whose largest entry is ``m`` (see
    :func:`fd_step`): ``h / m`` for ``0 < m < 1``, else ``h``."""
    if 0.0 < m < 1.0:
        return h / m
    return h


@njit(cache=True, inline="always")
def fd_step(h, a, b, c, d, s0):
    """Forward-difference step along the direction made of ``a, b, c, d`` (vectors) and ``s0``
    (a scalar): ``h / max|direction|`` for a direction whose entries are all below 1, so that
    its largest entry moves the base point by ``h``; ``h`` itself for larger (or zero)
    directions. Unscaled steps along the tiny preconditioned directions of multiple shooting
    (``P^-1 v``, ``~ v^2 / (mu r^2)`` near an active bound) moved the base point by less than
    its rounding unit at ``h <= 2e-8``, and the products were garbage. Large directions keep
    the plain step: their costate entries (~1e3) would otherwise shrink the step of the state
    and input entries below their rounding unit, and ``H`` is linear in the costates, so the
    large step costs no truncation error there.

    The sweeps call :func:`fd_scale` of :func:`absmax` over just the parts a direction has
    (the same value, without scanning zero vectors)."""
    m = absmax(a, a.shape[0], abs(s0))
    m = absmax(b, b.shape[0], m)
    m = absmax(c, c.shape[0], m)
    m = absmax(d, d.shape[0], m)
    return fd_scale(h, m)


@njit(cache=True, fastmath=FASTMATH)
def base_values(t, T, U, X, LMD, p, ws, multiple):
    """At the base point: ``f_i``, ``H_x,i``, ``H_z,i`` (= F), ``phi_x``; with ``multiple``
    also the residuals of the state and costate equations of independent ``X``, ``LMD``."""
    FI, HXI, RU, RX, RL, PX = ws[0], ws[1], ws[2], ws[3], ws[4], ws[9]
    N = FI.shape[0]
    dtau = T / N
    for i in range(N):
        ti = t + i * dtau
        z = seg(U, i * NUC, NUC)
        f(ti, row(X, i), z, p, row(FI, i))
        hxhu(ti, row(X, i), z, row(LMD, i + 1), p, row(HXI, i), row(RU, i))
    phix(t + T, row(X, N), p, PX)
    for i in range(N):
        for j in range(NX):
            if multiple:
                RX[i, j] = X[i, j] + dtau * FI[i, j] - X[i + 1, j]
                RL[i, j] = LMD[i + 1, j] + dtau * HXI[i, j] - LMD[i, j]
            else:
                RX[i, j] = 0.0
                RL[i, j] = 0.0
    for j in range(NX):
        RL[N, j] = PX[j] - LMD[N, j] if multiple else 0.0


@njit(cache=True, fastmath=FASTMATH)
def condensation(t, T, U, X, LMD, p, ws, mode, h):
    """Per stage: ``inv(H_ww)`` to condense the dummies/multipliers ``w``, and the block-Jacobi
    preconditioner ``inv(H_uu - H_uw inv(H_ww) H_wu)`` (the stage's condensed Hessian, the
    coupling through the dynamics left out). ``H_zz`` is exact (mode 0) or by differences of
    ``H_z`` (mode 1). Returns ``False`` if some ``H_ww`` is singular."""
    RU, HZZ, WINV, PINV, tz, Hww, S = ws[2], ws[5], ws[6], ws[7], ws[12], ws[14], ws[15]
    tz0, tz1 = tz[0], tz[1]
    N = RU.shape[0]
    dtau = T / N
    ok = True
    for i in range(N):
        ti = t + i * dtau
        z = seg(U, i * NUC, NUC)
        H = plane(HZZ, i)
        if mode == 0:
            huu(ti, row(X, i), z, row(LMD, i + 1), p, H)
        else:
            for b in range(NUC):
                for k in range(NUC):
                    tz0[k] = z[k]
                tz0[b] += h
                hu(ti, row(X, i), tz0, row(LMD, i + 1), p, tz1)
                for a in range(NUC):
                    H[a, b] = (tz1[a] - RU[i, a]) / h
        if NW > 0:
            for a in range(NW):
                for b in range(NW):
                    Hww[a, b] = H[NU + a, NU + b]
            if not invert_small(Hww, plane(WINV, i), NW):
                ok = False
        for a in range(NU):
            for b in range(NU):
                acc = H[a, b]
                for c in range(NW):
                    for d in range(NW):
                        acc -= H[a, NU + c] * WINV[i, c, d] * H[NU + d, b]
                S[a, b] = acc
        if not invert_small(S, plane(PINV, i), NU):
            for a in range(NU):
                for b in range(NU):
                    PINV[i, a, b] = 1.0 if a == b else 0.0
    return ok


@njit(cache=True, fastmath=FASTMATH)
def apply_pinv(ws, v, out):
    """``out = P^-1 v`` with the block-Jacobi preconditioner of :func:`condensation`."""
    PINV = ws[7]
    N = PINV.shape[0]
    for i in range(N):
        for a in range(NU):
            acc = 0.0
            for b in range(NU):
                acc += PINV[i, a, b] * v[i * NU + b]
            out[i * NU + a] = acc


@njit(cache=True, fastmath=FASTMATH)
def sweep(dz, dx0, s, Tdot, T, cu, cs, zeta, t, U, X, LMD, p, ws, mode, condense, h, dX, dL, out):
    """Directional derivative of the optimality conditions (see the module docstring).

    Fills ``dX``, ``dL``, the full stage direction ``ws[8]`` (``dZ``, with the ``w`` rows solved
    when condensing) and ``out`` (``G`` over all stage rows, or the input rows only when
    condensing).
    """
    FI, HXI, RU, RX, RL, WINV, dZ, PX = ws[0], ws[1], ws[2], ws[3], ws[4], ws[6], ws[8], ws[9]
    tx, zx, tz, tw = ws[10], ws[11], ws[12], ws[13]
    tx0, tx1, tx2, tz0, tz1 = tx[0], tx[1], tx[2], tz[0], tz[1]
    N = FI.shape[0]
    dtau = T / N
    ddtau = s * Tdot / N
    for j in range(NX):
        dX[0, j] = dx0[j]
        zx[j] = 0.0
    # ---------------------------------------------------------------- forward
    for i in range(N):
        ti = t + i * dtau
        tdot = s * (1.0 + i * Tdot / N)
        z = seg(U, i * NUC, NUC)
        if condense:
            for k in range(NUC):
                dZ[i, k] = dz[i * NU + k] if k < NU else 0.0
            if NW > 0:
                # w rows: H_ww dw = -(cu zeta RU_w + d(H_w) along (tdot, dX_i, (du_i, 0)))
                if mode == 0:
                    hxhu_dir(ti, row(X, i), z, row(LMD, i + 1), p, tdot, row(dX, i), row(dZ, i), zx, tx2, tz1)
                else:
                    e = fd_scale(h, absmax(row(dZ, i), NUC, absmax(row(dX, i), NX, abs(tdot))))
                    for j in range(NX):
                        tx0[j] = X[i, j] + e * dX[i, j]
                    for k in range(NUC):
                        tz0[k] = z[k] + e * dZ[i, k]
                    hu(ti + e * tdot, tx0, tz0, row(LMD, i + 1), p, tz1)
                    inv_e = 1.0 / e
                    for k in range(NUC):
                        tz1[k] = (tz1[k] - RU[i, k]) * inv_e
                for a in range(NW):
                    tw[a] = -(cu * zeta * RU[i, NU + a] + tz1[NU + a])
                for a in range(NW):
                    acc = 0.0
                    for b in range(NW):
                        acc += WINV[i, a, b] * tw[b]
                    dZ[i, NU + a] = acc
        else:
            for k in range(NUC):
                dZ[i, k] = dz[i * NUC + k]
        if mode == 0:
            f_dir(ti, row(X, i), z, p, tdot, row(dX, i), row(dZ, i), tx1)
        else:
            e = fd_scale(h, absmax(row(dZ, i), NUC, absmax(row(dX, i), NX, abs(tdot))))
            for j in range(NX):
                tx0[j] = X[i, j] + e * dX[i, j]
            for k in range(NUC):
                tz0[k] = z[k] + e * dZ[i, k]
            f(ti + e * tdot, tx0, tz0, p, tx1)
            inv_e = 1.0 / e
            for j in range(NX):
                tx1[j] = (tx1[j] - FI[i, j]) * inv_e
        for j in range(NX):
            dX[i + 1, j] = dX[i, j] + dtau * tx1[j] + ddtau * FI[i, j] + cs * zeta * RX[i, j]
    # ---------------------------------------------------------------- backward
    tdotN = s * (1.0 + Tdot)
    if mode == 0:
        phix_dir(t + T, row(X, N), p, tdotN, row(dX, N), tx1)
    else:
        e = fd_scale(h, absmax(row(dX, N), NX, abs(tdotN)))
        for j in range(NX):
            tx0[j] = X[N, j] + e * dX[N, j]
        phix(t + T + e * tdotN, tx0, p, tx1)
        inv_e = 1.0 / e
        for j in range(NX):
            tx1[j] = (tx1[j] - PX[j]) * inv_e
    for j in range(NX):
        dL[N, j] = tx1[j] + cs * zeta * RL[N, j]
    nout = NU if condense else NUC
    for i in range(N - 1, -1, -1):
        ti = t + i * dtau
        tdot = s * (1.0 + i * Tdot / N)
        z = seg(U, i * NUC, NUC)
        if mode == 0:
            hxhu_dir(ti, row(X, i), z, row(LMD, i + 1), p, tdot, row(dX, i), row(dZ, i), row(dL, i + 1), tx2, tz1)
        else:
            e = fd_scale(h, absmax(row(dL, i + 1), NX, absmax(row(dZ, i), NUC, absmax(row(dX, i), NX, abs(tdot)))))
            for j in range(NX):
                tx0[j] = X[i, j] + e * dX[i, j]
                tx1[j] = LMD[i + 1, j] + e * dL[i + 1, j]
            for k in range(NUC):
                tz0[k] = z[k] + e * dZ[i, k]
            hxhu(ti + e * tdot, tx0, tz0, tx1, p, tx2, tz1)
            inv_e = 1.0 / e
            for j in range(NX):
                tx2[j] = (tx2[j] - HXI[i, j]) * inv_e
            for k in range(NUC):
                tz1[k] = (tz1[k] - RU[i, k]) * inv_e
        for k in range(nout):
            out[i * nout + k] = tz1[k] + cu * zeta * RU[i, k]
        for j in range(NX):
            dL[i, j] = dL[i + 1, j] + dtau * tx2[j] + ddtau * HXI[i, j] + cs * zeta * RL[i, j]


@njit(cache=True, fastmath=FASTMATH)
def sweep_single_exact(dz, dx0, s, Tdot, T, cu, zeta, t, U, X, LMD, p, ws, dX, dL, out):
    """:func:`sweep` for single shooting with exact directional derivatives (``mode`` 0,
    ``cs`` 0, no condensation), without the branches and copies of the general sweep: one
    ``f_dir`` and one ``hxhu_dir`` per stage, ``dz`` and ``out`` over all stage rows."""
    FI, HXI, RU, tx = ws[0], ws[1], ws[2], ws[10]
    tx1, tx2 = tx[1], tx[2]
    N = FI.shape[0]
    dtau = T / N
    ddtau = s * Tdot / N
    for j in range(NX):
        dX[0, j] = dx0[j]
    for i in range(N):
        ti = t + i * dtau
        tdot = s * (1.0 + i * Tdot / N)
        f_dir(ti, row(X, i), seg(U, i * NUC, NUC), p, tdot, row(dX, i), seg(dz, i * NUC, NUC), tx1)
        for j in range(NX):
            dX[i + 1, j] = dX[i, j] + dtau * tx1[j] + ddtau * FI[i, j]
    phix_dir(t + T, row(X, N), p, s * (1.0 + Tdot), row(dX, N), row(dL, N))
    cz = cu * zeta
    for i in range(N - 1, -1, -1):
        ti = t + i * dtau
        tdot = s * (1.0 + i * Tdot / N)
        hxhu_dir(ti, row(X, i), seg(U, i * NUC, NUC), row(LMD, i + 1), p, tdot, row(dX, i),
                 seg(dz, i * NUC, NUC), row(dL, i + 1), tx2, seg(out, i * NUC, NUC))
        if cz != 0.0:
            for k in range(NUC):
                out[i * NUC + k] += cz * RU[i, k]
        for j in range(NX):
            dL[i, j] = dL[i + 1, j] + dtau * tx2[j] + ddtau * HXI[i, j]


@njit(cache=True, inline="always")
def _condense_w(i, dz, cz, ws):
    """``dZ_i = (du_i, dw_i)`` with ``H_ww dw_i = -(cz RU_w,i + H_wu du_i)``: the ``w`` rows of
    the linearised conditions when ``H_w`` depends on the stage only (``HW_STAGE_ONLY``)."""
    RU, HZZ, WINV, dZ, tw = ws[2], ws[5], ws[6], ws[8], ws[13]
    for k in range(NU):
        dZ[i, k] = dz[i * NU + k]
    for a in range(NW):
        acc = cz * RU[i, NU + a]
        for b in range(NU):
            acc += HZZ[i, NU + a, b] * dZ[i, b]
        tw[a] = -acc
    for a in range(NW):
        acc = 0.0
        for b in range(NW):
            acc += WINV[i, a, b] * tw[b]
        dZ[i, NU + a] = acc


@njit(cache=True, fastmath=FASTMATH)
def sweep_condensed(dz, dx0, s, Tdot, T, cu, cs, zeta, t, U, X, LMD, p, ws, h, dX, dL, out, exact):
    """:func:`sweep` for multiple shooting (``condense``) of a problem whose ``H_w`` depends on
    the stage only (``HW_STAGE_ONLY``): the ``w`` rows are solved from the condensation's
    ``H_zz`` blocks, so a stage costs one ``f`` and one ``(H_x, H_z)`` evaluation (or their
    directional derivatives with ``exact``), like single shooting. ``exact`` must be a
    compile-time constant of the caller's path (it selects the kernels)."""
    FI, HXI, RU, RX, RL, dZ, PX = ws[0], ws[1], ws[2], ws[3], ws[4], ws[8], ws[9]
    tx, zx, tz = ws[10], ws[11], ws[12]
    tx0, tx1, tx2, tz0, tz1 = tx[0], tx[1], tx[2], tz[0], tz[1]
    N = FI.shape[0]
    dtau = T / N
    ddtau = s * Tdot / N
    cz = cu * zeta
    czs = cs * zeta
    for j in range(NX):
        dX[0, j] = dx0[j]
        zx[j] = 0.0
    for i in range(N):
        ti = t + i * dtau
        tdot = s * (1.0 + i * Tdot / N)
        _condense_w(i, dz, cz, ws)
        if exact:
            f_dir(ti, row(X, i), seg(U, i * NUC, NUC), p, tdot, row(dX, i), row(dZ, i), tx1)
        else:
            e = fd_scale(h, absmax(row(dZ, i), NUC, absmax(row(dX, i), NX, abs(tdot))))
            for j in range(NX):
                tx0[j] = X[i, j] + e * dX[i, j]
            for k in range(NUC):
                tz0[k] = U[i * NUC + k] + e * dZ[i, k]
            f(ti + e * tdot, tx0, tz0, p, tx1)
            inv_e = 1.0 / e
            for j in range(NX):
                tx1[j] = (tx1[j] - FI[i, j]) * inv_e
        for j in range(NX):
            dX[i + 1, j] = dX[i, j] + dtau * tx1[j] + ddtau * FI[i, j] + czs * RX[i, j]
    tdotN = s * (1.0 + Tdot)
    if exact:
        phix_dir(t + T, row(X, N), p, tdotN, row(dX, N), tx1)
    else:
        e = fd_scale(h, absmax(row(dX, N), NX, abs(tdotN)))
        for j in range(NX):
            tx0[j] = X[N, j] + e * dX[N, j]
        phix(t + T + e * tdotN, tx0, p, tx1)
        inv_e = 1.0 / e
        for j in range(NX):
            tx1[j] = (tx1[j] - PX[j]) * inv_e
    for j in range(NX):
        dL[N, j] = tx1[j] + czs * RL[N, j]
    for i in range(N - 1, -1, -1):
        ti = t + i * dtau
        tdot = s * (1.0 + i * Tdot / N)
        if exact:
            hxhu_dir(ti, row(X, i), seg(U, i * NUC, NUC), row(LMD, i + 1), p, tdot, row(dX, i), row(dZ, i),
                     row(dL, i + 1), tx2, tz1)
        else:
            e = fd_scale(h, absmax(row(dL, i + 1), NX, absmax(row(dZ, i), NUC, absmax(row(dX, i), NX, abs(tdot)))))
            for j in range(NX):
                tx0[j] = X[i, j] + e * dX[i, j]
                tx1[j] = LMD[i + 1, j] + e * dL[i + 1, j]
            for k in range(NUC):
                tz0[k] = U[i * NUC + k] + e * dZ[i, k]
            hxhu(ti + e * tdot, tx0, tz0, tx1, p, tx2, tz1)
            inv_e = 1.0 / e
            for j in range(NX):
                tx2[j] = (tx2[j] - HXI[i, j]) * inv_e
            for k in range(NU):
                tz1[k] = (tz1[k] - RU[i, k]) * inv_e
        for k in range(NU):
            out[i * NU + k] = tz1[k] + cz * RU[i, k]
        for j in range(NX):
            dL[i, j] = dL[i + 1, j] + dtau * tx2[j] + ddtau * HXI[i, j] + czs * RL[i, j]
