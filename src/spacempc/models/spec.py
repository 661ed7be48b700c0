"""What the rest of spacempc knows about a model: one :class:`ModelSpec` per model module.

A spec says how to build the model's OCP from a scenario, what its ``[model]`` section holds
(a :class:`spacempc.config.fields.Section` with ``kind`` as its tag), its sizes and names, which
body the metrics track, which gaps they watch, which OCP parameters the plant faults scale, and
how its figures are labelled. The configuration, the factories, the metrics, the studies and the
figures read the spec; nothing tests a model's name or state size.

Adding a model is writing one module with a builder and a spec, and registering it
(:func:`register`).

    >>> from spacempc.models import SPECS
    >>> SPECS["chain"].tracked_position_index, SPECS["chain"].gap_pairs
    (2, ((0, 2), (2, 4)))
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

from ..config.fields import Section, key

__all__ = ["ModelSpec", "ModelSection", "SPECS", "register", "spec_of"]


class ModelSection(Section):
    """The ``[model]`` table; each model's section subclasses it with ``kind: Literal[name]``
    (the tag of the discriminated union) and its own parameters."""

    SECTION = "model"
    DOC = "plant and prediction model (SPEC 2)"
    KIND_DOC: ClassVar[str] = "model family"

    kind: str = key(doc=KIND_DOC)
    passive_index: int | None = key(None, ge=0, doc="0-based body tracked by the metrics "
                                    "(rigid: 0; chain: 1, the middle one)")

    @classmethod
    def keys(cls):
        """``kind``, the model's own parameters, then ``passive_index``."""
        keys = super().keys()
        return [k for k in keys if k.name != "passive_index"] + [k for k in keys if k.name == "passive_index"]

    def builder_kwargs(self) -> dict:
        """The builder's keyword arguments from this section's parameters."""
        raise NotImplementedError(f"{type(self).__name__}.builder_kwargs")


