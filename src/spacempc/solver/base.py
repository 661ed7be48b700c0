"""What every NMPC controller of spacempc shares: the problem, horizon, settings and parameter
vector; sizes, names and bounds; argument checks; and views of the solution through the
compiled single-shooting optimality function ``F``. Variants implement ``init`` and ``update``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..codegen import CompiledProblem, compile_ocp
from ..horizon import Horizon
from ..ocp import OCP
from ..settings import SolverSettings

__all__ = ["NMPCController", "UpdateStats", "STATUS_OK", "STATUS_DEGRADED", "STATUS_FAILED"]

STATUS_OK = "ok"
STATUS_DEGRADED = "degraded"
STATUS_FAILED = "failed"


@dataclass
class UpdateStats:
    """What the last update did.

    Attributes
    ----------
    residual : float
        The optimality residual of the solution held at ``t`` (before the update's advance).
        Its definition follows the unknowns of the variant:

        * single shooting (C/GMRES, IPOPT): ``||F(U(t), x(t), t)||``, the stacked ``H_z`` of
          every stage along the states and costates predicted from ``U``;
        * multiple shooting: ``sqrt(||H_z||^2 + ||r_x||^2 + ||r_lmd||^2)``, where ``r_x`` and
          ``r_lmd`` are the residuals of the state and costate equations of its independent
          state and costate unknowns (``X[i] + dtau f_i - X[i+1]`` and
          ``LMD[i+1] + dtau H_x,i - LMD[i]``, with ``X[0] = x(t)``, ``LMD[N] = phi_x``). It equals
          ``||F||`` only when those vanish; :meth:`NMPCController.residual` gives ``||F||`` of
          the inputs alone in every variant.
    iterations : int
        GMRES iterations (Krylov vectors) used, or the NLP solver's iterations.
    update_time_s : float
        Wall time of the public ``update`` call, s.
    status : str
        ``"ok"``, ``"degraded"`` or ``"failed"``.
    solution_max : float
        ``max |U|`` of the solution after the update (``inf`` if any entry is not finite;
        ``nan`` when the controller does not report it).
    costate_max : float
        ``max |lmd|`` along the prediction (same conventions).
    dummy_curvature_min : float
        ``min d2H/dv^2`` over the stages and dummy inputs of the solution held at ``t``. Negative
        means some stage sits at a *maximum* in a dummy input: a spurious stationary point of the
        dummy-input form (with the paper's cost, a negative box multiplier). ``nan`` when the
        controller does not report it, ``inf`` without dummies.
    dummy_maxima_fraction : float
        Fraction of the horizon's stages with a negative ``d2H/dv2`` (0 to 1; ``nan`` when not
        reported). A spurious branch covers most of the horizon; a bound activating or noisy
        measurements give a few stages briefly.
    """

    residual: float = float("nan")
    iterations: int = 0
    update_time_s: float = 0.0
    status: str = STATUS_OK
    solution_max: float = float("nan")
    costate_max: float = float("nan")
    dummy_curvature_min: float = float("nan")
    dummy_maxima_fraction: float = float("nan")


def as_problem(problem) -> CompiledProblem:
    """A :class:`CompiledProblem` from an OCP (compiled, cached) or a compiled problem."""
    if isinstance(problem, CompiledProblem):
        return problem
    if isinstance(problem, OCP):
        return compile_ocp(problem)
    raise TypeError(f"problem: expected an OCP or a CompiledProblem, got {type(problem).__name__}")


class NMPCController:
    """Base of the NMPC controllers: ``init(t, x)``, then ``update(t, x)`` once per sample.

    Parameters
    ----------
    problem : OCP or CompiledProblem
        The optimal control problem (compiled on first use, then cached).
    horizon : Horizon
        Horizon length law ``T(t)``.
    settings : SolverSettings, optional
        Grid and solver settings (defaults documented there).
    params : dict, optional
        Parameter values overriding the problem's defaults (the controller's model).

    Attributes
    ----------
    U : ndarray, shape (N * nuc,)
        The solution: stages ``(u, v, mu)`` one after the other (see :attr:`stages`).
    stats : UpdateStats
        What the last update did.
    """

    def __init__(self, problem, horizon: Horizon, settings: SolverSettings | None = None, params: dict | None = None):
        self.problem = as_problem(problem)
        if not isinstance(horizon, Horizon):
            raise TypeError(f"horizon: expected a spacempc.Horizon, got {type(horizon).__name__}")
        settings = SolverSettings() if settings is None else settings
        if not isinstance(settings, SolverSettings):
            raise TypeError(f"settings: expected a spacempc.SolverSettings, got {type(settings).__name__}")
        if params is not None and not isinstance(params, dict):
            raise TypeError(f"params: expected a dict of parameter values, got {type(params).__name__}")
        self.horizon = horizon
        self.settings = settings
        self.p = self.problem.params(params or {})
        ocp = self.problem.ocp
        self.nx, self.nu, self.nv, self.nc, self.nuc = ocp.nx, ocp.nu, ocp.nv, ocp.nc, ocp.nuc
        self.state_names, self.input_names = ocp.state_names, ocp.input_names
        self.input_lower, self.input_upper = ocp.input_lower, ocp.input_upper
        self._core = self.problem.core("cgmres")
        self._cfg = np.array(
            [horizon.T_f, horizon.alpha, settings.h, settings.zeta_value, settings.dt, settings.breakdown_tol]
        )
        self.stats = UpdateStats()
        self.initialised = False
        self._N = settings.N
        self._allocate_views(settings.N)

    def _allocate_views(self, N: int) -> None:
        """Scratch of the compiled single-shooting sweep behind :meth:`residual` and the views."""
        self._X = np.zeros((N + 1, self.nx))
        self._LMD = np.zeros((N + 1, self.nx))
        self._vecs = np.zeros((5, N * self.nuc))
        self._xs = np.zeros((3, self.nx))
        self._K = np.zeros((N, self._nkeep))

    @property
    def _nkeep(self) -> int:
        """Values per stage of the sweeps' stage cache (implicit dynamics; 0 for explicit): the
        compiled core's own ``NK``, with which it carves the slab."""
        return int(self._core.NK)

    @property
    def dt(self) -> float:
        """Sampling period, s."""
        return self.settings.dt

    @property
    def N(self) -> int:
        """Horizon grid size."""
        return self._N

    def _check_x(self, x, finite: bool = False) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if x.shape != (self.nx,):
            raise ValueError(f"x: expected shape ({self.nx},) ({', '.join(self.state_names)}), got {x.shape}")
        if finite and not np.all(np.isfinite(x)):
            raise ValueError(f"x: expected finite values, got {x}")
        return x

    def init(self, t: float, x) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def update(self, t: float, x) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError

    def residual(self, t: float, x) -> float:
        """``||F(U, x, t)||`` (the C/GMRES optimality function) of the current solution."""
        x = self._check_x(x)
        return float(self._core.residual(float(t), x, self.U, self.p, self._cfg, self._X, self._LMD, self._K, self._vecs,
                                         self._xs))

    @property
    def stages(self) -> np.ndarray:
        """Current solution as ``(N, nuc)``: each row ``(u, v, mu)`` (a view)."""
        return self.U.reshape(self._N, self.nuc)

    def predicted_states(self, t: float, x) -> np.ndarray:
        """States predicted along the horizon by the current solution from ``x``, ``(N + 1, nx)``."""
        self.residual(t, x)
        return self._X.copy()

    def predicted_costates(self, t: float, x) -> np.ndarray:
        """Costates ``lmd_0..lmd_N`` of the current solution, ``(N + 1, nx)``."""
        self.residual(t, x)
        return self._LMD.copy()

    # ------------------------------------------------------------------ dummy-input branches
    @property
    def _iv(self) -> np.ndarray:
        """Indices of the dummy inputs in a stage ``(u, v, mu)``."""
        return self.nu + np.arange(self.nv)

    @property
    def _imu(self) -> np.ndarray:
        """Indices of the boxes' multipliers in a stage."""
        return self.nu + self.nv + np.arange(self.nv)

    def dummy_maxima(self, t: float, x) -> np.ndarray:
        """``(N, nv)`` mask of stages sitting at a *maximum* in a dummy input, ``d2H/dv2 < 0``
        (with the paper's cost ``d2H/dv2 = 2 mu``: a negative box multiplier), for the current
        solution predicted from ``x`` at ``t``. These are the spurious stationary points of the
        dummy-input form."""
        if self.nv == 0:
            return np.zeros((self._N, 0), dtype=bool)
        t = float(t)
        self.residual(t, x)  # fills the predicted states and costates of the current U
        dtau = self.horizon(t) / self._N
        hvv = np.zeros((self._N, self.nv))
        for i, z in enumerate(self.stages):
            self.problem.hvv(t + i * dtau, self._X[i], z, self._LMD[i + 1], self.p, hvv[i])
        scale = max(1.0, float(np.abs(hvv).max()))
        return hvv < -1e-9 * scale

    def _reflect(self, mask: np.ndarray) -> None:
        """Move the stages of ``mask`` to the other branch: dummy and multiplier change sign
        (``C = 0`` and ``H_v = 0`` still hold; Newton or IPOPT then re-converge from there)."""
        rows, cols = np.nonzero(mask)
        Z = self.stages
        Z[rows, self._iv[cols]] *= -1.0
        Z[rows, self._imu[cols]] *= -1.0
