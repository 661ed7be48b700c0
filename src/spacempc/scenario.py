"""Scenarios: TOML files that hold every parameter of one closed-loop run.

A scenario is read once, at the boundary, checked completely, and turned into a frozen
:class:`Scenario`. Everything downstream (models, controller, actuator, plant, simulation)
is built from that object by :func:`build`; nothing downstream reads TOML.

    >>> from spacempc import scenario
    >>> s = scenario.load("direct", overrides=["solver.N=100", "actuator.kind=ideal"])
    >>> s.solver.N
    100
    >>> text = s.to_toml()             # fully resolved, defaults filled, round-trips
    >>> scenario.loads(text) == s
    True

Sources of a scenario:

* a built-in name (``direct``, ``cooperative``; see :func:`list_builtin`), read from the package
  data ``spacempc/scenarios/<name>.toml``;
* a path to a ``.toml`` file;
* a TOML string (:func:`loads`) or an already parsed mapping (:func:`from_dict`).

Overrides (``--set`` on the command line) are dotted keys ``section.key=value`` whose value is
parsed as a TOML literal (``1e-6``, ``[1, 2]``, ``"ideal"``, ``true``); a bare word such as
``ideal`` or ``1/dt`` is taken as a string. Values are never evaluated as Python.

Every mistake raises one exception type, :class:`ScenarioError` (a ``ValueError``), with one line
naming the source, the key, what was expected and what was given.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import os
import re
import shutil
import tempfile
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

__all__ = [
    "ScenarioError",
    "OutputError",
    "Scenario",
    "ScenarioInfo",
    "RigidModel",
    "ChainModel",
    "Task",
    "Cost",
    "Bounds",
    "Solver",
    "HorizonSpec",
    "Actuator",
    "Plant",
    "Simulation",
    "ModelKind",
    "MODEL_KINDS",
    "Built",
    "load",
    "loads",
    "from_dict",
    "apply_overrides",
    "parse_override",
    "list_builtin",
    "builtin_path",
    "build",
    "run_scenario",
    "save_run",
    "run_to_dir",
    "reproduce",
    "build_ocp",
    "build_controller",
    "build_settings",
    "build_horizon",
    "build_actuator",
    "build_plant",
    "build_supervisor",
    "build_faults",
    "SupervisorSpec",
    "Faults",
    "build_task",
    "atomic_output_dir",
    "check_output_dir",
]


# ----------------------------------------------------------------------------------------------
# Errors
# ----------------------------------------------------------------------------------------------


class ScenarioError(ValueError):
    """A scenario (file, TOML text, mapping or override) is not valid.

    ``str(err)`` is one line: ``"<source>: <key>: <message>"`` (source and key when known).
    Attributes ``key`` (dotted, e.g. ``"solver.N"``) and ``source`` (file, built-in name,
    ``"--set"``) say where the mistake is.
    """

    def __init__(self, message: str, *, key: str | None = None, source: str | None = None):
        self.message = message
        self.key = key
        self.source = source
        super().__init__(self._text())

    def _text(self) -> str:
        parts = [p for p in (self.source, self.key) if p]
        parts.append(self.message)
        text = ": ".join(parts)
        if not text.isprintable():  # a key or value from a file may hold newlines, escapes, ...
            text = "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)
        return text

    def with_source(self, source: str | None) -> "ScenarioError":
        """The same error, attributed to ``source`` unless it already has one."""
        if self.source or not source:
            return self
        return ScenarioError(self.message, key=self.key, source=source)

    def __reduce__(self):  # keep pickling (multiprocessing, dask) working
        return (_rebuild_error, (self.message, self.key, self.source))

    def __str__(self) -> str:
        return self._text()


def _rebuild_error(message, key, source):
    return ScenarioError(message, key=key, source=source)


class OutputError(OSError):
    """An output directory cannot be created, written or replaced."""


# ----------------------------------------------------------------------------------------------
# Schema: one table of fields per section
# ----------------------------------------------------------------------------------------------

_REQUIRED = object()


@dataclass(frozen=True)
class _Field:
    """One key of a section: type, default, bounds, units, and the model kinds it applies to."""

    name: str
    type: str  # "float" | "int" | "str" | "vec" | "zeta" | "bool"
    default: Any = _REQUIRED
    unit: str = ""
    doc: str = ""
    lo: float | None = None  # lower bound (scalar, or every element of a vector)
    lo_strict: bool = False
    hi: float | None = None
    hi_strict: bool = False
    choices: tuple[str, ...] | None = None
    length: str | None = None  # "nx" | "nu" | "nbodies" | "nlinks" for vectors
    kinds: tuple[str, ...] | None = None  # model kinds the key applies to (None: all)

    def applies(self, kind: str) -> bool:
        return self.kinds is None or kind in self.kinds

    def expected(self) -> str:
        """Human description of what the key accepts, e.g. ``"a number > 0 (kg)"``."""
        if self.type == "str":
            text = "one of " + ", ".join(repr(c) for c in self.choices) if self.choices else "a string"
        elif self.type == "bool":
            text = "true or false"
        elif self.type == "zeta":
            text = 'a number > 0 (1/s) or the string "1/dt"'
        else:
            base = {"float": "a number", "int": "an integer", "vec": "a list of numbers"}[self.type]
            text = base
            if self.type == "vec" and self.length:
                text = f"a list of {self.length} numbers"
            rng = []
            if self.lo is not None:
                rng.append(f"{'>' if self.lo_strict else '>='} {_num(self.lo)}")
            if self.hi is not None:
                rng.append(f"{'<' if self.hi_strict else '<='} {_num(self.hi)}")
            if rng:
                text += (" each " if self.type == "vec" else " ") + " and ".join(rng)
        if self.unit and self.type not in ("zeta",):
            text += f" ({self.unit})"
        return text


def _num(v: float) -> str:
    return str(int(v)) if float(v).is_integer() and abs(v) < 1e15 else repr(float(v))


@dataclass(frozen=True)
class ModelKind:
    """A model family the scenario layer knows how to build."""

    name: str
    description: str
    nx: int
    nu: int
    n_bodies: int
    state_names: tuple[str, ...]
    state_units: tuple[str, ...]
    body_names: tuple[str, ...]
    builder: str  # function name in spacempc.models
    default_passive_index: int

    @property
    def n_links(self) -> int:
        return self.n_bodies - 1

    def length(self, token: str) -> int:
        return {"nx": self.nx, "nu": self.nu, "nbodies": self.n_bodies, "nlinks": self.n_links}[token]

    def position_index(self, body: int) -> int:
        """Index in x of the position of body ``body`` (positions and velocities interleave)."""
        return 2 * body


MODEL_KINDS: dict[str, ModelKind] = {
    "rigid": ModelKind(
        name="rigid",
        description="servicers rigidly attached to the passive body: one mass, eq. 2-3",
        nx=2,
        nu=2,
        n_bodies=1,
        state_names=("x1", "x2"),
        state_units=("m", "m/s"),
        body_names=("passive body",),
        builder="rigid_body",
        default_passive_index=0,
    ),
    "chain": ModelKind(
        name="chain",
        description="servicer 1 - passive body - servicer 3 joined by spring-dampers, eq. 6-11",
        nx=6,
        nu=2,
        n_bodies=3,
        state_names=("x1", "x2", "x3", "x4", "x5", "x6"),
        state_units=("m", "m/s", "m", "m/s", "m", "m/s"),
        body_names=("servicer 1", "passive body", "servicer 3"),
        builder="flexible_chain",
        default_passive_index=1,
    ),
}

_POS = dict(lo=0.0, lo_strict=True)
_NONNEG = dict(lo=0.0)

# Field tables. The order is the order of the resolved TOML.
_SCHEMA: dict[str, tuple[_Field, ...]] = {
    "scenario": (
        _Field("name", "str", None, doc="short identifier; defaults to the file name"),
        _Field("description", "str", "", doc="one line for humans"),
    ),
    "model": (
        _Field("kind", "str", choices=tuple(MODEL_KINDS), doc="model family"),
        _Field("mass_kg", "float", unit="kg", doc="mass of the rigid stack", kinds=("rigid",), **_POS),
        _Field("masses_kg", "vec", unit="kg", length="nbodies", kinds=("chain",),
               doc="masses m1, m2, m3 (servicer 1, passive body, servicer 3)", **_POS),
        _Field("stiffness_N_per_m", "vec", unit="N/m", length="nlinks", kinds=("chain",),
               doc="link stiffnesses k2, k3", **_NONNEG),
        _Field("damping_Ns_per_m", "vec", unit="N s/m", length="nlinks", kinds=("chain",),
               doc="link dampings c2, c3", **_NONNEG),
        _Field("rest_length_m", "float", unit="m", kinds=("chain",),
               doc="natural length l of both links (SPEC 7c; 0 = the paper's literal eq. 6-11)",
               **_NONNEG),
        _Field("passive_index", "int", None, lo=0,
               doc="0-based body tracked by the metrics (rigid: 0; chain: 1, the middle one)"),
    ),
    "task": (
        _Field("x0", "vec", unit="m, m/s", length="nx", doc="initial state"),
        _Field("x_target", "vec", unit="m, m/s", length="nx", doc="target state x_f of the cost"),
        _Field("gap_m", "float", unit="m", kinds=("chain",),
               doc="desired gaps x1 - x3 and x3 - x5 in the w_gap cost term", **_NONNEG),
        _Field("settle_band", "float", 0.02, unit="-", lo=0.0, lo_strict=True, hi=1.0,
               hi_strict=True, doc="settling band of the metrics, fraction of the move"),
    ),
    "cost": (
        _Field("Q", "vec", unit="-", length="nx", doc="diagonal of the state weight Q", **_NONNEG),
        _Field("R", "vec", (1.0, 1.0), unit="1/N^2", length="nu",
               doc="input weights r1, r2 (R must be positive definite: H_uu is inverted)", **_POS),
        _Field("r_dummy", "vec", (0.0, 0.0), unit="1/N^2", length="nu",
               doc="dummy-input weights r3, r4", **_NONNEG),
        _Field("g1", "float", unit="1/N", doc="linear dummy-input weight g1 (inside the 1/2)",
               **_NONNEG),
        _Field("w_gap", "float", unit="1/m^2", kinds=("chain",), doc="gap-keeping weight",
               **_NONNEG),
        _Field("S_f", "vec", None, unit="-", length="nx",
               doc="diagonal of the terminal weight S_f (default zeros: phi = 0)", **_NONNEG),
        _Field("input_mode", "str", "pair", choices=("pair", "signed"),
               doc="pair = the paper's two thruster inputs; signed = one signed force mapped onto "
                   "the thruster pair (never both on)"),
        _Field("w_opposing", "float", 0.0, unit="1/N^2",
               doc="weight of -u1*u2 (opposing thrust at once); 0 = paper", **_NONNEG),
        _Field("w_fuel", "float", 0.0, unit="1/N",
               doc="weight of sum sqrt(u^2 + eps^2) - eps (smooth |u|, fuel); 0 = paper", **_NONNEG),
        _Field("fuel_eps_N", "float", 1.0, unit="N", doc="smoothing eps of the fuel term", **_POS),
        _Field("v_cruise_m_per_s", "float", 0.0, unit="m/s",
               doc="cruise speed vc: velocity errors become vel - vc tanh(e / (vc tau)), e = distance "
                   "to go of each body (speed-limited reference); 0 = paper", **_NONNEG),
        _Field("cruise_tau_s", "float", 5.0, unit="s",
               doc="time constant tau of the arrival (v_ref ~ e / tau near the target)", **_POS),
        _Field("huber_m", "float", 0.0, unit="m",
               doc="pseudo-Huber width d: position errors e^2 become 2 d (sqrt(d^2 + e^2) - d) "
                   "(bounded far-away pull); 0 = paper", **_NONNEG),
    ),
    "bounds": (
        _Field("u_min_N", "vec", (0.0, -50.0), unit="N", length="nu", doc="lower input bounds"),
        _Field("u_max_N", "vec", (50.0, 0.0), unit="N", length="nu", doc="upper input bounds"),
    ),
    "solver": (
        _Field("kind", "str", "cgmres", choices=("cgmres", "ipopt"),
               doc='controller: "cgmres" (C/GMRES) or "ipopt" (exact NMPC baseline, CasADi + IPOPT)'),
        _Field("N", "int", 50, lo=1, hi=100_000, doc="horizon steps"),
        _Field("kmax", "int", 5, lo=1, hi=10_000, doc="maximum GMRES iterations per update"),
        _Field("zeta", "zeta", "1/dt", unit="1/s", lo=0.0, lo_strict=True,
               doc='continuation gain; "1/dt" = 1 / simulation.dt_s'),
        _Field("h", "float", 1e-6, unit="-", lo=0.0, lo_strict=True, hi=1.0, hi_strict=True,
               doc="forward-difference step"),
        _Field("shooting", "str", "single", choices=("single", "multiple"), doc="shooting variant"),
        _Field("derivatives", "str", "fd", choices=("fd", "exact"),
               doc="Jacobian-vector products: forward differences or exact directional derivatives"),
        _Field("input_timing", "str", "current", choices=("current", "advanced"),
               doc='input held over [t, t + dt): "current" = u_0 of U(t) before the update\'s advance '
                   '(Ohtsuka, autogenu), "advanced" = u_0 of U(t + dt)'),
        _Field("newton_tol", "float", 1e-10, unit="-", lo=0.0, lo_strict=True,
               doc="tolerance of the zero-horizon Newton initialisation"),
        _Field("newton_maxiter", "int", 50, lo=1, doc="iterations of the initial Newton solve"),
    ),
    "horizon": (
        _Field("T_f_s", "float", 3.0, unit="s", doc="final horizon length T_f", **_POS),
        _Field("alpha_per_s", "float", 1.0, unit="1/s",
               doc="growth rate: T(t) = T_f (1 - exp(-alpha t)); 0 = fixed horizon T_f", **_NONNEG),
    ),
    "actuator": (
        _Field("kind", "str", "onoff", choices=("onoff", "ideal", "schmitt", "pwpf", "pwm"),
               doc="onoff = ON-OFF thrusters with deadband (eq. 4-5), ideal = u_mpc applied, "
                   "schmitt = hysteresis, pwpf = pulse-width pulse-frequency, pwm = pulse width"),
        _Field("u_max_N", "float", 50.0, unit="N", doc="thrust of one ON thruster", **_POS),
        _Field("deadband_N", "float", 5.0, unit="N",
               doc="trigger level f_t (onoff; the switch-on level of schmitt)", **_NONNEG),
        _Field("off_N", "float", 2.5, unit="N", doc="schmitt: switch-off level (<= deadband_N)",
               **_NONNEG),
        _Field("pwpf_gain", "float", 4.5, unit="-", doc="pwpf: filter gain K_m", **_POS),
        _Field("pwpf_tau_s", "float", 2.0, unit="s", doc="pwpf: filter time constant", **_POS),
        _Field("pwpf_on", "float", 0.45, unit="-", doc="pwpf: switch-on level (fraction of u_max)",
               **_NONNEG),
        _Field("pwpf_off", "float", 0.15, unit="-",
               doc="pwpf: switch-off level (fraction of u_max, < pwpf_on)", **_NONNEG),
        _Field("pwm_slots", "int", 10, lo=1, hi=10_000, doc="pwm: valve slots per sampling period"),
        _Field("min_on_s", "float", 0.0, unit="s", doc="minimum on-time (impulse bit / u_max)",
               **_NONNEG),
        _Field("min_off_s", "float", 0.0, unit="s", doc="minimum off-time", **_NONNEG),
        _Field("isp_s", "float", 220.0, unit="s",
               doc="specific impulse, for propellant_kg = impulse / (Isp g0)", **_POS),
    ),
    "plant": (
        _Field("substeps", "int", 1, lo=1, doc="RK4 steps per actuator sub-interval"),
    ),
    "simulation": (
        _Field("dt_s", "float", 0.01, unit="s", doc="sampling period T_s (controller and plant)",
               **_POS),
        _Field("duration_s", "float", unit="s", doc="simulated time", **_POS),
    ),
    "supervisor": (
        _Field("enabled", "bool", True,
               doc="wrap the controller in spacempc.solver.supervisor.Supervisor"),
        _Field("policy", "str", "off", choices=("off", "hold"),
               doc="command on a failed update: off = thrusters off, hold = last good input"),
        _Field("residual_limit", "float", 1e6, unit="-", doc="||F|| above this is a failure",
               **_POS),
        _Field("value_limit", "float", 1e9, unit="-",
               doc="|u|, |U| or |lambda| above this is a failure", **_POS),
        _Field("hold_max_samples", "int", 100, lo=0, hi=10**9,
               doc="policy hold: failed updates holding the last input before switching off"),
        _Field("check_costates", "bool", True, doc="also check the costates every update"),
        _Field("reinit", "bool", True,
               doc="re-initialise (zero-horizon Newton) at the current state after a failure"),
        _Field("check_curvature", "bool", True,
               doc="a spurious branch (most of the horizon at a maximum in a dummy input) is a failure"),
        _Field("curvature_patience", "int", 20, lo=1, hi=10**9,
               doc="consecutive updates on a spurious branch before that counts as a failure"),
        _Field("curvature_fraction", "float", 0.5, unit="-", lo=0.0, lo_strict=True, hi=1.0,
               doc="fraction of the horizon at a maximum in a dummy input that makes a spurious branch"),
    ),
    "faults": (
        _Field("stuck", "str", "none", choices=("none", "off", "on"),
               doc="thruster stuck_index stuck off (0 N) or on (full thrust) from stuck_from_s"),
        _Field("stuck_index", "int", 0, lo=0, doc="0-based thruster of the stuck fault (0: u1)"),
        _Field("stuck_from_s", "float", 0.0, unit="s", doc="time the thruster gets stuck",
               **_NONNEG),
        _Field("thrust_scale", "vec", None, unit="-", length="nu",
               doc="plant thrust / commanded thrust per thruster (0.9 = 10 % weak)", **_NONNEG),
        _Field("mass_scale", "vec", None, unit="-", length="nbodies",
               doc="plant masses / model masses per body", **_POS),
        _Field("stiffness_scale", "vec", None, unit="-", length="nlinks", kinds=("chain",),
               doc="plant / model link stiffness", **_NONNEG),
        _Field("damping_scale", "vec", None, unit="-", length="nlinks", kinds=("chain",),
               doc="plant / model link damping", **_NONNEG),
        _Field("noise_std", "vec", None, unit="m, m/s", length="nx",
               doc="standard deviation of additive Gaussian measurement noise per state",
               **_NONNEG),
        _Field("noise_seed", "int", 0, lo=0, hi=2**63 - 1, doc="seed of the measurement noise"),
        _Field("measurement_delay_samples", "int", 0, lo=0, hi=100_000,
               doc="the controller sees the state of this many samples ago"),
        _Field("actuation_delay_samples", "int", 0, lo=0, hi=100_000,
               doc="forces act this many samples after they are commanded"),
    ),
}

_SECTION_DOC = {
    "scenario": "identity",
    "model": "plant and prediction model (SPEC 2)",
    "task": "initial and target states (SPEC 6, 7c)",
    "cost": "weights of L and phi (SPEC 4, eq. 19-20)",
    "bounds": "input box of eq. 21",
    "solver": "C/GMRES settings (SPEC 5)",
    "horizon": "horizon law",
    "actuator": "what turns u_mpc into forces (SPEC 3)",
    "plant": "simulated plant (RK4, inputs held over each sample)",
    "simulation": "closed loop",
    "supervisor": "solver health checks and fallback (spacempc.solver.supervisor)",
    "faults": "faults injected in the plant, not in the controller's model (spacempc.sim.faults)",
}


# ----------------------------------------------------------------------------------------------
# The validated scenario
# ----------------------------------------------------------------------------------------------

Vec = tuple[float, ...]


@dataclass(frozen=True)
class ScenarioInfo:
    name: str
    description: str = ""


@dataclass(frozen=True)
class RigidModel:
    """Rigid stack (eq. 2-3): one body of mass ``mass_kg``."""

    mass_kg: float
    passive_index: int = 0
    kind: str = "rigid"


@dataclass(frozen=True)
class ChainModel:
    """Three-body chain (eq. 6-11 with natural length, SPEC 2.2)."""

    masses_kg: Vec
    stiffness_N_per_m: Vec
    damping_Ns_per_m: Vec
    rest_length_m: float
    passive_index: int = 1
    kind: str = "chain"


@dataclass(frozen=True)
class Task:
    x0: Vec
    x_target: Vec
    settle_band: float = 0.02
    gap_m: float | None = None  # chain only


@dataclass(frozen=True)
class Cost:
    Q: Vec
    R: Vec
    r_dummy: Vec
    g1: float
    S_f: Vec
    w_gap: float | None = None  # chain only
    input_mode: str = "pair"
    w_opposing: float = 0.0
    w_fuel: float = 0.0
    fuel_eps_N: float = 1.0
    v_cruise_m_per_s: float = 0.0
    cruise_tau_s: float = 5.0
    huber_m: float = 0.0


@dataclass(frozen=True)
class Bounds:
    u_min_N: Vec
    u_max_N: Vec


@dataclass(frozen=True)
class Solver:
    kind: str
    N: int
    kmax: int
    zeta: float | str  # a number or "1/dt"
    h: float
    shooting: str
    derivatives: str
    input_timing: str
    newton_tol: float
    newton_maxiter: int


@dataclass(frozen=True)
class HorizonSpec:
    T_f_s: float
    alpha_per_s: float


@dataclass(frozen=True)
class Actuator:
    kind: str
    u_max_N: float
    deadband_N: float
    off_N: float = 2.5
    pwpf_gain: float = 4.5
    pwpf_tau_s: float = 2.0
    pwpf_on: float = 0.45
    pwpf_off: float = 0.15
    pwm_slots: int = 10
    min_on_s: float = 0.0
    min_off_s: float = 0.0
    isp_s: float = 220.0


@dataclass(frozen=True)
class Plant:
    substeps: int


@dataclass(frozen=True)
class Simulation:
    dt_s: float
    duration_s: float


@dataclass(frozen=True)
class SupervisorSpec:
    """The [supervisor] section (see :class:`spacempc.solver.supervisor.Supervisor`)."""

    enabled: bool
    policy: str
    residual_limit: float
    value_limit: float
    hold_max_samples: int
    check_costates: bool
    reinit: bool
    check_curvature: bool
    curvature_patience: int
    curvature_fraction: float


@dataclass(frozen=True)
class Faults:
    """The [faults] section (see :mod:`spacempc.sim.faults`); the defaults inject nothing."""

    stuck: str
    stuck_index: int
    stuck_from_s: float
    thrust_scale: Vec
    mass_scale: Vec
    noise_std: Vec
    noise_seed: int
    measurement_delay_samples: int
    actuation_delay_samples: int
    stiffness_scale: Vec | None = None  # chain only
    damping_scale: Vec | None = None  # chain only

    @property
    def active(self) -> bool:
        """True if any fault changes the plant or the measurement."""
        ones = lambda v: v is None or all(e == 1.0 for e in v)  # noqa: E731
        return (self.stuck != "none" or not ones(self.thrust_scale) or not ones(self.mass_scale)
                or not ones(self.stiffness_scale) or not ones(self.damping_scale)
                or any(e != 0.0 for e in self.noise_std) or self.measurement_delay_samples > 0
                or self.actuation_delay_samples > 0)


_SECTION_CLASSES = {
    "scenario": ScenarioInfo,
    "task": Task,
    "cost": Cost,
    "bounds": Bounds,
    "solver": Solver,
    "horizon": HorizonSpec,
    "actuator": Actuator,
    "plant": Plant,
    "simulation": Simulation,
    "supervisor": SupervisorSpec,
    "faults": Faults,
}
_MODEL_CLASSES = {"rigid": RigidModel, "chain": ChainModel}


@dataclass(frozen=True)
class Scenario:
    """A complete, validated, immutable scenario. Build one with :func:`load`/:func:`loads`/
    :func:`from_dict`; turn it into objects with :func:`build`, or run it with
    :func:`run_scenario`."""

    scenario: ScenarioInfo
    model: RigidModel | ChainModel
    task: Task
    cost: Cost
    bounds: Bounds
    solver: Solver
    horizon: HorizonSpec
    actuator: Actuator
    plant: Plant
    simulation: Simulation
    supervisor: SupervisorSpec
    faults: Faults
    source: str | None = field(default=None, compare=False, repr=False)
    overridden: frozenset[str] = field(default=frozenset(), compare=False, repr=False)

    def source_of(self, key: str) -> str | None:
        """``"--set"`` if ``key`` was given by an override, else the file / built-in name."""
        return "--set" if key in self.overridden else self.source

    # -- derived values ---------------------------------------------------------------------
    @property
    def name(self) -> str:
        return self.scenario.name

    @property
    def kind(self) -> ModelKind:
        """The :class:`ModelKind` of the model (sizes, names)."""
        return MODEL_KINDS[self.model.kind]

    @property
    def zeta(self) -> float:
        """The continuation gain as a number (``"1/dt"`` resolved)."""
        z = self.solver.zeta
        return 1.0 / self.simulation.dt_s if isinstance(z, str) else float(z)

    @property
    def passive_position_index(self) -> int:
        """Index in x of the objective body's position."""
        return self.kind.position_index(self.model.passive_index)

    # -- serialisation ----------------------------------------------------------------------
    def to_dict(self) -> dict[str, dict[str, Any]]:
        """Plain nested dict (TOML types only: str, int, float, list of float), every key
        present that applies to the model kind, defaults filled. ``from_dict`` of it is equal."""
        out: dict[str, dict[str, Any]] = {}
        kind = self.model.kind
        for section, fields in _SCHEMA.items():
            obj = getattr(self, section)
            sec: dict[str, Any] = {}
            for f in fields:
                if not f.applies(kind):
                    continue
                value = getattr(obj, f.name)
                if isinstance(value, tuple):
                    value = list(value)
                sec[f.name] = value
            out[section] = sec
        return out

    def to_toml(self, *, comments: bool = True) -> str:
        """The fully resolved scenario as TOML text, with a unit/doc comment per key."""
        return _dump_toml(self.to_dict(), comments=comments, kind=self.model.kind)

    def with_overrides(self, overrides: Iterable[str]) -> "Scenario":
        """A new scenario with ``section.key=value`` overrides applied (see :func:`apply_overrides`)."""
        overrides = list(overrides)
        data = apply_overrides(self.to_dict(), overrides)
        return from_dict(data, source=self.source,
                         overridden=self.overridden | _override_keys(overrides))

    def replace(self, **sections: Mapping[str, Any]) -> "Scenario":
        """A new scenario with some keys changed, e.g. ``s.replace(solver={"N": 100})``."""
        data = self.to_dict()
        for section, values in sections.items():
            if section not in data:
                raise ScenarioError(f"unknown section{_suggest(section, data)}", key=section)
            if not isinstance(values, Mapping):
                raise ScenarioError(f"expected a mapping of keys, got {_show(values)}", key=section)
            data[section].update(values)
        return from_dict(data, source=self.source)


