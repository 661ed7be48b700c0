"""Prediction horizon length T(t) (SPEC §5)."""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["Horizon"]


@dataclass(frozen=True)
class Horizon:
    """Horizon length ``T(t) = T_f (1 - exp(-alpha t))``; ``alpha = 0`` gives the fixed ``T = T_f``.

    Parameters
    ----------
    T_f : float
        Final (or fixed) horizon length, s. Must be > 0.
    alpha : float
        Growth rate, 1/s, >= 0. With ``alpha > 0`` the horizon is zero at ``t = 0``, where the
        zero-horizon initialisation is exact.

    Examples
    --------
    >>> Horizon(3.0, 1.0)(0.0), round(Horizon(3.0, 1.0)(1.0), 4), Horizon(3.0)(0.0)
    (0.0, 1.8964, 3.0)
    """

    T_f: float
    alpha: float = 0.0

    def __post_init__(self):
        for name in ("T_f", "alpha"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise TypeError(f"Horizon.{name}: expected a number, got {v!r}")
            if not math.isfinite(v):
                raise ValueError(f"Horizon.{name}: expected a finite number, got {v!r}")
        if self.T_f <= 0:
            raise ValueError(f"Horizon.T_f: expected a horizon length > 0 s, got {self.T_f!r}")
        if self.alpha < 0:
            raise ValueError(f"Horizon.alpha: expected a growth rate >= 0 1/s, got {self.alpha!r}")

    @property
    def fixed(self) -> bool:
        return self.alpha == 0.0

    def __call__(self, t: float) -> float:
        """Horizon length at time ``t`` (s)."""
        if self.alpha > 0.0:
            return self.T_f * (1.0 - math.exp(-self.alpha * t))
        return float(self.T_f)
