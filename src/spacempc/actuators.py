"""Actuators: turn the controller's continuous input into the forces the plant receives.

The MPC computes a continuous input ``u_mpc`` (N) once per sampling period ``dt`` (s). An actuator
maps it to a *force profile*: an array of shape ``(substeps, nu)`` whose row ``j`` is the force
vector (N) held constant over the ``j``-th of ``substeps`` equal sub-intervals of the period.
The plant (:class:`spacempc.plant.RK4Plant`) integrates the dynamics over each row in turn.

Classes
-------
Actuator
    Base class. Its public :meth:`Actuator.apply` validates arguments, calls the subclass core
    :meth:`Actuator._apply` and checks what it returns. Subclasses hold their own state
    (hysteresis, integrators, timers) and clear it in :meth:`Actuator._reset`.
Ideal
    Passes the continuous input through, optionally clipped to a box.
OnOffDeadband
    The paper's ON-OFF thruster with a deadband (SPEC section 3, eq. 4-5), per thruster.

Writing a new modulator
-----------------------
Subclass :class:`Actuator`, set ``self.substeps`` (e.g. 10 for a PWM with 10 slots per period)
in ``__init__``, implement ``_apply(self, t, u, dt)`` returning a ``(substeps, nu)`` array, and,
if the modulator has memory, ``_reset(self)``. Validation of ``t``, ``u`` and ``dt`` and the
shape/finiteness check of the output are done by the base class::

    class Schmitt(Actuator):
        def __init__(self, u_max=50.0, on_N=5.0, off_N=2.5):
            super().__init__(nu=1)
            self.u_max, self.on_N, self.off_N = u_max, on_N, off_N
            self._on = False
        def _reset(self):
            self._on = False
        def _apply(self, t, u, dt):
            if abs(u[0]) >= self.on_N:
                self._on = True
            elif abs(u[0]) < self.off_N:
                self._on = False
            return np.array([[np.sign(u[0]) * self.u_max if self._on else 0.0]])

Numerics only: this module never imports matplotlib and never touches files.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

__all__ = ["Actuator", "Ideal", "OnOffDeadband"]


def _per_thruster(value, name: str, nu: int | None, *, minimum: float, strict: bool) -> np.ndarray:
    """Turn a scalar or a sequence into a 1-D float array, checking every entry.

    ``nu`` is the expected length for a sequence (``None``: any length). A scalar gives an array
    of length 1 that the caller broadcasts. ``strict`` means ``> minimum`` instead of ``>=``.
    """
    arr = np.asarray(value, dtype=float) if not isinstance(value, str) else None
    if arr is None or arr.ndim > 1 or (arr.ndim == 1 and arr.size == 0):
        raise ValueError(f"{name}: expected a number or a non-empty 1-D sequence of numbers, got {value!r}")
    arr = np.atleast_1d(arr).astype(float)
    if nu is not None and arr.size not in (1, nu):
        raise ValueError(f"{name}: expected a scalar or {nu} values (one per thruster), got {arr.size}: {value!r}")
    bad = ~np.isfinite(arr) | ((arr <= minimum) if strict else (arr < minimum))
    if bad.any():
        rel = ">" if strict else ">="
        raise ValueError(f"{name}: expected finite values {rel} {minimum:g}, got {value!r}")
    return arr


class Actuator:
    """Base class of all actuators (modulators) between controller and plant.

    Parameters
    ----------
    nu : int or None
        Number of inputs (thrusters). ``None`` means "set on the first call of :meth:`apply`";
        later calls must then keep that length.

    Attributes
    ----------
    substeps : int
        Number of equal sub-intervals of each sampling period; rows of the profile that
        :meth:`apply` returns. 1 for :class:`Ideal` and :class:`OnOffDeadband`.
    nu : int or None
        Number of inputs, once known.
    last_profile : numpy.ndarray or None
        The profile returned by the last :meth:`apply`, shape ``(substeps, nu)`` (N).

    Notes
    -----
    :meth:`apply` is the only public entry point. It checks that ``t`` (s) and ``dt`` (s) are
    finite, ``dt > 0``, ``t`` does not go backwards, ``u_mpc`` is a finite 1-D vector of the
    right length; then it calls ``self._apply(t, u, dt)`` (``u`` a fresh float64 copy) and checks
    that the result has shape ``(self.substeps, self.nu)`` and is finite. Subclasses implement
    ``_apply`` and, when they hold state, ``_reset``.
    """

    substeps: int = 1

    def __init__(self, nu: int | None = None):
        if nu is not None and (isinstance(nu, bool) or not isinstance(nu, (int, np.integer)) or nu < 1):
            raise ValueError(f"nu: expected a positive integer or None, got {nu!r}")
        self.nu = None if nu is None else int(nu)
        self._fixed_nu = self.nu
        self.last_profile: np.ndarray | None = None
        self._t_last: float | None = None

    # -- public -----------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget all history (switch states, timers, last time) before a new run."""
        self.last_profile = None
        self._t_last = None
        self.nu = self._fixed_nu
        self._reset()

    def apply(self, t: float, u_mpc, dt: float) -> np.ndarray:
        """Map the controller input held over ``[t, t + dt)`` to a force profile.

        Parameters
        ----------
        t : float
            Start of the sampling period (s).
        u_mpc : array_like, shape (nu,)
            Continuous controller input (N).
        dt : float
            Sampling period (s), > 0.

        Returns
        -------
        numpy.ndarray, shape (substeps, nu)
            Forces (N); row ``j`` is held over ``[t + j dt/substeps, t + (j+1) dt/substeps)``.

        Raises
        ------
        ValueError
            If ``t`` or ``dt`` is not finite, ``dt <= 0``, ``t`` is earlier than the previous
            call's ``t``, or ``u_mpc`` is not a finite vector of length ``nu``.
        """
        t = self._check_scalar(t, "t")
        dt = self._check_scalar(dt, "dt")
        if dt <= 0.0:
            raise ValueError(f"dt: expected a sampling period > 0 s, got {dt!r}")
        if self._t_last is not None and t < self._t_last:
            raise ValueError(
                f"t: expected a time >= the previous call's t = {self._t_last!r} s "
                f"(call reset() before a new run), got {t!r}"
            )
        try:
            u = np.array(u_mpc, dtype=float, copy=True)
        except (TypeError, ValueError):
            raise ValueError(f"u_mpc: expected a 1-D vector of forces (N), got {u_mpc!r}") from None
        if u.ndim != 1 or u.size == 0:
            raise ValueError(f"u_mpc: expected a non-empty 1-D vector of forces (N), got shape {u.shape}")
        if self.nu is None:
            self.nu = u.size
        elif u.size != self.nu:
            raise ValueError(f"u_mpc: expected {self.nu} inputs, got {u.size}")
        if not np.all(np.isfinite(u)):
            raise ValueError(f"u_mpc: expected finite values, got {u!r}")
        profile = np.asarray(self._apply(t, u, dt), dtype=float)
        expected = (self.substeps, self.nu)
        if profile.shape != expected:
            raise RuntimeError(
                f"{type(self).__name__}._apply returned shape {profile.shape}, expected {expected}"
            )
        if not np.all(np.isfinite(profile)):
            raise RuntimeError(f"{type(self).__name__}._apply returned non-finite forces: {profile!r}")
        self._t_last = t
        self.last_profile = profile
        return profile

    # -- for subclasses -----------------------------------------------------------------------
    def _apply(self, t: float, u: np.ndarray, dt: float) -> np.ndarray:  # pragma: no cover
        """Subclass core: return the ``(substeps, nu)`` profile for a validated input ``u``."""
        raise NotImplementedError(f"{type(self).__name__} must implement _apply(t, u, dt)")

    def _reset(self) -> None:
        """Subclass hook: clear internal state. The default has none."""

    @staticmethod
    def _check_scalar(value, name: str) -> float:
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{name}: expected a real number (s), got {value!r}") from None
        if not math.isfinite(v):
            raise ValueError(f"{name}: expected a finite number (s), got {value!r}")
        return v

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class Ideal(Actuator):
    """Perfect actuator: the continuous input is applied as it is, optionally clipped.

    Parameters
    ----------
    lower, upper : float or sequence of float, optional
        Bounds (N), scalars or one per input; ``None`` means unbounded on that side.
        Where both are given, ``lower <= upper`` is required.

    Examples
    --------
    >>> act = Ideal(lower=[0.0, -50.0], upper=[50.0, 0.0])
    >>> act.apply(0.0, [60.0, -10.0], 0.01)
    array([[ 50., -10.]])
    """

    def __init__(self, lower=None, upper=None):
        super().__init__()
        self.lower = None if lower is None else self._bound(lower, "lower")
        self.upper = None if upper is None else self._bound(upper, "upper")
        if self.lower is not None and self.upper is not None:
            if self.lower.size != self.upper.size and 1 not in (self.lower.size, self.upper.size):
                raise ValueError(
                    f"upper: expected as many values as lower ({self.lower.size}), got {self.upper.size}"
                )
            if np.any(self.lower > self.upper):
                raise ValueError(f"upper: expected upper >= lower = {lower!r}, got {upper!r}")
        sizes = {a.size for a in (self.lower, self.upper) if a is not None and a.size > 1}
        if sizes:
            self.nu = self._fixed_nu = sizes.pop()

    @staticmethod
    def _bound(value, name: str) -> np.ndarray:
        arr = np.atleast_1d(np.asarray(value, dtype=float))
        if arr.ndim != 1 or arr.size == 0 or np.any(np.isnan(arr)):
            raise ValueError(f"{name}: expected a number or a 1-D sequence of numbers (N), got {value!r}")
        return arr

    def _apply(self, t, u, dt):
        if self.lower is not None or self.upper is not None:
            u = np.clip(u, self.lower if self.lower is not None else -np.inf,
                        self.upper if self.upper is not None else np.inf)
        return u.reshape(1, -1)

    def __repr__(self) -> str:
        def fmt(a):
            return None if a is None else a.tolist()
        return f"Ideal(lower={fmt(self.lower)}, upper={fmt(self.upper)})"


