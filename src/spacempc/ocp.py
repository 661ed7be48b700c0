"""Symbolic optimal control problem: declared once, in SymPy.

An :class:`OCP` holds what the paper writes down (SPEC §4): states ``x``, inputs ``u``,
parameters ``p`` with default values and units, dynamics ``x' = f(x, u, p)``, stage cost ``L``,
terminal cost ``phi``, equality constraints ``C(x, u, p) = 0`` and input boxes, which are turned
into the dummy-input form ``(u - ubar)^2 - r^2 + v^2 = 0`` automatically.

Nothing numeric happens here: :func:`spacempc.codegen.compile_ocp` derives the Hamiltonian and
its gradients from this description and compiles them.

Examples
--------
>>> import spacempc as smp
>>> ocp = smp.OCP("double_integrator")
>>> x1, x2 = ocp.states("x1 x2", units="m m/s")
>>> (u1,) = ocp.inputs("u1", units="N")
>>> m = ocp.param("m", 1.0, units="kg")
>>> ocp.dynamics = [x2, u1 / m]
>>> v1 = ocp.bound_input(u1, -1.0, 1.0)
>>> ocp.stage_cost = (x1**2 + x2**2 + u1**2 + 0.01 * v1**2) / 2 - 0.01 * v1
>>> ocp.validate()
>>> ocp.nx, ocp.nu, ocp.nv, ocp.nc, ocp.nuc
(2, 1, 1, 1, 3)
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass

import numpy as np
import sympy as sp

__all__ = ["OCP", "InputBound", "Inequality", "Barrier", "relaxed_log_barrier"]


@dataclass(frozen=True)
class InputBound:
    """One input box ``lower <= u <= upper`` in dummy-input form (SPEC §4).

    The constraint is ``(u - ubar)^2 - (upper - ubar)^2 + v^2 = 0`` with ``ubar`` the box
    centre, ``v`` the dummy input and ``mu`` its multiplier.
    """

    u: sp.Symbol
    lower: float
    upper: float
    v: sp.Symbol
    mu: sp.Symbol
    dummy_weight: float

    @property
    def centre(self) -> float:
        return 0.5 * (self.upper + self.lower)

    @property
    def half_width(self) -> float:
        return 0.5 * (self.upper - self.lower)

    def expr(self) -> sp.Expr:
        """The equality ``C_i(u, v) = 0`` for this box."""
        ubar = sp.Float(self.centre)
        return (self.u - ubar) ** 2 - sp.Float(self.half_width) ** 2 + self.v**2


@dataclass(frozen=True)
class Inequality:
    """One general inequality ``g(t, x, u, p) <= 0`` in slack form (eq. 16-18 of the paper).

    The constraint is ``g + v^2 = 0`` with the dummy (slack) input ``v`` and multiplier ``mu``;
    ``-dummy_weight * v`` is added to the stage cost, as for the input boxes, so that ``v > 0``
    is selected and ``mu = dummy_weight / (2 v) > 0`` stays away from zero when ``g < 0``.
    """

    g: sp.Expr
    v: sp.Symbol
    mu: sp.Symbol
    dummy_weight: float
    name: str

    def expr(self) -> sp.Expr:
        """The equality ``g + v^2 = 0``."""
        return self.g + self.v**2


def relaxed_log_barrier(z, delta) -> sp.Expr:
    """The relaxed logarithmic barrier ``B(z)`` of a margin ``z`` (``z > 0``: satisfied).

    ``B(z) = -ln z`` for ``z > delta`` and, below, the quadratic that continues it with the same
    value, slope and curvature at ``delta`` (Feller & Ebenbauer's relaxation):
    ``B(z) = ((z - 2 delta) / delta)^2 / 2 - 1/2 - ln delta``. ``B`` is twice continuously
    differentiable and finite everywhere, so a violated constraint costs a finite, growing
    amount and its gradient never vanishes or overflows.

    >>> import sympy as sp
    >>> z = sp.Symbol("z", real=True)
    >>> B = relaxed_log_barrier(z, sp.Rational(1, 10))
    >>> float(B.subs(z, 1)), float(B.subs(z, 0))
    (0.0, 3.802585092994046)
    """
    z, delta = sp.sympify(z), sp.sympify(delta)
    quad = ((z - 2 * delta) / delta) ** 2 / 2 - sp.Rational(1, 2) - sp.log(delta)
    return sp.Piecewise((-sp.log(z), z > delta), (quad, True))


@dataclass(frozen=True)
class Barrier:
    """One general inequality ``g(t, x, u, p) <= 0`` handled by a relaxed logarithmic barrier
    in the stage cost: ``weight * B(-g)`` (:func:`relaxed_log_barrier` with width ``width``, in
    the units of ``g``). No dummy input and no multiplier: the optimality system keeps its size,
    and a constraint that becomes active at the end of the horizon leaves it regular (a slack
    ``v`` there goes to 0, where the Jacobian is singular and ``v`` can change sign)."""

    g: sp.Expr
    weight: sp.Expr
    width: sp.Expr
    name: str

    def cost(self) -> sp.Expr:
        """``weight * B(-g)``, added to the stage cost."""
        return self.weight * relaxed_log_barrier(-self.g, self.width)


def _split_names(names: str | list[str] | tuple[str, ...], what: str) -> list[str]:
    if isinstance(names, str):
        out = names.replace(",", " ").split()
    elif isinstance(names, (list, tuple)):
        out = list(names)
    else:
        raise TypeError(f"{what}: expected a string of names or a list of names, got {type(names).__name__}")
    if not out:
        raise ValueError(f"{what}: expected at least one name, got none")
    for n in out:
        if not isinstance(n, str) or not n.isidentifier():
            raise ValueError(f"{what}: {n!r} is not a valid identifier")
    return out


def _split_units(units, n: int, what: str) -> list[str]:
    if units is None:
        return ["-"] * n
    us = units.split() if isinstance(units, str) else list(units)
    if len(us) != n:
        raise ValueError(f"{what}: expected {n} units (one per name), got {len(us)}: {units!r}")
    return [str(u) for u in us]


class OCP:
    """Optimal control problem ``min phi(x(t+T)) + ∫ L dτ  s.t.  x' = f, C = 0, u in boxes``.

    Parameters
    ----------
    name : str
        A name for the problem (used in cache folder names and reports).

    Notes
    -----
    Declare symbols with :meth:`states`, :meth:`inputs`, :meth:`param`, then assign
    :attr:`dynamics`, :attr:`stage_cost`, optionally :attr:`terminal_cost`,
    :attr:`constraints`, and call :meth:`bound_input` for each input box. The time symbol
    :attr:`t` may appear in costs and dynamics. :meth:`validate` checks everything once;
    :func:`spacempc.codegen.compile_ocp` calls it.
    """

    def __init__(self, name: str = "ocp"):
        if not isinstance(name, str) or not name:
            raise ValueError(f"OCP name: expected a non-empty string, got {name!r}")
        self.name = name
        self.t = sp.Symbol("t", real=True)
        self._x: list[sp.Symbol] = []
        self._u: list[sp.Symbol] = []
        self._p: list[sp.Symbol] = []
        self.state_units: list[str] = []
        self.input_units: list[str] = []
        self.param_units: list[str] = []
        self._p_default: list[float] = []
        self._bounds: list[InputBound] = []
        self._mu_eq: list[sp.Symbol] = []
        self.dynamics: list = []
        self.stage_cost = sp.Integer(0)
        self.terminal_cost = sp.Integer(0)
        self.constraints: list = []
        self._names: set[str] = {"t"}
        self._ineq: list[Inequality] = []
        self._barriers: list[Barrier] = []
        # implicit dynamics (eq. 1): mass_matrix(t, x, p) a = forcing(t, x, u, p)
        self._a: list[sp.Symbol] = []
        self.acceleration_units: list[str] = []
        self.mass_matrix = None
        self.forcing: list = []

    # ------------------------------------------------------------------ declaration
    def _new_symbols(self, names, what) -> list[sp.Symbol]:
        syms = []
        for n in names:
            if n in self._names:
                raise ValueError(f"{what}: the name {n!r} is already used in problem {self.name!r}")
            self._names.add(n)
            syms.append(sp.Symbol(n, real=True))
        return syms

    def states(self, names, units=None) -> tuple[sp.Symbol, ...]:
        """Declare states, e.g. ``ocp.states("x1 x2", units="m m/s")``; returns their symbols."""
        ns = _split_names(names, "states")
        us = _split_units(units, len(ns), "states")
        syms = self._new_symbols(ns, "states")
        self._x += syms
        self.state_units += us
        return tuple(syms)

    def inputs(self, names, units=None) -> tuple[sp.Symbol, ...]:
        """Declare control inputs, e.g. ``ocp.inputs("u1 u2", units="N N")``."""
        ns = _split_names(names, "inputs")
        us = _split_units(units, len(ns), "inputs")
        syms = self._new_symbols(ns, "inputs")
        self._u += syms
        self.input_units += us
        return tuple(syms)

    def param(self, name: str, default: float, units: str = "-") -> sp.Symbol:
        """Declare a parameter with a default value; its value can change without recompiling."""
        (n,) = _split_names(name, "param")
        try:
            d = float(default)
        except (TypeError, ValueError):
            raise TypeError(f"param {name!r}: expected a number as default, got {default!r}") from None
        if not math.isfinite(d):
            raise ValueError(f"param {name!r}: expected a finite default, got {default!r}")
        (sym,) = self._new_symbols([n], "param")
        self._p.append(sym)
        self._p_default.append(d)
        self.param_units.append(str(units))
        return sym

    def bound_input(self, u: sp.Symbol, lower: float, upper: float, dummy_weight: float = 0.0) -> sp.Symbol:
        """Box ``lower <= u <= upper`` as ``(u - ubar)^2 - r^2 + v^2 = 0`` with a dummy input ``v``.

        Parameters
        ----------
        u : sympy.Symbol
            An input declared with :meth:`inputs`.
        lower, upper : float
            The box, ``lower < upper``, in the input's units.
        dummy_weight : float, optional
            ``r_d``: adds ``-r_d * v`` to the stage cost (Ohtsuka's convention, which selects
            ``v > 0``). Default 0: write the dummy's cost yourself with the returned symbol, as
            the paper does (``+ g1 (u3 + u4) / 2``, SPEC §7f).

        Returns
        -------
        sympy.Symbol
            The dummy input ``v`` (named ``v_<u>``), usable in :attr:`stage_cost`.
        """
        if u not in self._u:
            raise ValueError(f"bound_input: {u!r} is not an input of problem {self.name!r} (inputs: {self._u})")
        if any(b.u == u for b in self._bounds):
            raise ValueError(f"bound_input: input {u} already has a box")
        try:
            lo, hi, w = float(lower), float(upper), float(dummy_weight)
        except (TypeError, ValueError):
            raise TypeError(
                f"bound_input({u}): expected numbers for lower, upper, dummy_weight, got {lower!r}, {upper!r}, {dummy_weight!r}"
            ) from None
        if not (math.isfinite(lo) and math.isfinite(hi) and math.isfinite(w)):
            raise ValueError(f"bound_input({u}): bounds and dummy_weight must be finite, got {lo}, {hi}, {w}")
        if not lo < hi:
            raise ValueError(f"bound_input({u}): expected lower < upper, got lower={lo}, upper={hi}")
        v, mu = self._new_symbols([f"v_{u}", f"mu_{u}"], "bound_input")
        self._bounds.append(InputBound(u, lo, hi, v, mu, w))
        return v

    def _inequality_expr(self, expr, what: str) -> sp.Expr:
        """``g`` of ``g <= 0`` from a relational or an expression, its symbols checked."""
        if isinstance(expr, bool) or expr is sp.true or expr is sp.false:
            raise ValueError(f"{what}: the constraint is always {bool(expr)}; expected an expression of x, u, p")
        if isinstance(expr, (sp.LessThan, sp.StrictLessThan)):
            g = sp.sympify(expr.lhs) - sp.sympify(expr.rhs)
        elif isinstance(expr, (sp.GreaterThan, sp.StrictGreaterThan)):
            g = sp.sympify(expr.rhs) - sp.sympify(expr.lhs)
        elif isinstance(expr, sp.core.relational.Relational):
            raise ValueError(f"{what}: expected <=, <, >= or >, got {type(expr).__name__} in {expr}")
        else:
            try:
                g = sp.sympify(expr)
            except (TypeError, sp.SympifyError):
                raise TypeError(f"{what}: expected an expression or a relational, got {expr!r}") from None
        allowed = set(self._x) | set(self._u) | set(self._p) | {self.t}
        extra = g.free_symbols - allowed
        if extra:
            names = ", ".join(sorted(s.name for s in extra))
            raise ValueError(f"{what}: uses symbols that are not states, inputs or parameters: {names}")
        return g

    def inequality(self, expr, dummy_weight: float = 1e-2, name: str | None = None) -> sp.Symbol:
        """General inequality ``g(t, x, u, p) <= 0`` on states and inputs (eq. 16-18).

        Turned into the equality ``g + v^2 = 0`` with a new dummy (slack) input ``v`` and a
        multiplier ``mu``, exactly like the input boxes (:meth:`bound_input`), and
        ``-dummy_weight * v`` added to the stage cost.

        For constraints on positions (distances, keep-outs, joint angles: relative degree 2,
        no input acts on them directly) prefer :meth:`barrier`: where such a constraint turns
        active late in the horizon its slack has nothing to act on, the optimality system
        turns singular and the continuation can lose the solution. It did so twice here, in
        planar_cooperative's keep-out and in the README's servicer snippet (between 10 and 20 s
        of a closed loop that the barrier form holds; docs/decisions.md, "General
        inequalities").

        Parameters
        ----------
        expr : sympy relational or expression
            ``lhs <= rhs`` (or ``lhs >= rhs``, or ``<``/``>``, treated alike), or an expression
            ``g`` meaning ``g <= 0``. May use ``t``, the states, the inputs and parameters.
        dummy_weight : float, optional
            ``r_d > 0`` (units of the cost per unit of ``v``), default 1e-2: small, so the
            optimum is barely moved (``mu = r_d / (2 v)``) and the dummy branch ``v > 0`` is
            selected. It must be > 0: with 0 the multiplier of an inactive constraint is 0 and
            the dummy's curvature ``2 mu`` vanishes (a singular Newton system).
        name : str, optional
            Name of the constraint (reports); default ``g<k>``.

        Returns
        -------
        sympy.Symbol
            The dummy input ``v`` (named ``v_<name>``).

        Examples
        --------
        >>> import spacempc as smp
        >>> ocp = smp.OCP("di")
        >>> x1, x2 = ocp.states("x1 x2", units="m m/s")
        >>> (u1,) = ocp.inputs("u1", units="N")
        >>> v = ocp.inequality(x2 <= 0.5, name="speed")
        >>> ocp.inequalities[0].g, v
        (x2 - 0.5, v_speed)
        """
        g = self._inequality_expr(expr, "inequality")
        try:
            w = float(dummy_weight)
        except (TypeError, ValueError):
            raise TypeError(f"inequality: dummy_weight must be a number, got {dummy_weight!r}") from None
        if not (math.isfinite(w) and w > 0):
            raise ValueError(f"inequality: dummy_weight must be finite and > 0, got {dummy_weight!r}")
        nm = f"g{len(self._ineq) + len(self._barriers) + 1}" if name is None else name
        (nm,) = _split_names(nm, "inequality name")
        self._check_constraint_name(nm)
        v, mu = self._new_symbols([f"v_{nm}", f"mu_{nm}"], "inequality")
        self._ineq.append(Inequality(g, v, mu, w, nm))
        return v

    def barrier(self, expr, weight=1.0, width=0.1, name: str | None = None) -> Barrier:
        """General inequality ``g(t, x, u, p) <= 0`` by a relaxed logarithmic barrier.

        Adds ``weight * B(-g)`` to the stage cost, with ``B(z) = -ln z`` for ``z > width`` and
        its quadratic continuation below (:func:`relaxed_log_barrier`). Beside the slack form
        of :meth:`inequality` (the paper's eq. 16-18): no dummy input and no multiplier, so the
        optimality system keeps its size and stays regular where the constraint is active. The
        price: the constraint is soft. The barrier pushes away from the boundary even where
        ``g < 0`` (gradient ``weight / |g|``), and a strong enough pull can violate it inside
        the relaxed zone (``g > -width``); the metrics report the largest ``g`` of a run
        (``max_constraint_violation``). Prefer it for state constraints (positions,
        distances) that become active along the horizon: a slack there has no input to act
        on (relative degree 2 for a position), goes to 0 and can change sign.

        Parameters
        ----------
        expr : sympy relational or expression
            As for :meth:`inequality`.
        weight : float or sympy expression of parameters, optional
            ``w > 0``, in units of the cost (default 1). A parameter symbol makes it a runtime
            value.
        width : float or sympy expression of parameters, optional
            ``delta > 0``, the margin below which the barrier turns quadratic, in the units of
            ``g`` (default 0.1).
        name : str, optional
            Name of the constraint (reports); default ``g<k>``.

        Returns
        -------
        Barrier

        Examples
        --------
        >>> import spacempc as smp
        >>> ocp = smp.OCP("di")
        >>> x1, x2 = ocp.states("x1 x2", units="m m/s")
        >>> (u1,) = ocp.inputs("u1", units="N")
        >>> b = ocp.barrier(x2 <= 0.5, weight=0.1, width=0.05, name="speed")
        >>> b.g, ocp.nuc
        (x2 - 0.5, 1)
        """
        g = self._inequality_expr(expr, "barrier")
        vals = []
        for what, val in (("weight", weight), ("width", width)):
            if isinstance(val, bool) or not isinstance(val, (int, float, sp.Expr)):
                raise TypeError(f"barrier: {what} must be a number or an expression of parameters, got {val!r}")
            e = sp.sympify(val)
            if not e.free_symbols <= set(self._p):
                names = ", ".join(sorted(s.name for s in e.free_symbols - set(self._p)))
                raise ValueError(f"barrier: {what} may use parameters only, got symbols {names}")
            if not e.free_symbols and not (e.is_number and math.isfinite(float(e)) and float(e) > 0):
                raise ValueError(f"barrier: {what} must be finite and > 0, got {val!r}")
            vals.append(sp.Float(float(e)) if not e.free_symbols else e)
        nm = f"g{len(self._ineq) + len(self._barriers) + 1}" if name is None else name
        (nm,) = _split_names(nm, "barrier name")
        self._check_constraint_name(nm)
        b = Barrier(g, vals[0], vals[1], nm)
        self._barriers.append(b)
        return b

    def _check_constraint_name(self, nm: str) -> None:
        if nm in {q.name for q in self._ineq} | {q.name for q in self._barriers}:
            raise ValueError(f"inequality name: {nm!r} is already used by another inequality")

    def accelerations(self, names, units=None) -> tuple[sp.Symbol, ...]:
        """Declare acceleration symbols ``a`` of implicit dynamics ``M(t, x, p) a = r(t, x, u, p)``.

        Use them in :attr:`dynamics` (e.g. ``q' = qd, qd' = a``) and set :attr:`mass_matrix`
        (symmetric positive definite, ``(na, na)``) and :attr:`forcing` (``(na,)``, the paper's
        ``Q - C``). The compiled kernels never invert ``M`` symbolically: they solve
        ``M a = r`` (Cholesky) numerically at every call, and the derivatives by one more
        solve each (see :mod:`spacempc.codegen`).

        Examples
        --------
        >>> import spacempc as smp, sympy as sp
        >>> ocp = smp.OCP("pendulum_like")
        >>> q, qd = ocp.states("q qd", units="rad rad/s")
        >>> (tau,) = ocp.inputs("tau", units="N*m")
        >>> (a,) = ocp.accelerations("qdd", units="rad/s^2")
        >>> ocp.dynamics = [qd, a]
        >>> ocp.mass_matrix = sp.Matrix([[2 + sp.cos(q)]])
        >>> ocp.forcing = [tau]
        >>> ocp.stage_cost = q**2 + tau**2
        >>> ocp.validate(); ocp.is_implicit
        True
        """
        ns = _split_names(names, "accelerations")
        us = _split_units(units, len(ns), "accelerations")
        syms = self._new_symbols(ns, "accelerations")
        self._a += syms
        self.acceleration_units += us
        return tuple(syms)

    # ------------------------------------------------------------------ derived views
    @property
    def x(self) -> list[sp.Symbol]:
        return list(self._x)

    @property
    def u(self) -> list[sp.Symbol]:
        return list(self._u)

    @property
    def p(self) -> list[sp.Symbol]:
        return list(self._p)

    @property
    def v(self) -> list[sp.Symbol]:
        """Dummy inputs: one per input box, then one per inequality."""
        return [b.v for b in self._bounds] + [g.v for g in self._ineq]

    @property
    def mu(self) -> list[sp.Symbol]:
        """Multipliers: one per input box, one per inequality, then one per extra equality."""
        if len(self._mu_eq) != len(self.constraints):
            self._mu_eq = [sp.Symbol(f"mu_c{i + 1}", real=True) for i in range(len(self.constraints))]
        return [b.mu for b in self._bounds] + [g.mu for g in self._ineq] + list(self._mu_eq)

    @property
    def bounds(self) -> list[InputBound]:
        return list(self._bounds)

    @property
    def inequalities(self) -> list[Inequality]:
        return list(self._ineq)

    @property
    def barriers(self) -> list[Barrier]:
        """The inequalities handled by barriers (:meth:`barrier`)."""
        return list(self._barriers)

    @property
    def all_inequalities(self) -> list:
        """Every general inequality, slack form (:meth:`inequality`) then barriers
        (:meth:`barrier`): each has ``.g`` (``g <= 0``) and ``.name``."""
        return list(self._ineq) + list(self._barriers)

    @property
    def ng(self) -> int:
        """Number of general inequalities (:meth:`inequality`)."""
        return len(self._ineq)

    @property
    def a(self) -> list[sp.Symbol]:
        """Acceleration symbols of the implicit dynamics (empty for explicit problems)."""
        return list(self._a)

    @property
    def is_implicit(self) -> bool:
        """True when the dynamics use accelerations solved from ``M a = r`` (:meth:`accelerations`)."""
        return bool(self._a)

    @property
    def nx(self) -> int:
        return len(self._x)

    @property
    def nu(self) -> int:
        return len(self._u)

    @property
    def nv(self) -> int:
        """Number of dummy inputs: input boxes and inequalities."""
        return len(self._bounds) + len(self._ineq)

    @property
    def nc(self) -> int:
        """Number of equality constraints (boxes and inequalities included) = number of multipliers."""
        return len(self._bounds) + len(self._ineq) + len(self.constraints)

    @property
    def nuc(self) -> int:
        """Size of one stage of the solver's unknowns: inputs, dummies, multipliers."""
        return self.nu + self.nv + self.nc

    @property
    def np(self) -> int:
        return len(self._p)

    @property
    def state_names(self) -> list[str]:
        return [s.name for s in self._x]

    @property
    def input_names(self) -> list[str]:
        return [s.name for s in self._u]

    @property
    def param_names(self) -> list[str]:
        return [s.name for s in self._p]

    @property
    def stage_names(self) -> list[str]:
        return [s.name for s in self.z]

    @property
    def z(self) -> list[sp.Symbol]:
        """One stage of the unknowns: ``(u, v, mu)``."""
        return self.u + self.v + self.mu

    @property
    def param_defaults(self) -> np.ndarray:
        return np.array(self._p_default, dtype=float)

    @property
    def input_lower(self) -> np.ndarray:
        lo = np.full(self.nu, -np.inf)
        for b in self._bounds:
            lo[self._u.index(b.u)] = b.lower
        return lo

    @property
    def input_upper(self) -> np.ndarray:
        hi = np.full(self.nu, np.inf)
        for b in self._bounds:
            hi[self._u.index(b.u)] = b.upper
        return hi

    def constraint_exprs(self) -> list[sp.Expr]:
        """All equalities ``C = 0``: the input boxes first, the inequalities in slack form, then
        :attr:`constraints`."""
        return ([b.expr() for b in self._bounds] + [g.expr() for g in self._ineq]
                + [sp.sympify(c) for c in self.constraints])

    def full_stage_cost(self) -> sp.Expr:
        """``L`` including ``-dummy_weight * v`` for boxes declared with a dummy weight and
        inequalities in slack form, and the barrier terms (:meth:`barrier`)."""
        L = sp.sympify(self.stage_cost)
        for b in self._bounds:
            if b.dummy_weight != 0.0:
                L = L - sp.Float(b.dummy_weight) * b.v
        for g in self._ineq:
            L = L - sp.Float(g.dummy_weight) * g.v
        for b in self._barriers:
            L = L + b.cost()
        return L

    def hamiltonian(self, lmd: list[sp.Symbol]) -> sp.Expr:
        """``H = L + lmd' f + mu' C`` (SPEC §5); for implicit dynamics ``f`` holds the
        acceleration symbols :attr:`a`."""
        H = self.full_stage_cost()
        for li, fi in zip(lmd, self.dynamics):
            H += li * sp.sympify(fi)
        for mi, ci in zip(self.mu, self.constraint_exprs()):
            H += mi * ci
        return H

    # ------------------------------------------------------------------ checks
    def validate(self) -> None:
        """Check sizes and symbols once; raises ``ValueError``/``TypeError`` naming the culprit."""
        if self.nx == 0:
            raise ValueError(f"problem {self.name!r}: no states declared (use ocp.states)")
        if self.nu == 0:
            raise ValueError(f"problem {self.name!r}: no inputs declared (use ocp.inputs)")
        try:
            dyn = [sp.sympify(e) for e in list(self.dynamics)]
        except (TypeError, sp.SympifyError) as exc:
            raise TypeError(f"problem {self.name!r}: dynamics must be a list of expressions ({exc})") from None
        if len(dyn) != self.nx:
            raise ValueError(
                f"problem {self.name!r}: dynamics has {len(dyn)} entries, expected one per state ({self.nx})"
            )
        allowed_f = set(self._x) | set(self._u) | set(self._p) | {self.t}
        allowed_L = allowed_f | set(self.v)
        checks = [(f"dynamics[{i}]", e, allowed_f | set(self._a)) for i, e in enumerate(dyn)]
        checks += self._implicit_checks(allowed_f)
        checks.append(("stage_cost", self.stage_cost, allowed_L))
        checks.append(("terminal_cost", self.terminal_cost, set(self._x) | set(self._p) | {self.t}))
        checks += [(f"constraints[{i}]", c, allowed_L) for i, c in enumerate(self.constraints)]
        for what, e, allowed in checks:
            try:
                e = sp.sympify(e)
            except (TypeError, sp.SympifyError) as exc:
                raise TypeError(f"problem {self.name!r}: {what} is not an expression ({exc})") from None
            extra = e.free_symbols - allowed
            if extra:
                names = ", ".join(sorted(s.name for s in extra))
                raise ValueError(f"problem {self.name!r}: {what} uses undeclared or disallowed symbols: {names}")
            if e.has(sp.zoo, sp.oo, -sp.oo, sp.nan):
                raise ValueError(f"problem {self.name!r}: {what} contains an infinity or NaN")

    def _implicit_checks(self, allowed_f) -> list:
        """Shape and symbol checks of ``mass_matrix`` and ``forcing`` (implicit dynamics)."""
        na = len(self._a)
        if na == 0:
            if self.mass_matrix is not None or len(self.forcing):
                raise ValueError(f"problem {self.name!r}: mass_matrix/forcing given but no accelerations "
                                 "declared (use ocp.accelerations)")
            return []
        if self.mass_matrix is None:
            raise ValueError(f"problem {self.name!r}: accelerations declared but no mass_matrix")
        try:
            M = sp.Matrix(self.mass_matrix)
            r = [sp.sympify(e) for e in list(self.forcing)]
        except (TypeError, ValueError, sp.SympifyError) as exc:
            raise TypeError(f"problem {self.name!r}: mass_matrix/forcing must be SymPy expressions ({exc})") from None
        if M.shape != (na, na):
            raise ValueError(f"problem {self.name!r}: mass_matrix has shape {M.shape}, expected ({na}, {na}) "
                             "(one row and column per acceleration)")
        if len(r) != na:
            raise ValueError(f"problem {self.name!r}: forcing has {len(r)} entries, expected {na}")
        for i in range(na):
            for j in range(i + 1, na):
                if M[i, j] != M[j, i] and sp.expand(M[i, j] - M[j, i]) != 0:
                    raise ValueError(f"problem {self.name!r}: mass_matrix is not symmetric "
                                     f"(entries [{i}, {j}] and [{j}, {i}] differ)")
        allowed_M = set(self._x) | set(self._p) | {self.t}
        out = [(f"mass_matrix[{i}, {j}]", M[i, j], allowed_M) for i in range(na) for j in range(na)]
        out += [(f"forcing[{i}]", e, allowed_f) for i, e in enumerate(r)]
        return out

    def hash(self) -> str:
        """Digest of the symbolic problem: changes with any expression, not with parameter values."""
        parts = [
            self.name,
            repr(self.state_names),
            repr(self.input_names),
            repr(self.param_names),
            repr([(b.u.name, b.lower, b.upper, b.dummy_weight) for b in self._bounds]),
            sp.srepr([sp.sympify(e) for e in self.dynamics]),
            sp.srepr(sp.sympify(self.stage_cost)),
            sp.srepr(sp.sympify(self.terminal_cost)),
            sp.srepr([sp.sympify(c) for c in self.constraints]),
        ]
        # only present when used, so the digest of an explicit problem without inequalities
        # is what it always was
        if self._ineq:
            parts.append(sp.srepr([(g.name, g.g, g.dummy_weight) for g in self._ineq]))
        if self._barriers:
            parts.append(sp.srepr([(b.name, b.g, b.weight, b.width) for b in self._barriers]))
        if self._a:
            parts.append(repr([s.name for s in self._a]))
            # args in SymPy's canonical order, unsorted: sorting them for printing took seconds
            # for a two-servicer system (implicit problems only, explicit hashes unchanged)
            parts.append(sp.srepr(sp.Matrix(self.mass_matrix), order="none"))
            parts.append(sp.srepr([sp.sympify(e) for e in self.forcing], order="none"))
        return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:20]

    def __repr__(self) -> str:
        return (
            f"OCP({self.name!r}, states={self.state_names}, inputs={self.input_names}, "
            f"params={self.param_names}, boxes={len(self._bounds)}, inequalities={len(self._ineq)}, "
            f"barriers={len(self._barriers)}, "
            f"constraints={len(self.constraints)}, implicit={self.is_implicit})"
        )
