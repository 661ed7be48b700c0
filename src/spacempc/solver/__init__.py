"""C/GMRES solvers, layered like the method: problem kernels (generated) -> shooting F ->
continuation by forward differences -> matrix-free GMRES -> the controller object."""

from .cgmres import CGMRES, UpdateStats
from .gmres import gmres
from .init import InitialisationError, zero_horizon_newton

__all__ = ["CGMRES", "UpdateStats", "gmres", "zero_horizon_newton", "InitialisationError"]
