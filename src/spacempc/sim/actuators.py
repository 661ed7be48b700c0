"""Actuators: turn the controller's continuous input into the forces the plant receives.

The MPC computes a continuous input ``u_mpc`` (N) once per sampling period ``dt`` (s). An actuator
maps it to a *force profile*: an array of shape ``(substeps, nu)`` whose row ``j`` is the force
vector (N) held constant over the ``j``-th of ``substeps`` equal sub-intervals of the period.
The plant (:class:`spacempc.sim.plant.RK4Plant`) integrates the dynamics over each row in turn.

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
Schmitt
    ON-OFF thruster with hysteresis: separate switch-on and switch-off levels.
PWPF
    Pulse-width pulse-frequency modulator: first-order filter of the error between command and
    output, followed by a Schmitt trigger.
PWM
    Pulse-width modulator: opens the valve for a fraction ``u/u_max`` of each sampling period
    (``substeps`` slots per period).
SigmaDelta
    Impulse-matching modulator: fires whole slots so that the delivered impulse tracks the
    commanded one within one pulse, carrying the error from sample to sample (no dead zone).
SignedToPair
    Controller adapter: one signed force per axis mapped onto the +x / -x thruster pair, so the
    two can never be commanded together.

Every modulator carries an optional minimum on-time (minimum impulse bit) and minimum off-time
(``min_on_s``, ``min_off_s`` of :class:`Actuator`), enforced on the applied profile, and a
specific impulse ``isp_s`` for :func:`propellant_kg` (``m_p = impulse / (Isp g0)``).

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

__all__ = ["Actuator", "Ideal", "OnOffDeadband", "Schmitt", "PWPF", "PWM", "SigmaDelta", "SignedToPair", "Mixed",
           "G0_M_PER_S2", "propellant_kg", "pwpf_duty_cycle"]

#: Standard gravity g0 (m/s^2), for propellant mass from impulse and specific impulse.
G0_M_PER_S2 = 9.80665


def propellant_kg(impulse_Ns: float, isp_s: float) -> float:
    """Propellant mass (kg) for a total impulse: ``m_p = impulse / (Isp g0)``.

    Parameters
    ----------
    impulse_Ns : float
        Total impulse delivered (N s), >= 0.
    isp_s : float
        Specific impulse (s), > 0.

    Returns
    -------
    float
        Propellant mass (kg).

    Raises
    ------
    ValueError
        For a negative or non-finite impulse or a non-positive specific impulse.

    Examples
    --------
    >>> round(propellant_kg(980.665, 100.0), 12)
    1.0
    """
    try:
        imp, isp = float(impulse_Ns), float(isp_s)
    except (TypeError, ValueError):
        raise ValueError(f"impulse_Ns, isp_s: expected numbers, got {impulse_Ns!r}, {isp_s!r}") from None
    if not (math.isfinite(imp) and imp >= 0.0):
        raise ValueError(f"impulse_Ns: expected a finite impulse >= 0 N s, got {impulse_Ns!r}")
    if not (math.isfinite(isp) and isp > 0.0):
        raise ValueError(f"isp_s: expected a specific impulse > 0 s, got {isp_s!r}")
    return imp / (isp * G0_M_PER_S2)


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


def _directions(directions) -> np.ndarray:
    dirs = np.atleast_1d(np.asarray(directions))
    if dirs.ndim != 1 or dirs.size == 0 or not np.all(np.isin(dirs, (1, -1))):
        raise ValueError(f"directions: expected a non-empty sequence of +1/-1, got {directions!r}")
    return dirs.astype(float)


class Actuator:
    """Base class of all actuators (modulators) between controller and plant.

    Parameters
    ----------
    nu : int or None
        Number of inputs (thrusters). ``None`` means "set on the first call of :meth:`apply`";
        later calls must then keep that length.
    min_on_s : float, default 0.0
        Minimum on-time of each valve (s), >= 0: once a thruster fires it stays on at least this
        long (the minimum impulse bit is ``u_max * min_on_s``, N s). Enforced on the profile that
        the subclass returns, slot by slot; a short pulse is extended, never dropped.
    min_off_s : float, default 0.0
        Minimum off-time (s), >= 0: once a thruster has fired and closed it stays closed at least
        this long. Requests to fire earlier are ignored.
    isp_s : float or None, default None
        Specific impulse of the thrusters (s), > 0, for :meth:`propellant_kg`; ``None``: unknown.

    Attributes
    ----------
    substeps : int
        Number of equal sub-intervals of each sampling period; rows of the profile that
        :meth:`apply` returns. 1 for :class:`Ideal` and :class:`OnOffDeadband`.
    nu : int or None
        Number of inputs, once known.
    last_profile : numpy.ndarray or None
        The profile returned by the last :meth:`apply`, shape ``(substeps, nu)`` (N).
    min_on_s, min_off_s : float
        The timing constraints (s).
    isp_s : float or None
        Specific impulse (s).

    Notes
    -----
    :meth:`apply` is the only public entry point. It checks that ``t`` (s) and ``dt`` (s) are
    finite, ``dt > 0``, ``t`` does not go backwards, ``u_mpc`` is a finite 1-D vector of the
    right length; then it calls ``self._apply(t, u, dt)`` (``u`` a fresh float64 copy) and checks
    that the result has shape ``(self.substeps, self.nu)`` and is finite. Subclasses implement
    ``_apply`` and, when they hold state, ``_reset``.
    """

    substeps: int = 1

    def __init__(self, nu: int | None = None, *, min_on_s: float = 0.0, min_off_s: float = 0.0,
                 isp_s: float | None = None):
        if nu is not None and (isinstance(nu, bool) or not isinstance(nu, (int, np.integer)) or nu < 1):
            raise ValueError(f"nu: expected a positive integer or None, got {nu!r}")
        self.nu = None if nu is None else int(nu)
        self._fixed_nu = self.nu
        self.last_profile: np.ndarray | None = None
        self._t_last: float | None = None
        self.min_on_s = float(_per_thruster(min_on_s, "min_on_s", 1, minimum=0.0, strict=False)[0])
        self.min_off_s = float(_per_thruster(min_off_s, "min_off_s", 1, minimum=0.0, strict=False)[0])
        self.isp_s = None if isp_s is None else float(
            _per_thruster(isp_s, "isp_s", 1, minimum=0.0, strict=True)[0])
        self._timing_reset()

    # -- public -----------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget all history (switch states, timers, last time) before a new run."""
        self.last_profile = None
        self._t_last = None
        self.nu = self._fixed_nu
        self._timing_reset()
        self._reset()

    def propellant_kg(self, impulse_Ns: float) -> float:
        """Propellant mass (kg) for ``impulse_Ns`` (N s) at this actuator's ``isp_s``.

        Raises
        ------
        ValueError
            If ``isp_s`` is not set, or for a bad impulse (see :func:`propellant_kg`).
        """
        if self.isp_s is None:
            raise ValueError(f"isp_s: not set on {type(self).__name__}; pass isp_s=... (s)")
        return propellant_kg(impulse_Ns, self.isp_s)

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
        if self.min_on_s > 0.0 or self.min_off_s > 0.0:
            requested = profile
            profile = self._enforce_timing(profile, dt / self.substeps)
            self._delivered(requested, profile, dt / self.substeps)
        self._t_last = t
        self.last_profile = profile
        return profile

    # -- for subclasses -----------------------------------------------------------------------
    def _apply(self, t: float, u: np.ndarray, dt: float) -> np.ndarray:  # pragma: no cover
        """Subclass core: return the ``(substeps, nu)`` profile for a validated input ``u``."""
        raise NotImplementedError(f"{type(self).__name__} must implement _apply(t, u, dt)")

    def _reset(self) -> None:
        """Subclass hook: clear internal state. The default has none."""

    def _delivered(self, requested: np.ndarray, profile: np.ndarray, h: float) -> None:
        """Subclass hook: ``min_on_s`` / ``min_off_s`` turned the ``requested`` profile (slots of
        ``h`` s) into ``profile``. The default ignores it; a modulator that tracks the impulse it
        delivered (:class:`SigmaDelta`) books the difference."""

    def _timing_reset(self) -> None:
        self._tm_on: np.ndarray | None = None  # per thruster: currently on?
        self._tm_elapsed: np.ndarray | None = None  # time in the current state (s)
        self._tm_force: np.ndarray | None = None  # force held while latched on (N)
        self._tm_fired: np.ndarray | None = None  # fired at least once?

    def _enforce_timing(self, profile: np.ndarray, h: float) -> np.ndarray:
        """Apply ``min_on_s`` / ``min_off_s`` to a ``(substeps, nu)`` profile of slots of ``h`` s.

        A thruster that is on stays on (with the force of its last on slot) until it has been on
        ``min_on_s``; one that has closed stays closed until it has been off ``min_off_s``. State
        carries over from one sampling period to the next.
        """
        nu = profile.shape[1]
        if self._tm_on is None or self._tm_on.size != nu:
            self._tm_on = np.zeros(nu, dtype=bool)
            self._tm_elapsed = np.full(nu, np.inf)
            self._tm_force = np.zeros(nu)
            self._tm_fired = np.zeros(nu, dtype=bool)
        out = profile.copy()
        eps = 1e-9 * max(h, 1e-300)
        for j in range(out.shape[0]):
            for i in range(nu):
                want = out[j, i] != 0.0
                on = self._tm_on[i]
                if on and not want and self._tm_elapsed[i] + eps < self.min_on_s:
                    out[j, i] = self._tm_force[i]
                    want = True
                elif (not on) and want and self._tm_fired[i] and self._tm_elapsed[i] + eps < self.min_off_s:
                    out[j, i] = 0.0
                    want = False
                if want != on:
                    self._tm_on[i] = want
                    self._tm_elapsed[i] = h
                    if want:
                        self._tm_fired[i] = True
                else:
                    self._tm_elapsed[i] += h
                if want:
                    self._tm_force[i] = out[j, i]
        return out

    def _timing_repr(self) -> str:
        parts = []
        if self.min_on_s:
            parts.append(f", min_on_s={self.min_on_s!r}")
        if self.min_off_s:
            parts.append(f", min_off_s={self.min_off_s!r}")
        if self.isp_s is not None:
            parts.append(f", isp_s={self.isp_s!r}")
        return "".join(parts)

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
    min_on_s, min_off_s, isp_s
        Timing constraints and specific impulse, see :class:`Actuator`.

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

    def __init__(self, u_max=50.0, deadband=5.0, directions: Sequence[int] = (+1, -1), *,
                 min_on_s: float = 0.0, min_off_s: float = 0.0, isp_s: float | None = None):
        dirs = _directions(directions)
        nu = int(dirs.size)
        super().__init__(nu=nu, min_on_s=min_on_s, min_off_s=min_off_s, isp_s=isp_s)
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
            f"directions={[int(d) for d in self.directions]}{self._timing_repr()})"
        )


