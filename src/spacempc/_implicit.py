"""Kernels of problems with implicit dynamics ``M(t, x, p) a = r(t, x, u, p)`` (the paper's eq. 1).

The mass matrix ``M`` (the paper's ``H(q)``, symmetric positive definite) is never inverted
symbolically. Each generated kernel computes ``M`` and the forcing ``r = Q - C`` as straight-line
code, factors ``M = L D L'`` numerically (an unrolled square-root-free Cholesky factorisation
whose structural zeros, e.g. between separate bodies, are skipped) and solves:

* ``a = M^-1 r``: the accelerations, which the dynamics ``f(t, x, u, a, p)`` use as symbols;
* ``nu = M^-1 H_a``: the adjoint of the residual ``R = M a - r``. With the augmented Hamiltonian
  ``Hh = H(x, z, lmd, a) - nu' R(x, z, a)``, which is stationary in ``a`` at that ``nu``, the
  total derivatives of ``H`` are ``H_x = Hh_x`` and ``H_z = Hh_z``, so ``lmd' f_x`` costs one
  transposed solve (``M`` is symmetric) instead of a symbolic inverse;
* for directional derivatives along ``(dt, dx, dz, dl)``: ``da = -M^-1 dR`` (``dR`` the
  derivative of ``R`` at fixed ``a``) and ``dnu = M^-1 d(Hh_a)`` (at fixed ``nu``), then
  ``d(Hh_x)`` and ``d(Hh_z)`` along ``(dt, dx, dz, dl, da, dnu)``.

All symbolic derivatives come from SymPy; one common-subexpression elimination covers a whole
kernel and its pieces are scheduled around the solves that they depend on. Jacobian kernels
(``fx``, ``hxx``, ``huu`` ...) are the directional kernels applied to unit vectors.
"""

from __future__ import annotations

import sympy as sp

__all__ = ["derive_implicit"]


class _Kernel:
    """One generated kernel: solves with ``M`` interleaved with straight-line code."""

    def __init__(self, M: sp.Matrix, subs: dict, printer):
        self.M = M
        self.n = M.shape[0]
        self.subs = subs
        self.printer = printer
        # structural pattern of the Cholesky factor (fill-in included)
        n = self.n
        nz = [[M[i, j] != 0 for j in range(n)] for i in range(n)]
        for j in range(n):
            for i in range(j + 1, n):
                if not nz[i][j]:
                    nz[i][j] = any(nz[i][k] and nz[j][k] for k in range(j))
        self.nz = nz

    def _chol_lines(self, ind):
        """``M = L D L'`` (``L`` unit lower triangular): no square roots, and for a diagonal
        ``M`` the solve is exactly ``b_i * (1 / M_ii)``."""
        n, nz, lines = self.n, self.nz, []
        for j in range(n):
            acc = " - ".join([f"_M{j}_{j}"] + [f"_L{j}_{k} * _L{j}_{k} * _D{k}" for k in range(j) if nz[j][k]])
            lines.append(f"{ind}_D{j} = {acc}")
            lines.append(f"{ind}_iD{j} = 1.0 / _D{j}")
            for i in range(j + 1, n):
                if nz[i][j]:
                    terms = [f"_L{i}_{k} * _L{j}_{k} * _D{k}" for k in range(j) if nz[i][k] and nz[j][k]]
                    m = f"_M{i}_{j}" if self.M[i, j] != 0 else "0.0"
                    acc = " - ".join([m] + terms)
                    lines.append(f"{ind}_L{i}_{j} = ({acc}) * _iD{j}")
        return lines

    def _solve_lines(self, b: list[str], out: list[str], ind):
        n, nz, lines = self.n, self.nz, []
        for i in range(n):
            terms = [f"_L{i}_{k} * _y{k}" for k in range(i) if nz[i][k]]
            lines.append(f"{ind}_y{i} = " + (" - ".join([b[i]] + terms) if terms else b[i]))
        for i in range(n - 1, -1, -1):
            terms = [f"_L{k}_{i} * {out[k]}" for k in range(i + 1, n) if nz[k][i]]
            head = f"_y{i} * _iD{i}"
            lines.append(f"{ind}{out[i]} = " + (" - ".join([head] + terms) if terms else head))
        return lines

    def body(self, solves, outputs, ind="    "):
        """Lines of a kernel: ``solves`` is ``[(out_symbols, rhs_exprs), ...]`` in order (the
        first one is ``a = M^-1 r``), ``outputs`` ``[(target, expr), ...]`` after the last."""
        n = self.n
        pr = self.printer.doprint
        level: dict = {}
        for k, (syms, _) in enumerate(solves):
            for s in syms:
                level[s.xreplace(self.subs)] = k + 1
        mt = [(i, j) for i in range(n) for j in range(i + 1) if self.M[i, j] != 0]
        flat = [self.M[i, j] for i, j in mt]
        sizes = [len(flat)]
        for _, rhs in solves:
            flat += list(rhs)
            sizes.append(len(rhs))
        flat += [e for _, e in outputs]
        flat = [sp.sympify(e).xreplace(self.subs) for e in flat]
        repl, reduced = sp.cse(flat, symbols=sp.numbered_symbols("_c"), optimizations=None, order="none")
        for s, e in repl:
            level[s] = max([level.get(v, 0) for v in e.free_symbols], default=0)
        done = [False] * len(repl)
        lines: list[str] = []

        def emit_upto(k):
            for idx, (s, e) in enumerate(repl):
                if not done[idx] and level[s] <= k:
                    lines.append(f"{ind}{s} = {pr(e)}")
                    done[idx] = True

        pos = 0
        emit_upto(0)
        for (i, j), e in zip(mt, reduced[pos:pos + sizes[0]]):
            lines.append(f"{ind}_M{i}_{j} = {pr(e)}")
        pos += sizes[0]
        lines += self._chol_lines(ind)
        for k, (syms, _) in enumerate(solves):
            emit_upto(k)
            b = [f"_b{k}_{i}" for i in range(n)]
            for name, e in zip(b, reduced[pos:pos + sizes[k + 1]]):
                lines.append(f"{ind}{name} = {pr(e)}")
            pos += sizes[k + 1]
            lines += self._solve_lines(b, [str(s.xreplace(self.subs)) for s in syms], ind)
        emit_upto(len(solves))
        for (tgt, _), e in zip(outputs, reduced[pos:]):
            lines.append(f"{ind}{tgt} = {pr(e)}")
        return lines


