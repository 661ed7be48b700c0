"""The C/GMRES controller object (Ohtsuka 2004): ``init(t, x)`` then ``update(t, x)`` per sample."""

from __future__ import annotations

import math
from time import perf_counter

import numpy as np

from ..horizon import Horizon
from ..settings import SolverSettings
from .base import STATUS_FAILED, STATUS_OK, NMPCController, UpdateStats
from .init import zero_horizon_newton

__all__ = ["CGMRES", "UpdateStats"]


_contiguous, _F8 = np.ascontiguousarray, np.float64  # update's conversion of x, looked up once
SCRATCH_HEAD = 10  # solver/core/cgmres.py HEAD: cfg (6 entries), kmax, workspace length, N, parameters


def scratch_views(N: int, kmax: int, nw: int, nx: int, nuc: int, nkeep: int, npar: int):
    """The flat buffer of a controller and its numpy views, in the layout that the compiled
    entries carve (``solver/core/cgmres.py:scratch``): ``cfg`` (6), the solution ``U`` and its
    rate ``dU`` ``(N nuc,)``, the parameters ``p`` ``(npar,)``, the last update's state ``xl``
    ``(nx,)``, the state and costate unknowns
    of multiple shooting ``X``, ``LMD`` ``(N+1, nx)``, then scratch: the prediction ``(N+1, nx)``
    twice, ``V`` ``(kmax+1, N nuc)``, ``Hm`` ``(kmax+1, kmax)``, ``vecs`` ``(5, N nuc)``,
    ``small`` ``(4, kmax+1)``, ``xs`` ``(3, nx)``, ``D`` ``(2, N+1, nx)``, ``W`` ``(nw,)``, ``K``
    ``(N, nkeep)`` (the stage cache of implicit dynamics, ``solver/core/shooting.py``)."""
    n = N * nuc
    shapes = [(n,), (n,), (npar,), (nx,), (N + 1, nx), (N + 1, nx), (N + 1, nx), (N + 1, nx), (kmax + 1, n),
              (kmax + 1, kmax), (5, n), (4, kmax + 1), (3, nx), (2, N + 1, nx), (nw,), (N, nkeep)]
    S = np.zeros(SCRATCH_HEAD + sum(int(np.prod(sh)) for sh in shapes))
    S[6:10] = (kmax, nw, N, npar)
    views, o = [S[0:6]], SCRATCH_HEAD
    for sh in shapes:
        n = int(np.prod(sh))
        views.append(S[o:o + n].reshape(sh))
        o += n
    return S, views


class _InBuffer:
    """A public array of :class:`CGMRES` that is a view of its flat buffer: reading gives the
    view, assigning copies into it (the shape checked), so the next update reads the new values.
    Before the buffer exists (the base constructor's ``p``) the value is kept as a copy, which
    ``_allocate`` moves into the buffer. The view is the attribute ``_<name>v``."""

    def __init__(self, doc: str):
        self.__doc__ = doc + " A view of the controller's buffer; assigning copies into it."

    def __set_name__(self, owner, name):
        self.name, self.attr = name, f"_{name}v"

    def __get__(self, obj, owner=None):
        if obj is None:
            return self
        try:
            return obj.__dict__[self.attr]
        except KeyError:
            raise AttributeError(self.name) from None

    def __set__(self, obj, value):
        view = obj.__dict__.get(self.attr)
        if view is None:
            obj.__dict__[self.attr] = np.array(value, dtype=float)
            return
        value = np.asarray(value, dtype=float)
        if value.shape != view.shape:
            raise ValueError(f"{self.name}: expected shape {view.shape}, got {value.shape}")
        view[...] = value


