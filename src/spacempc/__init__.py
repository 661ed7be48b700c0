"""spacempc: fast nonlinear MPC (C/GMRES) for cooperating space robots.

Declare an optimal control problem once, symbolically (:class:`OCP`); spacempc derives and
compiles its derivatives (:func:`compile_ocp`) and controls a simulated plant with Ohtsuka's
continuation/GMRES method (:class:`CGMRES`).
"""

from . import models
from .codegen import CompiledProblem, compile_ocp
from .horizon import Horizon
from .ocp import OCP
from .settings import SolverSettings
from .solver import CGMRES, UpdateStats, gmres

__version__ = "0.1.0"

__all__ = ["OCP", "compile_ocp", "CompiledProblem", "Horizon", "SolverSettings", "CGMRES", "UpdateStats", "gmres", "models"]
