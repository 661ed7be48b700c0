"""Is the horizon's Euler step small enough for the model? (SPEC §5: C/GMRES predicts with
forward Euler, ``x_{i+1} = x_i + dtau f(t_i, x_i, u_i)``, ``dtau = T / N``.)

Forward Euler maps a mode ``exp(lambda t)`` of the linearised dynamics to
``(1 + lambda dtau)^i``. A decaying mode (``Re lambda < 0``) is predicted decaying only while
``|1 + lambda dtau| < 1``, i.e. ``dtau < -2 Re(lambda) / |lambda|^2``; beyond that the
prediction grows by ``|1 + lambda dtau|^N`` over the horizon where the model decays. A stiff
spring-damper (a compliant grasp on a light arm link, say) does that at horizon steps that are
fine for the slow task dynamics, and then no continuation or Newton step can make sense of
``F(U, x, t)``: the optimality conditions describe a prediction that explodes.

:func:`check_euler_step` measures this at one point (the eigenvalues of ``f_x`` there) and
says which step would be stable. It is a linear check at one state and input: a warning, not
a proof either way.

Examples
--------
>>> import spacempc as smp
>>> from spacempc.solver.discretisation import check_euler_step
>>> prob = smp.compile_ocp(smp.models.rigid_body())
>>> chk = check_euler_step(prob, T=3.0, N=50, x=[0.0, 0.0])
>>> chk.ok, chk.growth
(True, 1.0)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["PredictionCheck", "check_euler_step", "check_controller", "GROWTH_LIMIT"]

#: Largest growth over the horizon, ``max |1 + lambda dtau|^N`` over the decaying modes, that
#: :func:`check_euler_step` accepts (a decaying mode predicted to grow tenfold is wrong).
GROWTH_LIMIT = 10.0


@dataclass(frozen=True)
class PredictionCheck:
    """Result of :func:`check_euler_step`.

    Attributes
    ----------
    dtau_s : float
        The horizon step checked, ``T / N`` (s).
    N : int
        Horizon steps.
    growth : float
        ``max |1 + lambda dtau|^N`` over the decaying modes (1 when none grows): how much the
        Euler prediction amplifies the worst mode over the horizon, where the model decays.
    worst_mode_per_s : complex
        That mode's eigenvalue ``lambda`` of ``f_x`` (1/s).
    fastest_mode_per_s : complex
        The eigenvalue of largest modulus (1/s).
    dtau_limit_s : float
        The largest step at which every mode that fails the check decays in the prediction,
        ``min -2 Re(lambda) / |lambda|^2`` over them (s); ``inf`` when none fails.
    ok : bool
        ``growth <= limit``.
    """

    dtau_s: float
    N: int
    growth: float
    worst_mode_per_s: complex
    fastest_mode_per_s: complex
    dtau_limit_s: float
    ok: bool

    def message(self) -> str:
        """One line for a warning: what is wrong and what to change."""
        lam = self.worst_mode_per_s
        head = (f"the prediction's Euler step dtau = T_f/N = {self.dtau_s:.4g} s is too large for the "
                f"model's mode lambda = {lam.real:.4g}{lam.imag:+.4g}j 1/s: the prediction grows it "
                f"{self.growth:.3g}x over the horizon where the model damps it")
        if np.isfinite(self.dtau_limit_s) and self.dtau_limit_s > 0:
            head += (f"; stable below dtau = {self.dtau_limit_s:.3g} s (raise solver.N to "
                     f"{int(np.ceil(self.N * self.dtau_s / self.dtau_limit_s))} or more, or lower "
                     f"horizon.T_f_s), or soften or damp less the stiff element")
        return head


def check_euler_step(problem, T: float, N: int, x, z=None, p=None, t: float = 0.0,
                     limit: float = GROWTH_LIMIT) -> PredictionCheck:
    """Check the horizon step ``T / N`` against the linearised dynamics at ``(t, x, z)``.

    Parameters
    ----------
    problem : CompiledProblem or OCP
        The model (compiled on first use if an :class:`~spacempc.ocp.OCP`).
    T : float
        Horizon length, s (> 0): the final one, ``T_f``, is the one that matters.
    N : int
        Horizon steps (>= 1).
    x : array_like, shape (nx,)
        State.
    z : array_like, shape (nuc,), optional
        Stage ``(u, v, mu)``; default: the inputs at their box centres
        (:func:`spacempc.solver.init.default_guess`).
    p : array_like, optional
        Parameter vector (default: the problem's defaults).
    t : float
        Time, s.
    limit : float
        Largest accepted growth (default :data:`GROWTH_LIMIT`).

    Returns
    -------
    PredictionCheck

    Raises
    ------
    ValueError
        For ``T <= 0``, ``N < 1`` or a state of the wrong shape or with non-finite entries.
    """
    from spacempc.solver.base import as_problem
    from spacempc.solver.init import default_guess

    prob = as_problem(problem)
    T, N = float(T), int(N)
    if not (np.isfinite(T) and T > 0.0):
        raise ValueError(f"T: expected a horizon length > 0 s, got {T!r}")
    if N < 1:
        raise ValueError(f"N: expected at least 1 horizon step, got {N!r}")
    x = np.asarray(x, dtype=np.float64).reshape(-1)
    if x.shape != (prob.nx,) or not np.all(np.isfinite(x)):
        raise ValueError(f"x: expected {prob.nx} finite numbers, got {x.tolist()}")
    p = prob.p_default.copy() if p is None else np.ascontiguousarray(p, dtype=np.float64)
    z = default_guess(prob, float(t), x, p) if z is None else np.ascontiguousarray(z, dtype=np.float64)
    A = np.empty((prob.nx, prob.nx))
    prob.fx(float(t), np.ascontiguousarray(x), z, p, A)
    lam = np.linalg.eigvals(A)
    dtau = T / N
    amp = np.abs(1.0 + lam * dtau)
    decaying = lam.real < 0.0
    growth = np.where(decaying, amp, 1.0) ** N
    i = int(np.argmax(growth))
    bad = decaying & (growth > float(limit))
    limits = -2.0 * lam.real[bad] / np.abs(lam[bad]) ** 2
    g = float(max(1.0, growth[i]))
    return PredictionCheck(
        dtau_s=dtau, N=N, growth=g, worst_mode_per_s=complex(lam[i]),
        fastest_mode_per_s=complex(lam[int(np.argmax(np.abs(lam)))]),
        dtau_limit_s=float(limits.min()) if limits.size else float("inf"), ok=g <= float(limit))


def check_controller(controller, x, t: float = 0.0) -> PredictionCheck | None:
    """:func:`check_euler_step` for a controller of spacempc (C/GMRES or IPOPT, also inside a
    :class:`~spacempc.solver.supervisor.Supervisor` or the signed-input wrapper): its problem,
    parameters, final horizon ``T_f`` and ``N``, at the state ``x``. ``None`` for a controller
    without these (a user's own), which predicts in its own way."""
    need = ("problem", "p", "horizon", "N")
    ctrl = controller
    for _ in range(4):  # through the supervisor and the signed-input wrapper
        if ctrl is None or all(hasattr(ctrl, a) for a in need):
            break
        ctrl = getattr(ctrl, "controller", None) or getattr(ctrl, "inner", None)
    if ctrl is None or not all(hasattr(ctrl, a) for a in need):
        return None
    T_f = getattr(ctrl.horizon, "T_f", None)
    if T_f is None or not hasattr(ctrl.problem, "fx"):
        return None
    return check_euler_step(ctrl.problem, T_f, ctrl.N, x, p=ctrl.p, t=t)