@dataclass(frozen=True)
class ModelSpec:
    """One model family.

    Parameters
    ----------
    name : str
        ``model.kind`` in a scenario.
    description : str
        One line (``spacempc list``).
    section : type
        Its ``[model]`` section class (a :class:`~spacempc.config.fields.Section` whose ``kind``
        is ``Literal[name]``, and whose ``builder_kwargs()`` gives the builder its parameters).
    builder : callable
        ``builder(**kwargs) -> OCP``: the model's own parameters (from the section), the shared
        cost and bounds keywords, and :attr:`shared_kwargs`.
    state_names, state_units : tuple of str
        Sizes follow: ``nx = len(state_names)``.
    input_names : tuple of str
    body_names : tuple of str
        One per body; ``body_of_state`` maps each state to one.
    body_of_state : tuple of int
        Body index of each state (labels of the figures).
    position_index : tuple of int
        State index of each body's position (its velocity is the next state).
    input_labels : tuple of str
        Label of each input in the figures (which thruster it is).
    tracked_body : int
        Default ``model.passive_index``: the body the metrics track.
    n_links : int
        Links between bodies (length of the link vectors, e.g. stiffnesses).
    gap_pairs : tuple of (int, int)
        State index pairs whose gap the metrics watch (``max_gap_error_m``).
    shared_kwargs : mapping of str to str
        Builder keyword -> dotted key in a shared section (``{"gap_m": "task.gap_m"}``); those
        keys only exist for this model.
    fault_params : mapping of str to tuple of str
        ``[faults]`` scale key -> OCP parameter names it scales, one per element (an element may
        be a tuple of names, all scaled by it, e.g. a grasp's three stiffnesses).
    figures : tuple of str
        The figures of :mod:`spacempc.plotting` it wants.
    planar : bool
        A planar multibody model (:mod:`spacempc.models.planar`): states ``(q, q')`` with the
        tracked body's ``x, y, theta`` first; metrics measure the planar position and attitude
        errors, the actuator applies ON-OFF only to :attr:`thruster_inputs`.
    thruster_inputs : tuple of int, optional
        Inputs that are thrusters (one-way, ``[0, u_max]``: modulated by the actuator, counted
        in impulse and firings); None: every input (the 1-D models' +x / -x pair).
    separation_pairs : tuple of (int, int, int, int)
        ``(ix_a, iy_a, ix_b, iy_b)`` state indices of two points whose distance the metrics watch
        (``min_separation_m``).
    owns : tuple of str
        More dotted keys of shared sections (declared ``models=True``) that this model has
        without passing them to its builder (e.g. the planar metrics' tolerances).
    """

    name: str
    description: str
    section: type
    builder: Callable[..., Any]
    state_names: tuple[str, ...]
    state_units: tuple[str, ...]
    input_names: tuple[str, ...]
    body_names: tuple[str, ...]
    body_of_state: tuple[int, ...]
    position_index: tuple[int, ...]
    input_labels: tuple[str, ...]
    tracked_body: int = 0
    n_links: int = 0
    gap_pairs: tuple[tuple[int, int], ...] = ()
    shared_kwargs: Mapping[str, str] = field(default_factory=dict)
    fault_params: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    figures: tuple[str, ...] = ("positions", "velocities", "u_mpc", "actuator", "residual")
    planar: bool = False
    thruster_inputs: tuple[int, ...] | None = None
    separation_pairs: tuple[tuple[int, int, int, int], ...] = ()
    owns: tuple[str, ...] = ()

    def __post_init__(self):
        n = len(self.state_names)
        for what, seq, size in (("state_units", self.state_units, n), ("body_of_state", self.body_of_state, n),
                                ("position_index", self.position_index, len(self.body_names)),
                                ("input_labels", self.input_labels, len(self.input_names))):
            if len(seq) != size:
                raise ValueError(f"ModelSpec {self.name!r}: {what}: expected {size} entries, got {len(seq)}")
        if not 0 <= self.tracked_body < len(self.body_names):
            raise ValueError(f"ModelSpec {self.name!r}: tracked_body: expected 0..{len(self.body_names) - 1}")
        if any(not (0 <= i < n and 0 <= j < n) for i, j in self.gap_pairs):
            raise ValueError(f"ModelSpec {self.name!r}: gap_pairs: expected state indices < {n}")
        sizes = {"mass_scale": len(self.body_names), "inertia_scale": len(self.body_names),
                 "stiffness_scale": self.n_links,
                 "damping_scale": self.n_links}
        for group, names in self.fault_params.items():
            if group in sizes and len(names) != sizes[group]:
                raise ValueError(f"ModelSpec {self.name!r}: fault_params[{group!r}]: expected "
                                 f"{sizes[group]} parameter names, got {len(names)}")

    # -- sizes ----------------------------------------------------------------------------------
    @property
    def nx(self) -> int:
        return len(self.state_names)

    @property
    def nu(self) -> int:
        return len(self.input_names)

    @property
    def n_bodies(self) -> int:
        return len(self.body_names)

    def length(self, token: str) -> int:
        """Size named by a key's ``length`` (``"nx"``, ``"nu"``, ``"nbodies"``, ``"nlinks"``)."""
        return {"nx": self.nx, "nu": self.nu, "nbodies": self.n_bodies, "nlinks": self.n_links}[token]

    @property
    def owned_keys(self) -> frozenset[str]:
        """Dotted keys of shared sections that this model has (its shared builder keywords and
        fault scales); a key declared ``models=True`` applies only to the models owning it."""
        return (frozenset(self.shared_kwargs.values()) | frozenset(f"faults.{k}" for k in self.fault_params)
                | frozenset(self.owns))

    @property
    def tracked_position_index(self) -> int:
        """State index of the tracked body's position."""
        return self.position_index[self.tracked_body]

    def state_labels(self) -> list[str]:
        """The body each state belongs to (figure legends)."""
        return [self.body_names[b] for b in self.body_of_state]


#: Registered models by ``model.kind``.
SPECS: dict[str, ModelSpec] = {}


def register(spec: ModelSpec) -> ModelSpec:
    """Add ``spec`` to :data:`SPECS` (the scenario's ``model.kind`` choices); returns it."""
    if not isinstance(spec, ModelSpec):
        raise TypeError(f"register: expected a ModelSpec, got {type(spec).__name__}")
    if spec.name in SPECS and SPECS[spec.name] is not spec:
        raise ValueError(f"register: a model {spec.name!r} is already registered")
    SPECS[spec.name] = spec
    return spec


def spec_of(name: str | None) -> ModelSpec | None:
    """The registered spec called ``name``, or None (a result from elsewhere)."""
    return SPECS.get(name) if isinstance(name, str) else None