# ----------------------------------------------------------------------------------------------
# Loading
# ----------------------------------------------------------------------------------------------

_PACKAGE_SCENARIOS = "spacempc.scenarios"


def _builtin_dir():
    return resources.files("spacempc").joinpath("scenarios")


def list_builtin() -> list[str]:
    """Names of the built-in scenarios, sorted."""
    try:
        entries = list(_builtin_dir().iterdir())
    except (FileNotFoundError, NotADirectoryError):  # pragma: no cover - broken install
        return []
    return sorted(e.name[: -len(".toml")] for e in entries if e.name.endswith(".toml"))


def builtin_path(name: str):
    """The package resource of built-in scenario ``name`` (a Traversable)."""
    names = list_builtin()
    if name not in names:
        raise ScenarioError(
            f"unknown built-in scenario {name!r}{_suggest(name, names)}; built-ins: "
            f"{', '.join(names) or 'none'}; or give a path to a .toml file",
            key=None,
        )
    return _builtin_dir().joinpath(f"{name}.toml")


def _looks_like_path(s: str) -> bool:
    return s.endswith(".toml") or os.sep in s or (os.altsep is not None and os.altsep in s)


def load(name_or_path: str | os.PathLike, overrides: Iterable[str] = ()) -> Scenario:
    """Load a built-in scenario by name or a scenario file by path, apply ``overrides``
    (``"section.key=value"`` strings), validate, and return a :class:`Scenario`."""
    overrides = list(overrides)
    if isinstance(name_or_path, os.PathLike) or _looks_like_path(str(name_or_path)):
        path = Path(name_or_path)
        source = str(path)
        try:
            raw = path.read_bytes()
        except FileNotFoundError:
            raise ScenarioError("no such scenario file", source=source) from None
        except IsADirectoryError:
            raise ScenarioError("is a directory, expected a .toml file", source=source) from None
        except OSError as e:
            raise ScenarioError(f"cannot read: {e.strerror or e}", source=source) from None
        default_name = path.stem
    elif Path(str(name_or_path)).is_file() and str(name_or_path) not in list_builtin():
        return load(Path(str(name_or_path)), overrides)
    else:
        name = str(name_or_path)
        res = builtin_path(name)
        source = f"{name} (built-in)"
        raw = res.read_bytes()
        default_name = name
    data = _parse_toml_bytes(raw, source)
    return _finish(data, source, default_name, overrides)