class _Pair(Actuator):
    """Shared set-up of the per-thruster ON-OFF modulators: thrust, directions, timing."""

    def __init__(self, u_max, directions, substeps: int, min_on_s, min_off_s, isp_s):
        dirs = _directions(directions)
        nu = int(dirs.size)
        if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
            raise ValueError(f"substeps: expected an integer >= 1 (slots per sampling period), got {substeps!r}")
        self.substeps = int(substeps)
        super().__init__(nu=nu, min_on_s=min_on_s, min_off_s=min_off_s, isp_s=isp_s)
        self.directions = dirs
        self.u_max = np.broadcast_to(_per_thruster(u_max, "u_max", nu, minimum=0.0, strict=True), (nu,)).copy()

    def _vec(self, value, name: str, *, minimum: float = 0.0, strict: bool = False) -> np.ndarray:
        return np.broadcast_to(_per_thruster(value, name, self.nu, minimum=minimum, strict=strict),
                               (self.nu,)).copy()

    def _demand(self, u: np.ndarray) -> np.ndarray:
        """Command along each thruster's direction (N), negative parts cut to 0."""
        return np.maximum(self.directions * u, 0.0)


class Schmitt(_Pair):
    """ON-OFF thrusters with hysteresis (a Schmitt trigger), one per input.

    With ``a_i = directions[i] * u_i`` the command along thruster ``i``'s direction, thruster
    ``i`` switches **on** when ``a_i >= on_N[i]`` and **off** when ``a_i < off_N[i]``; between
    the two levels it keeps its state. ``off_N == on_N`` is the paper's deadband
    (:class:`OnOffDeadband`). The force ``directions[i] * u_max[i]`` is held over the whole period.

    Parameters
    ----------
    u_max : float or sequence of float, default 50.0
        Thrust when on (N), > 0.
    on_N : float or sequence of float, default 5.0
        Switch-on level (N), >= 0.
    off_N : float or sequence of float, default 2.5
        Switch-off level (N), 0 <= off_N <= on_N.
    directions : sequence of {+1, -1}, default (+1, -1)
    min_on_s, min_off_s, isp_s
        See :class:`Actuator`.

    Raises
    ------
    ValueError
        For ``off_N > on_N``, or any bad value (named).

    Examples
    --------
    >>> act = Schmitt(on_N=5.0, off_N=2.0)
    >>> [float(act.apply(0.01 * k, [a, 0.0], 0.01)[0, 0]) for k, a in enumerate([4.0, 5.0, 3.0, 1.9])]
    [0.0, 50.0, 50.0, 0.0]
    """

    def __init__(self, u_max=50.0, on_N=5.0, off_N=2.5, directions: Sequence[int] = (+1, -1), *,
                 min_on_s: float = 0.0, min_off_s: float = 0.0, isp_s: float | None = None):
        super().__init__(u_max, directions, 1, min_on_s, min_off_s, isp_s)
        self.on_N = self._vec(on_N, "on_N")
        self.off_N = self._vec(off_N, "off_N")
        if np.any(self.off_N > self.on_N):
            raise ValueError(f"off_N: expected values <= on_N = {self.on_N.tolist()} N, got {self.off_N.tolist()}")
        self._on = np.zeros(self.nu, dtype=bool)

    def _reset(self):
        self._on = np.zeros(self.nu, dtype=bool)

    def _apply(self, t, u, dt):
        a = self.directions * u
        self._on = np.where(a >= self.on_N, True, np.where(a < self.off_N, False, self._on))
        return np.where(self._on, self.directions * self.u_max, 0.0).reshape(1, -1)

    def __repr__(self) -> str:
        return (f"Schmitt(u_max={self.u_max.tolist()}, on_N={self.on_N.tolist()}, off_N={self.off_N.tolist()}, "
                f"directions={[int(d) for d in self.directions]}{self._timing_repr()})")


