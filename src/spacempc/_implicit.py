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

Derivation runs on SymPy's input (the OCP's expressions) converted to SymEngine (a C++ core with
the same algebra): differentiation and common-subexpression elimination there are one to two
orders of magnitude faster than in SymPy, which made the derivation of a two-servicer system
take minutes. One common-subexpression elimination covers a whole kernel and its pieces are
scheduled around the solves that they depend on. Jacobian kernels (``fx``, ``hxx``, ``huu`` ...)
are the directional kernels applied to unit vectors.

Transcendentals: every ``sin``/``cos`` whose argument is a linear form of states and parameters
(the angles of planar bodies, ``th + q1 + off1``, thruster directions ``th + dir``) is rewritten
through the angle-sum identities from one ``sin``/``cos`` pair per *angle atom* (a group of
symbols that always appear together with the same coefficients, e.g. ``q1 + off1``), computed
by a polynomial ``sincos`` (:data:`SINCOS_SOURCE`, accurate to about one unit in the last
place). A two-link servicer's dynamics kernel needs 7 pairs instead of 28 library calls.

The stage cache: in the single-shooting sweeps the backward sweep's ``H_x``, ``H_z`` are taken at
the forward sweep's ``(t_i, x_i, u_i)``. ``f_keep`` stores ``L``, ``1/D``, ``a`` and the
``sin``/``cos`` pairs in a row ``keep``, each right after it is computed; ``hxhu_kept`` reads
them at each use and evaluates neither ``M`` nor ``r``. The exact variants' sensitivity sweeps
run at those same points (after ``F_store`` or multiple shooting's residuals). The forcing
sweep's ``f_dir_store`` loads the factorisation, ``a`` and the pairs, and stores the residual's
Jacobian ``R_w = d(M a - r)/dw`` (at fixed ``a``, nonzero entries, the time column included)
and ``da``; each GMRES product's ``f_dir_kept`` loads ``R_w`` too, so that ``dR = R_w dw`` is
a sparse product; ``hxhu_dir_kept``, at the same stage and direction in the backward sweep,
loads ``da`` and ``R_w`` and solves only for the adjoint ``nu`` and ``dnu``. The row's ``NK``
values are named by ``KEEP_NAMES``.

The large implicit kernels are compiled as separate functions (no ``inline="always"``): a call
costs a few nanoseconds next to their hundreds, and inlining them into each solver loop that
calls them made numba compile every copy again.
"""

from __future__ import annotations

import math
import re

import sympy as sp
import symengine as se

__all__ = ["derive_implicit", "SINCOS_SOURCE"]


def _sincos_constants():
    """pi/2 split in three parts (the first two with 33 significant bits, so that their
    products with a quadrant number below 2**20 are exact), 2/pi, and the Taylor coefficients
    of sin and cos on [-pi/4, pi/4] (truncation error below 1e-19)."""
    import mpmath

    with mpmath.workprec(256):
        parts = []
        rest = mpmath.pi / 2
        for _ in range(2):
            m, e = math.frexp(float(rest))
            v = math.ldexp(math.floor(m * 2.0**33), e - 33)
            parts.append(v)
            rest = rest - mpmath.mpf(v)
        parts.append(float(rest))
        two_over_pi = float(2 / mpmath.pi)
    s_coef = [(-1) ** k / math.factorial(2 * k + 1) for k in range(1, 9)]
    c_coef = [(-1) ** k / math.factorial(2 * k) for k in range(1, 9)]
    return tuple(parts), two_over_pi, s_coef, c_coef


_SINCOS_CONST = _sincos_constants()


def _sincos_source() -> str:
    """``_sincos(a) -> (sin a, cos a)``: Cody-Waite reduction by pi/2 and Taylor polynomials on
    [-pi/4, pi/4] (:func:`_sincos_constants`); the library functions beyond |a| = 1e5 rad."""
    parts, two_over_pi, s_coef, c_coef = _SINCOS_CONST

    def horner(coefs):
        out = repr(coefs[-1])
        for c in reversed(coefs[:-1]):
            out = f"{c!r} + z * ({out})"
        return out

    return f'''
@njit(cache=True, fastmath=FASTMATH, inline="always")
def _sincos(a):
    """(sin a, cos a), to about one unit in the last place (see spacempc._implicit)."""
    if not abs(a) < 1e5:
        return math.sin(a), math.cos(a)
    k = math.floor(a * {two_over_pi!r} + 0.5)
    r = ((a - k * {parts[0]!r}) - k * {parts[1]!r}) - k * {parts[2]!r}
    z = r * r
    s = r + r * z * ({horner(s_coef)})
    c = 1.0 + z * ({horner(c_coef)})
    q = int(k) & 3
    if q == 0:
        return s, c
    if q == 1:
        return c, -s
    if q == 2:
        return -s, -c
    return -c, s

'''


SINCOS_SOURCE = _sincos_source()


# ---------------------------------------------------------------------------------- printing
_FUNCS = {"sin", "cos", "tan", "asin", "acos", "atan", "sinh", "cosh", "tanh", "log"}


def _num(v) -> str:
    return repr(float(v))


def _pr(e) -> str:
    """Python/numba source of a SymEngine expression (the conventions of codegen._Printer:
    float literals, integer powers 2-4 as products, ``math.*`` functions)."""
    if isinstance(e, se.Symbol):
        return e.name
    if e.is_Number:
        return _num(e)
    cls = type(e).__name__
    if cls == "Add":
        out = ""
        for k, a in enumerate(e.args):
            neg, body = _signed(a)
            if k == 0:
                out = f"-{body}" if neg else body
            else:
                out += f" - {body}" if neg else f" + {body}"
        return out
    if cls == "Mul":
        neg, body = _signed(e)
        return f"-{body}" if neg else body
    if cls == "Pow":
        b, x = e.args
        if b == se.E:
            return f"math.exp({_pr(x)})"
        if x.is_Integer and 1 < abs(int(x)) <= 4:
            prod = "*".join([_paren(b)] * abs(int(x)))
            return f"(1.0/({prod}))" if int(x) < 0 else f"({prod})"
        if x == se.Rational(1, 2):
            return f"math.sqrt({_pr(b)})"
        if x == se.Rational(-1, 2):
            return f"(1.0/math.sqrt({_pr(b)}))"
        if x == -1:
            return f"(1.0/{_paren(b)})"
        return f"{_paren(b)}**{_paren(x)}"
    if cls in _FUNCS and len(e.args) == 1:
        return f"math.{cls}({_pr(e.args[0])})"
    # anything else (Abs, Piecewise, atan2, ...): SymPy's printer of codegen
    from .codegen import _Printer

    return _Printer({"fully_qualified_modules": True}).doprint(sp.sympify(e))


def _paren(e) -> str:
    if isinstance(e, se.Symbol) or (e.is_Number and float(e) >= 0):
        return _pr(e)
    cls = type(e).__name__
    if cls == "Pow" or cls in _FUNCS:
        s = _pr(e)
        return s if not s.startswith("-") else f"({s})"
    return f"({_pr(e)})"


def _signed(e) -> tuple[bool, str]:
    """``(negative, source of |e|)`` for a term of a sum."""
    if e.is_Number:
        v = float(e)
        return v < 0, _num(abs(v))
    if type(e).__name__ != "Mul":
        return False, _paren(e) if type(e).__name__ == "Add" else _pr(e)
    args = list(e.args)
    neg = False
    if args[0].is_Number:
        v = float(args[0])
        neg = v < 0
        if abs(v) == 1.0:
            args = args[1:]
        else:
            args = [abs(args[0])] + args[1:]
    return neg, "*".join(_paren(a) for a in args)


# ---------------------------------------------------------------------------------- transcendentals
def _linear_form(g):
    """``{symbol: coefficient}`` and the constant of a linear argument, or ``None``."""
    g = se.expand(g)
    terms = g.args if type(g).__name__ == "Add" else (g,)
    coef: dict = {}
    const = 0.0
    for t in terms:
        if not t.free_symbols:
            const += float(t)
        elif isinstance(t, se.Symbol):
            coef[t] = coef.get(t, 0.0) + 1.0
        elif (type(t).__name__ == "Mul" and len(t.args) == 2 and t.args[0].is_Number
              and isinstance(t.args[1], se.Symbol)):
            coef[t.args[1]] = coef.get(t.args[1], 0.0) + float(t.args[0])
        else:
            return None
    return coef, const


class _Trig:
    """``sin``/``cos`` of linear arguments through angle atoms, before any differentiation.

    Built from the problem's input expressions: each ``sin(g)``/``cos(g)`` whose argument is a
    linear form is replaced by a symbol of a *pair* ``(s, c) = (sin, cos)`` of an integer
    combination of atoms (a group of symbols that always appear together with the same
    coefficients, e.g. ``q1 + off1``), up to a sign and a constant phase; a pair's derivative
    follows the chain rule (:meth:`diff`), so that every derived expression is a polynomial in
    the pairs. :meth:`lines` computes the pairs a kernel uses: one ``_sincos`` per atom, then
    four multiplications and two additions per composed angle."""

    def __init__(self, exprs: list, prefix: str = "_t"):
        self.rep: dict = {}
        self.plan: list = []  # (defined names, needed names, source)
        self.dth: dict = {}  # pair symbol -> {symbol: d(angle)/d(symbol)}
        self.partner: dict = {}  # s -> c and c -> s
        self.by_sym: dict = {}  # symbol -> pairs whose angle depends on it
        fns = set()
        for e in exprs:
            fns |= e.atoms(se.sin, se.cos)
        forms = {}
        for g in sorted({f.args[0] for f in fns}, key=str):
            lf = _linear_form(g)
            if lf is not None and lf[0]:
                forms[g] = lf
        if not forms:
            return
        order = list(forms)
        syms = sorted({v for c, _ in forms.values() for v in c}, key=str)
        groups: dict = {}
        for v in syms:
            groups.setdefault(tuple(forms[g][0].get(v, 0.0) for g in order), []).append(v)
        atoms = []  # (members, scale, column of coefficients of the atom)
        for col, members in groups.items():
            first = next(c for c in col if c != 0)
            atoms.append((members, first, tuple(c / first for c in col)))
        names: dict = {}
        count = [0]

        def new(dth):
            count[0] += 1
            sn, cn = se.Symbol(f"{prefix}s{count[0]}"), se.Symbol(f"{prefix}c{count[0]}")
            self.dth[sn] = self.dth[cn] = dth
            self.partner[sn], self.partner[cn] = cn, sn
            for v in dth:
                self.by_sym.setdefault(v, []).append(sn)
            return sn, cn

        def atom_dth(i, k=1):
            members, first, _ = atoms[i]
            return {v: k * first for v in members}

        def atom_pair(i):
            key = ("atom", i)
            if key not in names:
                members, first, _ = atoms[i]
                sn, cn = new(atom_dth(i))
                self.plan.append(({sn.name, cn.name}, set(), f"{sn}, {cn} = _sincos({_pr(se.Add(*members) * first)})"))
                names[key] = (sn, cn)
            return names[key]

        def canon(v):
            for c in v:
                if c != 0:
                    return (v, 1) if c > 0 else (tuple(-x for x in v), -1)
            return v, 1

        def vec_dth(v):
            out: dict = {}
            for i, k in enumerate(v):
                if k:
                    for sym, d in atom_dth(i, k).items():
                        out[sym] = out.get(sym, 0.0) + d
            return out

        def pair(v):
            if v in names:
                return names[v]
            nz = [i for i, c in enumerate(v) if c != 0]
            if len(nz) == 1 and v[nz[0]] == 1:
                names[v] = atom_pair(nz[0])
                return names[v]
            cands = []
            for i in reversed(nz):
                w = list(v)
                w[i] -= 1 if v[i] > 0 else -1
                cands.append((i,) + canon(tuple(w)))
            i, wc, sg = next((cd for cd in cands if cd[1] in names), cands[0])
            sw, cw = pair(wc)
            sa, ca = atom_pair(i)
            e = 1 if v[i] > 0 else -1
            sn, cn = new(vec_dth(v))
            # v = w + e a_i, w = sg wc: sin v = sg sw ca + e cw sa; cos v = cw ca - sg e sw sa
            deps = {sw.name, cw.name, sa.name, ca.name}
            self.plan.append(({sn.name}, deps, f"{sn} = {'-' if sg < 0 else ''}{sw} * {ca} {'+' if e > 0 else '-'} {cw} * {sa}"))
            self.plan.append(({cn.name}, deps, f"{cn} = {cw} * {ca} {'-' if sg * e > 0 else '+'} {sw} * {sa}"))
            names[v] = (sn, cn)
            return names[v]

        for k, g in enumerate(order):
            coef, const = forms[g]
            v = tuple(a[2][k] for a in atoms)
            if all(float(c).is_integer() for c in v):
                vc, sg = canon(tuple(int(c) for c in v))
                sn, cn = pair(vc)
                S, C = sn * sg, cn
                if const != 0.0:
                    q = const / (math.pi / 2)
                    if abs(q - round(q)) < 1e-15 * max(1.0, abs(q)):
                        for _ in range(int(round(q)) % 4):
                            S, C = C, -S
                    else:  # sin(w + c0) = S cos c0 + C sin c0; cos(w + c0) = C cos c0 - S sin c0
                        sc0, cc0 = math.sin(const), math.cos(const)
                        S, C = S * cc0 + C * sc0, C * cc0 - S * sc0
            else:  # no integer combination of atoms: its own pair
                sn, cn = new(dict(coef))
                self.plan.append(({sn.name, cn.name}, set(), f"{sn}, {cn} = _sincos({_pr(g)})"))
                S, C = sn, cn
            self.rep[se.sin(g)] = S
            self.rep[se.cos(g)] = C

    def sub(self, e):
        """``e`` with its ``sin``/``cos`` of linear arguments replaced by pairs."""
        return e.subs(self.rep) if self.rep else e

    def diff(self, e, v, fs=None):
        """``de/dv`` through the pairs (``d s/dv = c dtheta/dv``, ``d c/dv = -s dtheta/dv``)."""
        fs = e.free_symbols if fs is None else fs
        out = e.diff(v) if v in fs else se.Integer(0)
        for sn in self.by_sym.get(v, ()):
            cn = self.partner[sn]
            k = self.dth[sn][v]
            if sn in fs:
                out += e.diff(sn) * cn * k
            if cn in fs:
                out -= e.diff(cn) * sn * k
        return out

    def depends(self, v, fs) -> bool:
        return v in fs or any(sn in fs or self.partner[sn] in fs for sn in self.by_sym.get(v, ()))

    def lines(self, used_names: set, ind: str, have: set = frozenset()) -> list[str]:
        """The plan's lines that compute the pairs in ``used_names`` (with what they need),
        except those in ``have`` (already computed: derived parameters)."""
        need = set(used_names) - set(have)
        keep = [False] * len(self.plan)
        for k in range(len(self.plan) - 1, -1, -1):
            defs, deps, _ = self.plan[k]
            if defs & need:
                keep[k] = True
                need |= set(deps) - set(have)
        return [f"{ind}{src}" for k, (_, _, src) in enumerate(self.plan) if keep[k]]

    def closure(self, used_names: set) -> set:
        """``used_names`` and the names of the pairs that computing them needs."""
        need = set(used_names)
        for k in range(len(self.plan) - 1, -1, -1):
            defs, deps, _ = self.plan[k]
            if defs & need:
                need |= deps
        return need

    def param_only(self, sym) -> bool:
        """Whether ``sym`` is a pair of an angle of parameters only (e.g. a thruster direction)."""
        d = self.dth.get(sym)
        return d is not None and all(v.name.startswith("p[") for v in d)


class _Lift:
    """Parameter-only subexpressions of a kernel's expressions, lifted out as *derived
    parameters* (``_pdK``): the maximal subtrees whose symbols are all parameters (``p[k]``) or
    pairs of parameter angles (thruster directions, joint offsets), and the parameter-only
    groups of the terms of a sum or the factors of a product (``p[4] + p[15] + p[0]``,
    ``(p[2]*p[2] + p[3]*p[3])*p[0]``). A kernel computes them in a block that runs only when
    ``p`` differs (bit for bit) from the ``p`` of its previous call (:func:`ir_kernel`), so
    they cost nothing per stage of a horizon."""

    def __init__(self, trig: _Trig):
        self.trig = trig
        self.derived: dict = {}  # expression -> symbol
        self.memo: dict = {}
        self.kinds: dict = {}

    def _kind(self, e) -> int:
        """0: a number, 1: parameters only (and numbers), 2: anything else (memoised)."""
        k = self.kinds.get(e)
        if k is None:
            if e.is_Number:
                k = 0
            elif isinstance(e, se.Symbol):
                k = 1 if e.name.startswith(("p[", "_pd")) or self.trig.param_only(e) else 2
            elif not e.args or type(e).__name__ not in ("Add", "Mul", "Pow") + tuple(_FUNCS):
                k = 2 if e.free_symbols else 0
            else:
                k = max(self._kind(a) for a in e.args)
            self.kinds[e] = k
        return k

    def is_par(self, e, fs=None) -> bool:
        return self._kind(e) == 1

    def _sym(self, e):
        if e not in self.derived:
            self.derived[e] = se.Symbol(f"_pd{len(self.derived)}")
        return self.derived[e]

    def __call__(self, e):
        if e.is_Number or isinstance(e, se.Symbol):
            return e
        if e in self.memo:
            return self.memo[e]
        cls = type(e).__name__
        if self.is_par(e):
            out = self._sym(e)
        elif cls in ("Add", "Mul"):
            args = self._collect(e) if cls == "Add" else e.args
            par = [a for a in args if not a.is_Number and self.is_par(a)]
            num = [a for a in args if a.is_Number]
            rest = [self(a) for a in args if not a.is_Number and not self.is_par(a)]
            op = se.Add if cls == "Add" else se.Mul
            if len(par) == 1 and isinstance(par[0], se.Symbol):
                grp = par
            elif par:
                # a product keeps its numeric factor with the parameters; a sum its constant
                grp, num = [self._sym(op(*(par + num)))], []
            else:
                grp = []
            out = op(*(grp + num + rest))
        elif cls == "Pow":
            out = se.Pow(self(e.args[0]), e.args[1])
        elif e.args and type(e).__name__ in _FUNCS:
            out = e.func(*[self(a) for a in e.args])
        else:
            out = e
        self.memo[e] = out
        return out

    def _collect(self, e):
        """The terms of the sum ``e``, those that differ only in parameter factors combined
        (``x*p[1] + x*p[2]`` -> ``x*_pdK`` with ``_pdK = p[1] + p[2]``), then those with the
        same parameter factor (``x*_pd1 + y*_pd1`` -> ``(x + y)*_pd1``)."""
        groups: dict = {}
        for a in e.args:
            if type(a).__name__ == "Mul":
                par = [f for f in a.args if f.is_Number or self.is_par(f)]
                rest = [f for f in a.args if not (f.is_Number or self.is_par(f))]
            elif a.is_Number or self.is_par(a):
                par, rest = [a], []
            else:
                par, rest = [], [a]
            key = se.Mul(*rest) if rest else se.Integer(1)
            groups.setdefault(key, []).append(se.Mul(*par) if par else se.Integer(1))
        terms = []  # (non-parameter part, parameter coefficient)
        for k, v in groups.items():
            c = se.Add(*v)
            if len(v) > 1 and not c.is_Number and k != 1:
                c = self._sym(c)
            terms.append((k, c))
        # then the parts that share a (non-numeric) coefficient: x*_pd1 + y*_pd1 -> (x + y)*_pd1
        by_c: dict = {}
        for k, c in terms:
            by_c.setdefault(c if not c.is_Number and k != 1 else (k, c), []).append(k)
        if len(by_c) == len(e.args):
            return e.args
        out = []
        for c, ks in by_c.items():
            if isinstance(c, tuple):
                out.append(c[0] * c[1])
            else:
                out.append(se.Mul(se.Add(*ks), c) if len(ks) > 1 else ks[0] * c)
        return out

    def lines(self, used: set, ind: str):
        """``(pre lines, names)``: the lines computing the derived parameters and parameter
        pairs in ``used`` (a set of names), and those names in order."""
        trig = self.trig
        exprs = [(s, e) for e, s in self.derived.items() if s.name in used]
        pairs = sorted((v for v in trig.dth if trig.param_only(v) and v.name in used), key=lambda v: v.name)
        names = [s.name for s, _ in exprs] + [v.name for v in pairs]
        if not names:
            return [], []
        repl, reduced = _cse([e for _, e in exprs])
        ren = {s: se.Symbol(f"_px{k}") for k, (s, _) in enumerate(repl)}
        repl = [(ren[s], e.xreplace(ren)) for s, e in repl]
        reduced = [e.xreplace(ren) for e in reduced]
        need = _used_names(repl, reduced) | {v.name for v in pairs}
        out = trig.lines(need, ind)
        out += [f"{ind}{s} = {_pr(e)}" for s, e in repl]
        out += [f"{ind}{s} = {_pr(e)}" for (s, _), e in zip(exprs, reduced)]
        return out, names


def _used_names(repl, reduced) -> set:
    out = set()
    for _, e in repl:
        out |= {v.name for v in e.free_symbols}
    for e in reduced:
        out |= {v.name for v in e.free_symbols}
    return out


# ---------------------------------------------------------------------------------- LLVM IR
# numba's type inference costs ~10 ms per arithmetic statement of a straight-line kernel (a
# two-link servicer's kernels took minutes to compile). The big implicit kernels are therefore
# compiled from their printed Python body (kept in the generated module, readable) straight to
# LLVM IR by :func:`ir_kernel`: a numba intrinsic inside a thin ``@njit(cache=True)`` wrapper,
# so that numba's disk cache, calling convention and optimisation pipeline are unchanged.

_IR_MATH = {"sin": "llvm.sin.f64", "cos": "llvm.cos.f64", "sqrt": "llvm.sqrt.f64", "exp": "llvm.exp.f64",
            "log": "llvm.log.f64", "fabs": "llvm.fabs.f64",
            # no LLVM intrinsic: the C library's function, the one numba's own math.tanh calls
            "tanh": "tanh"}


def _const_exponent(n):
    """The number of a constant exponent node (``2``, ``-1.5``: printed as a negated constant),
    or ``None``."""
    import ast

    if isinstance(n, ast.Constant) and isinstance(n.value, (int, float)) and not isinstance(n.value, bool):
        return n.value
    if (isinstance(n, ast.UnaryOp) and isinstance(n.op, (ast.USub, ast.UAdd))
            and isinstance(n.operand, ast.Constant) and isinstance(n.operand.value, (int, float))
            and not isinstance(n.operand.value, bool)):
        return -n.operand.value if isinstance(n.op, ast.USub) else n.operand.value
    return None


def _ir_unsupported_statement(body_src: str) -> str | None:
    """The first statement of ``body_src`` (shortened) that :func:`ir_kernel` does not take."""
    import ast

    try:
        tree = ast.parse(body_src)
    except SyntaxError as e:
        return f"not Python: {e}"
    for st in tree.body:
        text = ast.unparse(st)
        if not _ir_supported(text):
            return text if len(text) <= 120 else text[:117] + "..."
    return None


_IR_COMPARE = {"Lt": "<", "LtE": "<=", "Gt": ">", "GtE": ">="}


def _ir_comparison(n) -> bool:
    """Whether ``n`` is one ordered comparison ``a < b`` (``<=``, ``>``, ``>=``)."""
    import ast

    return (isinstance(n, ast.Compare) and len(n.ops) == 1 and len(n.comparators) == 1
            and type(n.ops[0]).__name__ in _IR_COMPARE)


def _ir_named_condition(n) -> bool:
    """Whether ``n`` is ``name == True`` (a condition that common-subexpression elimination
    assigned to ``name``)."""
    import ast

    return (isinstance(n, ast.Compare) and len(n.ops) == 1 and isinstance(n.ops[0], ast.Eq)
            and isinstance(n.left, ast.Name) and isinstance(n.comparators[0], ast.Constant)
            and n.comparators[0].value is True)


def _ir_supported(body_src: str) -> bool:
    """Whether :func:`ir_kernel` translates every statement of ``body_src``."""
    import ast

    try:
        tree = ast.parse(body_src)
    except SyntaxError:
        return False

    def ok(n) -> bool:
        if isinstance(n, ast.Constant):
            return isinstance(n.value, (int, float)) and not isinstance(n.value, bool)
        if isinstance(n, ast.Name):
            return True
        if isinstance(n, ast.Subscript):
            idx = n.slice.elts if isinstance(n.slice, ast.Tuple) else [n.slice]
            return isinstance(n.value, ast.Name) and all(isinstance(i, ast.Constant) and isinstance(i.value, int)
                                                         for i in idx)
        if isinstance(n, ast.BinOp):
            if isinstance(n.op, ast.Pow):
                return ok(n.left) and _const_exponent(n.right) is not None
            return isinstance(n.op, (ast.Add, ast.Sub, ast.Mult, ast.Div)) and ok(n.left) and ok(n.right)
        if isinstance(n, ast.UnaryOp):
            return isinstance(n.op, (ast.USub, ast.UAdd)) and ok(n.operand)
        if _ir_comparison(n):  # a condition of a Piecewise (common subexpressions name them)
            return ok(n.left) and ok(n.comparators[0])
        if _ir_named_condition(n):  # ``c == True``: a condition named by CSE, as SymEngine prints it
            return True
        if isinstance(n, ast.IfExp):  # a Piecewise of two pieces: a condition, both values
            return (isinstance(n.test, ast.Name) or _ir_comparison(n.test) or _ir_named_condition(n.test)) \
                and ok(n.test) and ok(n.body) and ok(n.orelse)
        if isinstance(n, ast.Call):
            f = n.func
            return (isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) and f.value.id == "math"
                    and f.attr in _IR_MATH and len(n.args) == 1 and ok(n.args[0]))
        return False

    for st in tree.body:
        if not isinstance(st, ast.Assign) or len(st.targets) != 1:
            return False
        tgt, val = st.targets[0], st.value
        if isinstance(tgt, ast.Tuple):
            if not (len(tgt.elts) == 2 and all(isinstance(e, ast.Name) for e in tgt.elts)
                    and isinstance(val, ast.Call) and isinstance(val.func, ast.Name)
                    and val.func.id == "_sincos" and len(val.args) == 1 and ok(val.args[0])):
                return False
        elif isinstance(tgt, (ast.Name, ast.Subscript)):
            if not (ok(tgt) and ok(val)):
                return False
        else:
            return False
    return True


def ir_kernel(name: str, argnames: tuple, body_src: str, fastmath=("contract", "arcp", "nsz", "afn"),
              pre_src: str = "", derived: tuple = ()):
    """A numba intrinsic ``name(*argnames)`` (returns nothing) executing the straight-line
    Python ``body_src`` (assignments to locals and to array elements with constant indices,
    ``+ - * /``, constant powers, ``math.sin/cos/sqrt/exp/log/fabs/tanh``, ``a, b = _sincos(e)``,
    ``a if x < y else b`` with one ordered comparison: a two-piece ``Piecewise``),
    emitted as LLVM IR with the fast-math flags ``fastmath`` (those of :mod:`spacempc._jit`).

    ``pre_src`` (the same statements, reading only the parameters ``p``) computes the
    ``derived`` names that ``body_src`` uses. It runs only when one of the ``p[k]`` it reads
    differs bit for bit from that of the kernel's previous run: the kernel keeps those ``p[k]``
    and the derived values in two private global arrays (initially NaN, so the first call
    computes them). The values are the same whether computed now or kept, so results never
    depend on the order of calls. Not safe for concurrent calls from several threads (the
    kernels run under the GIL: numba's ``nogil`` is not used)."""
    import ast

    from llvmlite import ir
    from numba import types
    from numba.core import cgutils
    from numba.extending import intrinsic

    tree = ast.parse(body_src)
    pre_tree = ast.parse(pre_src) if derived else None
    pre_idx = sorted({n.slice.value for n in ast.walk(pre_tree) if isinstance(n, ast.Subscript)
                      and isinstance(n.value, ast.Name) and n.value.id == "p"}) if derived else []
    flags = tuple(fastmath)
    (p0, p1, p2), two_over_pi, s_coef, c_coef = _SINCOS_CONST
    f64 = ir.DoubleType()

    def make(*argtys):
        sig = types.void(*argtys)

        def codegen(context, builder, sg, args):
            mod = builder.module
            intp = context.get_value_type(types.intp)
            vals: dict = {}
            lazy: dict = {}
            arrays: dict = {}
            for nm, ty, v in zip(argnames, sg.args, args):
                if isinstance(ty, types.Array):
                    arrays[nm] = (ty, context.make_array(ty)(context, builder, v))
                elif isinstance(ty, types.Integer):  # the address of a contiguous float64 array
                    arrays[nm] = (None, builder.inttoptr(v, ir.PointerType(f64)))
                else:
                    vals[nm] = context.cast(builder, v, ty, types.float64)

            def fn(opname):
                fty = ir.FunctionType(f64, [f64])
                if opname.startswith("llvm."):
                    return mod.declare_intrinsic(opname, (), fty)
                return cgutils.get_or_insert_function(mod, fty, opname)

            def c(v):
                return ir.Constant(f64, float(v))

            def bop(op, a, b):
                return getattr(builder, op)(a, b, flags=flags)

            def call(opname, a):
                return builder.call(fn(opname), [a], fastmath=flags)

            def ptr(node):
                ty, ary = arrays[node.value.id]
                idx = node.slice.elts if isinstance(node.slice, ast.Tuple) else [node.slice]
                if ty is None:
                    if len(idx) != 1:
                        raise NotImplementedError("2-D element of an array passed by address")
                    return builder.gep(ary, [ir.Constant(intp, idx[0].value)])
                return cgutils.get_item_pointer(context, builder, ty, ary, [ir.Constant(intp, i.value) for i in idx])

            def ev(n):
                if isinstance(n, ast.Constant):
                    return c(n.value)
                if isinstance(n, ast.Name):
                    if n.id in lazy:
                        return builder.load(lazy[n.id])
                    return vals[n.id]
                if isinstance(n, ast.Subscript):
                    return builder.load(ptr(n))
                if isinstance(n, ast.UnaryOp):
                    v = ev(n.operand)
                    return builder.fneg(v, flags=flags) if isinstance(n.op, ast.USub) else v
                if isinstance(n, ast.BinOp):
                    a = ev(n.left)
                    if isinstance(n.op, ast.Pow):
                        e = _const_exponent(n.right)
                        if float(e).is_integer() and 1 <= abs(e) <= 4:
                            out = a
                            for _ in range(int(abs(e)) - 1):
                                out = bop("fmul", out, a)
                            return bop("fdiv", c(1.0), out) if e < 0 else out
                        pw = mod.declare_intrinsic("llvm.pow", [f64])
                        return builder.call(pw, [a, c(e)], fastmath=flags)
                    b = ev(n.right)
                    op = {ast.Add: "fadd", ast.Sub: "fsub", ast.Mult: "fmul", ast.Div: "fdiv"}[type(n.op)]
                    return bop(op, a, b)
                if isinstance(n, ast.Call):
                    return call(_IR_MATH[n.func.attr], ev(n.args[0]))
                if _ir_named_condition(n):
                    return ev(n.left)
                if isinstance(n, ast.Compare):  # an i1; a NaN operand gives False, as in Python
                    return builder.fcmp_ordered(_IR_COMPARE[type(n.ops[0]).__name__], ev(n.left),
                                                ev(n.comparators[0]))
                if isinstance(n, ast.IfExp):
                    # both values are computed and one selected (no branch): a NaN or inf in
                    # the other one (log of a negative margin) is discarded
                    return builder.select(ev(n.test), ev(n.body), ev(n.orelse))
                raise NotImplementedError(ast.dump(n))

            def horner(z, coefs):
                out = c(coefs[-1])
                for cf in reversed(coefs[:-1]):
                    out = bop("fadd", c(cf), bop("fmul", z, out))
                return out

            def sincos(a):
                small = builder.fcmp_ordered("<", call("llvm.fabs.f64", a), c(1e5))
                with builder.if_else(small) as (then, other):
                    with then:
                        k = call("llvm.floor.f64", bop("fadd", bop("fmul", a, c(two_over_pi)), c(0.5)))
                        r = bop("fsub", bop("fsub", bop("fsub", a, bop("fmul", k, c(p0))), bop("fmul", k, c(p1))),
                                bop("fmul", k, c(p2)))
                        z = bop("fmul", r, r)
                        s = bop("fadd", r, bop("fmul", bop("fmul", r, z), horner(z, s_coef)))
                        co = bop("fadd", c(1.0), bop("fmul", z, horner(z, c_coef)))
                        q = builder.and_(builder.fptosi(k, ir.IntType(64)), ir.Constant(ir.IntType(64), 3))
                        ns, nc = builder.fneg(s, flags=flags), builder.fneg(co, flags=flags)
                        eq = [builder.icmp_signed("==", q, ir.Constant(ir.IntType(64), j)) for j in range(3)]
                        s_out = builder.select(eq[0], s, builder.select(eq[1], co, builder.select(eq[2], ns, nc)))
                        c_out = builder.select(eq[0], co, builder.select(eq[1], ns, builder.select(eq[2], nc, s)))
                        b_then = builder.block
                    with other:
                        s_lib, c_lib = call("llvm.sin.f64", a), call("llvm.cos.f64", a)
                        b_other = builder.block
                ps, pc = builder.phi(f64), builder.phi(f64)
                ps.add_incoming(s_out, b_then)
                ps.add_incoming(s_lib, b_other)
                pc.add_incoming(c_out, b_then)
                pc.add_incoming(c_lib, b_other)
                return ps, pc

            def run(stmts):
                for st in stmts:
                    tgt = st.targets[0]
                    if isinstance(tgt, ast.Tuple):
                        s, co = sincos(ev(st.value.args[0]))
                        vals[tgt.elts[0].id], vals[tgt.elts[1].id] = s, co
                    elif isinstance(tgt, ast.Name):
                        vals[tgt.id] = ev(st.value)
                    else:
                        builder.store(ev(st.value), ptr(tgt))

            if derived and not pre_idx:  # nothing to compare with: compute them every call
                run(pre_tree.body)
            elif derived:
                i64 = ir.IntType(64)
                gp = ir.GlobalVariable(mod, ir.ArrayType(f64, len(pre_idx)), mod.get_unique_name(f"_{name}_pkept"))
                gp.linkage = "internal"
                gp.initializer = ir.Constant(ir.ArrayType(f64, len(pre_idx)), [float("nan")] * len(pre_idx))
                gd = ir.GlobalVariable(mod, ir.ArrayType(f64, len(derived)), mod.get_unique_name(f"_{name}_derived"))
                gd.linkage = "internal"
                gd.initializer = ir.Constant(ir.ArrayType(f64, len(derived)), [0.0] * len(derived))
                zero32 = ir.Constant(ir.IntType(32), 0)

                def slot(g, j):
                    return builder.gep(g, [zero32, ir.Constant(ir.IntType(32), j)])

                pvals = [builder.load(ptr(ast.parse(f"p[{k}]", mode="eval").body)) for k in pre_idx]
                changed = ir.Constant(ir.IntType(1), 0)
                for j, v in enumerate(pvals):
                    kept = builder.load(slot(gp, j))
                    ne = builder.icmp_unsigned("!=", builder.bitcast(v, i64), builder.bitcast(kept, i64))
                    changed = builder.or_(changed, ne)
                with builder.if_then(changed, likely=False):
                    run(pre_tree.body)
                    for j, nm in enumerate(derived):
                        builder.store(vals[nm], slot(gd, j))
                    for j, v in enumerate(pvals):
                        builder.store(v, slot(gp, j))
                # loaded where used, not all at the start: ~40 values live through the whole
                # kernel spilled to the stack and made it slower than recomputing them
                for j, nm in enumerate(derived):
                    lazy[nm] = slot(gd, j)
            run(tree.body)
            return context.get_dummy_value()

        return sig, codegen

    ns: dict = {}
    exec(f"def _{name}_ir(typingctx, {', '.join(argnames)}):\n    return make({', '.join(argnames)})",
         {"make": make}, ns)
    return intrinsic(ns[f"_{name}_ir"])


def _address_intrinsic():
    from llvmlite import ir
    from numba import types
    from numba.core.errors import TypingError
    from numba.extending import intrinsic

    @intrinsic
    def address(typingctx, a):
        """Address of the data of a C-contiguous float64 array (uint64)."""
        if not (isinstance(a, types.Array) and a.layout == "C" and a.dtype == types.float64):
            raise TypingError(f"spacempc kernel: expected a C-contiguous float64 array, got {a}")

        def codegen(context, builder, sig, args):
            data = context.make_array(sig.args[0])(context, builder, args[0]).data
            return builder.ptrtoint(data, ir.IntType(64))

        return types.uint64(a), codegen

    return address


address = _address_intrinsic()


class kernel_opt:
    """Context manager: numba's LLVM optimisation level (``numba.core.config.OPT``, read when
    numba builds its pass managers) while a kernel's C callback compiles.

    The directional kernels (``f_dir``, ``hxhu_dir``: the exact variant; ``hu_dirz``: the
    Hessian of the initialisation) hold most of the generated code; at level 1 they compiled ~20 % faster
    (two-servicer system: all IR kernels 20.2 -> 16.4 s CPU) and ran 0-4 % slower than at 3
    (two-link servicer, interleaved A/B). ``f`` and ``hxhu`` (every update) keep level 3."""

    def __init__(self, level: int = 3):
        self.level = int(level)

    def __enter__(self):
        from numba.core import config

        self.saved = config.OPT
        config.OPT = type(config.OPT)(self.level)
        return self

    def __exit__(self, *exc):
        from numba.core import config

        config.OPT = self.saved
        return False


#: Every :class:`LazyKernel` of this process (their pointer slots stay valid for good).
_LAZY_KERNELS: list = []


class LazyKernel:
    """A generated kernel's C callback, compiled (or loaded from numba's cache) when first needed,
    and the numba intrinsic ``call`` through which compiled code calls it.

    Callers link a call, not the kernel's code: numba optimises the IR of every callee again
    inside each caller's module, which for the big implicit kernels cost more than compiling
    them. The callback ``pyfunc`` (``types.void`` of float64 scalars and uint64 array addresses,
    ``sig``) is compiled by ``numba.cfunc(sig, cache=True)`` at LLVM level ``opt``
    (:class:`kernel_opt`).

    Compiled code calls it through a pointer slot of this process, registered at import under
    the symbol ``<symbol>_ptr`` (``llvmlite.binding.add_symbol``): one load and an indirect call.
    The slot holds the kernel's address once it is compiled, which happens

    * at import, if an earlier process compiled it (the marker ``<symbol>.compiled`` beside the
      generated module: numba's cache then holds it and loading takes milliseconds);
    * otherwise the first time numba *types* a function that calls it, i.e. before that
      function's machine code exists.

    Until then the slot holds a ctypes callback that compiles the kernel, fills the slot and runs
    it. It is reached only by a caller loaded from numba's cache that another process wrote after
    this one imported the module (parallel campaign workers on an empty cache): such code calls
    the kernel without having been typed here. Nothing can be raised through that caller, so if
    the compile fails there the process stops with one line naming the kernel (exit status 70).

    So a run compiles only the kernels its variant calls: single shooting with finite
    differences never compiles ``hxhu_dir`` (most of a multibody model's generated code)."""

    def __init__(self, symbol: str, pyfunc, sig, opt: int, folder, cache: bool = True):
        import ctypes
        from pathlib import Path

        import llvmlite.binding as llb
        from numba import types

        self.symbol, self.pyfunc, self.sig, self.opt, self.cache = symbol, pyfunc, sig, int(opt), bool(cache)
        # no folder (source executed without a file) or no cache: nothing to find later
        self.marker = Path(folder) / f"{symbol}.compiled" if folder is not None and cache else None
        self.cfunc = None
        ctys = [ctypes.c_double if a == types.float64 else ctypes.c_uint64 for a in sig.args]
        self._on_demand = ctypes.CFUNCTYPE(None, *ctys)(self._first_call)
        self.slot = ctypes.c_void_p(ctypes.cast(self._on_demand, ctypes.c_void_p).value)
        llb.add_symbol(f"{symbol}_ptr", ctypes.addressof(self.slot))
        # machine code linked against this slot may outlive the module (a re-imported package):
        # the slot and its callback must never be freed
        _LAZY_KERNELS.append(self)
        self.call = self._intrinsic()
        if self.marker is not None and self.marker.exists():
            self.ensure()

    @property
    def compiled(self) -> bool:
        """Whether the callback is compiled (or loaded) in this process."""
        return self.cfunc is not None

    def ensure(self):
        """Compile or load the callback and point the slot at it (once per process)."""
        if self.cfunc is not None:
            return
        from numba import cfunc

        with kernel_opt(self.opt):
            cf = cfunc(self.sig, cache=self.cache)(self.pyfunc)
        self.cfunc = cf
        self.slot.value = cf.address
        if self.marker is not None:
            try:
                self.marker.touch()
            except OSError:  # a read-only cache: every process compiles what it calls
                pass

    def _first_call(self, *args):
        # called from compiled code, through ctypes: an exception here cannot reach the caller,
        # which would go on with outputs never written; stop the process with the reason instead
        try:
            self.ensure()
            self.cfunc.ctypes(*args)
        except BaseException as e:  # noqa: BLE001 - nothing can be raised through the caller
            import os
            import sys

            sys.stderr.write(f"spacempc: kernel {self.symbol} could not be compiled at its first call "
                             f"({type(e).__name__}: {e}); stopping, since the solver that called it "
                             f"would continue with undefined results\n")
            sys.stderr.flush()
            os._exit(70)

    def _intrinsic(self):
        from llvmlite import ir
        from numba.extending import intrinsic

        kernel, sig, name = self, self.sig, f"{self.symbol}_ptr"

        def typer(typingctx, *args):
            if len(args) != len(sig.args):
                return None
            kernel.ensure()  # before any code that calls it is generated

            def codegen(context, builder, sg, vals):
                fnty = ir.FunctionType(ir.VoidType(), [context.get_value_type(a) for a in sig.args])
                mod = builder.module
                slot = mod.globals.get(name)
                if slot is None:
                    slot = ir.GlobalVariable(mod, fnty.as_pointer(), name=name)
                    slot.linkage = "external"
                builder.call(builder.load(slot), vals)
                return context.get_dummy_value()

            return sig, codegen

        names = [f"a{i}" for i in range(len(sig.args))]
        ns: dict = {"typer": typer}
        exec(f"def call(typingctx, {', '.join(names)}):\n    return typer(typingctx, {', '.join(names)})", ns)
        return intrinsic(ns["call"])


# ---------------------------------------------------------------------------------- kernels
def _cse(flat):
    return se.cse(flat)


class _Kernel:
    """One generated kernel: solves with ``M`` interleaved with straight-line code."""

    def __init__(self, M, trig: _Trig):
        self.trig = trig
        self.M = M  # list of lists of SymEngine expressions (lower triangle used)
        self.n = n = len(M)
        nz = [[M[max(i, j)][min(i, j)] != 0 for j in range(n)] for i in range(n)]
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
                    m = f"_M{i}_{j}" if self.M[i][j] != 0 else "0.0"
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

    def pairs_read(self, solves, outputs) -> set:
        """Names of the (non-parameter) ``sin``/``cos`` pairs that a kernel of ``solves`` and
        ``outputs`` reads when the factorisation of ``M`` is loaded (``given``): the slots of
        the stage cache that :meth:`body` would load for them."""
        names: set = set()
        for e in [e for _, rhs in solves for e in rhs] + [e for _, e in outputs]:
            names |= {v.name for v in e.free_symbols}
        return {v.name for v in self.trig.dth if v.name in names and not self.trig.param_only(v)}

    def factor_names(self) -> list[str]:
        """Names of the factorisation's values that a solve reads: ``L`` below the diagonal
        (structural zeros skipped) and ``1 / D``."""
        n, nz = self.n, self.nz
        return [f"_L{i}_{j}" for j in range(n) for i in range(j + 1, n) if nz[i][j]] + [f"_iD{j}" for j in range(n)]

    def body(self, solves, outputs, ind="    ", lift: "_Lift | None" = None, given: dict | None = None,
             store: dict | None = None, extra_trig: frozenset = frozenset()):
        """Lines of a kernel: ``solves`` is ``[(out_symbols, rhs_exprs), ...]`` in order (the
        first one is ``a = M^-1 r``), ``outputs`` ``[(target, expr), ...]`` after the last.
        With ``lift``, parameter-only subexpressions become derived parameters: the lines
        that compute them and their names are left in :attr:`pre` (``(lines, names)``).

        The stage cache (:func:`derive_implicit`): with ``given`` (``{name: slot}``), the
        factorisation of ``M``, the accelerations and the ``sin``/``cos`` pairs named there
        are loaded from ``keep[slot]`` instead of computed (``M`` is then not evaluated);
        together with every (non-parameter) ``sin``/``cos`` pair that the kernel reads, in
        the slots after them; :attr:`loaded` lists the names of all slots in order. ``store``
        maps the names whose values the kernel writes into ``keep`` to their slots and
        ``extra_trig`` names the pairs it computes for them beyond its own."""
        n = self.n
        self.pre = ([], [])
        level: dict = {}
        for k, (syms, _) in enumerate(solves):
            for s in syms:
                level[s] = k + 1
        mt = [] if given is not None else [(i, j) for i in range(n) for j in range(i + 1) if self.M[i][j] != 0]
        flat = [self.M[i][j] for i, j in mt]
        sizes = [len(flat)]
        for _, rhs in solves:
            flat += list(rhs)
            sizes.append(len(rhs))
        flat += [e for _, e in outputs]
        if lift is not None:
            flat = [lift(e) for e in flat]
        repl, reduced = _cse(flat)
        for s, e in repl:
            level[s] = max([level.get(v, 0) for v in e.free_symbols], default=0)
        done = [False] * len(repl)
        used = _used_names(repl, reduced)
        have: set = set()
        if lift is not None:
            self.pre = lift.lines(self.trig.closure(used | set(extra_trig)), ind)
            have = set(self.pre[1])
        loads = dict(given or {})
        if given is not None:  # and every (non-parameter) pair the expressions read, after them
            for name in sorted(v.name for v in self.trig.dth if v.name in used and v.name not in have):
                if name not in loads:
                    loads[name] = max(loads.values(), default=-1) + 1
        self.loaded = list(loads)
        lines: list[str] = self.trig.lines(used | set(extra_trig), ind, have | set(loads))

        def emit_upto(k):
            for idx, (s, e) in enumerate(repl):
                if not done[idx] and level[s] <= k:
                    lines.append(f"{ind}{s} = {_pr(e)}")
                    done[idx] = True

        pos = 0
        emit_upto(0)
        if given is None:
            for (i, j), e in zip(mt, reduced[pos:pos + sizes[0]]):
                lines.append(f"{ind}_M{i}_{j} = {_pr(e)}")
            lines += self._chol_lines(ind)
        pos += sizes[0]
        for k, (syms, _) in enumerate(solves):
            emit_upto(k)
            b = [f"_b{k}_{i}" for i in range(n)]
            for name, e in zip(b, reduced[pos:pos + sizes[k + 1]]):
                lines.append(f"{ind}{name} = {_pr(e)}")
            pos += sizes[k + 1]
            lines += self._solve_lines(b, [str(s) for s in syms], ind)
        emit_upto(len(solves))
        for (tgt, _), e in zip(outputs, reduced[pos:]):
            lines.append(f"{ind}{tgt} = {_pr(e)}")
        if loads:
            # read where used (a load per use), not copied into locals at the start: a hundred
            # values live through the whole kernel spill to the stack (as derived parameters did)
            pat = re.compile(r"\b(" + "|".join(re.escape(nm) for nm in loads) + r")\b")
            lines = [pat.sub(lambda m: f"keep[{loads[m.group(1)]}]", ln) for ln in lines]
        if store:
            # each value stored right after the line that computes it (none stays live to the end)
            slot = dict(store)
            out: list[str] = []
            for ln in lines:
                out.append(ln)
                lhs = ln.split(" = ", 1)[0].strip()
                for nm in (v.strip() for v in lhs.split(",")):
                    if nm in slot:
                        out.append(f"{ind}keep[{slot.pop(nm)}] = {nm}")
            if slot:  # pragma: no cover - guards the layout of the stage cache
                raise RuntimeError(f"stage cache: the kernel computes no {sorted(slot)}")
            lines = out
        return lines


def _straight(outputs, trig: _Trig, ind="    "):
    """Straight-line code of ``[(target, expr), ...]`` (no solve)."""
    flat = [e for _, e in outputs]
    repl, reduced = _cse(flat)
    return (trig.lines(_used_names(repl, reduced), ind) + [f"{ind}{s} = {_pr(e)}" for s, e in repl]
            + [f"{ind}{t} = {_pr(e)}" for (t, _), e in zip(outputs, reduced)])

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
    dz = np.zeros(NUC)
    col = np.empty(NUC)
    for j in range(NUC):
        dz[j] = 1.0
        hu_dirz(t, x, u, lmd, p, dz, col)
        dz[j] = 0.0
        for i in range(NUC):
            out[i, j] = col[i]


@njit(cache=True, fastmath=FASTMATH)
def hxt(t, x, u, lmd, p, out):
    _h_cols(t, x, u, lmd, p, 2, out.reshape((NX, 1)), np.empty((NUC, 1)))


@njit(cache=True, fastmath=FASTMATH)
def hut(t, x, u, lmd, p, out):
    _h_cols(t, x, u, lmd, p, 2, np.empty((NX, 1)), out.reshape((NUC, 1)))
'''


def _add(terms):
    terms = [t for t in terms if t != 0]
    return se.Add(*terms) if terms else se.Integer(0)


def derive_implicit(ocp, head, lines_for=None, vec=None, mat=None) -> str:
    """Source of the problem module of an OCP with implicit dynamics (same kernels and
    signatures as the explicit one of :func:`spacempc.codegen._derive`)."""
    X, Z, P, A = ocp.x, ocp.z, ocp.p, ocp.a
    nx, nuc, na = ocp.nx, ocp.nuc, len(A)
    xs = [se.Symbol(f"x[{i}]") for i in range(nx)]
    zs = [se.Symbol(f"u[{i}]") for i in range(nuc)]
    As = [se.Symbol(f"_a{i}") for i in range(na)]
    lmd = [se.Symbol(f"lmd[{i}]") for i in range(nx)]
    nus = [se.Symbol(f"_n{i}") for i in range(na)]
    das = [se.Symbol(f"_da{i}") for i in range(na)]
    dns = [se.Symbol(f"_dn{i}") for i in range(na)]
    dxs = [se.Symbol(f"dx[{i}]") for i in range(nx)]
    dzs = [se.Symbol(f"dz[{i}]") for i in range(nuc)]
    dls = [se.Symbol(f"dl[{i}]") for i in range(nx)]
    dts = se.Symbol("dt")
    ts = se.Symbol("t")
    subs = {s: sp.Symbol(f"x[{i}]") for i, s in enumerate(X)}
    subs.update({s: sp.Symbol(f"u[{i}]") for i, s in enumerate(Z)})
    subs.update({s: sp.Symbol(f"p[{i}]") for i, s in enumerate(P)})
    subs.update({s: sp.Symbol(f"_a{i}") for i, s in enumerate(A)})
    subs[ocp.t] = sp.Symbol("t")

    def S(e):
        return se.sympify(sp.sympify(e).xreplace(subs))

    Msp = sp.Matrix(ocp.mass_matrix)
    M = [[S(Msp[i, j]) if j <= i else None for j in range(na)] for i in range(na)]
    r = [S(e) for e in ocp.forcing]
    fvec = [S(e) for e in ocp.dynamics]
    # H = G + lmd' f with G = L + mu' C; Hh = H - nu' (M a - r). Every derivative is assembled
    # from derivatives of the (small) components G, f_k, M_ij, r_i: differentiating the
    # assembled Hh would walk one huge expression per symbol.
    G = S(ocp.full_stage_cost() + sum(m_ * c_ for m_, c_ in zip(ocp.mu, ocp.constraint_exprs())))
    Lc = S(ocp.full_stage_cost())
    phi = S(ocp.terminal_cost)
    g_ineq = [S(g.g) for g in ocp.inequalities] or [se.Integer(0)]
    # sin/cos of the angles through pairs, before any derivative (see _Trig)
    trig = _Trig([e for row in M for e in row if e is not None] + r + fvec + [G, Lc, phi] + g_ineq)
    M = [[trig.sub(e) if e is not None else None for e in row] for row in M]
    r = [trig.sub(e) for e in r]
    fvec = [trig.sub(e) for e in fvec]
    G, Lc, phi = trig.sub(G), trig.sub(Lc), trig.sub(phi)
    g_ineq = [trig.sub(e) for e in g_ineq]
    W = xs + zs
    dirW = dict(zip(xs, dxs)) | dict(zip(zs, dzs)) | {ts: dts}
    dirWA = dirW | dict(zip(As, das))
    zero = se.Integer(0)

    def grad(e, syms):
        fs = e.free_symbols
        return {q: trig.diff(e, q, fs) for q in syms if trig.depends(q, fs)}

    memo: dict = {}

    def jvp(e, dirs):
        key = (e, id(dirs))
        if key not in memo:
            fs = e.free_symbols
            memo[key] = _add([trig.diff(e, q, fs) * dq for q, dq in dirs.items() if trig.depends(q, fs)])
        return memo[key]

    def Mel(i, j):
        return M[i][j] if i >= j else M[j][i]

    gG = grad(G, W)
    gf = [grad(e, W) for e in fvec]
    gM = {(i, j): grad(M[i][j], xs) for i in range(na) for j in range(i + 1)}
    gr = [grad(e, W) for e in r]

    def gMel(i, j, w):
        return gM[(i, j) if i >= j else (j, i)].get(w, zero)

    def Rw(i, w):  # d(M a - r)_i / dw at fixed a
        return _add([gMel(i, j, w) * As[j] for j in range(na)]) - gr[i].get(w, zero)

    # the adjoint term nu' R_w as the gradient of the scalar s = nu' (M a - r) at fixed nu, a:
    # with the symmetric weights w_ij = nu_i a_j + nu_j a_i (i > j) and w_ii = nu_i a_i,
    # s = sum_{i>=j} w_ij M_ij - nu' r, and its derivative through an angle pair,
    # ds/d(pair), is the same expression for every coordinate that turns that angle: summed
    # once per pair instead of once per (i, j) and coordinate
    wts = [[nus[i] * As[j] + nus[j] * As[i] if i != j else nus[i] * As[i] for j in range(i + 1)] for i in range(na)]
    s_res = (_add([wts[i][j] * M[i][j] for i in range(na) for j in range(i + 1) if M[i][j] != 0])
             - _add([nus[i] * r[i] for i in range(na)]))
    gs = grad(s_res, W)
    hh = {w: gG.get(w, zero) + _add([lmd[k] * gf[k].get(w, zero) for k in range(nx)]) - gs.get(w, zero)
          for w in W}
    hx = [hh[w] for w in xs]
    hz = [hh[w] for w in zs]
    fa = [[e.diff(aj) for aj in As] for e in fvec]
    Ha = [_add([lmd[k] * fa[k][j] for k in range(nx)]) for j in range(na)]
    # the residual's Jacobian at fixed a, entry by entry (the time column too): values of the
    # point alone, which the exact variants' forcing sweep stores in the stage cache so that
    # their GMRES products read them (dR = R_w dw, and the term dnu' R_w of d(Hh_w))
    def Rt(i):
        return trig.diff(_add([Mel(i, j) * As[j] for j in range(na)]) - r[i], ts)

    R_entries = [(i, w, e) for i in range(na) for w in W + [ts] if (e := Rt(i) if w is ts else Rw(i, w)) != 0]
    R_syms = {(i, w): se.Symbol(f"_R{k}") for k, (i, w, _) in enumerate(R_entries)}

    def R_kept(i, w):
        return R_syms.get((i, w), zero)

    def directional(dW, dWA, dl, R=None):
        """Pieces of the directional kernels along ``dW`` (``dWA``: with the accelerations'
        ``da``; ``dl``: the costates' direction, or None for none): ``-dR`` at fixed ``a``,
        ``d(Hh_a)`` at fixed ``nu``, and ``w -> d(Hh_w)``; with ``R`` (``(i, w) ->`` an entry of
        the residual's Jacobian) ``dR`` and the ``dnu`` terms are taken from it."""
        dM = {(i, j): jvp(M[i][j], dW) for i in range(na) for j in range(i + 1)}

        def dMel(i, j):
            return dM[(i, j) if i >= j else (j, i)]

        if R is None:
            minus_dR = [jvp(r[i], dW) - _add([dMel(i, j) * As[j] for j in range(na)]) for i in range(na)]
        else:
            minus_dR = [-_add([R(i, w) * dw for w, dw in dW.items()]) for i in range(na)]
        Rij = Rw if R is None else R
        Hha_dir = [_add([(dl[k] * fa[k][j] if dl is not None else zero) + lmd[k] * jvp(fa[k][j], dWA)
                         for k in range(nx)])
                   - _add([nus[i] * dMel(i, j) for i in range(na)]) for j in range(na)]

        def hh_dir(w):
            terms = [jvp(gG.get(w, zero), dW)]
            for k in range(nx):
                e = gf[k].get(w, zero)
                if e != 0:
                    terms += ([dl[k] * e] if dl is not None else []) + [lmd[k] * jvp(e, dWA)]
            for i in range(na):
                terms.append(-dns[i] * Rij(i, w))
                acc = [-jvp(gr[i].get(w, zero), dW)]
                for j in range(na):
                    e = gMel(i, j, w)
                    if e != 0:
                        acc += [jvp(e, dW) * As[j], e * das[j]]
                terms.append(-nus[i] * _add(acc))
            return _add(terms)

        return minus_dR, Hha_dir, hh_dir

    minus_dR, Hha_dir, hh_dir = directional(dirW, dirWA, dls)
    minus_dR_k, _, hh_dir_k = directional(dirW, dirWA, dls, R_kept)  # d(Hh_a) does not read R
    f_dir = [jvp(e, dirWA) for e in fvec]
    hx_dir = [hh_dir(w) for w in xs]
    hz_dir = [hh_dir(w) for w in zs]
    # the same along dz alone (dt = 0, dx = 0, dl = 0), H_z's part only: the Hessian H_zz of
    # the zero-horizon Newton initialisation, without compiling the full hxhu_dir
    dirZ = dict(zip(zs, dzs))
    minus_dRz, Hha_dirz, hh_dirz = directional(dirZ, dirZ | dict(zip(As, das)), None)
    hz_dirz = [hh_dirz(w) for w in zs]
    phix = [trig.diff(phi, v) for v in xs]
    phixx = [[trig.diff(e, v) for v in xs] for e in phix]
    phixt = [trig.diff(e, ts) for e in phix]
    phix_dir = [_add([phixx[i][j] * dxs[j] for j in range(nx)]) + phixt[i] * dts for i in range(nx)]
    iv = [ocp.nu + i for i in range(ocp.nv)]
    hvv = [trig.diff(trig.diff(G, zs[i]), zs[i]) for i in iv] or [zero]

    K = _Kernel(M, trig)
    lift = _Lift(trig)
    sol_a = (As, r)
    sol_nu = (nus, Ha)
    sol_da = (das, minus_dR)
    sol_dn = (dns, Hha_dir)
    sol_da_k = (das, minus_dR_k)
    body: list[str] = [SINCOS_SOURCE]

    def kernel(sig, solves, outputs, **cache):
        # compiled from LLVM IR, not inlined: see the module docstring
        name, args = sig.split("(", 1)
        args = [a.strip() for a in args.rstrip(")").split(",")]
        src = "\n".join(K.body(solves, outputs, ind="", lift=lift, **cache))
        pre_src, derived = "\n".join(K.pre[0]), tuple(K.pre[1])
        if _ir_supported(pre_src + "\n" + src):
            # the kernel: LLVM IR from its Python body, a C callback (cfunc) of float64 scalars
            # and array addresses, registered under a symbol; the njit wrapper calls it by name
            scal = {"t", "dt"}
            ctys = ", ".join("types.float64" if a in scal else "types.uint64" for a in args)
            body.append(f"_{name}_body = \"\"\"\n{src}\n\"\"\"")
            # derived parameters: computed when p changes (see ir_kernel), then loaded
            body.append(f"_{name}_pre = \"\"\"\n{pre_src}\n\"\"\"")
            body.append(f"_{name}_derived = {derived!r}")
            body.append(f"_{name}_ir = ir_kernel({name!r}, {tuple(args)!r}, _{name}_body, tuple(sorted(IR_FASTMATH)), "
                        f"_{name}_pre, _{name}_derived)")
            body.append("")
            body.append("")
            body.append(f"def _{name}_c({', '.join(args)}):")
            body.append(f"    _{name}_ir({', '.join(args)})")
            body.append("")
            body.append("")
            body.append(f"_{name}_k = LazyKernel(_SYMBOL + {'_' + name!r}, _{name}_c, types.void({ctys}), "
                        f"{1 if '_dir' in name else 3}, _HERE, cache=True)")
            body.append(f"_{name}_x = _{name}_k.call")
            body.append("")
            body.append("")
            body.append('@njit(cache=True, fastmath=FASTMATH, inline="always")')
            body.append(f"def {sig}:")
            cargs = ", ".join(a if a in scal else f"address({a})" for a in args)
            body.append(f"    _{name}_x({cargs})")
        else:
            # still correct, but numba types every statement (~10 ms each): say so, so that a
            # construct the translator lacks never silently costs minutes of compile time
            import warnings

            bad = _ir_unsupported_statement(src)
            warnings.warn(f"{ocp.name}: kernel {name} has a statement the LLVM IR translator does not "
                          f"take ({bad}); it is compiled by numba's typing instead, which is slow for "
                          f"large kernels", RuntimeWarning, stacklevel=2)
            body.append("@njit(cache=True, fastmath=FASTMATH)")
            body.append(f"def {sig}:")
            body.extend("    " + ln for ln in (pre_src + "\n" + src).strip("\n").splitlines())
        body.append("")
        body.append("")

    def plain(sig, outputs, ret=None):
        body.append('@njit(cache=True, fastmath=FASTMATH, inline="always")')
        body.append(f"def {sig}:")
        if ret is not None:
            lines = _straight([("_r", ret)], trig)
            lines[-1] = lines[-1].replace("_r = ", "return ", 1)
            body.extend(lines)
        else:
            body.extend(_straight(outputs, trig) or ["    pass"])
        body.append("")
        body.append("")

    def tg(name, exprs):
        return [(f"{name}[{i}]", e) for i, e in enumerate(exprs)]

    kernel("f(t, x, u, p, out)", [sol_a], tg("out", fvec))
    plain("phix(t, x, p, out)", tg("out", phix))
    kernel("hxhu(t, x, u, lmd, p, hx, hu)", [sol_a, sol_nu], tg("hx", hx) + tg("hu", hz))
    kernel("hu(t, x, u, lmd, p, out)", [sol_a, sol_nu], tg("out", hz))
    plain("L(t, x, u, p)", None, ret=Lc)
    plain("phi(t, x, p)", None, ret=phi)
    plain("phixx(t, x, p, out)", [(f"out[{i}, {j}]", phixx[i][j]) for i in range(nx) for j in range(nx)])
    plain("phixt(t, x, p, out)", tg("out", phixt))
    plain("hvv(t, x, u, lmd, p, out)", tg("out", hvv))
    # the stage cache of the sweeps (solver.core.shooting, solver.core.linear): the forward
    # sweep's f_keep leaves the factorisation of M, the accelerations and the sin/cos pairs of
    # each stage in a row of keep; hxhu_kept, at the same (t, x, u) in the backward sweep, loads
    # them. The exact variants' sensitivity sweeps run at those same points: the forcing
    # sweep's f_dir_store loads them too and leaves da (along its direction) and the residual's
    # Jacobian R_w; a product's f_dir_kept reads R_w as well; hxhu_dir_kept, at the same stage and
    # direction in the backward sweep, loads all of it. hxhu_dir_kept solves for the adjoint nu
    # itself (one solve): stored by hxhu_kept, its extra use blocked the fusion of multiply-adds
    # there, and so changed the last bits of the fd variants
    out_h = tg("hx", hx) + tg("hu", hz)
    out_fd = tg("out", f_dir)
    out_hd = tg("hx", hx_dir) + tg("hu", hz_dir)
    out_hd_k = tg("hx", [hh_dir_k(w) for w in xs]) + tg("hu", [hh_dir_k(w) for w in zs])
    pairs = sorted(K.pairs_read([sol_nu], out_h) | K.pairs_read([sol_da], out_fd + [(None, e) for *_, e in R_entries])
                   | K.pairs_read([sol_nu, sol_dn], out_hd_k))
    layout = K.factor_names() + [str(a) for a in As] + pairs
    given = {nm: k for k, nm in enumerate(layout)}
    da_slots = {str(v): len(layout) + i for i, v in enumerate(das)}
    R_slots = {f"_R{k}": len(layout) + na + k for k in range(len(R_entries))}
    out_R = [(f"keep[{len(layout) + na + k}]", e) for k, (*_, e) in enumerate(R_entries)]

    def kept(sig, solves, outputs, loads, **cache):
        kernel(sig, solves, outputs, given=loads, **cache)
        if K.loaded != list(loads):  # pragma: no cover - guards the layout of the stage cache
            raise RuntimeError(f"stage cache: {sig} reads {sorted(set(K.loaded) - set(loads))} outside its layout")

    kept("hxhu_kept(t, x, u, lmd, p, keep, hx, hu)", [sol_nu], out_h, given)
    kernel("f_keep(t, x, u, p, out, keep)", [sol_a], tg("out", fvec), store=given, extra_trig=frozenset(pairs))
    kernel("f_dir(t, x, u, p, dt, dx, dz, out)", [sol_a, sol_da], out_fd)
    kernel("hxhu_dir(t, x, u, lmd, p, dt, dx, dz, dl, hx, hu)", [sol_a, sol_nu, sol_da, sol_dn], out_hd)
    # the forcing sweep's: also stores the residual's Jacobian; the products': reads it
    kept("f_dir_store(t, x, u, p, dt, dx, dz, keep, out)", [sol_da], out_fd + out_R, given, store=da_slots)
    kept("f_dir_kept(t, x, u, p, dt, dx, dz, keep, out)", [sol_da_k], out_fd, given | R_slots, store=da_slots)
    kept("hxhu_dir_kept(t, x, u, lmd, p, dt, dx, dz, dl, keep, hx, hu)", [sol_nu, sol_dn], out_hd_k,
         given | da_slots | R_slots)
    layout = layout + list(da_slots) + list(R_slots)
    kernel("hu_dirz(t, x, u, lmd, p, dz, hu)", [sol_a, sol_nu, (das, minus_dRz), (dns, Hha_dirz)], tg("hu", hz_dirz))
    plain("phix_dir(t, x, p, dt, dx, out)", tg("out", phix_dir))
    plain("g_ineq(t, x, u, p, out)", tg("out", g_ineq))
    # the residual's pieces, for tests and diagnostics: M (full) and r
    plain("mass_matrix(t, x, p, out)", [(f"out[{i}, {j}]", Mel(i, j)) for i in range(na) for j in range(na)])
    plain("forcing(t, x, u, p, out)", tg("out", r))
    head = head(ocp) + ["from numba import types", "import os", "from spacempc._implicit import LazyKernel, address, ir_kernel", "from spacempc._jit import IR_FASTMATH", "",
                        f"NA = {na}",
                        f"NK = {len(layout)}",
                        f"KEEP_NAMES = {tuple(layout)!r}",
                        "_SYMBOL = 'spacempc_' + __name__.replace('.', '_')",
                        "_HERE = os.path.dirname(os.path.abspath(__file__)) if '__file__' in globals() else None", ""]
    return "\n".join(head + body) + _MATRIX_KERNELS