def loads(text: str, overrides: Iterable[str] = (), *, source: str = "<string>",
          name: str = "scenario") -> Scenario:
    """Like :func:`load`, from TOML text."""
    if not isinstance(text, str):
        raise ScenarioError(f"expected TOML text (str), got {type(text).__name__}", source=source)
    data = _parse_toml_text(text, source)
    return _finish(data, source, name, list(overrides))


def from_dict(data: Mapping[str, Any], overrides: Iterable[str] = (), *, source: str | None = None,
              name: str = "scenario", overridden: Iterable[str] = ()) -> Scenario:
    """Validate an already parsed mapping (TOML shape) into a :class:`Scenario`."""
    if not isinstance(data, Mapping):
        raise ScenarioError(f"expected a mapping of sections, got {_show(data)}", source=source)
    overrides = list(overrides)
    if overrides:
        data = apply_overrides(data, overrides)
    keys = set(overridden) | _override_keys(overrides)
    try:
        out = _validate(data, default_name=name, source=source)
        return dataclasses.replace(out, source=source, overridden=frozenset(keys))
    except ScenarioError as e:
        if e.key and any(e.key == k or e.key.startswith(k + ".") or k.startswith(e.key + ".")
                         for k in keys):
            raise e.with_source("--set") from None
        raise e.with_source(source) from None


