"""The multibody example systems (kept in the library: spacempc.multibody.examples)."""

from spacempc.multibody.examples import servicer_ocp, servicer_system  # noqa: F401
