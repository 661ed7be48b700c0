"""What the closed loop needs from its parts, in one place: :class:`Controller`, :class:`Plant`
and :class:`Actuator` (``typing.Protocol``; structural, so any object with these members fits).

:func:`spacempc.sim.simulate.simulate` and :class:`spacempc.solver.supervisor.Supervisor` check
their arguments against these (:func:`require`) instead of probing attributes one by one.
Optional capabilities are protocols too: :class:`Measuring` and :class:`Resettable` plants and
actuators, :class:`Predicting` controllers (``U``, predicted states and costates, ``residual``),
:class:`HasEvents` controllers (the supervisor's log).

    >>> from spacempc.sim.actuators import Ideal
    >>> isinstance(Ideal(), Actuator), isinstance(Ideal(), Resettable)
    (True, True)
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = ["Controller", "Predicting", "HasEvents", "Plant", "Measuring", "Actuator", "Resettable",
           "UpdateStatsLike", "require"]


@runtime_checkable
class UpdateStatsLike(Protocol):
    """What a controller reports after each update (``controller.stats``); each field may be
    missing (``simulate`` records NaN / -1 / its own wall time / ``"unknown"``)."""

    residual: float
    iterations: int
    update_time_s: float


@runtime_checkable
class Controller(Protocol):
    """A sampled controller: ``init`` once at the start of a run, ``update`` every ``dt`` s."""

    nx: int
    nu: int
    dt: float  # sampling period (s)

    def init(self, t: float, x: np.ndarray, **options: Any) -> None:
        """Initialise at time ``t`` (s) and state ``x`` (``(nx,)``)."""

    def update(self, t: float, x: np.ndarray) -> np.ndarray:
        """The input ``(nu,)`` (N) for the state ``x`` measured at ``t``; afterwards ``stats``
        describes this update."""


@runtime_checkable
class Predicting(Controller, Protocol):
    """A predictive controller that exposes its horizon (NMPC: C/GMRES, IPOPT); its ``init``
    also takes ``solve`` (whether to solve at ``t``, or only set the initial guess)."""

    U: np.ndarray

    def residual(self, t: float, x: np.ndarray) -> float:
        """``||F(U, x, t)||`` of the held solution."""

    def predicted_states(self) -> np.ndarray:
        """``(N + 1, nx)`` along the horizon."""

    def predicted_costates(self) -> np.ndarray:
        """``(N + 1, nx)`` along the horizon."""


@runtime_checkable
class HasEvents(Protocol):
    """A controller keeping a log of ``(t, status, reason)`` (the supervisor)."""

    events: list


@runtime_checkable
class Plant(Protocol):
    """The simulated system: one sample of ``dt`` s under a force profile."""

    nx: int
    nu: int

    def step(self, t: float, x: np.ndarray, profile: np.ndarray, dt: float) -> np.ndarray:
        """``x(t + dt)`` from ``x(t)`` with ``profile`` ``(substeps, nu)`` (N) held over equal
        sub-intervals."""


@runtime_checkable
class Measuring(Protocol):
    """A plant with a sensor model (noise, delays): the controller sees ``measure(t, x)``."""

    def measure(self, t: float, x: np.ndarray) -> np.ndarray:
        """The state the controller sees at ``t``."""


@runtime_checkable
class Resettable(Protocol):
    """A part with memory (delay lines, noise generators, valve states) cleared before a run."""

    def reset(self) -> None:
        """Forget everything from a previous run."""


@runtime_checkable
class Actuator(Protocol):
    """What turns the controller's input into the forces applied over one sample."""

    def apply(self, t: float, u_mpc: np.ndarray, dt: float) -> np.ndarray:
        """The force profile ``(substeps, nu)`` (N) over ``[t, t + dt)``."""


_MEMBERS = {
    Controller: ("init", "update", "nx", "nu", "dt"),
    Plant: ("step", "nx", "nu"),
    Actuator: ("apply",),
}


def require(obj: Any, protocol: type, who: str) -> Any:
    """``obj`` if it satisfies ``protocol``, else a ``TypeError`` naming ``who`` and every
    missing member."""
    if isinstance(obj, protocol):
        return obj
    members = _MEMBERS.get(protocol) or tuple(n for n in getattr(protocol, "__protocol_attrs__", ()))
    missing = [m for m in members if not hasattr(obj, m)]
    raise TypeError(f"{who}: expected a {protocol.__name__} ({', '.join(members)}), got "
                    f"{type(obj).__name__} without {', '.join(missing) or 'the right members'}")