def _finish(data, source, default_name, overrides) -> Scenario:
    data = apply_overrides(data, overrides) if overrides else data
    return from_dict(data, source=source, name=default_name, overridden=_override_keys(overrides))


def _parse_toml_bytes(raw: bytes, source: str) -> dict:
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ScenarioError(f"not UTF-8 text (byte {e.start})", source=source) from None
    return _parse_toml_text(text, source)


def _parse_toml_text(text: str, source: str) -> dict:
    try:
        return tomllib.loads(text)
    except ValueError as e:  # TOMLDecodeError carries "(at line L, column C)"
        raise ScenarioError(f"invalid TOML: {e}", source=source) from None


# ----------------------------------------------------------------------------------------------
# Overrides
# ----------------------------------------------------------------------------------------------

_KEY_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_\-]*(\.[A-Za-z_][A-Za-z0-9_\-]*)+")
_BARE_RE = re.compile(r"[^\s\"'\[\]{},=#]+")


def parse_override(item: str) -> tuple[str, Any]:
    """Split ``"section.key=value"`` into the dotted key and the parsed value.

    The value is a TOML literal (``1e-6``, ``[1, 2]``, ``"text"``, ``true``); a bare word
    without spaces, quotes, brackets, commas, ``=`` or ``#`` (``ideal``, ``1/dt``) is a string.
    """
    if not isinstance(item, str):
        raise ScenarioError(f"expected a string KEY=VALUE, got {_show(item)}", source="--set")
    if "=" not in item:
        raise ScenarioError(f"expected KEY=VALUE (e.g. solver.N=100), got {_clip(item)!r}", source="--set")
    key, value = item.split("=", 1)
    key = key.strip()
    value = value.strip()
    if not _KEY_RE.fullmatch(key):
        raise ScenarioError(
            f"expected a dotted key section.key (e.g. solver.N), got {_clip(key)!r}", source="--set"
        )
    if value == "":
        raise ScenarioError("missing value after '='", key=key, source="--set")
    try:
        parsed = tomllib.loads(f"v = {value}")
        if set(parsed) != {"v"}:
            raise tomllib.TOMLDecodeError("trailing text")
        return key, parsed["v"]
    except ValueError:  # TOMLDecodeError, or an integer beyond Python's digit limit
        pass
    if _BARE_RE.fullmatch(value):
        return key, value
    raise ScenarioError(
        f"cannot parse value {_clip(value)!r} as a TOML literal (numbers 1e-6, lists [1, 2], "
        f'strings "text")',
        key=key,
        source="--set",
    )


