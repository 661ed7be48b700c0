"""Exact NMPC baseline: the discretised OCP of C/GMRES solved to convergence by CasADi + IPOPT.

:class:`IpoptNMPC` solves, at every sample, *the same* finite-dimensional problem whose
first-order conditions are C/GMRES's ``F(U, x, t) = 0`` (SPEC §5,
:mod:`spacempc.solver.core.shooting`):

* horizon ``T = T(t)`` (:class:`~spacempc.horizon.Horizon`), ``dtau = T / N``,
  ``t_i = t + i dtau``;
* decision variables: the stages ``z_i = (u_i, v_i)`` (inputs and dummy inputs) and the
  predicted states ``x_1 .. x_N`` (multiple shooting; ``x_0`` is the measured state);
* Euler dynamics ``x_{i+1} = x_i + dtau f(t_i, x_i, u_i, p)``;
* cost ``J = phi(t + T, x_N) + sum_i dtau L(t_i, x_i, z_i, p)`` with ``L`` =
  :meth:`~spacempc.ocp.OCP.full_stage_cost` (dummy-input terms included);
* equalities ``C(t_i, x_i, z_i, p) = 0`` of :meth:`~spacempc.ocp.OCP.constraint_exprs` at every
  stage (input boxes in dummy form ``(u - ubar)^2 - r^2 + v^2 = 0``, then user equalities).

The multipliers ``mu`` are *not* decision variables: they are IPOPT's multipliers of ``C``.

Scaling (same optimum, O(1) multipliers)
-----------------------------------------
IPOPT is given the equivalent problem

    min  (phi(t+T, x_N) - phi(t, x_0)) / dtau + sum_i L(t_i, x_i, z_i)
    s.t. (x_{i+1} - x_i) / dtau - f(t_i, x_i, u_i) = 0,    C(t_i, x_i, z_i) = 0,

i.e. the objective and the dynamics rows divided by ``dtau > 0`` (``phi(t, x_0)`` is a
constant). With CasADi's Lagrangian ``J_s + lam_g' g``, stationarity in ``z_i`` reads
``L_z - lam_dyn_i' f_z + lam_C_i' C_z = 0`` and in ``x_i`` gives the costate recursion
``lmd_i = lmd_{i+1} + dtau H_x``. Hence, exactly:

* ``mu_i = lam_C_i`` (C/GMRES's ``mu_i``; for the unscaled problem ``J`` the multiplier of
  ``C_i`` would be ``dtau mu_i``, same sign);
* ``lmd_{i+1} = -lam_dyn_i`` (the costates of C/GMRES; ``lmd_N = phi_x``).

So :attr:`IpoptNMPC.stages` ``(N, nuc)`` holds ``(u_i, v_i, mu_i)`` in C/GMRES's convention and
``stats.residual`` is ``||F(U, x, t)||`` of that stage vector, evaluated with the compiled
C/GMRES optimality function (independent of IPOPT's own error measure).

Zero horizon
------------
With ``T(t) = 0`` (growing horizon at ``t = 0``) the problem above is undefined (``dtau = 0``).
Its limit for ``dtau -> 0`` is ``N`` copies of the zero-horizon problem that C/GMRES
initialises with: ``min_z L(t, x, z) + phi_x(t, x)' f(t, x, u)  s.t.  C(t, x, z) = 0``, whose
KKT conditions are ``H_u(t, x, z, phi_x(x)) = 0`` with ``mu = lam_C``. When
``T(t) <= zero_horizon_tol * T_f`` (default ``1e-9``) that small NLP is solved by IPOPT instead
and its solution copied to all ``N`` stages — the exact solution of the degenerate problem,
identical to :func:`spacempc.solver.init.zero_horizon_newton`.

Warm start
----------
Each update passes new NLP parameters ``(t, T, x, p)`` to the solver built once, and the
previous primal-dual solution as the starting point: the stages ``(u, v, mu)`` of the last
solution, with the states and costates re-predicted from the *new* measured state (one forward
and one backward sweep of the compiled C/GMRES kernels), so the dynamics hold exactly at the
start. IPOPT runs with ``warm_start_init_point yes``. The problem has equality constraints only,
so IPOPT's barrier plays no role and each update is a globalised Newton (SQP) iteration on the
KKT system, typically 1-3 iterations.
"""

from __future__ import annotations

import time

try:
    import casadi as ca
