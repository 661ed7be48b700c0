"""Solver settings: one frozen struct with documented defaults, checked once."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

__all__ = ["SolverSettings"]

_SHOOTING = ("single", "multiple")
_DERIVATIVES = ("fd", "exact")
_INPUT_TIMING = ("current", "advanced")


@dataclass(frozen=True)
class SolverSettings:
    """Settings of the C/GMRES solver.

    Parameters
    ----------
    dt : float
        Sampling period, s (default 0.01, the paper's T_s).
    N : int
        Horizon grid size (default 50, SPEC §7h). Changeable at run time without recompiling.
    kmax : int
        GMRES iterations per update (default 5). Changeable at run time.
    zeta : float or None
        Stabilisation rate of the continuation ``dF/dt = -zeta F``, 1/s (default ``1/dt``).
    h : float
        Forward-difference step for the Jacobian–vector products (default 1e-6).
    newton_tol : float
        Tolerance on the zero-horizon Newton initialisation's residual (default 1e-10).
    newton_maxiter : int
        Iteration cap of that Newton solve (default 50).
    breakdown_tol : float
        Relative tolerance for a GMRES happy breakdown (default 1e-14).
    shooting : {"single", "multiple"}
        Shooting variant (default "single").
    derivatives : {"fd", "exact"}
        Directional derivatives by forward differences or exact sensitivity sweeps.
    input_timing : {"current", "advanced"}
        Which input ``update(t, x)`` returns, to hold over ``[t, t + dt)`` (default
        ``"current"``):

        * ``"current"`` -- ``u_0`` of ``U(t)``, the solution held *before* this update's advance
          (computed by the previous update from ``x(t - dt)``). This is Ohtsuka's (2004) loop
          and autogenu's (``uopt()[0]`` read before ``update(t, x)``): the input applied at ``t``
          never waits for the computation that uses ``x(t)``, as on a real-time computer.
        * ``"advanced"`` -- ``u_0`` of ``U(t + dt) = U(t) + dt U'``, the solution advanced with
          the measurement ``x(t)``: the input planned for ``t + dt``, applied one sample early,
          as if the update took no time. spacempc's behaviour before version 0.2.

    Examples
    --------
    >>> s = SolverSettings(dt=0.01, N=50, kmax=5)
    >>> s.zeta_value
    100.0
    """

    dt: float = 0.01
    N: int = 50
    kmax: int = 5
    zeta: float | None = None
    h: float = 1e-6
    newton_tol: float = 1e-10
    newton_maxiter: int = 50
    breakdown_tol: float = 1e-14
    shooting: str = "single"
    derivatives: str = "fd"
    input_timing: str = "current"

    def __post_init__(self):
        for fld in fields(self):
            v = getattr(self, fld.name)
            if fld.name in ("shooting", "derivatives", "input_timing"):
                continue
            if fld.name == "zeta" and v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise TypeError(f"SolverSettings.{fld.name}: expected a number, got {v!r}")
            if not math.isfinite(v):
                raise ValueError(f"SolverSettings.{fld.name}: expected a finite number, got {v!r}")
        for name in ("N", "kmax", "newton_maxiter"):
            v = getattr(self, name)
            if not float(v).is_integer() or v < 1:
                raise ValueError(f"SolverSettings.{name}: expected an integer >= 1, got {v!r}")
            object.__setattr__(self, name, int(v))
        for name in ("dt", "h", "newton_tol", "breakdown_tol"):
            if getattr(self, name) <= 0:
                raise ValueError(f"SolverSettings.{name}: expected a value > 0, got {getattr(self, name)!r}")
        if self.zeta is not None and self.zeta <= 0:
            raise ValueError(f"SolverSettings.zeta: expected a rate > 0 1/s (or None for 1/dt), got {self.zeta!r}")
        if self.shooting not in _SHOOTING:
            raise ValueError(f"SolverSettings.shooting: expected one of {_SHOOTING}, got {self.shooting!r}")
        if self.derivatives not in _DERIVATIVES:
            raise ValueError(f"SolverSettings.derivatives: expected one of {_DERIVATIVES}, got {self.derivatives!r}")
        if self.input_timing not in _INPUT_TIMING:
            raise ValueError(f"SolverSettings.input_timing: expected one of {_INPUT_TIMING}, got {self.input_timing!r}")

    @property
    def zeta_value(self) -> float:
        """``zeta`` with the default applied: ``1 / dt`` when not set."""
        return 1.0 / self.dt if self.zeta is None else float(self.zeta)

    def replace(self, **changes) -> "SolverSettings":
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)