_MATRIX_KERNELS = '''
@njit(cache=True, fastmath=FASTMATH)
def fx(t, x, u, p, out):
    dx = np.zeros(NX)
    dz = np.zeros(NUC)
    col = np.empty(NX)
    for j in range(NX):
        dx[j] = 1.0
        f_dir(t, x, u, p, 0.0, dx, dz, col)
        dx[j] = 0.0
        for i in range(NX):
            out[i, j] = col[i]


@njit(cache=True, fastmath=FASTMATH)
def fu(t, x, u, p, out):
    dx = np.zeros(NX)
    dz = np.zeros(NUC)
    col = np.empty(NX)
    for j in range(NUC):
        dz[j] = 1.0
        f_dir(t, x, u, p, 0.0, dx, dz, col)
        dz[j] = 0.0
        for i in range(NX):
            out[i, j] = col[i]


@njit(cache=True, fastmath=FASTMATH)
def ft(t, x, u, p, out):
    f_dir(t, x, u, p, 1.0, np.zeros(NX), np.zeros(NUC), out)


@njit(cache=True, fastmath=FASTMATH)
def _h_cols(t, x, u, lmd, p, which, outx, outz):
    """Columns of the second derivatives of H along unit directions of x (which 0) or z (1),
    or along t (which 2); hx parts into outx, hz parts into outz."""
    dx = np.zeros(NX)
    dz = np.zeros(NUC)
    dl = np.zeros(NX)
    cx = np.empty(NX)
    cz = np.empty(NUC)
    n = NX if which == 0 else (NUC if which == 1 else 1)
    for j in range(n):
        dtt = 0.0
        if which == 0:
            dx[j] = 1.0
        elif which == 1:
            dz[j] = 1.0
        else:
            dtt = 1.0
        hxhu_dir(t, x, u, lmd, p, dtt, dx, dz, dl, cx, cz)
        if which == 0:
            dx[j] = 0.0
        elif which == 1:
            dz[j] = 0.0
        for i in range(NX):
            outx[i, j] = cx[i]
        for i in range(NUC):
            outz[i, j] = cz[i]


@njit(cache=True, fastmath=FASTMATH)
def hxx(t, x, u, lmd, p, out):
    _h_cols(t, x, u, lmd, p, 0, out, np.empty((NUC, NX)))


@njit(cache=True, fastmath=FASTMATH)
def hxu(t, x, u, lmd, p, out):
    _h_cols(t, x, u, lmd, p, 1, out, np.empty((NUC, NUC)))


@njit(cache=True, fastmath=FASTMATH)
def huu(t, x, u, lmd, p, out):
    _h_cols(t, x, u, lmd, p, 1, np.empty((NX, NUC)), out)


@njit(cache=True, fastmath=FASTMATH)
def hxt(t, x, u, lmd, p, out):
    _h_cols(t, x, u, lmd, p, 2, out.reshape((NX, 1)), np.empty((NUC, 1)))


@njit(cache=True, fastmath=FASTMATH)
def hut(t, x, u, lmd, p, out):
    _h_cols(t, x, u, lmd, p, 2, np.empty((NX, 1)), out.reshape((NUC, 1)))
'''