def pwpf_duty_cycle(r: float, gain: float, on: float, off: float) -> float:
    """Static duty cycle of a PWPF modulator for a constant normalised input ``r`` (analytic).

    With the filter ``tau f' = gain (r - y) - f`` and the Schmitt trigger switching ``y`` from
    0 to 1 at ``f = on`` and back at ``f = off`` (``0 <= off < on``), the filter output rises
    during OFF toward ``gain r`` and falls during ON toward ``gain (r - 1)``, so

        T_on  = -tau ln(1 - h / (on - gain (r - 1))),   h = on - off
        T_off = -tau ln(1 - h / (gain r - off))

    and the duty cycle ``T_on / (T_on + T_off)`` does not depend on ``tau``.

    Parameters
    ----------
    r : float
        Command divided by the thrust ``u_max`` (-).
    gain, on, off : float
        Filter gain ``K_m`` and trigger levels (same normalised units as ``r``).

    Returns
    -------
    float
        Duty cycle in [0, 1]: 0 in the dead zone ``r <= on / gain``; 1 only where
        ``gain (r - 1) >= off`` (the output never switches off), i.e. never for ``r <= 1``.

    Examples
    --------
    >>> round(pwpf_duty_cycle(0.5, 4.5, 0.45, 0.15), 4)
    0.4331
    """
    r, gain, on, off = float(r), float(gain), float(on), float(off)
    if not (gain > 0 and 0 <= off < on):
        raise ValueError(f"gain, on, off: expected gain > 0 and 0 <= off < on, got {gain}, {on}, {off}")
    if gain * r <= on:
        return 0.0
    if gain * (r - 1.0) >= off:
        return 1.0
    h = on - off
    t_on = -math.log(1.0 - h / (on - gain * (r - 1.0)))
    t_off = -math.log(1.0 - h / (gain * r - off))
    return t_on / (t_on + t_off)


