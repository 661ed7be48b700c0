"""Model builders: each returns an :class:`~spacempc.ocp.OCP` with the paper's defaults, and each
module exports one :class:`~spacempc.models.spec.ModelSpec` (registered in :data:`SPECS`)."""

from . import rigid, chain, planar  # noqa: F401, I001  (registration order: the paper's order, then the planar ones)
from .chain import flexible_chain
from .rigid import rigid_body
from .spec import SPECS, ModelSection, ModelSpec, register, spec_of

__all__ = ["rigid_body", "flexible_chain", "MODELS", "SPECS", "ModelSpec", "ModelSection",
           "register", "spec_of"]

#: Built-in model builders by name.
MODELS = {name: spec.builder for name, spec in SPECS.items()}