except ImportError as _e:  # an optional dependency: only the exact baseline needs it
    raise ImportError("the IPOPT baseline (solver.kind = 'ipopt', spacempc bench) needs CasADi: "
                      "pip install 'spacempc[ipopt]'") from _e
import numpy as np
import sympy as sp

from ..horizon import Horizon
from ..settings import SolverSettings
from .base import STATUS_DEGRADED, STATUS_FAILED, STATUS_OK, NMPCController
from .init import default_guess

__all__ = ["IpoptNMPC", "sympy_to_casadi"]


# ---------------------------------------------------------------------- SymPy -> CasADi
_UNARY = {
    sp.sin: ca.sin, sp.cos: ca.cos, sp.tan: ca.tan,
    sp.asin: ca.asin, sp.acos: ca.acos, sp.atan: ca.atan,
    sp.sinh: ca.sinh, sp.cosh: ca.cosh, sp.tanh: ca.tanh,
    sp.asinh: ca.asinh, sp.acosh: ca.acosh, sp.atanh: ca.atanh,
    sp.exp: ca.exp, sp.log: ca.log, sp.Abs: ca.fabs, sp.sign: ca.sign,
    sp.floor: ca.floor, sp.ceiling: ca.ceil, sp.erf: ca.erf,
    sp.cot: lambda a: 1.0 / ca.tan(a), sp.sec: lambda a: 1.0 / ca.cos(a), sp.csc: lambda a: 1.0 / ca.sin(a),
}
_RELATIONAL = {
    sp.StrictLessThan: ca.lt, sp.LessThan: ca.le, sp.StrictGreaterThan: ca.gt,
    sp.GreaterThan: ca.ge, sp.Equality: ca.eq, sp.Unequality: ca.ne,
}


def sympy_to_casadi(expr, mapping: dict):
    """Convert a SymPy expression to CasADi by walking its tree (no strings, no ``eval``).

    Parameters
    ----------
    expr : sympy.Expr
        Expression built from the symbols in ``mapping``, numbers, ``+ * **`` and the usual
        elementary functions (sin .. atanh, exp, log, Abs, sign, floor, ceiling, erf, atan2,
        Min, Max, Piecewise with relational conditions).
    mapping : dict
        ``{sympy.Symbol: casadi SX/MX scalar}``.

    Returns
    -------
    casadi.SX or casadi.MX or float

    Raises
    ------
    ValueError
        For a symbol missing from ``mapping``; ``TypeError`` for an unsupported function.
    """
    memo: dict = {}

    def conv(e):
        hit = memo.get(e)
        if hit is not None:
            return hit
        out = _conv(e)
        memo[e] = out
        return out

    def _conv(e):
        if e.is_Symbol:
            try:
                return mapping[e]
            except KeyError:
                raise ValueError(f"sympy_to_casadi: symbol {e} has no CasADi counterpart") from None
        if e.is_Number or isinstance(e, sp.NumberSymbol):
            v = complex(e)
            if v.imag != 0:
                raise ValueError(f"sympy_to_casadi: complex number {e} in a real problem")
            return float(v.real)
        if e is sp.true:
            return 1.0
        if e is sp.false:
            return 0.0
        if e.is_Add:
            args = [conv(a) for a in e.args]
            out = args[0]
            for a in args[1:]:
                out = out + a
            return out
        if e.is_Mul:
            args = [conv(a) for a in e.args]
            out = args[0]
            for a in args[1:]:
                out = out * a
            return out
        if e.is_Pow:
            b, x = e.args
            cb = conv(b)
            if x == sp.Rational(1, 2):
                return ca.sqrt(cb)
            if x == -1:
                return 1.0 / cb
            if x.is_Integer:
                n = int(x)
                if n == 2:
                    return cb * cb
                return cb ** n
            return cb ** conv(x)
        fn = type(e)
        if fn in _UNARY and len(e.args) == 1:
            return _UNARY[fn](conv(e.args[0]))
        if fn is sp.atan2:
            return ca.atan2(conv(e.args[0]), conv(e.args[1]))
        if fn in (sp.Min, sp.Max):
            f2 = ca.fmin if fn is sp.Min else ca.fmax
            args = [conv(a) for a in e.args]
            out = args[0]
            for a in args[1:]:
                out = f2(out, a)
            return out
        if fn in _RELATIONAL:
            return _RELATIONAL[fn](conv(e.args[0]), conv(e.args[1]))
        if fn is sp.And or fn is sp.Or:
            f2 = ca.logic_and if fn is sp.And else ca.logic_or
            args = [conv(a) for a in e.args]
            out = args[0]
            for a in args[1:]:
                out = f2(out, a)
            return out
        if fn is sp.Not:
            return ca.logic_not(conv(e.args[0]))
        if fn is sp.Piecewise:
            # Piecewise((e1, c1), (e2, c2), ...): first true condition wins.
            pieces = list(e.args)
            out = None
            for val, cond in reversed(pieces):
                cv = conv(val)
                if cond is sp.true:
                    out = cv
                else:
                    out = ca.if_else(conv(cond), cv, out if out is not None else np.nan)
            return out
        raise TypeError(f"sympy_to_casadi: unsupported function {fn.__name__} in {e}")

    return conv(sp.sympify(expr))