def _override_keys(overrides: Iterable[str]) -> set[str]:
    keys = set()
    for item in overrides:
        if isinstance(item, str) and "=" in item:
            keys.add(item.split("=", 1)[0].strip())
    return keys


def apply_overrides(data: Mapping[str, Any], overrides: Iterable[str]) -> dict[str, Any]:
    """Return a deep copy of ``data`` with each ``"a.b=value"`` override set.

    Only the syntax is checked here (and that the path goes through tables); whether the key
    exists and the value fits is checked by validation, which names the key.
    """
    if isinstance(overrides, str):
        overrides = [overrides]
    out = _deepcopy(data)
    for item in overrides:
        key, value = parse_override(item)
        parts = key.split(".")
        node = out
        for i, part in enumerate(parts[:-1]):
            nxt = node.get(part)
            if nxt is None:
                nxt = node[part] = {}
            elif not isinstance(nxt, dict):
                raise ScenarioError(
                    f"{'.'.join(parts[: i + 1])!r} is a value, not a section",
                    key=key,
                    source="--set",
                )
            node = nxt
        node[parts[-1]] = value
    return out


def _deepcopy(data):
    if isinstance(data, Mapping):
        return {k: _deepcopy(v) for k, v in data.items()}
    if isinstance(data, (list, tuple)):
        return [_deepcopy(v) for v in data]
    return data


# ----------------------------------------------------------------------------------------------
# Validation
# ----------------------------------------------------------------------------------------------


