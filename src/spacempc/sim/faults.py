"""Fault injection in the simulated plant: thrusters, sensors, delays, model mismatch.

A fault changes what the *plant* does or what the controller *sees*, never the controller's own
model. Each fault is a small object with up to three hooks, all identities by default:

``transform_input(t, profile, dt) -> profile``
    The forces (N) that actually act over ``[t, t + dt)``, from the actuator's profile of shape
    ``(segments, nu)`` (row ``s`` is held over ``[t + s dt/segments, t + (s+1) dt/segments)``).
``measure(t, x) -> y``
    What the controller sees of the true state ``x`` at ``t``.
``plant_params(problem, p) -> p``
    The plant's parameter vector (mass, stiffness, damping, ...), from the model's.

:class:`FaultyPlant` is an :class:`~spacempc.sim.plant.RK4Plant` that chains a list of faults: input
faults in list order on every step, measurement faults in list order on every sample, parameter
faults once at construction. Faults with memory (delays, noise) are cleared by :meth:`Fault.reset`,
which :func:`spacempc.sim.simulate.simulate` calls (through ``plant.reset()``) at the start of every
run, so that a run is reproducible.

Faults
------
StuckThruster
    Thruster ``index`` stuck off (zero force) or stuck on (a constant force) from ``t_from_s``.
ThrustError
    Thrust magnitude error: force ``i`` multiplied by ``scale[i]`` (0.9 = 10 % weak).
ActuationDelay
    The profile commanded ``k`` samples ago is applied; zero force for the first ``k`` samples.
MeasurementDelay
    The controller sees the state of ``k`` samples ago (the initial state before that).
MeasurementNoise
    Additive Gaussian noise of standard deviation ``std`` (per state, SI units), seeded.
ParameterMismatch
    The plant's parameters differ from the controller's model: absolute values or scale factors
    by parameter name (``m``; ``m1..m3``, ``k1, k2``, ``c1, c2`` for the chain).

Examples
--------
>>> from spacempc import compile_ocp, models                          # doctest: +SKIP
>>> plant = FaultyPlant(compile_ocp(models.rigid_body()), faults=[
...     StuckThruster(0, "off", t_from_s=10.0), ThrustError([1.0, 0.9]),
...     MeasurementNoise([0.01, 0.0], seed=1), ParameterMismatch(scale={"m": 1.1})])   # doctest: +SKIP

Numerics only: this module never imports matplotlib and never touches files.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence

import numpy as np

from spacempc.sim.plant import RK4Plant

__all__ = ["Fault", "StuckThruster", "ThrustError", "ActuationDelay", "MeasurementDelay",
           "MeasurementNoise", "ParameterMismatch", "FaultyPlant", "STUCK_MODES"]

#: Modes of :class:`StuckThruster`.
STUCK_MODES = ("off", "on")


def _int_arg(value, name: str, lo: int = 0) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name}: expected an integer >= {lo}, got {value!r}")
    if value < lo:
        raise ValueError(f"{name}: expected an integer >= {lo}, got {value!r}")
    return int(value)


def _float_arg(value, name: str, *, lo: float | None = None, strict: bool = False, unit: str = "") -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name}: expected a number{f' ({unit})' if unit else ''}, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name}: expected a finite number{f' ({unit})' if unit else ''}, got {value!r}")
    if lo is not None and (v <= lo if strict else v < lo):
        raise ValueError(f"{name}: expected a number {'>' if strict else '>='} {lo:g}"
                         f"{f' ({unit})' if unit else ''}, got {value!r}")
    return v


def _vec_arg(value, name: str, *, lo: float | None = None, strict: bool = False, unit: str = "") -> np.ndarray:
    if isinstance(value, (str, bytes, Mapping)):
        raise TypeError(f"{name}: expected a sequence of numbers{f' ({unit})' if unit else ''}, got {value!r}")
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(f"{name}: expected a sequence of numbers{f' ({unit})' if unit else ''}, "
                        f"got {value!r}") from None
    if a.ndim != 1 or a.size == 0:
        raise ValueError(f"{name}: expected a non-empty 1-D sequence of numbers, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: expected finite numbers, got {a.tolist()}")
    if lo is not None and np.any(a <= lo if strict else a < lo):
        raise ValueError(f"{name}: expected every element {'>' if strict else '>='} {lo:g}"
                         f"{f' ({unit})' if unit else ''}, got {a.tolist()}")
    return a


class Fault:
    """Base class: every hook is the identity. Subclasses override what they change."""

    def reset(self) -> None:
        """Clear memory (delay lines, random generator) before a run."""

    def transform_input(self, t: float, profile: np.ndarray, dt: float) -> np.ndarray:
        """Forces (N) acting over ``[t, t + dt)``, shape ``(segments, nu)``."""
        return profile

    def measure(self, t: float, x: np.ndarray) -> np.ndarray:
        """What the controller sees of the state ``x`` at ``t``."""
        return x

    def plant_params(self, problem, p: np.ndarray) -> np.ndarray:
        """The plant's parameter vector from ``p`` (the model's)."""
        return p

    def check(self, nx: int, nu: int) -> None:
        """Raise ValueError if the fault does not fit a plant with ``nx`` states, ``nu`` inputs."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class StuckThruster(Fault):
    """Thruster ``index`` stuck off or on from ``t_from_s``.

    Parameters
    ----------
    index : int
        0-based input index (0: ``u1``, 1: ``u2``).
    mode : {"off", "on"}
        ``"off"``: zero force; ``"on"``: the constant force ``on_force_N``.
    t_from_s : float, default 0.0
        Time (s) from which the thruster is stuck; a profile segment is affected when it starts
        at or after this time.
    on_force_N : float, default 0.0
        The (signed) force of a thruster stuck on, N (e.g. +50 for ``u1``, -50 for ``u2``).
        Required (non-zero) for ``mode="on"``.
    """

    def __init__(self, index: int, mode: str = "off", t_from_s: float = 0.0, on_force_N: float = 0.0):
        self.index = _int_arg(index, "StuckThruster.index")
        if mode not in STUCK_MODES:
            raise ValueError(f"StuckThruster.mode: expected one of {STUCK_MODES}, got {mode!r}")
        self.mode = mode
        self.t_from_s = _float_arg(t_from_s, "StuckThruster.t_from_s", unit="s")
        self.on_force_N = _float_arg(on_force_N, "StuckThruster.on_force_N", unit="N")
        if mode == "on" and self.on_force_N == 0.0:
            raise ValueError("StuckThruster.on_force_N: expected a non-zero force (N) for mode 'on', got 0")

    def check(self, nx, nu):
        if self.index >= nu:
            raise ValueError(f"StuckThruster.index: expected an input index < {nu}, got {self.index}")

    def transform_input(self, t, profile, dt):
        seg = profile.shape[0]
        starts = t + dt * np.arange(seg) / seg
        hit = starts >= self.t_from_s - 1e-9 * max(1.0, abs(self.t_from_s))
        if not hit.any():
            return profile
        out = profile.copy()
        out[hit, self.index] = 0.0 if self.mode == "off" else self.on_force_N
        return out

    def __repr__(self):
        extra = f", on_force_N={self.on_force_N}" if self.mode == "on" else ""
        return f"StuckThruster({self.index}, {self.mode!r}, t_from_s={self.t_from_s}{extra})"


