"""Solver supervision: detect a diverging or broken controller, fall back, re-initialise.

:class:`Supervisor` wraps any controller with the interface ``init(t, x)``, ``update(t, x)``,
``stats``, ``nx``, ``nu``, ``dt`` (e.g. :class:`spacempc.solver.CGMRES`) and offers the same
interface, so :func:`spacempc.sim.simulate.simulate` runs it unchanged.

Per update it checks
--------------------
* the measurement ``x``: finite (a non-finite one is never passed to the controller, so it cannot
  poison the solution);
* the returned input ``u``: finite, ``|u| <= value_limit``;
* the solution ``controller.U`` (when the controller has one): finite, ``|U| <= value_limit``;
* the costates ``controller.predicted_costates(t, x)`` (when ``check_costates`` and the
  controller has them): finite, ``|lambda| <= value_limit``;
* the residual ``controller.stats.residual`` (when reported): finite, ``<= residual_limit``;
* the controller's own ``stats.status`` is not ``"failed"``, and ``update`` raised nothing.

A controller class with ``update_checks_state = True`` (:class:`~spacempc.solver.CGMRES`)
promises that its ``update`` rejects a non-finite ``x`` by raising ``ValueError`` before it
changes anything, and returns a fresh ``float64`` array of shape ``(nu,)``. The supervisor then
passes ``x`` straight to it, without a copy, and scans ``x`` only when the update raised (the
same statuses and reasons).

Status of an update (``stats.status``)
--------------------------------------
``"ok"``
    All checks passed; the controller's input is applied.
``"degraded"``
    The controller failed a check, was re-initialised at the current ``(t, x)`` (zero-horizon
    Newton, :meth:`CGMRES.init`) and its next update passed: that input is applied.
    Also when the residual is finite but above ``residual_warn``.
``"failed"``
    No trustworthy input: the fallback command is applied (policy below) and re-initialisation
    is tried again at the next update.

Fallback policy (``policy``)
----------------------------
``"off"``
    Zero force command: every thruster off (with the paper's ON-OFF actuators, 0 N is inside the
    deadband). Safe default: the stack drifts, it is not pushed.
``"hold"``
    The last input of an ``ok``/``degraded`` update, for at most ``hold_max_samples`` consecutive
    failed updates, then ``"off"``. Zero if there never was one.

Numerics only: this module never imports matplotlib and never touches files.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from spacempc.protocols import Controller, Predicting, require

from .base import UpdateStats

__all__ = ["Supervisor", "SupervisorStats", "POLICIES", "STATUSES"]

#: Fallback policies.
POLICIES = ("off", "hold")
#: Update statuses, from best to worst.
STATUSES = ("ok", "degraded", "failed")


@dataclass
class SupervisorStats:
    """What the last supervised update did (the interface of ``controller.stats`` and more).

    Attributes
    ----------
    residual : float
        ``||F||`` of the applied solution (NaN when no solution was applied).
    iterations : int
        Inner GMRES iterations (of the update that produced the applied input; -1 if none).
    update_time_s : float
        Wall time of the whole supervised update, s (re-initialisation included).
    status : str
        ``"ok"``, ``"degraded"`` or ``"failed"``.
    reason : str
        Why the update was not ok (empty when ok).
    fallback : bool
        The fallback command was applied.
    reinitialised : bool
        The controller was re-initialised during this update.
    counts : dict
        Running totals since :meth:`Supervisor.init`: one entry per status, plus
        ``"reinit"`` (re-initialisations tried) and ``"reinit_failed"``.
    """

    residual: float = float("nan")
    iterations: int = -1
    update_time_s: float = 0.0
    status: str = "ok"
    reason: str = ""
    fallback: bool = False
    reinitialised: bool = False
    counts: dict = field(default_factory=lambda: {"ok": 0, "degraded": 0, "failed": 0,
                                                   "reinit": 0, "reinit_failed": 0})


def _positive(value, name: str, allow_none: bool = False) -> float | None:
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"Supervisor.{name}: expected a number > 0, got {value!r}")
    v = float(value)
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"Supervisor.{name}: expected a finite number > 0, got {value!r}")
    return v


def _within(a: np.ndarray, limit: float) -> bool:
    """Every entry finite and ``|a_i| <= limit``; a plain loop, cheaper than numpy's ufuncs for
    the few entries of a state or an input (this runs every sample)."""
    if limit == math.inf:
        for v in a.tolist():
            if v - v != 0.0:  # nan or +-inf
                return False
        return True
    lo = -limit
    for v in a.tolist():
        if not lo <= v <= limit:  # False for nan too
            return False
    return True


class Supervisor:
    """Wrap a controller: health checks per update, a safe fallback, recovery by re-initialising.

    Parameters
    ----------
    controller
        Any controller with ``init(t, x)``, ``update(t, x) -> (nu,)``, ``stats``, ``nx``, ``nu``,
        ``dt``; ``U`` and ``predicted_costates(t, x)`` are checked when present.
    policy : {"off", "hold"}, default "off"
        Fallback command when an update fails (module docstring).
    residual_limit : float, default 1e6
        ``||F||`` above this (or non-finite) is a failure (exploding solver).
    value_limit : float, default 1e9
        ``|u|``, ``|U|`` or ``|lambda|`` above this (or non-finite) is a failure.
    residual_warn : float, optional
        A finite ``||F||`` above this (and below ``residual_limit``) marks the update degraded
        while still applying it. None: no such warning.
    hold_max_samples : int, default 100
        With ``policy="hold"``, consecutive failed updates during which the last good input is
        held before switching to zero.
    check_costates : bool, default True
        Also check the costates (free for controllers that report ``stats.costate_max``, like
        CGMRES; one extra residual evaluation per update otherwise).
    check_curvature : bool, default True
        Treat a spurious branch as a failure, so the controller is re-initialised: at least
        ``curvature_fraction`` of the horizon's stages at a *maximum* in a dummy input
        (``stats.dummy_maxima_fraction``; ``d2H/dv2 < 0``) for ``curvature_patience``
        consecutive updates. The continuation can follow such a spurious stationary point of
        the dummy-input form with a small ``||F||`` (seen with fast cruise-speed costs, where
        the thrusters then push the wrong way). A few stages briefly negative, while a bound
        activates or under measurement noise, are transients and do not count.
    curvature_patience : int, default 20
        Consecutive updates before a spurious branch counts as a failure.
    curvature_fraction : float, default 0.5
        Fraction of the horizon that must sit at a maximum.
    reinit : bool, default True
        Try to re-initialise the controller at the current ``(t, x)`` after a failure.
    reinit_solve : bool, optional
        Passed as ``init(t, x, solve=...)`` to controllers whose ``init`` accepts it (CGMRES:
        also converge the full-horizon problem by Newton-GMRES). None: the controller's default.

    Attributes
    ----------
    stats : SupervisorStats
    controller
        The wrapped controller.
    events : list of tuple
        ``(t, status, reason)`` of every update that was not ok (the run's log).

    Examples
    --------
    >>> ctrl = Supervisor(CGMRES(problem, Horizon(3.0, 1.0)), policy="hold")   # doctest: +SKIP
    >>> result = simulate(ctrl, plant, actuator, x0, 30.0)                     # doctest: +SKIP
    >>> result.metrics()["n_failed"]                                            # doctest: +SKIP
    0
    """

    def __init__(self, controller, policy: str = "off", residual_limit: float = 1e6,
                 value_limit: float = 1e9, residual_warn: float | None = None,
                 hold_max_samples: int = 100, check_costates: bool = True, reinit: bool = True,
                 reinit_solve: bool | None = None, check_curvature: bool = True,
                 curvature_patience: int = 20, curvature_fraction: float = 0.5):
        require(controller, Controller, "Supervisor.controller")
        if not isinstance(policy, str) or policy not in POLICIES:
            raise ValueError(f"Supervisor.policy: expected one of {POLICIES}, got {policy!r}")
        self.residual_limit = _positive(residual_limit, "residual_limit")
        self.value_limit = _positive(value_limit, "value_limit")
        self.residual_warn = _positive(residual_warn, "residual_warn", allow_none=True)
        if self.residual_warn is not None and self.residual_warn >= self.residual_limit:
            raise ValueError(f"Supervisor.residual_warn: expected a value < residual_limit = "
                             f"{self.residual_limit:g}, got {residual_warn!r}")
        if isinstance(hold_max_samples, bool) or not isinstance(hold_max_samples, (int, np.integer)) \
                or hold_max_samples < 0:
            raise ValueError(f"Supervisor.hold_max_samples: expected an integer >= 0, got {hold_max_samples!r}")
        for name, v in (("check_costates", check_costates), ("reinit", reinit), ("check_curvature", check_curvature)):
            if not isinstance(v, (bool, np.bool_)):
                raise TypeError(f"Supervisor.{name}: expected a bool, got {v!r}")
        if reinit_solve is not None and not isinstance(reinit_solve, (bool, np.bool_)):
            raise TypeError(f"Supervisor.reinit_solve: expected a bool or None, got {reinit_solve!r}")
        self.controller = controller
        self.policy = policy
        self.hold_max_samples = int(hold_max_samples)
        self.check_costates = bool(check_costates)
        self.check_curvature = bool(check_curvature)
        if isinstance(curvature_patience, bool) or not isinstance(curvature_patience, (int, np.integer)) \
                or curvature_patience < 1:
            raise ValueError(f"Supervisor.curvature_patience: expected an integer >= 1, got {curvature_patience!r}")
        self.curvature_patience = int(curvature_patience)
        cf = float(curvature_fraction)
        if not 0.0 < cf <= 1.0:
            raise ValueError(f"Supervisor.curvature_fraction: expected a fraction in (0, 1], got {curvature_fraction!r}")
        self.curvature_fraction = cf
        self._neg_curvature_run = 0
        self.reinit = bool(reinit)
        self.reinit_solve = reinit_solve
        self._init_takes_solve = isinstance(controller, Predicting)  # NMPC: init(t, x, solve=...)
        self.stats = SupervisorStats()
        self.events: list[tuple[float, str, str]] = []
        self._nx, self._nu = self.nx, self.nu  # read once: every update checks shapes against them
        self._last_good = np.zeros(self.nu)
        self._n_fail_run = 0
        self._need_reinit = False
        # a controller whose update checks the state itself (finite, or ValueError with nothing
        # changed) and returns a fresh float (nu,) array: CGMRES (see the module docstring)
        self._fast = getattr(type(controller), "update_checks_state", False) is True

    # -- the controller interface -----------------------------------------------------------
    @property
    def nx(self) -> int:
        return int(self.controller.nx)

    @property
    def nu(self) -> int:
        return int(self.controller.nu)

    @property
    def dt(self) -> float:
        return float(self.controller.dt)

    def __getattr__(self, name):  # state_names, input_names, U, ... of the wrapped controller
        if name.startswith("_") or name == "controller":
            raise AttributeError(name)
        return getattr(self.controller, name)

    def init(self, t: float, x, **kwargs) -> None:
        """Initialise the wrapped controller and clear the counters, the log and the held input.

        Raises whatever the controller raises (a bad initial state is the caller's mistake).
        """
        self.controller.init(t, x, **kwargs)
        self.stats = SupervisorStats()
        self.events = []
        self._last_good = np.zeros(self.nu)
        self._n_fail_run = 0
        self._need_reinit = False

    def update(self, t: float, x) -> np.ndarray:
        """Supervised update: the controller's input if healthy, else recovery or the fallback.

        Never returns a non-finite input. Raises ValueError only for a state of the wrong shape.

        Returns
        -------
        numpy.ndarray, shape (nu,)
        """
        tic = time.perf_counter()
        st = self.stats
        st.reinitialised = False
        t = float(t)
        if self._fast and not self._need_reinit and t - t == 0.0:  # t finite
            # the controller checks x itself (its shape, and in its compiled update that it is
            # finite) before touching anything, raising ValueError, and returns a fresh (nu,)
            # float array: no conversion or scan of x first, no copies
            ctrl = self.controller
            try:
                u = ctrl.update(t, x)
            except Exception as e:
                x = self._state(x)  # a state of the wrong shape raises here, as below
                if not _within(x, math.inf):
                    u = self._fail(t, f"non-finite measurement x = {x.tolist()} at t = {t!r}", reinit=False)
                    st.update_time_s = time.perf_counter() - tic
                    return u
                u, reason = None, f"update raised {type(e).__name__}: {e}"
            else:
                u, reason = self._check(t, x, u, ctrl.stats, True)
                if reason:  # recovery, the fallback and the log read x as an array
                    x = self._state(x)
            u = self._settle(t, x, u, reason)
            st.update_time_s = time.perf_counter() - tic
            return u
        x = self._state(x)
        if not (math.isfinite(t) and _within(x, math.inf)):
            u = self._fail(t, f"non-finite measurement x = {x.tolist()} at t = {t!r}", reinit=False)
        else:
            u = None
            reason = ""
            if not self._need_reinit:
                u, reason = self._try_update(t, x)
            else:
                reason = "still recovering from an earlier failure"
            u = self._settle(t, x, u, reason)
        st.update_time_s = time.perf_counter() - tic
        return u

    # -- internals --------------------------------------------------------------------------
    def _state(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if x.shape != (self._nx,):
            raise ValueError(f"x: expected a state of shape ({self._nx},), got {x.shape}")
        return x

    def _settle(self, t: float, x: np.ndarray, u, reason: str) -> np.ndarray:
        """After the inner update: accept ``u``, or re-initialise and retry, or fall back."""
        st = self.stats
        if u is not None and (self.residual_warn is None or not st.residual > self.residual_warn):
            return self._accept(u, "ok", "")  # the common case
        if u is None and self.reinit:
            first = reason
            ok, why = self._reinitialise(t, x)
            if ok:
                u, reason = self._try_update(t, x)
                if u is not None:
                    u = self._accept(u, "degraded", f"recovered by re-initialisation after: {first}")
            else:
                reason = f"{first}; re-initialisation failed: {why}"
        elif u is not None:
            res = st.residual
            if self.residual_warn is not None and math.isfinite(res) and res > self.residual_warn:
                u = self._accept(u, "degraded", f"residual {res:.3g} > residual_warn {self.residual_warn:g}")
            else:
                u = self._accept(u, "ok", "")
        if u is None:
            u = self._fail(t, reason, reinit=True)
        elif st.status != "ok":
            self.events.append((t, st.status, st.reason))
        return u

    def _try_update(self, t: float, x: np.ndarray):
        """One inner update; (u, "") if healthy, else (None, reason)."""
        ctrl = self.controller
        try:
            u = np.asarray(ctrl.update(t, x.copy()), dtype=float).reshape(-1)
        except Exception as e:  # any controller: a raising update is a failed update
            return None, f"update raised {type(e).__name__}: {e}"
        inner = getattr(ctrl, "stats", None)
        return self._check(t, x, u, inner, type(inner) is UpdateStats)

    def _check(self, t: float, x: np.ndarray, u: np.ndarray, inner, plain: bool):
        """The health checks of one inner update at ``(t, x)``: its ``u`` and ``stats``
        (``plain``: a :class:`UpdateStats`, read as plain attributes), and the predicted
        costates of a controller that does not report their maximum itself; (u, "") if
        healthy, else (None, reason)."""
        st = self.stats
        ctrl = self.controller
        if plain:
            # the common case first: every check below passes (each comparison is False for nan;
            # a None field raises TypeError), decided in one expression. Otherwise the checks
            # below run one by one and give the reason.
            try:
                spurious = inner.dummy_maxima_fraction >= self.curvature_fraction
                res, lim = float(inner.residual), self.value_limit
                healthy = (u.shape == (self._nu,) and res <= self.residual_limit and _within(u, lim)
                           and inner.solution_max <= lim and (inner.costate_max <= lim or not self.check_costates)
                           and inner.status != "failed"
                           and not (self.check_curvature and spurious
                                    and self._neg_curvature_run + 1 >= self.curvature_patience))
            except TypeError:
                healthy = False
            if healthy:
                st.residual = res
                st.iterations = int(inner.iterations)
                if self.check_curvature:
                    self._neg_curvature_run = self._neg_curvature_run + 1 if spurious else 0
                return u, ""
            vals = (inner.residual, inner.iterations, inner.solution_max, inner.costate_max)
            if None in vals:
                vals = (float("nan") if vals[0] is None else vals[0], -1 if vals[1] is None else vals[1],
                        float("nan") if vals[2] is None else vals[2], float("nan") if vals[3] is None else vals[3])
        else:
            vals = (self._stat(inner, "residual", float("nan")), self._stat(inner, "iterations", -1),
                    self._stat(inner, "solution_max", float("nan")), self._stat(inner, "costate_max", float("nan")))
        res = float(vals[0])
        st.residual = res
        st.iterations = int(vals[1])
        lim = self.value_limit
        if u.shape != (self._nu,):
            return None, f"update returned shape {u.shape}, expected ({self._nu},)"
        if not _within(u, lim):
            return None, f"input u = {u.tolist()} is non-finite or beyond value_limit {lim:g}"
        umax = float(vals[2])
        lmax = float(vals[3])
        if not math.isnan(umax) and not math.isnan(lmax):
            # the controller reports its own max |U| and max |lambda| (CGMRES does, computed in
            # its compiled update): no need to scan the solution or recompute the costates here
            if not umax <= lim:
                return None, f"solution U is non-finite or exploded: max |U| = {umax:.3g} > value_limit {lim:g}"
            if self.check_costates and not lmax <= lim:
                return None, f"costates are non-finite or exploded: max |lambda| = {lmax:.3g} > value_limit {lim:g}"
            U = None
            fast = True
        else:
            U = getattr(ctrl, "U", None)
            fast = False
        if U is not None:
            U = np.asarray(U, dtype=float)
            if not np.all(np.isfinite(U)):
                return None, "solution U is non-finite"
            if U.size and np.max(np.abs(U)) > lim:
                return None, f"solution U exploded: max |U| = {np.max(np.abs(U)):.3g} > value_limit {lim:g}"
        if plain or self._has_stat(inner, "residual"):
            if not math.isfinite(res):
                return None, f"residual ||F|| is {res}"
            if res > self.residual_limit:
                return None, f"residual ||F|| = {res:.3g} > residual_limit {self.residual_limit:g}"
        if self.check_curvature:
            frac = inner.dummy_maxima_fraction if plain else None
            frac = float(self._stat(inner, "dummy_maxima_fraction", float("nan")) if frac is None else frac)
            self._neg_curvature_run = self._neg_curvature_run + 1 if frac >= self.curvature_fraction else 0
            if self._neg_curvature_run >= self.curvature_patience:
                self._neg_curvature_run = 0
                cmin = float(self._stat(inner, "dummy_curvature_min", float("nan")))
                return None, (f"spurious stationary point: {frac:.0%} of the horizon has sat at a maximum in a "
                              f"dummy input for {self.curvature_patience} updates (min d2H/dv2 = {cmin:.3g})")
        status = inner.status if plain else None
        if str(self._stat(inner, "status", "ok") if status is None else status) == "failed":
            return None, "the controller reported status 'failed'"
        if self.check_costates and not fast and isinstance(ctrl, Predicting):
            try:
                lmd = np.asarray(ctrl.predicted_costates(t, x), dtype=float)
            except Exception as e:
                return None, f"predicted_costates raised {type(e).__name__}: {e}"
            if not np.all(np.isfinite(lmd)):
                return None, "costates lambda are non-finite"
            if lmd.size and np.max(np.abs(lmd)) > lim:
                return None, f"costates exploded: max |lambda| = {np.max(np.abs(lmd)):.3g} > value_limit {lim:g}"
        return u, ""

    def _reinitialise(self, t: float, x: np.ndarray):
        st = self.stats
        st.counts["reinit"] += 1
        st.reinitialised = True
        kwargs = {}
        if self.reinit_solve is not None and self._init_takes_solve:
            kwargs["solve"] = bool(self.reinit_solve)
        try:
            self.controller.init(t, x.copy(), **kwargs)
        except Exception as e:
            st.counts["reinit_failed"] += 1
            self._need_reinit = True
            return False, f"{type(e).__name__}: {e}"
        U = getattr(self.controller, "U", None)
        if U is not None and not np.all(np.isfinite(np.asarray(U, dtype=float))):
            st.counts["reinit_failed"] += 1
            self._need_reinit = True
            return False, "the re-initialised solution U is non-finite"
        self._need_reinit = False
        return True, ""

    def _accept(self, u: np.ndarray, status: str, reason: str) -> np.ndarray:
        st = self.stats
        st.status, st.reason, st.fallback = status, reason, False
        st.counts[status] += 1
        if self.policy == "hold":  # the only reader of the last good input
            self._last_good = u.copy()
        self._n_fail_run = 0
        return u

    def _fail(self, t: float, reason: str, reinit: bool) -> np.ndarray:
        st = self.stats
        st.status, st.reason, st.fallback = "failed", reason, True
        st.counts["failed"] += 1
        st.residual = float("nan")
        st.iterations = -1
        if reinit and self.reinit:
            self._need_reinit = True
        self._n_fail_run += 1
        self.events.append((t, "failed", reason))
        if self.policy == "hold" and self._n_fail_run <= self.hold_max_samples:
            return self._last_good.copy()
        return np.zeros(self.nu)

    @staticmethod
    def _has_stat(stats, name) -> bool:
        if stats is None:
            return False
        return (name in stats) if isinstance(stats, dict) else hasattr(stats, name)

    @staticmethod
    def _stat(stats, name, default):
        if stats is None:
            return default
        v = stats.get(name, default) if isinstance(stats, dict) else getattr(stats, name, default)
        return default if v is None else v

    def __repr__(self) -> str:
        return (f"Supervisor({type(self.controller).__name__}, policy={self.policy!r}, "
                f"residual_limit={self.residual_limit:g}, value_limit={self.value_limit:g})")