def _suggest(word: str, candidates: Iterable[str]) -> str:
    close = difflib.get_close_matches(str(word), list(candidates), n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _show(value: Any) -> str:
    """Short description of a given value for messages."""
    if isinstance(value, bool):
        return f"boolean {str(value).lower()}"
    if isinstance(value, str):
        return f"string {_clip(value)!r}"
    if isinstance(value, float):
        return _fmt_float(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, Mapping):
        return "a table"
    if isinstance(value, (list, tuple)):
        text = "[" + ", ".join(_show(v) if not isinstance(v, str) else repr(v) for v in value) + "]"
        return text if len(text) <= 80 else text[:77] + "...]"
    return f"{type(value).__name__} {value!s}"


def _clip(text: str, n: int = 60) -> str:
    return text if len(text) <= n else text[: n - 3] + "..."


def _fmt_float(v: float) -> str:
    if math.isnan(v):
        return "nan"
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return repr(v)


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _to_float(v: Any, key: str, what: str = "") -> float:
    try:
        return float(v)
    except OverflowError:
        raise ScenarioError(f"{what}expected a finite number, got an integer beyond the float "
                            "range", key=key) from None


def _check_scalar(f: _Field, key: str, v: Any) -> float:
    if not _is_number(v):
        raise ScenarioError(f"expected {f.expected()}, got {_show(v)}", key=key)
    given, v = v, _to_float(v, key)
    if not math.isfinite(v):
        raise ScenarioError(f"expected a finite number, got {_fmt_float(v)}", key=key)
    _check_range(f, key, v, given)
    return v


def _check_range(f: _Field, key: str, v: float, given: Any) -> None:
    bad = (
        (f.lo is not None and (v <= f.lo if f.lo_strict else v < f.lo))
        or (f.hi is not None and (v >= f.hi if f.hi_strict else v > f.hi))
    )
    if bad:
        raise ScenarioError(f"expected {f.expected()}, got {_show(given)}", key=key)


def _check_value(f: _Field, key: str, v: Any, kind: ModelKind | None) -> Any:
    if f.type == "float":
        return _check_scalar(f, key, v)
    if f.type == "int":
        if isinstance(v, bool) or not isinstance(v, int):
            if isinstance(v, float) and math.isfinite(v) and v.is_integer():
                raise ScenarioError(f"expected {f.expected()}, got {_show(v)} (write {int(v)})",
                                    key=key)
            raise ScenarioError(f"expected {f.expected()}, got {_show(v)}", key=key)
        _check_range(f, key, v, v)
        return int(v)
    if f.type == "bool":
        if not isinstance(v, bool):
            raise ScenarioError(f"expected {f.expected()}, got {_show(v)}", key=key)
        return v
    if f.type == "str":
        if not isinstance(v, str):
            raise ScenarioError(f"expected {f.expected()}, got {_show(v)}", key=key)
        if f.choices is not None and v not in f.choices:
            raise ScenarioError(
                f"expected {f.expected()}, got {_clip(v)!r}{_suggest(v, f.choices)}", key=key
            )
        return v
    if f.type == "zeta":
        if isinstance(v, str):
            if v.replace(" ", "") != "1/dt":
                raise ScenarioError(f"expected {f.expected()}, got {_show(v)}", key=key)
            return "1/dt"
        return _check_scalar(f, key, v)
    if f.type == "vec":
        if not isinstance(v, (list, tuple)):
            raise ScenarioError(f"expected {f.expected()}, got {_show(v)}", key=key)
        n = kind.length(f.length) if (kind is not None and f.length) else None
        if n is not None and len(v) != n:
            what = {"nx": "states", "nu": "inputs", "nbodies": "bodies", "nlinks": "links"}[f.length]
            raise ScenarioError(
                f"expected {n} values (model {kind.name!r} has {n} {what}), "
                f"got {len(v)}: {_show(v)}",
                key=key,
            )
        out = []
        for i, e in enumerate(v):
            if not _is_number(e):
                raise ScenarioError(f"element {i}: expected a number, got {_show(e)}", key=key)
            e = _to_float(e, key, f"element {i}: ")
            if not math.isfinite(e):
                raise ScenarioError(f"element {i}: expected a finite number, got {_fmt_float(e)}",
                                    key=key)
            if (f.lo is not None and (e <= f.lo if f.lo_strict else e < f.lo)) or (
                f.hi is not None and (e >= f.hi if f.hi_strict else e > f.hi)
            ):
                raise ScenarioError(f"element {i}: expected {f.expected()}, got {_show(v)}",
                                    key=key)
            out.append(e)
        return tuple(out)
    raise AssertionError(f.type)  # pragma: no cover


def _validate_section(section: str, raw: Any, kind: ModelKind | None) -> dict[str, Any]:
    """Check one section's keys and values; return them with defaults filled."""
    if raw is None:
        raw = {}
    if not isinstance(raw, Mapping):
        raise ScenarioError(f"expected a [{section}] table, got {_show(raw)}", key=section)
    fields = _SCHEMA[section]
    kind_name = kind.name if kind else None
    allowed = {f.name: f for f in fields if kind_name is None or f.applies(kind_name)}
    for k in raw:
        if k not in allowed:
            key = f"{section}.{k}"
            other = next((f for f in fields if f.name == k), None)
            if other is not None:  # exists, but for another model kind
                raise ScenarioError(
                    f"not a key of model.kind = {kind_name!r} (only for "
                    f"{', '.join(repr(x) for x in other.kinds)}){_suggest(k, allowed)}",
                    key=key,
                )
            raise ScenarioError(
                f"unknown key{_suggest(k, allowed)}; keys of [{section}]: {', '.join(allowed)}",
                key=key,
            )
    out: dict[str, Any] = {}
    for name, f in allowed.items():
        key = f"{section}.{name}"
        if name in raw:
            out[name] = _check_value(f, key, raw[name], kind)
        elif f.default is _REQUIRED:
            raise ScenarioError(f"missing; expected {f.expected()}", key=key)
        else:
            out[name] = f.default
    return out


def _validate(data: Mapping[str, Any], *, default_name: str, source: str | None) -> Scenario:
    for section in data:
        if section not in _SCHEMA:
            raise ScenarioError(
                f"unknown section [{section}]{_suggest(section, _SCHEMA)}; sections: "
                f"{', '.join(_SCHEMA)}",
                key=str(section),
            )
    # model first: it fixes the sizes of every vector
    model_raw = data.get("model")
    if model_raw is None:
        raise ScenarioError("missing section [model]", key="model")
    if not isinstance(model_raw, Mapping):
        raise ScenarioError(f"expected a [model] table, got {_show(model_raw)}", key="model")
    if "kind" not in model_raw:
        raise ScenarioError(f"missing; expected one of {', '.join(map(repr, MODEL_KINDS))}",
                            key="model.kind")
    kind_field = _SCHEMA["model"][0]
    kind = MODEL_KINDS[_check_value(kind_field, "model.kind", model_raw["kind"], None)]

    sections = {s: _validate_section(s, data.get(s), kind) for s in _SCHEMA}

    # defaults that depend on the model
    info = sections["scenario"]
    if info["name"] is None:
        info["name"] = default_name
    if not info["name"]:
        raise ScenarioError("expected a non-empty string, got ''", key="scenario.name")
    model = sections["model"]
    if model["passive_index"] is None:
        model["passive_index"] = kind.default_passive_index
    if model["passive_index"] >= kind.n_bodies:
        raise ScenarioError(
            f"expected a body index 0..{kind.n_bodies - 1} (model {kind.name!r} has "
            f"{kind.n_bodies} bodies), got {model['passive_index']}",
            key="model.passive_index",
        )
    cost = sections["cost"]
    if cost["S_f"] is None:
        cost["S_f"] = (0.0,) * kind.nx
    faults = sections["faults"]
    for name, n, fill in (("thrust_scale", kind.nu, 1.0), ("mass_scale", kind.n_bodies, 1.0),
                          ("stiffness_scale", kind.n_links, 1.0),
                          ("damping_scale", kind.n_links, 1.0), ("noise_std", kind.nx, 0.0)):
        if name in faults and faults[name] is None:
            faults[name] = (fill,) * n
    if faults["stuck_index"] >= kind.nu:
        raise ScenarioError(
            f"expected a thruster index 0..{kind.nu - 1} (model {kind.name!r} has {kind.nu} "
            f"inputs), got {faults['stuck_index']}",
            key="faults.stuck_index",
        )

    # cross-field checks
    b = sections["bounds"]
    for i, (lo, hi) in enumerate(zip(b["u_min_N"], b["u_max_N"])):
        if not lo < hi:
            raise ScenarioError(
                f"element {i}: expected u_min_N < u_max_N, got u_min_N[{i}] = {_num(lo)} N "
                f">= u_max_N[{i}] = {_num(hi)} N",
                key="bounds.u_min_N",
            )
    act = sections["actuator"]
    if act["deadband_N"] > act["u_max_N"]:
        raise ScenarioError(
            f"expected a deadband <= actuator.u_max_N = {_num(act['u_max_N'])} N "
            f"(the thrusters would never fire), got {_num(act['deadband_N'])}",
            key="actuator.deadband_N",
        )
    if act["kind"] == "schmitt" and act["off_N"] > act["deadband_N"]:
        raise ScenarioError(
            f"expected a switch-off level <= actuator.deadband_N = {_num(act['deadband_N'])} N "
            f"(the switch-on level), got {_num(act['off_N'])}",
            key="actuator.off_N",
        )
    if act["pwpf_off"] >= act["pwpf_on"]:
        raise ScenarioError(
            f"expected a switch-off level < actuator.pwpf_on = {_num(act['pwpf_on'])}, "
            f"got {_num(act['pwpf_off'])}",
            key="actuator.pwpf_off",
        )
    if cost["input_mode"] == "signed" and cost["w_opposing"] > 0:
        raise ScenarioError(
            "expected 0 with cost.input_mode = 'signed' (one signed input has no opposing pair), "
            f"got {_num(cost['w_opposing'])}",
            key="cost.w_opposing",
        )
    sim = sections["simulation"]
    if sim["duration_s"] < sim["dt_s"]:
        raise ScenarioError(
            f"expected at least one sample (>= simulation.dt_s = {_num(sim['dt_s'])} s), "
            f"got {_num(sim['duration_s'])}",
            key="simulation.duration_s",
        )

    objs = {s: _SECTION_CLASSES[s](**v) for s, v in sections.items() if s != "model"}
    objs["model"] = _MODEL_CLASSES[kind.name](**sections["model"])
    return Scenario(**objs, source=source)


# ----------------------------------------------------------------------------------------------
# TOML output
# ----------------------------------------------------------------------------------------------


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        text = repr(v)
        return text if any(c in text for c in ".en") else text + ".0"
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(e) for e in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")  # pragma: no cover


def _dump_toml(data: Mapping[str, Mapping[str, Any]], *, comments: bool, kind: str) -> str:
    lines = []
    if comments:
        lines += [
            "# spacempc scenario, fully resolved (every default filled in).",
            "# Load it with `spacempc run FILE.toml` or spacempc.scenario.load(path).",
            "",
        ]
    for section, values in data.items():
        head = f"[{section}]"
        if comments and section in _SECTION_DOC:
            head += f"  # {_SECTION_DOC[section]}"
        lines.append(head)
        fields = {f.name: f for f in _SCHEMA.get(section, ())}
        width = min(40, max((len(f"{k} = {_toml_value(v)}") for k, v in values.items()), default=0))
        for k, v in values.items():
            text = f"{k} = {_toml_value(v)}"
            f = fields.get(k)
            if comments and f is not None:
                note = f.doc
                if f.unit:
                    note = f"[{f.unit}] {note}"
                text = f"{text.ljust(width)}  # {note}"
            lines.append(text)
        lines.append("")
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------
# Building objects from a scenario
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Built:
    """Everything one closed-loop run needs, built from a :class:`Scenario` by :func:`build`."""

    scenario: Scenario
    ocp: Any  # spacempc.ocp.OCP
    controller: Any  # spacempc.solver.CGMRES
    plant: Any  # spacempc.sim.plant.RK4Plant
    actuator: Any  # spacempc.sim.actuators.Actuator
    x0: Any  # (nx,) float64
    x_target: Any  # (nx,) float64
    duration_s: float
    dt_s: float
    task: Any  # spacempc.sim.result.Task: what metrics() measures

    @property
    def meta(self) -> dict[str, Any]:
        """Copied into ``result.meta`` by :meth:`simulate`."""
        s = self.scenario
        meta = {"scenario": s.name, "model": s.model.kind, "description": s.scenario.description}
        if s.task.gap_m is not None:
            meta["nominal_gap_m"] = s.task.gap_m
        meta["isp_s"] = s.actuator.isp_s
        return meta

    def simulate(self):
        """Run the closed loop once and return the :class:`~spacempc.sim.result.Result`."""
        from spacempc.sim.simulate import simulate

        return simulate(
            self.controller, self.plant, self.actuator, self.x0.copy(), self.duration_s,
            x_target=self.x_target.copy(), meta=self.meta,
        )


def build_ocp(scenario: Scenario, *, plant: bool = False):
    """The symbolic :class:`~spacempc.ocp.OCP` of the scenario's model and cost (``plant``: the
    paper's two-thruster model without remedy terms, what the simulated plant integrates)."""
    from spacempc import models

    s = scenario
    remedies = {} if plant else dict(
        w_opposing=s.cost.w_opposing, w_fuel=s.cost.w_fuel, fuel_eps_N=s.cost.fuel_eps_N,
        v_cruise=s.cost.v_cruise_m_per_s, cruise_tau_s=s.cost.cruise_tau_s, huber_m=s.cost.huber_m,
        signed_input=s.cost.input_mode == "signed")
    common = dict(
        Q=s.cost.Q,
        R=s.cost.R,
        r_dummy=s.cost.r_dummy,
        g1=s.cost.g1,
        u_min=s.bounds.u_min_N,
        u_max=s.bounds.u_max_N,
        x_target=s.task.x_target,
        S_f=s.cost.S_f,
        **remedies,
    )
    builder = getattr(models, s.kind.builder)
    if s.model.kind == "rigid":
        kwargs = dict(mass_kg=s.model.mass_kg, **common)
    else:
        kwargs = dict(
            masses_kg=s.model.masses_kg,
            stiffness=s.model.stiffness_N_per_m,
            damping=s.model.damping_Ns_per_m,
            rest_length_m=s.model.rest_length_m,
            w_gap=s.cost.w_gap,
            gap_m=s.task.gap_m,
            **common,
        )
    try:
        return builder(**kwargs)
    except ScenarioError:
        raise
    except (ValueError, TypeError) as e:
        raise ScenarioError(f"the {s.model.kind!r} model rejected the scenario: {e}",
                            key="model", source=s.source) from e


def build_settings(scenario: Scenario):
    """:class:`~spacempc.settings.SolverSettings` from the [solver] and [simulation] sections."""
    from spacempc.settings import SolverSettings

    s = scenario.solver
    return SolverSettings(
        dt=scenario.simulation.dt_s,
        N=s.N,
        kmax=s.kmax,
        zeta=None if isinstance(s.zeta, str) else s.zeta,  # None: 1/dt
        h=s.h,
        newton_tol=s.newton_tol,
        newton_maxiter=s.newton_maxiter,
        shooting=s.shooting,
        derivatives=s.derivatives,
        input_timing=s.input_timing,
    )


def build_horizon(scenario: Scenario):
    """:class:`~spacempc.horizon.Horizon` from the [horizon] section."""
    from spacempc.horizon import Horizon

    return Horizon(scenario.horizon.T_f_s, scenario.horizon.alpha_per_s)


def build_controller(scenario: Scenario, ocp=None):
    """The controller named by ``solver.kind`` (``cgmres``: :class:`~spacempc.solver.CGMRES`;
    ``ipopt``: :class:`~spacempc.solver.ipopt.IpoptNMPC`, the exact NMPC of the same OCP),
    wrapped in a :class:`~spacempc.solver.supervisor.Supervisor` when ``supervisor.enabled``."""
    ocp = build_ocp(scenario) if ocp is None else ocp
    if scenario.solver.kind in ("cgmres", "ipopt"):
        from spacempc.solver import CGMRES
        from spacempc.solver.ipopt import IpoptNMPC

        solver_cls = CGMRES if scenario.solver.kind == "cgmres" else IpoptNMPC

        # pass the OCP's own parameter values: compiled kernels are shared by problems of the
        # same structure, whose default values may differ (e.g. two fuel weights)
        params = dict(zip(ocp.param_names, [float(v) for v in ocp.param_defaults])) \
            if hasattr(ocp, "param_defaults") else None
        try:
            ctrl = build_supervisor(scenario, solver_cls(ocp, build_horizon(scenario),
                                                         build_settings(scenario), params=params))
            if scenario.cost.input_mode == "signed":
                from spacempc.sim.actuators import SignedToPair

                ctrl = SignedToPair(ctrl)
            return ctrl
        except NotImplementedError as e:
            key = "solver.shooting" if scenario.solver.shooting != "single" else "solver.derivatives"
            raise ScenarioError(f"not available yet: {e}", key=key,
                                source=scenario.source_of(key)) from e
    raise ScenarioError(f"no controller {scenario.solver.kind!r}", key="solver.kind")  # pragma: no cover


def build_supervisor(scenario: Scenario, controller):
    """``controller`` wrapped in a :class:`~spacempc.solver.supervisor.Supervisor` configured by
    the [supervisor] section, or ``controller`` itself when ``supervisor.enabled = false``."""
    v = scenario.supervisor
    if not v.enabled:
        return controller
    from spacempc.solver.supervisor import Supervisor

    return Supervisor(controller, policy=v.policy, residual_limit=v.residual_limit,
                      value_limit=v.value_limit, hold_max_samples=v.hold_max_samples,
                      check_costates=v.check_costates, reinit=v.reinit,
                      check_curvature=v.check_curvature, curvature_patience=v.curvature_patience,
                      curvature_fraction=v.curvature_fraction)


def build_faults(scenario: Scenario) -> list:
    """The :mod:`spacempc.sim.faults` objects of the [faults] section, in the order the plant applies
    them: actuation delay, thrust error, stuck thruster (inputs); measurement delay, then noise
    (measurements); parameter mismatch. Empty when nothing is injected."""
    from spacempc.sim import faults as fl

    f = scenario.faults
    out: list = []
    if f.actuation_delay_samples:
        out.append(fl.ActuationDelay(f.actuation_delay_samples))
    if any(e != 1.0 for e in f.thrust_scale):
        out.append(fl.ThrustError(f.thrust_scale))
    if f.stuck != "none":
        i = f.stuck_index
        sign = 1.0 if scenario.bounds.u_max_N[i] > 0 else -1.0  # the thruster's push direction
        out.append(fl.StuckThruster(i, f.stuck, t_from_s=f.stuck_from_s,
                                    on_force_N=sign * scenario.actuator.u_max_N))
    if f.measurement_delay_samples:
        out.append(fl.MeasurementDelay(f.measurement_delay_samples))
    if any(e != 0.0 for e in f.noise_std):
        out.append(fl.MeasurementNoise(f.noise_std, seed=f.noise_seed))
    scale: dict[str, float] = {}
    kind = scenario.kind
    names = ["m"] if kind.n_bodies == 1 else [f"m{i + 1}" for i in range(kind.n_bodies)]
    scale.update({n: v for n, v in zip(names, f.mass_scale) if v != 1.0})
    for prefix, values in (("k", f.stiffness_scale), ("c", f.damping_scale)):
        scale.update({f"{prefix}{i + 1}": v for i, v in enumerate(values or ()) if v != 1.0})
    if scale:
        out.append(fl.ParameterMismatch(scale=scale))
    return out


def build_actuator(scenario: Scenario):
    """:class:`~spacempc.sim.actuators.OnOffDeadband` (eq. 4-5, thruster 1 pushes +x, thruster 2
    pushes -x) or :class:`~spacempc.sim.actuators.Ideal`, from the [actuator] section."""
    from spacempc.sim import actuators

    a = scenario.actuator
    if a.kind == "ideal":
        return actuators.Ideal()
    timing = dict(directions=(+1, -1), min_on_s=a.min_on_s, min_off_s=a.min_off_s, isp_s=a.isp_s)
    if a.kind == "schmitt":
        return actuators.Schmitt(u_max=a.u_max_N, on_N=a.deadband_N, off_N=a.off_N, **timing)
    if a.kind == "pwpf":
        return actuators.PWPF(u_max=a.u_max_N, gain=a.pwpf_gain, tau_s=a.pwpf_tau_s, on=a.pwpf_on,
                              off=a.pwpf_off, **timing)
    if a.kind == "pwm":
        return actuators.PWM(u_max=a.u_max_N, substeps=a.pwm_slots, **timing)
    return actuators.OnOffDeadband(u_max=a.u_max_N, deadband=a.deadband_N, **timing)


def build_plant(scenario: Scenario, problem=None):
    """:class:`~spacempc.sim.plant.RK4Plant` of the scenario's model (``problem``: an OCP or an
    already compiled problem, to share the controller's kernels); a
    :class:`~spacempc.sim.faults.FaultyPlant` when the [faults] section injects anything."""
    from spacempc.sim.plant import RK4Plant

    problem = build_ocp(scenario) if problem is None else problem
    faults = build_faults(scenario)
    if faults:
        from spacempc.sim.faults import FaultyPlant

        try:
            return FaultyPlant(problem, faults=faults, substeps=scenario.plant.substeps)
        except (KeyError, ValueError, TypeError) as e:
            raise ScenarioError(f"the plant rejected the faults: {e}", key="faults",
                                source=scenario.source) from e
    return RK4Plant(problem, substeps=scenario.plant.substeps)


def build_task(scenario: Scenario):
    """:class:`~spacempc.sim.result.Task` for the metrics: the objective body's position index,
    target and start, the chain's gap pairs, the settling band."""
    from spacempc.sim.result import Task as MetricsTask

    s = scenario
    i = s.passive_position_index
    gaps: tuple = ()
    if s.model.kind == "chain":
        # x1 - x3 and x3 - x5: neighbouring bodies' positions
        gaps = tuple((2 * b, 2 * (b + 1)) for b in range(s.kind.n_links))
    return MetricsTask(
        passive_index=i,
        target_m=s.task.x_target[i],
        start_m=s.task.x0[i],
        gaps=gaps,
        nominal_gap_m=s.task.gap_m if s.task.gap_m is not None else 1.5,
        band=s.task.settle_band,
    )


def build(scenario: Scenario) -> Built:
    """Turn a scenario into its OCP, controller, plant, actuator and metrics task (nothing is
    run). Raises :class:`ScenarioError` where the library rejects a value validation let
    through."""
    import numpy as np

    if not isinstance(scenario, Scenario):
        raise TypeError(f"build() expects a Scenario, got {type(scenario).__name__}")
    ocp = build_ocp(scenario)
    controller = build_controller(scenario, ocp)
    return Built(
        scenario=scenario,
        ocp=ocp,
        controller=controller,
        plant=build_plant(scenario, build_ocp(scenario, plant=True)
                          if scenario.cost.input_mode == "signed" or scenario.cost.w_opposing
                          or scenario.cost.w_fuel or scenario.cost.v_cruise_m_per_s
                          or scenario.cost.huber_m else getattr(controller, "problem", ocp)),
        actuator=build_actuator(scenario),
        x0=np.asarray(scenario.task.x0, dtype=np.float64),
        x_target=np.asarray(scenario.task.x_target, dtype=np.float64),
        duration_s=scenario.simulation.duration_s,
        dt_s=scenario.simulation.dt_s,
        task=build_task(scenario),
    )


def _as_scenario(s: Scenario | str | os.PathLike, overrides: Iterable[str] = ()) -> Scenario:
    if isinstance(s, Scenario):
        return s.with_overrides(overrides) if overrides else s
    return load(s, overrides)


def run_scenario(scenario: Scenario | str | os.PathLike, overrides: Iterable[str] = ()):
    """Build and run one closed loop; return the :class:`~spacempc.sim.result.Result`
    (``result.metrics(build_task(s))`` gives the task's figures of merit)."""
    return build(_as_scenario(scenario, overrides)).simulate()


# ----------------------------------------------------------------------------------------------
# Writing results, atomically
# ----------------------------------------------------------------------------------------------

_RESULT_MARKERS = ("metrics.json", "summary.json")


def check_output_dir(out_dir: str | os.PathLike) -> Path:
    """Fail early (:class:`OutputError`) if ``out_dir`` cannot receive a result: its parent
    cannot be created or written, it is a file, or it is a non-empty directory that is not a
    previous spacempc result (no ``metrics.json``/``summary.json``) -- a result directory is
    replaced, anything else is never deleted. Returns the absolute path."""
    out = Path(out_dir).expanduser().absolute()
    try:
        if out.exists():
            if not out.is_dir():
                raise OutputError(f"--out {out_dir}: exists and is not a directory")
            entries = list(out.iterdir())
            if entries and not any((out / m).is_file() for m in _RESULT_MARKERS):
                raise OutputError(
                    f"--out {out_dir}: is a non-empty directory that is not a spacempc result; "
                    "refusing to replace it (choose a new or empty directory)"
                )
        parent = out.parent
        for anc in (parent, *parent.parents):
            if anc.exists():
                if not anc.is_dir():
                    raise OutputError(f"--out {out_dir}: {anc} is a file, not a directory")
                break
        parent.mkdir(parents=True, exist_ok=True)
        probe = tempfile.mkdtemp(prefix=f".{out.name}.probe-", dir=parent)  # really writable?
        os.rmdir(probe)
    except OutputError:
        raise
    except PermissionError:
        raise OutputError(f"--out {out_dir}: {out.parent} is not writable") from None
    except OSError as e:
        raise OutputError(f"--out {out_dir}: cannot write in {out.parent}: {e.strerror or e}") from None
    return out


class atomic_output_dir:
    """Context manager: yields a fresh temporary directory next to ``out_dir``; on success it
    replaces ``out_dir`` with it (an earlier result there is removed only once the new one is in
    place), on any exception it is deleted and ``out_dir`` is left untouched.

        with atomic_output_dir("out/direct") as tmp:
            (tmp / "metrics.json").write_text("{}")
    """

    def __init__(self, out_dir: str | os.PathLike):
        self.out = check_output_dir(out_dir)
        self.tmp: Path | None = None

    def __enter__(self) -> Path:
        try:
            self.tmp = Path(tempfile.mkdtemp(prefix=f".{self.out.name}.tmp-", dir=self.out.parent))
        except OSError as e:
            raise OutputError(f"--out {self.out}: cannot create a directory next to it: "
                              f"{e.strerror or e}") from None
        return self.tmp

    def __exit__(self, exc_type, exc, tb) -> bool:
        assert self.tmp is not None
        if exc_type is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)
            return False
        try:
            self._commit()
        except OSError as e:
            shutil.rmtree(self.tmp, ignore_errors=True)
            raise OutputError(f"--out {self.out}: cannot move the result into place: "
                              f"{e.strerror or e}") from None
        return False

    def _commit(self) -> None:
        os.chmod(self.tmp, 0o777 & ~_umask())  # mkdtemp makes it 0700
        out = self.out
        if out.exists() and any(out.iterdir()):
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
            os.rmdir(old)
            os.rename(out, old)
            try:
                os.rename(self.tmp, out)
            except OSError:
                os.rename(old, out)  # put the previous result back
                raise
            shutil.rmtree(old, ignore_errors=True)
        else:
            if out.exists():
                os.rmdir(out)
            os.rename(self.tmp, out)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def save_run(result, built: Built, out_dir: str | os.PathLike, *, figures: bool = True) -> dict:
    """Write one run atomically into ``out_dir`` -- ``trajectory.csv``, ``metrics.json``,
    ``meta.json``, the resolved ``scenario.toml`` and (``figures``) the paper's figures and
    ``||F||`` -- and return the metrics. A failure leaves ``out_dir`` as it was."""
    out = check_output_dir(out_dir)
    extra = {"scenario.toml": built.scenario.to_toml()}
    try:
        result.save(out, task=built.task, extra_files=extra, figures=figures, overwrite=True)
    except OSError as e:
        raise OutputError(f"--out {out_dir}: cannot write the result: {e.strerror or e}") from None
    try:
        os.chmod(out, 0o777 & ~_umask())  # the temporary directory was created 0700
    except OSError:  # pragma: no cover
        pass
    return result.metrics(built.task)