class OnOffDeadband(Actuator):
    """ON-OFF thrusters with a deadband, one per input (SPEC section 3, eq. 4-5).

    Thruster ``i`` pushes only in its ``directions[i]``:

    * direction ``+1``: force ``+u_max[i]`` if ``u_i >= deadband[i]``, else 0;
    * direction ``-1``: force ``-u_max[i]`` if ``u_i <= -deadband[i]``, else 0.

    The comparison is inclusive: a command exactly at the threshold fires. The force is held
    over the whole sampling period (``substeps = 1``). Memoryless, so :meth:`reset` has no effect
    beyond the base class bookkeeping.

    Parameters
    ----------
    u_max : float or sequence of float, default 50.0
        Thrust when on (N), > 0; a scalar applies to every thruster.
    deadband : float or sequence of float, default 5.0
        Trigger level f_t (N), >= 0; a scalar applies to every thruster.
    directions : sequence of {+1, -1}, default (+1, -1)
        Direction of each thruster; its length is the number of inputs ``nu``. The default is the
        paper's: ``u1`` pushes +x, ``u2`` pushes -x.

    Raises
    ------
    ValueError
        For a non-positive ``u_max``, a negative ``deadband``, a direction other than +1/-1, or a
        sequence whose length differs from ``len(directions)``.

    Examples
    --------
    >>> act = OnOffDeadband(u_max=50.0, deadband=5.0)
    >>> act.apply(0.0, [5.0, -4.9], 0.01)
    array([[50.,  0.]])
    >>> OnOffDeadband(u_max=[50.0, 20.0], deadband=[5.0, 1.0]).apply(0.0, [4.0, -1.0], 0.01)
    array([[  0., -20.]])
    """

    def __init__(self, u_max=50.0, deadband=5.0, directions: Sequence[int] = (+1, -1)):
        dirs = np.atleast_1d(np.asarray(directions))
        if dirs.ndim != 1 or dirs.size == 0 or not np.all(np.isin(dirs, (1, -1))):
            raise ValueError(f"directions: expected a non-empty sequence of +1/-1, got {directions!r}")
        nu = int(dirs.size)
        super().__init__(nu=nu)
        self.directions = dirs.astype(float)
        self.u_max = np.broadcast_to(_per_thruster(u_max, "u_max", nu, minimum=0.0, strict=True), (nu,)).copy()
        self.deadband = np.broadcast_to(
            _per_thruster(deadband, "deadband", nu, minimum=0.0, strict=False), (nu,)
        ).copy()

    def _apply(self, t, u, dt):
        on = self.directions * u >= self.deadband
        return np.where(on, self.directions * self.u_max, 0.0).reshape(1, -1)

    def __repr__(self) -> str:
        return (
            f"OnOffDeadband(u_max={self.u_max.tolist()}, deadband={self.deadband.tolist()}, "
            f"directions={[int(d) for d in self.directions]})"
        )