def derive_implicit(ocp, head, lines_for, vec, mat) -> str:
    """Source of the problem module of an OCP with implicit dynamics (same kernels and
    signatures as the explicit one of :func:`spacempc.codegen._derive`)."""
    from .codegen import _Printer

    X, Z, P, A = ocp.x, ocp.z, ocp.p, ocp.a
    nx, nuc, na = ocp.nx, ocp.nuc, len(A)
    lmd = [sp.Symbol(f"lmd_{i}", real=True) for i in range(nx)]
    nus = [sp.Symbol(f"_n{i}") for i in range(na)]
    das = [sp.Symbol(f"_da{i}") for i in range(na)]
    dns = [sp.Symbol(f"_dn{i}") for i in range(na)]
    dxs = [sp.Symbol(f"dx[{i}]", real=True) for i in range(nx)]
    dzs = [sp.Symbol(f"dz[{i}]", real=True) for i in range(nuc)]
    dls = [sp.Symbol(f"dl[{i}]", real=True) for i in range(nx)]
    dts = sp.Symbol("dt", real=True)
    subs = {s: sp.Symbol(f"x[{i}]", real=True) for i, s in enumerate(X)}
    subs.update({s: sp.Symbol(f"u[{i}]", real=True) for i, s in enumerate(Z)})
    subs.update({s: sp.Symbol(f"p[{i}]", real=True) for i, s in enumerate(P)})
    subs.update({s: sp.Symbol(f"lmd[{i}]", real=True) for i, s in enumerate(lmd)})
    subs.update({s: sp.Symbol(f"_a{i}") for i, s in enumerate(A)})
    subs[ocp.t] = sp.Symbol("t", real=True)
    printer = _Printer({"fully_qualified_modules": True})

    M = sp.Matrix(ocp.mass_matrix)
    r = [sp.sympify(e) for e in ocp.forcing]
    fvec = [sp.sympify(e) for e in ocp.dynamics]
    # H = G + lmd' f with G = L + mu' C; Hh = H - nu' (M a - r). Every derivative is assembled
    # from derivatives of the (small) components G, f_k, M_ij, r_i: differentiating the
    # assembled Hh would walk one huge expression per symbol.
    G = ocp.full_stage_cost() + sum(m_ * c_ for m_, c_ in zip(ocp.mu, ocp.constraint_exprs()))
    W = X + Z
    dirW = dict(zip(X, dxs)) | dict(zip(Z, dzs)) | {ocp.t: dts}
    dirWA = dirW | dict(zip(A, das))

    def grad(e, syms):
        fs = e.free_symbols
        return {q: e.diff(q) for q in syms if q in fs}

    memo: dict = {}

    def jvp(e, dirs):
        e = sp.sympify(e)
        key = (e, id(dirs))
        if key not in memo:
            fs = e.free_symbols
            memo[key] = sp.Add(*[e.diff(q) * dq for q, dq in dirs.items() if q in fs])
        return memo[key]

    def Mel(i, j):
        return M[i, j] if i >= j else M[j, i]

    gG = grad(G, W)
    gf = [grad(e, W) for e in fvec]
    gM = {(i, j): grad(M[i, j], X) for i in range(na) for j in range(i + 1)}
    gr = [grad(e, W) for e in r]
    zero = sp.Integer(0)

    def gMel(i, j, w):
        return gM[(i, j) if i >= j else (j, i)].get(w, zero)

    def Rw(i, w):  # d(M a - r)_i / dw at fixed a
        return sp.Add(*[gMel(i, j, w) * A[j] for j in range(na)]) - gr[i].get(w, zero)

    hh = {w: gG.get(w, zero) + sp.Add(*[lmd[k] * gf[k].get(w, zero) for k in range(nx)])
          - sp.Add(*[nus[i] * Rw(i, w) for i in range(na)]) for w in W}
    hx = [hh[w] for w in X]
    hz = [hh[w] for w in Z]
    fa = [[e.diff(aj) for aj in A] for e in fvec]
    Ha = [sp.Add(*[lmd[k] * fa[k][j] for k in range(nx)]) for j in range(na)]
    dM = {(i, j): jvp(M[i, j], dirW) for i in range(na) for j in range(i + 1)}

    def dMel(i, j):
        return dM[(i, j) if i >= j else (j, i)]

    minus_dR = [-(sp.Add(*[dMel(i, j) * A[j] for j in range(na)]) - jvp(r[i], dirW)) for i in range(na)]
    f_dir = [jvp(e, dirWA) for e in fvec]
    Hha_dir = [sp.Add(*[dls[k] * fa[k][j] + lmd[k] * jvp(fa[k][j], dirWA) for k in range(nx)])
               - sp.Add(*[nus[i] * dMel(i, j) for i in range(na)]) for j in range(na)]

    def hh_dir(w):
        out = jvp(gG.get(w, zero), dirW)
        for k in range(nx):
            e = gf[k].get(w, zero)
            if e != 0:
                out += dls[k] * e + lmd[k] * jvp(e, dirWA)
        for i in range(na):
            out -= dns[i] * Rw(i, w)
            acc = -jvp(gr[i].get(w, zero), dirW)
            for j in range(na):
                e = gMel(i, j, w)
                if e != 0:
                    acc += jvp(e, dirW) * A[j] + e * das[j]
            out -= nus[i] * acc
        return out

    hx_dir = [hh_dir(w) for w in X]
    hz_dir = [hh_dir(w) for w in Z]
    phi = sp.sympify(ocp.terminal_cost)
    phix = [phi.diff(s) for s in X]
    phixx = sp.Matrix(phix).jacobian(sp.Matrix(X))
    phixt = [e.diff(ocp.t) for e in phix]
    phix_dir = list(phixx * sp.Matrix(dxs) + sp.Matrix(phixt) * dts)
    iv = [ocp.nu + i for i in range(ocp.nv)]
    hvv = [G.diff(Z[i], 2) for i in iv] or [sp.Integer(0)]

    K = _Kernel(M, subs, printer)
    sol_a = (A, r)
    sol_nu = (nus, Ha)
    sol_da = (das, minus_dR)
    sol_dn = (dns, Hha_dir)
    body: list[str] = []

    def kernel(sig, solves, outputs, inline=True):
        body.append('@njit(cache=True, fastmath=FASTMATH, inline="always")' if inline
                    else "@njit(cache=True, fastmath=FASTMATH)")
        body.append(f"def {sig}:")
        body.extend(K.body(solves, outputs))
        body.append("")
        body.append("")

    def fast_lines(outputs):
        flat, targets = [], []
        for name, exprs in outputs:
            for idx, e in exprs:
                flat.append(sp.sympify(e).xreplace(subs))
                targets.append(f"{name}[{idx}]")
        repl, reduced = sp.cse(flat, symbols=sp.numbered_symbols("_c"), optimizations=None, order="none")
        pr = printer.doprint
        return [f"    {q} = {pr(e)}" for q, e in repl] + [f"    {t_} = {pr(e)}" for t_, e in zip(targets, reduced)]

    def plain(sig, outputs, ret=None):
        body.append('@njit(cache=True, fastmath=FASTMATH, inline="always")')
        body.append(f"def {sig}:")
        if ret is not None:
            lines = fast_lines([("_r", [("0", ret)])])
            lines[-1] = lines[-1].replace("_r[0] = ", "return ", 1)
            body.extend(lines)
        else:
            body.extend(fast_lines(outputs) or ["    pass"])
        body.append("")
        body.append("")

    def tg(name, exprs):
        return [(f"{name}[{i}]", e) for i, e in enumerate(exprs)]

    kernel("f(t, x, u, p, out)", [sol_a], tg("out", fvec))
    plain("phix(t, x, p, out)", [("out", vec(phix))])
    kernel("hxhu(t, x, u, lmd, p, hx, hu)", [sol_a, sol_nu], tg("hx", hx) + tg("hu", hz))
    kernel("hu(t, x, u, lmd, p, out)", [sol_a, sol_nu], tg("out", hz))
    plain("L(t, x, u, p)", None, ret=ocp.full_stage_cost())
    plain("phi(t, x, p)", None, ret=phi)
    plain("phixx(t, x, p, out)", [("out", mat(phixx))])
    plain("phixt(t, x, p, out)", [("out", vec(phixt))])
    plain("hvv(t, x, u, lmd, p, out)", [("out", vec(hvv))])
    kernel("f_dir(t, x, u, p, dt, dx, dz, out)", [sol_a, sol_da], tg("out", f_dir))
    kernel("hxhu_dir(t, x, u, lmd, p, dt, dx, dz, dl, hx, hu)", [sol_a, sol_nu, sol_da, sol_dn],
           tg("hx", hx_dir) + tg("hu", hz_dir))
    plain("phix_dir(t, x, p, dt, dx, out)", [("out", vec(phix_dir))])
    plain("g_ineq(t, x, u, p, out)", [("out", vec([g.g for g in ocp.inequalities] or [sp.Integer(0)]))])
    # the residual's pieces, for tests and diagnostics: M (full) and r
    plain("mass_matrix(t, x, p, out)", [("out", [(f"{i}, {j}", M[i, j]) for i in range(na) for j in range(na)])])
    plain("forcing(t, x, u, p, out)", [("out", vec(r))])
    head = head(ocp) + [f"NA = {na}", ""]
    return "\n".join(head + body) + _MATRIX_KERNELS