def run_to_dir(scenario: Scenario | str | os.PathLike, out_dir: str | os.PathLike,
               overrides: Iterable[str] = (), *, figures: bool = True) -> dict[str, Any]:
    """``spacempc run``: load, run, and write the result atomically into ``out_dir`` (see
    :func:`save_run`). Returns the metrics."""
    s = _as_scenario(scenario, overrides)
    check_output_dir(out_dir)  # fail before minutes of simulation
    built = build(s)
    result = built.simulate()
    return save_run(result, built, out_dir, figures=figures)


def reproduce(out_dir: str | os.PathLike, overrides: Iterable[str] = (), *,
              scenarios: Sequence[str] = ("direct", "cooperative"),
              figures: bool = True) -> dict[str, dict[str, Any]]:
    """``spacempc reproduce``: run the paper's scenarios into ``out_dir/<name>/`` (figures 3-6
    for ``direct``, 7-10 for ``cooperative``, plus ``||F||``) and write ``out_dir/summary.json``;
    the whole ``out_dir`` is replaced atomically. ``overrides`` apply to every scenario.
    Returns ``{name: metrics}``."""
    overrides = list(overrides)
    loaded = [load(name, overrides) for name in scenarios]  # validate all before running any
    summary: dict[str, dict[str, Any]] = {}
    with atomic_output_dir(out_dir) as tmp:
        for s in loaded:
            built = build(s)
            result = built.simulate()
            summary[s.name] = save_run(result, built, tmp / s.name, figures=figures)
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")
    return summary