class PWPF(_Pair):
    """Pulse-width pulse-frequency modulator, one per thruster.

    Per thruster, with ``r = max(directions[i] u_i, 0) / u_max[i]`` the normalised command and
    ``y`` in {0, 1} the valve state, a first-order filter of the error

        tau_s f' = gain (r - y) - f

    drives a Schmitt trigger: the valve opens when ``f >= on`` and closes when ``f <= off``.
    The filter is integrated exactly over each of ``substeps`` slots of the sampling period
    (``r`` and ``y`` constant over a slot); a switch takes effect at the next slot. For a
    constant command the duty cycle tends to :func:`pwpf_duty_cycle` (quantised by the slot
    length ``dt / substeps``), and the mean force is close to the command: PWPF turns a small
    continuous demand into few, long pulses instead of a sample-rate chatter.

    Parameters
    ----------
    u_max : float or sequence of float, default 50.0
        Thrust when on (N), > 0.
    gain : float, default 4.5
        Filter gain ``K_m`` (-), > 0.
    tau_s : float, default 2.0 (the scenario's actuator.pwpf_tau_s)
        Filter time constant (s), > 0.
    on, off : float, default 0.45, 0.15
        Trigger levels on the filter output (normalised, -), ``0 <= off < on``.
    directions : sequence of {+1, -1}, default (+1, -1)
    substeps : int, default 1
        Slots per sampling period (valve switching resolution).
    min_on_s, min_off_s, isp_s
        See :class:`Actuator`.

    Examples
    --------
    >>> act = PWPF(tau_s=0.1, substeps=10)
    >>> prof = np.vstack([act.apply(0.01 * k, [25.0, 0.0], 0.01) for k in range(2000)])
    >>> round(float(np.mean(prof[:, 0] > 0)), 2)
    0.43
    """

    def __init__(self, u_max=50.0, gain: float = 4.5, tau_s: float = 2.0, on: float = 0.45,
                 off: float = 0.15, directions: Sequence[int] = (+1, -1), substeps: int = 1, *,
                 min_on_s: float = 0.0, min_off_s: float = 0.0, isp_s: float | None = None):
        super().__init__(u_max, directions, substeps, min_on_s, min_off_s, isp_s)
        self.gain = float(_per_thruster(gain, "gain", 1, minimum=0.0, strict=True)[0])
        self.tau_s = float(_per_thruster(tau_s, "tau_s", 1, minimum=0.0, strict=True)[0])
        self.on = float(_per_thruster(on, "on", 1, minimum=0.0, strict=False)[0])
        self.off = float(_per_thruster(off, "off", 1, minimum=0.0, strict=False)[0])
        if not self.off < self.on:
            raise ValueError(f"off: expected a level < on = {self.on!r}, got {off!r}")
        self._reset()

    def _reset(self):
        self._f = np.zeros(self.nu)
        self._y = np.zeros(self.nu)

    def _apply(self, t, u, dt):
        r = self._demand(u) / self.u_max
        h = dt / self.substeps
        decay = math.exp(-h / self.tau_s)
        out = np.empty((self.substeps, self.nu))
        for j in range(self.substeps):
            out[j] = self._y * self.directions * self.u_max
            a = self.gain * (r - self._y)
            self._f = a + (self._f - a) * decay
            self._y = np.where(self._f >= self.on, 1.0, np.where(self._f <= self.off, 0.0, self._y))
        return out

    def __repr__(self) -> str:
        return (f"PWPF(u_max={self.u_max.tolist()}, gain={self.gain!r}, tau_s={self.tau_s!r}, on={self.on!r}, "
                f"off={self.off!r}, directions={[int(d) for d in self.directions]}, substeps={self.substeps}"
                f"{self._timing_repr()})")


