"""The simulated plant: the model's dynamics integrated with classic RK4 (SPEC section 7j).

The plant integrates the *same* dynamics kernel as the controller's model,
``f(t, x, u, p, out)`` from :func:`spacempc.codegen.compile_ocp`, but with its own parameter
vector, so that plant and model can differ (mass errors, stiffer links, ...).

Hooks for faults and sensors
----------------------------
:meth:`RK4Plant.step` passes the actuator's force profile through
:meth:`RK4Plant.transform_input` before integrating, and :func:`spacempc.sim.simulate.simulate`
feeds the controller :meth:`RK4Plant.measure` of the true state. Both are identities here;
a subclass (or a later fault layer) overrides them for stuck thrusters, thrust errors, sensor
noise or delays without touching the integrator.

Numerics only: this module never imports matplotlib and never touches files.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

__all__ = ["RK4Plant", "rk4_step"]


def rk4_step(f, t: float, x: np.ndarray, profile: np.ndarray, dt_seg: float, substeps: int,
             p: np.ndarray) -> np.ndarray:
    """Integrate ``x' = f(t, x, u, p)`` with classic RK4 over a piecewise-constant input.

    Pure-Python reference loop (works with any callable ``f(t, x, u, p, out)``); for a compiled
    problem the plant uses its compiled twin (``spacempc.solver.core.integrate.rk4``).

    Parameters
    ----------
    f : callable
        Dynamics kernel ``f(t, x, u, p, out)`` writing ``x'`` into ``out``.
    t : float
        Start time (s).
    x : numpy.ndarray, shape (nx,)
        Initial state.
    profile : numpy.ndarray, shape (segments, nu)
        Input held over each of ``segments`` consecutive intervals of length ``dt_seg``.
    dt_seg : float
        Length of one segment (s).
    substeps : int
        RK4 steps per segment.
    p : numpy.ndarray
        Parameter vector.

    Returns
    -------
    numpy.ndarray, shape (nx,)
        The state at ``t + segments * dt_seg``.

    Examples
    --------
    >>> def f(t, x, u, p, out):
    ...     out[0] = x[1]; out[1] = u[0] / p[0]
    >>> rk4_step(f, 0.0, np.zeros(2), np.array([[2.0]]), 1.0, 1, np.array([1.0]))
    array([1., 2.])
    """
    nx = x.shape[0]
    k1, k2, k3, k4 = (np.empty(nx) for _ in range(4))
    xc = np.array(x, dtype=float, copy=True)
    h = dt_seg / substeps
    for s in range(profile.shape[0]):
        u = profile[s]
        for j in range(substeps):
            tt = t + s * dt_seg + j * h
            f(tt, xc, u, p, k1)
            f(tt + 0.5 * h, xc + 0.5 * h * k1, u, p, k2)
            f(tt + 0.5 * h, xc + 0.5 * h * k2, u, p, k3)
            f(tt + h, xc + h * k3, u, p, k4)
            xc += (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return xc


def _looks_compiled(problem) -> bool:
    return callable(getattr(problem, "f", None)) and callable(getattr(problem, "params", None))


def _dims(problem) -> tuple[int, int]:
    for src in (problem, getattr(problem, "ocp", None)):
        if src is not None and hasattr(src, "nx") and hasattr(src, "nu"):
            return int(src.nx), int(src.nu)
    raise TypeError(f"problem: expected an object with nx and nu (a CompiledProblem), got {type(problem).__name__}")


def _names(problem, attr: str, n: int, prefix: str) -> list[str]:
    for src in (problem, getattr(problem, "ocp", None)):
        val = getattr(src, attr, None) if src is not None else None
        if val is not None and len(val) == n:
            return [str(v) for v in val]
    return [f"{prefix}{i + 1}" for i in range(n)] if prefix else [""] * n


def check_profile(profile, name: str, nu: int) -> np.ndarray:
    """``profile`` as a C-contiguous ``(segments, nu)`` array of finite forces (N, N m); a 1-D
    profile is one segment. ``name`` is the argument named in the ``ValueError``."""
    prof = np.asarray(profile, dtype=float)
    if prof.ndim == 1:
        prof = prof.reshape(1, -1)
    if prof.ndim != 2 or prof.shape[0] < 1 or prof.shape[1] != nu:
        raise ValueError(f"{name}: expected forces of shape (segments, {nu}), got {np.shape(profile)}")
    if not np.all(np.isfinite(prof)):
        raise ValueError(f"{name}: expected finite forces (N), got {prof!r}")
    return np.ascontiguousarray(prof)


def checked_step(plant, t, x, profile, dt):
    """The checked arguments of a plant's ``step``: ``(t, x, prof, dt_seg)`` with the profile
    through the plant's ``transform_input`` hook (checked before and after) and ``dt_seg`` the
    length of one profile segment (s). Every plant (RK4, MuJoCo) validates the same way."""
    t = float(t)
    dt = float(dt)
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt: expected a finite sampling period > 0 s, got {dt!r}")
    if not math.isfinite(t):
        raise ValueError(f"t: expected a finite time (s), got {t!r}")
    x = np.ascontiguousarray(x, dtype=float)
    if x.shape != (plant.nx,):
        raise ValueError(f"x: expected a state of shape ({plant.nx},), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"x: expected finite values, got {x!r}")
    prof = check_profile(profile, "profile", plant.nu)
    prof = check_profile(plant.transform_input(t, prof, dt), "transform_input(...) result", plant.nu)
    return t, x, prof, dt / prof.shape[0]


class RK4Plant:
    """Plant that integrates the model's dynamics kernel with classic RK4.

    Parameters
    ----------
    problem : CompiledProblem or OCP
        The compiled problem (from :func:`spacempc.codegen.compile_ocp`) whose kernel
        ``f(t, x, u, p, out)`` gives the dynamics, or an :class:`spacempc.ocp.OCP`, which is then
        compiled (cached by the code generator).
    params : mapping of str to float, or array_like, optional
        The plant's own parameters: a dict of named overrides of the problem's defaults
        (``problem.params(**params)``, e.g. ``{"m": 95.0}`` for a 95 kg plant when the model says
        90 kg), or a full parameter vector. ``None``: the defaults.
    substeps : int, default 1
        RK4 steps per segment of the force profile (a profile row held over ``dt/len(profile)``).

    Attributes
    ----------
    nx, nu : int
        Numbers of states and inputs.
    p : numpy.ndarray
        The plant's parameter vector (read-only copy semantics: replace it, do not edit it).
    state_names, state_units, input_names, input_units : list of str
        From the problem where it has them, else ``x1..``, ``u1..`` and empty units.

    Examples
    --------
    >>> from spacempc.codegen import compile_ocp            # doctest: +SKIP
    >>> from spacempc.models import rigid                   # doctest: +SKIP
    >>> plant = RK4Plant(compile_ocp(rigid()), params={"m": 95.0}, substeps=4)  # doctest: +SKIP
    >>> plant.step(0.0, np.zeros(2), np.array([[50.0, 0.0]]), 0.01)             # doctest: +SKIP
    array([2.63157895e-05, 5.26315789e-03])
    """

    def __init__(self, problem, params=None, substeps: int = 1):
        if not _looks_compiled(problem):
            if hasattr(problem, "dynamics") and hasattr(problem, "hash"):
                from spacempc.codegen import compile_ocp

                problem = compile_ocp(problem)
            else:
                raise TypeError(
                    "problem: expected a CompiledProblem (with f and params) or an OCP, "
                    f"got {type(problem).__name__}"
                )
        if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
            raise ValueError(f"substeps: expected an integer >= 1 (RK4 steps per profile segment), got {substeps!r}")
        self.problem = problem
        self.substeps = int(substeps)
        self.nx, self.nu = _dims(problem)
        self.state_names = _names(problem, "state_names", self.nx, "x")
        self.input_names = _names(problem, "input_names", self.nu, "u")
        self.state_units = _names(problem, "state_units", self.nx, "")
        self.input_units = _names(problem, "input_units", self.nu, "")
        if params is None:
            p = problem.params()
        elif isinstance(params, Mapping):
            p = problem.params(**dict(params))
        else:
            p = np.asarray(params, dtype=float)
            ref = np.asarray(problem.params(), dtype=float)
            if p.shape != ref.shape:
                raise ValueError(
                    f"params: expected a dict of named overrides or a vector of shape {ref.shape}, "
                    f"got shape {p.shape}"
                )
        self.p = np.ascontiguousarray(p, dtype=float)
        if not np.all(np.isfinite(self.p)):
            raise ValueError(f"params: expected finite parameter values, got {self.p!r}")
        self._f = problem.f
        # A CompiledProblem carries an RK4 compiled against its own kernel (cached on disk);
        # anything else offering f(t, x, u, p, out) runs the Python reference loop.
        core = getattr(problem, "core", None)
        self._rk4 = core("integrate").rk4 if callable(core) else None
        self._wk = np.empty((6, self.nx))  # the compiled RK4's scratch

    # -- hooks ------------------------------------------------------------------------------
    def transform_input(self, t: float, profile: np.ndarray, dt: float) -> np.ndarray:
        """Hook: the forces actually acting on the plant, from the actuator's profile.

        Identity here. Override (or wrap) for thruster faults: stuck or failed thrusters, thrust
        magnitude errors, misalignment, delays. Must return a ``(segments, nu)`` array.
        """
        return profile

    def measure(self, t: float, x: np.ndarray) -> np.ndarray:
        """Hook: the state the controller sees at time ``t`` (s). Identity (a copy) here.

        Override for sensor noise, bias or measurement delay.
        """
        return np.array(x, dtype=float, copy=True)

    # -- integration ------------------------------------------------------------------------
    def step(self, t: float, x, profile, dt: float) -> np.ndarray:
        """Advance the state over one sampling period ``[t, t + dt]``.

        Parameters
        ----------
        t : float
            Start time (s).
        x : array_like, shape (nx,)
            State at ``t``.
        profile : array_like, shape (segments, nu) or (nu,)
            Forces (N) held over ``segments`` equal sub-intervals of ``dt`` (an actuator's
            :meth:`~spacempc.sim.actuators.Actuator.apply` output); a 1-D vector is one segment.
        dt : float
            Sampling period (s), > 0.

        Returns
        -------
        numpy.ndarray, shape (nx,)
            The state at ``t + dt``.

        Raises
        ------
        ValueError
            For a state or profile of the wrong shape or with non-finite entries, or ``dt <= 0``.
        """
        t, x, prof, dt_seg = checked_step(self, t, x, profile, dt)
        if self._rk4 is not None:
            return self._rk4(t, x, prof, dt_seg, self.substeps, self.p, self._wk)
        return rk4_step(self._f, t, x, prof, dt_seg, self.substeps, self.p)

    def __repr__(self) -> str:
        return f"RK4Plant(nx={self.nx}, nu={self.nu}, substeps={self.substeps}, p={self.p.tolist()})"