# ---------------------------------------------------------------------- controller
_DEFAULT_IPOPT = {
    "print_level": 0,
    "sb": "yes",
    "tol": 1e-8,
    "acceptable_tol": 1e-6,
    "max_iter": 200,
    "warm_start_init_point": "yes",
    "warm_start_bound_push": 1e-9,
    "warm_start_mult_bound_push": 1e-9,
    "mu_init": 1e-9,
    "nlp_scaling_method": "none",
    "linear_solver": "mumps",
}


class IpoptNMPC(NMPCController):
    """Exact NMPC: the discretised OCP of C/GMRES solved to convergence by IPOPT every sample.

    Parameters
    ----------
    problem : OCP or CompiledProblem
        The optimal control problem (the compiled kernels are used for the residual ``||F||``
        and the warm-start sweeps; the NLP is built from the symbolic OCP).
    horizon : Horizon
        Horizon length law ``T(t)``.
    settings : SolverSettings, optional
        Only ``dt`` (sample time) and ``N`` (grid) are used; ``newton_tol``/``newton_maxiter``
        are not (IPOPT's ``tol`` is set by ``ipopt_options``).
    params : dict, optional
        Parameter values overriding the problem's defaults (the controller's model).
    ipopt_options : dict, optional
        IPOPT options (the ``ipopt.`` prefix is optional) overriding the defaults: ``print_level 0,
        sb yes, tol 1e-8, acceptable_tol 1e-6, max_iter 200, warm_start_init_point yes,
        nlp_scaling_method none, linear_solver mumps``.
    zero_horizon_tol : float, optional
        Relative horizon length ``T(t) / T_f`` at or below which the zero-horizon problem is
        solved instead (default 1e-9; see the module notes).

    Notes
    -----
    ``update(t, x)`` returns ``u_0`` of the solution of the OCP posed at ``(t, x)`` itself,
    solved to convergence, to hold over ``[t, t + dt)``. :class:`~spacempc.solver.CGMRES`
    instead returns ``u_0`` of its continuation prediction ``U(t + dt) = U(t) + dt U'``
    (autogenu's convention). ``stats.residual`` is ``||F(U, x, t)||`` of the returned solution,
    at the same ``(t, x)``; for CGMRES it is that of ``U(t)`` before the advance.

    Examples
    --------
    >>> import spacempc as smp
    >>> from spacempc.solver.ipopt import IpoptNMPC
    >>> ctrl = IpoptNMPC(smp.models.rigid_body(), smp.Horizon(3.0, 1.0), smp.SolverSettings(N=20))
    >>> ctrl.init(0.0, [0.0, 0.0])
    >>> u = ctrl.update(0.01, [0.0, 0.0])
    >>> u.shape, ctrl.stats.status
    ((2,), 'ok')
    """

    def __init__(self, problem, horizon: Horizon, settings: SolverSettings | None = None, params: dict | None = None,
                 ipopt_options: dict | None = None, zero_horizon_tol: float = 1e-9):
        if ipopt_options is not None and not isinstance(ipopt_options, dict):
            raise TypeError(f"ipopt_options: expected a dict, got {type(ipopt_options).__name__}")
        super().__init__(problem, horizon, settings, params)
        self.zero_horizon_tol = float(zero_horizon_tol)
        #: Re-solves after reflecting stages that IPOPT left at a maximum in a dummy input.
        self.repair_attempts = 3
        self.nz = self.nu + self.nv
        user = {(k[6:] if str(k).startswith("ipopt.") else k): v for k, v in (ipopt_options or {}).items()}
        self.ipopt_options = {**_DEFAULT_IPOPT, **user}
        self.U = np.zeros(self._N * self.nuc)
        #: CasADi/IPOPT statistics of the last update (``return_status``, ``iter_count``, timings).
        self.ipopt_stats: dict = {}
        tic = time.perf_counter()
        self._build()
        self.build_time_s = time.perf_counter() - tic

    # ------------------------------------------------------------------ NLP construction
    def _stage_functions(self):
        ocp = self.problem.ocp
        nx, nz, nc = self.nx, self.nz, self.nc
        t = ca.SX.sym("t")
        x = ca.SX.sym("x", nx)
        z = ca.SX.sym("z", nz)
        p = ca.SX.sym("p", ocp.np)
        mapping = {ocp.t: t}
        mapping.update({s: x[i] for i, s in enumerate(ocp.x)})
        mapping.update({s: z[i] for i, s in enumerate(ocp.u + ocp.v)})
        mapping.update({s: p[i] for i, s in enumerate(ocp.p)})
        conv = lambda e: sympy_to_casadi(e, mapping)  # noqa: E731
        if ocp.is_implicit:
            # implicit dynamics M(x) a = r(x, u): CasADi's own linear solve (SX), its derivatives
            # by CasADi's AD; an independent path from the compiled Cholesky kernels
            na = len(ocp.a)
            Mc = ca.SX(na, na)
            for i in range(na):
                for j in range(na):
                    Mc[i, j] = conv(ocp.mass_matrix[i, j])
            a = ca.solve(Mc, ca.vertcat(*[conv(e) for e in ocp.forcing]))
            mapping.update({s: a[i] for i, s in enumerate(ocp.a)})
        fx = ca.vertcat(*[conv(e) for e in ocp.dynamics])
        L = conv(ocp.full_stage_cost())
        C = ca.vertcat(*[conv(e) for e in ocp.constraint_exprs()]) if nc else ca.SX(0, 1)
        phi = conv(ocp.terminal_cost)
        phi = ca.SX(phi) if not isinstance(phi, ca.SX) else phi
        self._f = ca.Function("f", [t, x, z, p], [fx])
        self._L = ca.Function("L", [t, x, z, p], [L])
        self._C = ca.Function("C", [t, x, z, p], [C])
        self._phi = ca.Function("phi", [t, x, p], [phi])
        self._phix = ca.Function("phix", [t, x, p], [ca.gradient(phi, x)])

    def _solver_opts(self):
        return {"ipopt": dict(self.ipopt_options), "print_time": False, "error_on_fail": False}

    def _build(self):
        self._stage_functions()
        N, nx, nz, nc = self._N, self.nx, self.nz, self.nc
        np_ = self.problem.ocp.np
        # NLP parameters: (t, T, x0, p)
        P = ca.SX.sym("P", 2 + nx + np_)
        t, T, x0, p = P[0], P[1], P[2:2 + nx], P[2 + nx:]
        dtau = T / N
        inv = N / T
        # variables, stage-wise: [z_0, x_1, z_1, x_2, ..., z_{N-1}, x_N]
        w = ca.SX.sym("w", N * (nz + nx))
        Z = [w[i * (nz + nx): i * (nz + nx) + nz] for i in range(N)]
        Xs = [x0] + [w[i * (nz + nx) + nz: (i + 1) * (nz + nx)] for i in range(N)]
        J = (self._phi(t + T, Xs[N], p) - self._phi(t, x0, p)) * inv
        g = []
        for i in range(N):
            ti = t + i * dtau
            J = J + self._L(ti, Xs[i], Z[i], p)
            if nc:
                g.append(self._C(ti, Xs[i], Z[i], p))
            g.append((Xs[i + 1] - Xs[i]) * inv - self._f(ti, Xs[i], Z[i], p))
        self._solver = ca.nlpsol("S", "ipopt", {"x": w, "p": P, "f": J, "g": ca.vertcat(*g)}, self._solver_opts())
        self._nw = N * (nz + nx)
        self._ng = N * (nc + nx)
        idx = np.arange(self._nw).reshape(N, nz + nx)
        self._iz, self._ix = idx[:, :nz], idx[:, nz:]
        gdx = np.arange(self._ng).reshape(N, nc + nx)
        self._gc, self._gd = gdx[:, :nc], gdx[:, nc:]
        # zero-horizon problem: min L + phi_x' f s.t. C = 0 at (t, x0)
        P0 = ca.SX.sym("P0", 1 + nx + np_)
        t0, xz, p0 = P0[0], P0[1:1 + nx], P0[1 + nx:]
        z = ca.SX.sym("z", nz)
        J0 = self._L(t0, xz, z, p0) + ca.dot(self._phix(t0, xz, p0), self._f(t0, xz, z, p0))
        g0 = self._C(t0, xz, z, p0)
        self._solver0 = ca.nlpsol("S0", "ipopt", {"x": z, "p": P0, "f": J0, "g": g0}, self._solver_opts())
        self._w = np.zeros(self._nw)
        self._lam_g = np.zeros(self._ng)
        self._lam_x = np.zeros(self._nw)

    # ------------------------------------------------------------------ helpers
    def _is_zero_horizon(self, T: float) -> bool:
        return T <= self.zero_horizon_tol * self.horizon.T_f

    def _warm_start_from_U(self, t: float, x: np.ndarray):
        """Primal-dual start from the stages ``U``: states and costates swept for the new ``x``."""
        self._core.residual(float(t), x, self.U, self.p, self._cfg, self._X, self._LMD, self._K, self._vecs,
                            self._xs)
        S = self.U.reshape(self._N, self.nuc)
        w = np.empty(self._nw)
        w[self._iz.ravel()] = S[:, : self.nz].ravel()
        w[self._ix.ravel()] = self._X[1:].ravel()
        lam = np.empty(self._ng)
        lam[self._gc.ravel()] = S[:, self.nz:].ravel()
        lam[self._gd.ravel()] = -self._LMD[1:].ravel()
        if np.all(np.isfinite(w)) and np.all(np.isfinite(lam)):
            self._w, self._lam_g = w, lam
            self._lam_x = np.zeros(self._nw)

    def _solve_zero_horizon(self, t: float, x: np.ndarray, z0: np.ndarray):
        sol = self._solver0(x0=z0[: self.nz], p=np.concatenate([[t], x, self.p]), lam_g0=z0[self.nz:], lbg=0.0, ubg=0.0)
        st = self._solver0.stats()
        z = np.concatenate([np.asarray(sol["x"]).ravel(), np.asarray(sol["lam_g"]).ravel()])
        return z, st

    def _solve(self, t: float, x: np.ndarray):
        """Solve the NLP at ``(t, x)`` from the current warm start; update ``U``. Returns IPOPT stats."""
        T = float(self.horizon(t))
        if self._is_zero_horizon(T):
            z0 = self.U[: self.nuc].copy()
            z, st = self._solve_zero_horizon(t, x, z0)
            if np.all(np.isfinite(z)):
                self.U[:] = np.tile(z, self._N)
                self._warm_start_from_U(t, x)  # X = x, lmd = phi_x(x) at every stage
            return st
        self._warm_start_from_U(t, x)
        st = self._solve_nlp(t, T, x)
        # IPOPT can stop at a spurious stationary point of the dummy-input form (stages at a
        # maximum in a dummy input): reflect those stages onto the other branch and re-solve
        for _ in range(self.repair_attempts):
            wrong = self.dummy_maxima(t, x)
            if not wrong.any():
                break
            self._reflect(wrong)
            self._warm_start_from_U(t, x)
            st = self._solve_nlp(t, T, x)
        return st

    def _solve_nlp(self, t: float, T: float, x: np.ndarray) -> dict:
        sol = self._solver(x0=self._w, p=np.concatenate([[t, T], x, self.p]), lam_g0=self._lam_g, lam_x0=self._lam_x,
                           lbg=0.0, ubg=0.0)
        st = self._solver.stats()
        w = np.asarray(sol["x"]).ravel()
        lam = np.asarray(sol["lam_g"]).ravel()
        if np.all(np.isfinite(w)) and np.all(np.isfinite(lam)):
            self._w, self._lam_g, self._lam_x = w, lam, np.asarray(sol["lam_x"]).ravel()
            S = self.U.reshape(self._N, self.nuc)
            S[:, : self.nz] = w[self._iz]
            S[:, self.nz:] = lam[self._gc]
        return st

    # ------------------------------------------------------------------ public API
    def init(self, t: float, x, z0=None, solve: bool = True) -> None:
        """Initialise: the zero-horizon solution (IPOPT) copied to all stages, then, unless
        ``solve=False`` or ``T(t) = 0``, the full problem at ``(t, x)`` solved to convergence.

        Parameters
        ----------
        t : float
            Time, s.
        x : array_like, shape (nx,)
            Measured state.
        z0 : array_like, shape (nuc,), optional
            Starting stage ``(u, v, mu)`` of the zero-horizon solve (default: box centres,
            :func:`spacempc.solver.init.default_guess`, whose dummy signs select the minimum).
        solve : bool
            Also solve the full-horizon problem at ``(t, x)`` (default True).
        """
        t = float(t)
        x = self._check_x(x, finite=True)
        if z0 is None:
            z0 = default_guess(self.problem, t, x, self.p)
        z0 = np.asarray(z0, dtype=float)
        if z0.shape != (self.nuc,):
            raise ValueError(f"z0: expected shape ({self.nuc},) = (u, v, mu), got {z0.shape}")
        z, st = self._solve_zero_horizon(t, x, z0)
        if not (st.get("success") and np.all(np.isfinite(z))):
            raise RuntimeError(f"IpoptNMPC.init: zero-horizon IPOPT solve failed ({st.get('return_status')})")
        self.U[:] = np.tile(z, self._N)
        self._warm_start_from_U(t, x)
        self.initialised = True
        if solve and not self._is_zero_horizon(float(self.horizon(t))):
            self._solve(t, x)
        self._t_plan = t

    def solve(self, t: float, x) -> float:
        """Solve the OCP at ``(t, x)`` from the current solution; returns ``||F||`` (no stats)."""
        if not self.initialised:
            raise RuntimeError("solve: call init(t, x) first")
        x = self._check_x(x, finite=True)
        self._solve(float(t), x)
        return self.residual(t, x)

    def update(self, t: float, x) -> np.ndarray:
        """Solve the OCP posed at ``(t, x)`` to convergence, warm-started; return its first input.

        Returns
        -------
        ndarray, shape (nu,)
            The input to hold over ``[t, t + dt)``, by ``settings.input_timing`` as for
            :class:`~spacempc.solver.CGMRES`: ``"advanced"`` -- ``u_0`` of the solution just
            converged for the measured ``x`` at ``t`` (exact NMPC without computational delay);
            ``"current"`` -- the input that the solution held before this update (converged at
            the previous sample) plans for time ``t``, i.e. one sample of computational delay,
            like C/GMRES's ``u_0`` of ``U(t)``. If IPOPT fails, the best finite iterate is kept
            (status ``"degraded"``); if none is finite, the previous solution is kept (status
            ``"failed"``).
        """
        tic = time.perf_counter()
        if not self.initialised:
            raise RuntimeError("update: call init(t, x) first")
        t = float(t)
        x = self._check_x(x, finite=True)
        U_prev = self.U.copy()
        u_planned = self._planned_input(t)
        st = self._solve(t, x)
        res = self.residual(t, x)
        s = self.stats
        s.iterations = int(st.get("iter_count", -1))
        if not np.isfinite(res):
            self.U[:] = U_prev  # the plan held before stays the plan
            s.status = STATUS_FAILED
        else:
            self._t_plan = t
            s.status = STATUS_OK if st.get("success") else STATUS_DEGRADED
        s.residual = res
        u = u_planned if self.settings.input_timing == "current" else self.U[: self.nu].copy()
        s.update_time_s = time.perf_counter() - tic
        self.ipopt_stats = st
        return u

    def _planned_input(self, t: float) -> np.ndarray:
        """The input that the solution held now (converged at ``self._t_plan``) plans for ``t``:
        its stage covering ``t`` (piecewise constant over each step of ``T / N``)."""
        t_plan = getattr(self, "_t_plan", t)
        dtau = float(self.horizon(t_plan)) / self._N
        j = int((t - t_plan) / dtau + 1e-9) if dtau > 0.0 else 0
        j = min(max(j, 0), self._N - 1)
        return self.U[j * self.nuc: j * self.nuc + self.nu].copy()

    # ------------------------------------------------------------------ views
    @property
    def multiplier_costates(self) -> np.ndarray:
        """Costates ``lmd_1..lmd_N`` read from IPOPT's dynamics multipliers (``-lam_dyn``), ``(N, nx)``.

        After a zero-horizon solve (``T = 0``, no dynamics rows) they are ``phi_x(x)``.

        At a converged solution they equal :meth:`predicted_costates` ``[1:]`` (the discrete
        costate recursion), which checks the multiplier mapping of the module notes.
        """
        return -self._lam_g[self._gd]