class PWM(_Pair):
    """Pulse-width modulator: each valve open for a fraction of the sampling period.

    The period is split into ``substeps`` equal slots. Thruster ``i`` gets the duty
    ``d = clip(max(directions[i] u_i, 0) / u_max[i], 0, 1)``, rounded to whole slots
    (``k = round(d * substeps)``), and is on over the first ``k`` slots; so the impulse per
    sample is ``u_max * dt * k / substeps`` (N s), the command's impulse ``u * dt`` to within half
    a slot. Duties below ``min_duty`` give no pulse (a deadband on the duty, which with
    ``min_duty = 1 / substeps`` keeps every pulse at least one slot long).

    Parameters
    ----------
    u_max : float or sequence of float, default 50.0
        Thrust when on (N), > 0.
    substeps : int, default 10
        Slots per sampling period.
    min_duty : float, default 0.0
        Smallest duty that fires (-), in [0, 1].
    directions : sequence of {+1, -1}, default (+1, -1)
    min_on_s, min_off_s, isp_s
        See :class:`Actuator` (a pulse shorter than ``min_on_s`` is extended).

    Examples
    --------
    >>> PWM(substeps=4).apply(0.0, [25.0, -50.0], 0.01)
    array([[ 50., -50.],
           [ 50., -50.],
           [  0., -50.],
           [  0., -50.]])
    """

    def __init__(self, u_max=50.0, substeps: int = 10, min_duty: float = 0.0,
                 directions: Sequence[int] = (+1, -1), *, min_on_s: float = 0.0,
                 min_off_s: float = 0.0, isp_s: float | None = None):
        super().__init__(u_max, directions, substeps, min_on_s, min_off_s, isp_s)
        self.min_duty = float(_per_thruster(min_duty, "min_duty", 1, minimum=0.0, strict=False)[0])
        if self.min_duty > 1.0:
            raise ValueError(f"min_duty: expected a fraction in [0, 1], got {min_duty!r}")

    def duty(self, u) -> np.ndarray:
        """Duty of each thruster for the command ``u`` (N), before rounding to slots (-)."""
        d = np.clip(self._demand(np.asarray(u, dtype=float)) / self.u_max, 0.0, 1.0)
        return np.where(d < self.min_duty, 0.0, d)

    def _apply(self, t, u, dt):
        k = np.rint(self.duty(u) * self.substeps).astype(int)
        slots = np.arange(self.substeps)[:, None]
        return np.where(slots < k[None, :], self.directions * self.u_max, 0.0)

    def __repr__(self) -> str:
        return (f"PWM(u_max={self.u_max.tolist()}, substeps={self.substeps}, min_duty={self.min_duty!r}, "
                f"directions={[int(d) for d in self.directions]}{self._timing_repr()})")