class CGMRES(NMPCController):
    """Continuation/GMRES NMPC (Ohtsuka 2004), single or multiple shooting, FD or exact.

    Parameters
    ----------
    problem : OCP or CompiledProblem
        The optimal control problem (compiled on first use, then cached).
    horizon : Horizon
        Horizon length law ``T(t)``.
    settings : SolverSettings, optional
        Grid, GMRES size, continuation gain, FD step (defaults documented there).
    params : dict, optional
        Parameter values overriding the problem's defaults (the controller's model).

    Notes
    -----
    Variants (``settings.shooting`` x ``settings.derivatives``):

    * ``single``/``fd`` -- Ohtsuka's original: ``F(U, x, t)`` by one forward and one backward
      sweep, every Jacobian–vector product by a forward difference of ``F`` with step ``h``.
    * ``single``/``exact`` -- the same unknowns; the products are exact directional
      derivatives (forward/backward sensitivity sweeps through generated directional-derivative
      kernels), independent of ``h``.
    * ``multiple``/``fd`` and ``multiple``/``exact`` -- multiple shooting (Shimizu, Ohtsuka &
      Diehl 2009), in the form of Ohtsuka's and autogenu's code: states and costates are
      unknowns with their own residuals, driven to zero by the same continuation, and are
      condensed out by recursions that keep a decaying share of those residuals, so GMRES runs
      over every stage row as in single shooting. In ``fd`` each product is a forward
      difference of the resulting function ``G`` (one forward and one backward pass, like
      ``F``); in ``exact`` the sensitivity sweeps carry the residual terms
      (:mod:`spacempc.solver.core.multiple`).

    ``update(t, x)`` computes ``U'`` at ``(t, x)`` and advances the solution to
    ``U(t + dt) = U(t) + dt U'``. It returns the input to hold over ``[t, t + dt)``, chosen by
    ``settings.input_timing``: ``"current"`` (default) -- ``u_0`` of ``U(t)``, the solution
    held *before* the advance, as in Ohtsuka (2004) and autogenu; ``"advanced"`` -- ``u_0`` of
    the advanced ``U(t + dt)``. ``stats.residual`` is the optimality residual of the solution
    held at ``t``, before the advance (see :class:`~spacempc.solver.base.UpdateStats`).

    Examples
    --------
    >>> import spacempc as smp
    >>> ctrl = smp.CGMRES(smp.models.rigid_body(), smp.Horizon(3.0, 1.0), smp.SolverSettings())
    >>> ctrl.init(0.0, [0.0, 0.0])
    >>> u = ctrl.update(0.0, [0.0, 0.0])
    >>> u.shape
    (2,)
    """

    #: :class:`~spacempc.solver.supervisor.Supervisor` contract: ``update`` rejects a non-finite
    #: state with ``ValueError`` before changing anything (its compiled kernels check ``x``) and
    #: returns a fresh ``float64`` ``(nu,)`` array, so the supervisor need not scan ``x`` first.
    update_checks_state = True

    def __init__(self, problem, horizon: Horizon, settings: SolverSettings | None = None, params: dict | None = None):
        super().__init__(problem, horizon, settings, params)
        settings = self.settings
        self._linear = self.problem.core("linear")
        self._multiple = settings.shooting == "multiple"
        # one compiled entry per variant, each compiling only its own path: step(t, x, S) updates
        # the solution held in the buffer S in place
        if self._multiple:
            msh = self.problem.core("multiple")
            self._step = msh.step_exact if settings.derivatives == "exact" else msh.step_fd
        else:
            self._step = self._core.step_fd if settings.derivatives == "fd" else self._core.step_single_exact
        self._variant = "fd" if (not self._multiple and settings.derivatives == "fd") else "linear"
        self._advanced = settings.input_timing == "advanced"
        self._xshape = (self.nx,)
        self._allocate(settings.N, settings.kmax)

    # ------------------------------------------------------------------ sizes
    @property
    def kmax(self) -> int:
        return self._kmax

    def _allocate(self, N: int, kmax: int, U: np.ndarray | None = None, dU: np.ndarray | None = None):
        self._N, self._kmax = N, kmax
        # the solution, its rate, the parameters, the unknowns of multiple shooting and every
        # scratch array of the compiled update live in one flat buffer: a call from Python then
        # unboxes three arguments, (t, x, S), and no array it counts references on
        # multiple shooting keeps its Krylov products' trajectories (fd) or derivatives (exact)
        store = self.problem.core("multiple").trajectory_store_size(N, kmax) if self._multiple else 0
        nw = self._linear.workspace_size(N) + store if self._variant == "linear" else 0
        cfg = np.array(self._cfg, dtype=float)
        p = self._pv
        self._S, views = scratch_views(N, kmax, nw, self.nx, self.nuc, self._nkeep, p.size)
        (self._cfg, self._Uv, self._dUv, self._pv, self._xl, self._Xv, self._LMDv, self._X, self._LMD, self._V, self._Hm,
         self._vecs, self._small, self._xs, self._D, self._W, self._K) = views
        self._cfg[:] = cfg
        self._pv[:] = p
        if U is not None:
            self._Uv[:] = U
        if dU is not None:
            self._dUv[:] = dU
        self._u0 = self._Uv[: self.nu]  # u_0 of U: what update returns (a copy of it)
        # (that the compiled carve uses exactly workspace_size(N) entries is a test: calling it
        # here compiled it, ~1 s of every first run of the exact and multiple-shooting variants)

    # ------------------------------------------------------------------ the buffer's public views
    U = _InBuffer("""The solution, ``(N * nuc,)``: stages ``(u, v, mu)`` one after the other.""")
    dU = _InBuffer("""The rate ``U'`` of the solution, ``(N * nuc,)``, 1/s (the warm start of the next GMRES).""")
    X = _InBuffer("""Multiple shooting's state unknowns ``X_0..X_N``, ``(N + 1, nx)`` (unused by single
    shooting, see :meth:`predicted_states`).""")
    LMD = _InBuffer("""Multiple shooting's costate unknowns ``lmd_0..lmd_N``, ``(N + 1, nx)``.""")
    p = _InBuffer("""Parameter values of the controller's model, in ``problem.ocp.param_names`` order
    (changing an entry changes the next update).""")

    def set_grid(self, N: int | None = None, kmax: int | None = None) -> None:
        """Change the horizon grid ``N`` and/or GMRES size ``kmax`` at run time (no recompiling).

        The current solution and its rate are resampled onto the new grid (linear interpolation
        over the normalised horizon), so a running controller can continue.
        """
        N = self._N if N is None else N
        kmax = self._kmax if kmax is None else kmax
        self.settings = self.settings.replace(N=N, kmax=kmax)  # validates
        N, kmax = self.settings.N, self.settings.kmax
        U, dU = self.U, self.dU
        if N != self._N:
            old = (np.arange(self._N) + 0.5) / self._N
            new = (np.arange(N) + 0.5) / N

            def resample(A):
                A = A.reshape(self._N, self.nuc)
                return np.column_stack([np.interp(new, old, A[:, j]) for j in range(self.nuc)]).ravel()

            U, dU = resample(U), resample(dU)
        self._allocate(N, kmax, U, dU)
        if self._multiple and self.initialised:
            self._sync(self._t_last, self._x_last)

    def _sync(self, t, x) -> None:
        """Multiple shooting: states and costates from the single-shooting prediction of ``U``."""
        if self.settings.derivatives != "fd":
            self._core.sync_trajectories(float(t), x, self.U, self.X, self.LMD, self._K, self.p, self._cfg,
                                         self._xs[2], self._vecs[0])
            return
        # fd: G with c = 0 is F's rollout (the residual terms vanish: the same values), and it is
        # already compiled with the update, where F is not (~1 s of a first run)
        T = self._core.horizon_length(float(t), self._cfg[0], self._cfg[1])
        N, nx = self._N, self.nx
        self.problem.core("multiple").G(self.U, x, float(t), T, self.p, np.zeros((N, nx)), np.zeros((N + 1, nx)), 0.0,
                                        self.X, self.LMD, self._K, self._xs[2], self._vecs[0])

    # ------------------------------------------------------------------ solving
    def init(self, t: float, x, z0=None, solve: bool | None = None) -> None:
        """Initialise ``U`` with the zero-horizon Newton solution copied to all stages.

        Also runs the compiled update once on a copy, so that compiling (first run) or loading
        the kernels from the cache happens here and not in the first :meth:`update`.

        Parameters
        ----------
        t : float
            Time, s.
        x : array_like, shape (nx,)
            Measured state.
        z0 : array_like, shape (nuc,), optional
            Starting stage ``(u, v, mu)`` for Newton (default: box centres, see
            :func:`spacempc.solver.init.default_guess`).
        solve : bool, optional
            Also converge the full-horizon problem at ``(t, x)`` by Newton–GMRES. Default: only
            when the horizon is not zero at ``t`` (fixed horizon).
        """
        x = self._check_x(x, finite=True)
        z, _, _ = zero_horizon_newton(
            self.problem, float(t), x, self.p, z0, self.settings.newton_tol, self.settings.newton_maxiter
        )
        self.U[:] = np.tile(z, self._N)
        self.dU[:] = 0.0
        self.initialised = True
        self._warm_up(float(t), x)
        self._t_last, self._x_last = float(t), x.copy()
        if solve is None:
            solve = self.horizon(float(t)) > 0.0
        if solve:
            self.solve(t, x)
        elif self._multiple:
            self._sync(t, x)

    def set_solution(self, t: float, x, U, dU=None, solve: bool = False) -> None:
        """Set the solution held at ``(t, x)`` explicitly: the initial guess of a run, without the
        zero-horizon Newton initialisation of :meth:`init`.

        Parameters
        ----------
        t : float
            Time, s.
        x : array_like, shape (nx,)
            State at ``t`` (multiple shooting predicts its state and costate unknowns from it).
        U : array_like, shape (nuc,), (N, nuc) or (N * nuc,)
            Stages ``(u, v, mu)``: one stage (copied to all ``N``) or all of them, in the layout
            of :attr:`stages` (inputs, then the boxes' dummy inputs, then their multipliers).
        dU : array_like, optional
            Its rate ``U'`` (same shapes; default zero), the warm start of the first GMRES.
        solve : bool, default False
            Then converge ``F(U, x, t) = 0`` by Newton–GMRES (:meth:`solve`) from it.

        Examples
        --------
        >>> import numpy as np, spacempc as smp
        >>> ctrl = smp.CGMRES(smp.models.rigid_body(), smp.Horizon(3.0, 1.0), smp.SolverSettings(N=10))
        >>> ctrl.set_solution(0.0, [0.0, 0.0], ctrl.stages.shape[1] * [1.0])
        >>> ctrl.stages.shape, ctrl.initialised
        ((10, 6), True)
        """
        x = self._check_x(x, finite=True)
        n = self._N * self.nuc

        def layout(A, name):
            A = np.asarray(A, dtype=float)
            if A.shape == (self.nuc,):
                A = np.tile(A, self._N)
            elif A.shape in ((self._N, self.nuc), (n,)):
                A = A.reshape(n)
            else:
                raise ValueError(f"{name}: expected shape ({self.nuc},), ({self._N}, {self.nuc}) or ({n},) "
                                 f"(stages u, v, mu), got {A.shape}")
            if not np.all(np.isfinite(A)):
                raise ValueError(f"{name}: expected finite values, got {A.tolist()}")
            return A

        U = layout(U, "U")
        dU = np.zeros(n) if dU is None else layout(dU, "dU")
        self.U[:] = U
        self.dU[:] = dU
        self.initialised = True
        self._warm_up(float(t), x)
        self._t_last, self._x_last = float(t), x.copy()
        if solve:
            self.solve(t, x)
        elif self._multiple:
            self._sync(t, x)

    def _warm_up(self, t: float, x: np.ndarray) -> None:
        """Run the compiled update once on a copy of the buffer, so that numba's compilation (or
        loading from the disk cache) happens here and the first real ``update`` is as fast as
        the others."""
        self._step(t, x, self._S.copy())

    def solve(self, t: float, x, tol: float = 1e-8, maxiter: int = 100) -> float:
        """Converge ``F(U, x, t) = 0`` at fixed ``(t, x)`` by Newton–GMRES, from the current ``U``.

        This is exact NMPC for the discretised problem (up to ``tol``), used to initialise with a
        fixed horizon and to check the continuation. The dummy-input form has spurious
        stationary points where a stage sits at a maximum in a dummy input (``H_vv < 0``; with
        the paper's cost, a negative box multiplier). Plain Newton is tried first; if it does
        not reach ``tol`` at a proper point, a safeguarded Newton restarts from the same ``U``:
        its steps keep the dummy inputs' signs (fraction to the boundary, 0.95) and are damped
        by backtracking on ``||F||``. In both, stages that land on a maximum have their dummy
        and multiplier reflected and Newton continues (at most ``N`` repairs). The better
        result is kept (a proper point first, then the smaller ``||F||``).

        Parameters
        ----------
        t : float
            Time, s.
        x : array_like, shape (nx,)
            State.
        tol : float
            Target ``||F||``.
        maxiter : int
            Newton iterations per attempt.

        Returns
        -------
        float
            The final ``||F||``.
        """
        x = self._check_x(x)
        if not self.initialised:
            raise RuntimeError("solve: call init(t, x) first")
        t = float(t)
        U_start = self.U.copy()
        best = None
        for safeguarded in (False, True):
            self.U[:] = U_start
            r = self._newton(t, x, tol, maxiter, safeguarded)
            good = bool(np.isfinite(r) and not self._dummy_maxima().any())
            key = (not good, r if np.isfinite(r) else np.inf)
            if best is None or key < best[0]:
                best = (key, self.U.copy())
            if good and r <= tol:
                break
        self.U[:] = best[1]
        if self._multiple:
            self._sync(t, x)
        return float(self.residual(t, x))

    def _dummy_maxima(self) -> np.ndarray:
        return self.dummy_maxima(self._t_last, self._x_last)

    def _newton(self, t: float, x: np.ndarray, tol: float, maxiter: int, safeguarded: bool) -> float:
        n = self._N * self.nuc
        k = min(n, max(self._kmax, 100))
        V, Hm, small = np.zeros((k + 1, n)), np.zeros((k + 1, k)), np.zeros((4, k + 1))
        core = self._core
        iv = self._iv
        self._t_last, self._x_last = t, x
        r = self.residual(t, x)
        for _repair in range(self._N + 1):
            for _ in range(maxiter):
                if r <= tol or not np.isfinite(r):
                    break
                U0 = self.U.copy()
                core.newton_step(t, x, self.U, self.p, self._cfg, self._X, self._LMD, self._K, V, Hm, self._vecs, small,
                                 self._xs)
                if safeguarded:
                    step = self.U - U0
                    Z0, dZ = U0.reshape(self._N, self.nuc), step.reshape(self._N, self.nuc)
                    a = 1.0
                    z0, dz = Z0[:, iv], dZ[:, iv]
                    cross = z0 * dz < 0.0
                    if cross.any():
                        a = min(a, 0.95 * float(np.min(-z0[cross] / dz[cross])))
                    self.U[:] = U0 + a * step
                    while True:
                        rn = self.residual(t, x)
                        if (np.isfinite(rn) and rn < (1.0 - 1e-4 * a) * r) or a < 1e-3:
                            break
                        a *= 0.5
                        self.U[:] = U0 + a * step
                else:
                    rn = self.residual(t, x)
                r = rn
            wrong = self._dummy_maxima()
            if not wrong.any() or not np.isfinite(r):
                break
            self._reflect(wrong)
            r = self.residual(t, x)
        return r

    def update(self, t: float, x) -> np.ndarray:
        """Advance the solution with the measurement ``x(t)`` and return the input to apply.

        Returns
        -------
        ndarray, shape (nu,)
            The continuous MPC output to hold over ``[t, t + dt)``: ``u_0`` of ``U(t)`` (the
            solution before this update's advance) with ``settings.input_timing = "current"``,
            ``u_0`` of the advanced ``U(t + dt)`` with ``"advanced"``.

        Raises
        ------
        ValueError
            For a state of the wrong shape or with non-finite entries (the solution is left
            untouched).
        """
        tic = perf_counter()
        x = _contiguous(x, dtype=_F8)  # no copy of a float64 vector
        if x.shape != self._xshape:
            self._check_x(x)
        u = None if self._advanced else self._u0.copy()  # u_0 of U(t), before the advance
        # the compiled entry updates the solution in the buffer and copies x into its slot xl,
        # the last state (never the caller's array)
        res, k, umax, lmax, cmin, cfrac = self._step(float(t), x, self._S)
        if k < 0:
            raise ValueError(f"x: expected a finite state ({', '.join(self.state_names)}), got {x.tolist()}")
        if self._advanced:
            u = self._u0.copy()  # u_0 of U(t + dt)
        self._t_last, self._x_last = t, self._xl
        st = self.stats
        st.residual = res
        st.iterations = k
        st.status = STATUS_OK if res < math.inf and umax < math.inf else STATUS_FAILED  # False for nan too
        st.solution_max = umax
        st.costate_max = lmax
        st.dummy_curvature_min = cmin
        st.dummy_maxima_fraction = cfrac
        st.update_time_s = perf_counter() - tic
        return u

    # ------------------------------------------------------------------ views
    def predicted_states(self, t: float, x) -> np.ndarray:
        """States along the horizon, ``(N + 1, nx)``: predicted from ``U`` (single shooting) or
        the solver's own state unknowns (multiple shooting)."""
        if self._multiple:
            return self.X.copy()
        return super().predicted_states(t, x)

    def predicted_costates(self, t: float, x) -> np.ndarray:
        """Costates ``lmd_0..lmd_N``, ``(N + 1, nx)`` (see :meth:`predicted_states`)."""
        if self._multiple:
            return self.LMD.copy()
        return super().predicted_costates(t, x)