class ThrustError(Fault):
    """Thrust magnitude error: force ``i`` is multiplied by ``scale[i]``.

    Parameters
    ----------
    scale : sequence of float, shape (nu,)
        Factors >= 0 (1: nominal, 0.9: 10 % weak, 0: dead).
    """

    def __init__(self, scale: Sequence[float]):
        self.scale = _vec_arg(scale, "ThrustError.scale", lo=0.0)

    def check(self, nx, nu):
        if self.scale.size != nu:
            raise ValueError(f"ThrustError.scale: expected {nu} factors (one per input), got {self.scale.size}")

    def transform_input(self, t, profile, dt):
        return profile * self.scale[None, :]

    def __repr__(self):
        return f"ThrustError({self.scale.tolist()})"


class ActuationDelay(Fault):
    """The force profile is applied ``samples`` sampling periods late (zero force before).

    Parameters
    ----------
    samples : int
        Delay in samples, >= 0 (0: no delay).
    """

    def __init__(self, samples: int):
        self.samples = _int_arg(samples, "ActuationDelay.samples")
        self._line: deque = deque()

    def reset(self):
        self._line = deque()

    def transform_input(self, t, profile, dt):
        if self.samples == 0:
            return profile
        self._line.append(np.array(profile, copy=True))
        if len(self._line) > self.samples:
            return self._line.popleft()
        return np.zeros_like(profile)

    def __repr__(self):
        return f"ActuationDelay({self.samples})"