class SigmaDelta(_Pair):
    """Impulse-matching (first-order sigma-delta) modulator: ON-OFF pulses with no dead zone.

    Per thruster, an accumulator ``e`` (N s) holds the commanded impulse not yet delivered. In
    each of the ``substeps`` slots of length ``h = dt / substeps`` of a sampling period, with
    ``d = min(max(directions[i] u_i, 0), u_max[i])`` the command along the thruster and
    ``P = u_max[i] h`` the impulse of one slot on,

        e += d h;    fire this slot if e >= threshold P;    if fired: e -= P

    so the delivered impulse never differs from the commanded one by more than one slot's
    pulse ``P``, over any run length: a 1 N command to a 50 N thruster fires one slot in 50,
    where the deadband law (:class:`OnOffDeadband`) gives nothing below its trigger level, and
    :class:`PWM` and :class:`PWPF` nothing below half a slot and ``on / gain`` of ``u_max``.
    The error is carried from sample to sample, which is what removes the dead zone; every
    pulse is at least one slot long (the minimum impulse bit ``P``; ``min_on_s`` lengthens it).

    Parameters
    ----------
    u_max : float or sequence of float, default 50.0
        Thrust when on (N), > 0.
    substeps : int, default 1
        Slots per sampling period (valve switching resolution); 1 fires whole samples.
    threshold : float, default 0.5
        Fraction of one pulse ``P`` the accumulator must reach to fire (-), in (0, 1]: 0.5
        rounds the running impulse to the nearest pulse, 1 fires only impulse already owed.
    directions : sequence of {+1, -1}, default (+1, -1)
    min_on_s, min_off_s, isp_s
        See :class:`Actuator`. The accumulator books what is delivered: a pulse that
        ``min_on_s`` lengthens is paid back by later pulses skipped, one that ``min_off_s``
        blocks stays owed, so the running error stays within ``u_max * max(h, min_on_s)`` plus
        one pulse instead of one pulse.

    Raises
    ------
    ValueError
        For a threshold outside (0, 1], or any bad value (named).

    Examples
    --------
    >>> act = SigmaDelta(u_max=50.0)
    >>> prof = np.vstack([act.apply(0.01 * k, [5.0, 0.0], 0.01) for k in range(100)])
    >>> int(np.count_nonzero(prof[:, 0])), float(prof[:, 0].mean())
    (10, 5.0)
    """

    def __init__(self, u_max=50.0, substeps: int = 1, threshold: float = 0.5,
                 directions: Sequence[int] = (+1, -1), *, min_on_s: float = 0.0,
                 min_off_s: float = 0.0, isp_s: float | None = None):
        super().__init__(u_max, directions, substeps, min_on_s, min_off_s, isp_s)
        self.threshold = float(_per_thruster(threshold, "threshold", 1, minimum=0.0, strict=True)[0])
        if self.threshold > 1.0:
            raise ValueError(f"threshold: expected a fraction of one pulse in (0, 1], got {threshold!r}")
        self._reset()

    def _reset(self):
        self._e = np.zeros(self.nu)

    def _apply(self, t, u, dt):
        h = dt / self.substeps
        d = np.minimum(self._demand(u), self.u_max)
        pulse = self.u_max * h
        out = np.empty((self.substeps, self.nu))
        for j in range(self.substeps):
            self._e += d * h
            fire = self._e >= self.threshold * pulse
            self._e -= np.where(fire, pulse, 0.0)
            out[j] = np.where(fire, self.directions * self.u_max, 0.0)
        return out

    def _delivered(self, requested, profile, h):
        self._e += (np.abs(requested) - np.abs(profile)).sum(axis=0) * h

    def __repr__(self) -> str:
        return (f"SigmaDelta(u_max={self.u_max.tolist()}, substeps={self.substeps}, threshold={self.threshold!r}, "
                f"directions={[int(d) for d in self.directions]}{self._timing_repr()})")


