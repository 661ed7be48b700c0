"""Controllers, layered like the method: problem kernels (generated) -> shooting F ->
continuation (forward differences or exact sensitivity sweeps) -> matrix-free GMRES -> the
controller object. :class:`IpoptNMPC` (exact NMPC of the same OCP, CasADi + IPOPT) is the
baseline they are checked against; it is imported on first use so that ``import spacempc``
does not load CasADi."""

from .base import NMPCController, UpdateStats
from .cgmres import CGMRES
from .gmres import gmres
from .init import InitialisationError, zero_horizon_newton

__all__ = ["NMPCController", "CGMRES", "IpoptNMPC", "UpdateStats", "gmres", "zero_horizon_newton", "InitialisationError"]


def __getattr__(name):
    if name == "IpoptNMPC":
        from .ipopt import IpoptNMPC

        return IpoptNMPC
    raise AttributeError(f"module 'spacempc.solver' has no attribute {name!r}")