class MeasurementDelay(Fault):
    """The controller sees the state of ``samples`` samples ago (the first state until then).

    Parameters
    ----------
    samples : int
        Delay in samples, >= 0. :meth:`measure` must be called once per sample (as
        :func:`spacempc.sim.simulate.simulate` does).
    """

    def __init__(self, samples: int):
        self.samples = _int_arg(samples, "MeasurementDelay.samples")
        self._line: deque = deque()

    def reset(self):
        self._line = deque()

    def measure(self, t, x):
        if self.samples == 0:
            return x
        self._line.append(np.array(x, dtype=float, copy=True))
        if len(self._line) > self.samples + 1:
            self._line.popleft()
        return self._line[0].copy()

    def __repr__(self):
        return f"MeasurementDelay({self.samples})"


class MeasurementNoise(Fault):
    """Additive Gaussian measurement noise, reproducible from its seed.

    Parameters
    ----------
    std : sequence of float, shape (nx,)
        Standard deviation per state, in the state's SI unit (m, m/s), >= 0.
    seed : int, default 0
        Seed of the generator (:func:`numpy.random.default_rng`); :meth:`reset` restarts it, so
        every run with the same seed sees the same noise sequence.
    """

    def __init__(self, std: Sequence[float], seed: int = 0):
        self.std = _vec_arg(std, "MeasurementNoise.std", lo=0.0, unit="SI units of the states")
        self.seed = _int_arg(seed, "MeasurementNoise.seed")
        self.reset()

    def check(self, nx, nu):
        if self.std.size != nx:
            raise ValueError(f"MeasurementNoise.std: expected {nx} values (one per state), got {self.std.size}")

    def reset(self):
        self._rng = np.random.default_rng(self.seed)

    def measure(self, t, x):
        return x + self.std * self._rng.standard_normal(self.std.size)

    def __repr__(self):
        return f"MeasurementNoise({self.std.tolist()}, seed={self.seed})"


class ParameterMismatch(Fault):
    """The plant's physical parameters differ from the controller's model.

    Parameters
    ----------
    values : mapping of str to float, optional
        Absolute plant values by parameter name, e.g. ``{"m": 95.0}`` (kg).
    scale : mapping of str to float, optional
        Factors applied to the model's values by name, e.g. ``{"m1": 1.1, "k2": 0.8}``
        (applied after ``values``).

    Notes
    -----
    Only the plant changes: the controller keeps its own parameter vector. Unknown names raise
    KeyError naming them (from :meth:`spacempc.codegen.CompiledProblem.params`).
    """

    def __init__(self, values: Mapping[str, float] | None = None, scale: Mapping[str, float] | None = None):
        self.values = self._named(values, "ParameterMismatch.values", positive=False)
        self.scale = self._named(scale, "ParameterMismatch.scale", positive=True)

    @staticmethod
    def _named(d, name, positive):
        if d is None:
            return {}
        if not isinstance(d, Mapping):
            raise TypeError(f"{name}: expected a mapping of parameter name to number, got {d!r}")
        out = {}
        for k, v in d.items():
            if not isinstance(k, str):
                raise TypeError(f"{name}: expected parameter names (str), got {k!r}")
            out[k] = _float_arg(v, f"{name}[{k!r}]", lo=0.0 if positive else None, strict=positive)
        return out

    def plant_params(self, problem, p):
        names = list(getattr(getattr(problem, "ocp", problem), "param_names", []))
        p = np.array(p, dtype=float, copy=True)
        for group, label in ((self.values, "values"), (self.scale, "scale")):
            for k, v in group.items():
                if k not in names:
                    raise KeyError(f"ParameterMismatch.{label}: unknown parameter {k!r}; parameters: "
                                   f"{', '.join(names)}")
                i = names.index(k)
                p[i] = v if group is self.values else p[i] * v
        return p

    def __repr__(self):
        return f"ParameterMismatch(values={self.values}, scale={self.scale})"