class SignedToPair:
    """Controller adapter: one signed force per axis mapped onto the pair of opposing thrusters.

    Wraps a controller whose model has a single input ``u`` (N) in ``[-u_max, u_max]`` (e.g.
    :func:`spacempc.models.rigid_body` with ``signed_input=True``) and presents it to
    :func:`spacempc.sim.simulate.simulate` as the paper's two-thruster controller: ``update``
    returns ``(max(u, 0), min(u, 0))``, so the +x thruster gets the positive part and the -x
    thruster the negative part and **the two are never commanded together**. Any two-thruster
    modulator (:class:`OnOffDeadband`, :class:`Schmitt`, :class:`PWPF`, :class:`PWM`) then
    follows, and the plant is the paper's two-input model.

    Parameters
    ----------
    controller
        Offers ``init``, ``update``, ``stats``, ``nx``, ``nu == 1``, ``dt``.

    Raises
    ------
    ValueError
        If the controller does not have exactly one input.
    """

    nu = 2
    input_names = ["u1", "u2"]
    input_units = ["N", "N"]

    def __init__(self, controller):
        if int(getattr(controller, "nu", -1)) != 1:
            raise ValueError(f"controller: expected a single signed input (nu = 1), got nu = "
                             f"{getattr(controller, 'nu', None)!r}")
        self.inner = controller
        self.dt = controller.dt
        self.nx = controller.nx
        self.state_names = getattr(controller, "state_names", None)
        self.problem = getattr(controller, "problem", None)

    @property
    def stats(self):
        return getattr(self.inner, "stats", None)

    @property
    def events(self):
        """The wrapped controller's event log (e.g. a :class:`~spacempc.solver.supervisor.Supervisor`'s)."""
        return getattr(self.inner, "events", None)

    def init(self, t, x, **kwargs):
        return self.inner.init(t, x, **kwargs)

    @property
    def initialised(self) -> bool:
        return bool(getattr(self.inner, "initialised", True))

    def update(self, t, x) -> np.ndarray:
        u = float(np.asarray(self.inner.update(t, x), dtype=float).reshape(-1)[0])
        return np.array([max(u, 0.0), min(u, 0.0)])

    def __repr__(self) -> str:
        return f"SignedToPair({type(self.inner).__name__})"


