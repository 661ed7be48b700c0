"""Model builders: each returns an :class:`~spacempc.ocp.OCP` with the paper's defaults."""

from .chain import flexible_chain
from .rigid import rigid_body

__all__ = ["rigid_body", "flexible_chain", "MODELS"]

#: Built-in models by name (``spacempc list``).
MODELS = {"rigid": rigid_body, "chain": flexible_chain}