def resolve_faults(problem, faults, nx: int, nu: int, p_model: np.ndarray):
    """``(faults, p)``: the faults as a checked tuple (a single :class:`Fault` allowed) and the
    plant's actual parameters, ``p_model`` through every fault's parameter hook in order."""
    if isinstance(faults, Fault):
        faults = (faults,)
    faults = tuple(faults)
    for i, f in enumerate(faults):
        if not isinstance(f, Fault):
            raise TypeError(f"faults[{i}]: expected a spacempc.sim.faults.Fault, got {type(f).__name__}")
        f.check(nx, nu)
    p = p_model
    for f in faults:
        p = np.asarray(f.plant_params(problem, p), dtype=float)
    if p.shape != p_model.shape or not np.all(np.isfinite(p)):
        raise ValueError(f"faults: expected finite plant parameters of shape {p_model.shape}, got {p!r}")
    return faults, np.ascontiguousarray(p)


class FaultHooks:
    """The plant hooks of a faulted plant (``self.faults``): input hooks in :meth:`transform_input`,
    sensor hooks in :meth:`measure`, memory cleared by :meth:`reset` (each run)."""

    faults: tuple = ()

    def reset(self) -> None:
        """Clear every fault's memory (called by :func:`~spacempc.sim.simulate.simulate` per run)."""
        for f in self.faults:
            f.reset()

    def transform_input(self, t, profile, dt):
        """The forces acting on the plant (the faults' input hooks; identity without faults)."""
        out = np.asarray(profile, dtype=float)
        for f in self.faults:
            out = f.transform_input(t, out, dt)
        return out

    def measure(self, t, x):
        """The state the controller sees (the faults' sensor hooks; a copy without faults)."""
        y = np.array(x, dtype=float, copy=True)
        for f in self.faults:
            y = np.asarray(f.measure(t, y), dtype=float)
        return y


class FaultyPlant(FaultHooks, RK4Plant):
    """An :class:`~spacempc.sim.plant.RK4Plant` with faults injected.

    Parameters
    ----------
    problem : CompiledProblem or OCP
        As for :class:`~spacempc.sim.plant.RK4Plant`.
    faults : sequence of Fault, default ()
        Applied in order: input hooks on every :meth:`step`, measurement hooks on every
        :meth:`measure`, parameter hooks once here (on top of ``params``).
    params : mapping or array_like, optional
        The plant's parameters before the parameter faults (as for RK4Plant).
    substeps : int, default 1
        RK4 steps per profile segment.

    Attributes
    ----------
    p_model : numpy.ndarray
        Parameters before the faults (``params`` or the problem's defaults).
    p : numpy.ndarray
        The plant's actual parameters.
    faults : tuple of Fault
    """

    def __init__(self, problem, faults: Sequence[Fault] = (), params=None, substeps: int = 1):
        super().__init__(problem, params=params, substeps=substeps)
        self.p_model = self.p.copy()
        self.faults, self.p = resolve_faults(self.problem, faults, self.nx, self.nu, self.p_model)
        self.reset()

    def __repr__(self):
        return (f"FaultyPlant(nx={self.nx}, nu={self.nu}, substeps={self.substeps}, "
                f"faults=[{', '.join(map(repr, self.faults))}], p={self.p.tolist()})")