class Mixed(Actuator):
    """Some inputs through a modulator (the thrusters), the others applied as commanded (joint
    motors, reaction wheels: continuous torques), e.g. a planar servicer's ON-OFF thrusters
    beside its continuous motors.

    Parameters
    ----------
    modulator : Actuator
        Applied to the inputs ``modulated`` (in that order); its ``substeps`` is this actuator's.
    modulated : sequence of int
        Input indices the modulator drives.
    nu : int
        Number of inputs.
    lower, upper : sequence of float, optional
        Box (N or N m) the pass-through inputs are clipped to (one value per input; only the
        pass-through entries are used).

    Examples
    --------
    >>> act = Mixed(OnOffDeadband(u_max=50.0, deadband=5.0, directions=(1, 1)), [0, 1], 3)
    >>> act.apply(0.0, [6.0, 1.0, -2.5], 0.01)
    array([[50. ,  0. , -2.5]])
    """

    def __init__(self, modulator: Actuator, modulated, nu: int, lower=None, upper=None):
        if not isinstance(modulator, Actuator):
            raise TypeError(f"modulator: expected an Actuator, got {type(modulator).__name__}")
        super().__init__(nu=nu, isp_s=modulator.isp_s)
        idx = [int(i) for i in modulated]
        if not idx or len(set(idx)) != len(idx) or any(not 0 <= i < self.nu for i in idx):
            raise ValueError(f"modulated: expected distinct input indices in [0, {self.nu}), got {modulated!r}")
        self.modulator = modulator
        self.modulated = np.array(idx, dtype=int)
        self.passed = np.array([i for i in range(self.nu) if i not in idx], dtype=int)
        self.substeps = int(modulator.substeps)
        lo = np.full(self.nu, -np.inf) if lower is None else np.asarray(lower, dtype=float).reshape(-1)
        hi = np.full(self.nu, np.inf) if upper is None else np.asarray(upper, dtype=float).reshape(-1)
        if lo.size != self.nu or hi.size != self.nu or np.any(lo > hi):
            raise ValueError(f"lower/upper: expected {self.nu} values each with lower <= upper, got {lower!r}, {upper!r}")
        self.lower, self.upper = lo, hi

    def _reset(self):
        self.modulator.reset()

    def _apply(self, t, u, dt):
        out = np.empty((self.substeps, self.nu))
        out[:, self.modulated] = self.modulator.apply(t, u[self.modulated], dt)
        if self.passed.size:
            out[:, self.passed] = np.clip(u[self.passed], self.lower[self.passed], self.upper[self.passed])[None, :]
        return out

    def __repr__(self) -> str:
        return f"Mixed({self.modulator!r}, {self.modulated.tolist()}, {self.nu})"
