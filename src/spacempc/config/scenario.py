"""The validated scenario: one pydantic model over the sections, ``model`` a discriminated union
on ``model.kind`` built from the registered model specs; model-dependent defaults and the
cross-field rules live here, once."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Annotated, Any, Union

from pydantic import (BaseModel, ConfigDict, Discriminator, PrivateAttr, Tag, ValidationInfo,
                      model_validator)

from spacempc.models.spec import SPECS, ModelSection, ModelSpec

from .errors import ScenarioError, num, suggest
from .fields import KeySpec, Section
from .sections import (ActuatorSection, BoundsSection, CostSection, FaultsSection, HorizonSection, PlantSection, ScenarioSection, SimulationSection,
                       SolverSection, SupervisorSection, TaskSection)

__all__ = ["Scenario", "SECTIONS", "section_keys", "all_keys", "MODEL_SECTIONS"]

#: The ``[model]`` section class of each registered model.
MODEL_SECTIONS: dict[str, type[ModelSection]] = {name: spec.section for name, spec in SPECS.items()}



def _kind_tag(v: Any) -> str | None:
    kind = v.get("kind") if isinstance(v, Mapping) else getattr(v, "kind", None)
    return None if kind is None else str(kind)


#: ``[model]``: a union of the registered models' sections, discriminated by ``kind``.
ModelConfig = Annotated[Union[tuple(Annotated[c, Tag(name)] for name, c in MODEL_SECTIONS.items())],
                        Discriminator(_kind_tag)]

#: Section name -> its class (``model``: the base class; each kind has its own).
SECTIONS: dict[str, type[Section]] = {
    "scenario": ScenarioSection, "model": ModelSection, "task": TaskSection, "cost": CostSection, "bounds": BoundsSection,
    "solver": SolverSection, "horizon": HorizonSection, "actuator": ActuatorSection, "plant": PlantSection,
    "simulation": SimulationSection, "supervisor": SupervisorSection, "faults": FaultsSection,
}


def section_keys(section: str, kind: str | None = None) -> list[KeySpec]:
    """The declared keys of ``section`` that apply to model ``kind`` (None: every key of every
    model)."""
    if section == "model":
        classes = [MODEL_SECTIONS[kind]] if kind is not None else list(MODEL_SECTIONS.values())
        out: dict[str, KeySpec] = {}
        for c in classes:
            for k in c.keys():
                out.setdefault(k.name, k)
        return list(out.values())
    keys = SECTIONS[section].keys()
    if kind is None:
        return keys
    owned = SPECS[kind].owned_keys
    return [k for k in keys if not k.models or k.dotted in owned]


def all_keys() -> list[KeySpec]:
    """Every declared key of every section and model, in order (docs, tests)."""
    return [k for s in SECTIONS for k in section_keys(s)]


def _owners(dotted: str) -> list[str]:
    return [name for name, spec in SPECS.items() if dotted in spec.owned_keys]


class Scenario(BaseModel):
    """A complete, validated, immutable scenario.

    Build one with :func:`spacempc.config.load` / ``loads`` / ``from_dict``; change it with
    :meth:`updated` (typed values, validated again); turn it into objects with
    :func:`spacempc.factories.build`.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    scenario: ScenarioSection
    model: ModelConfig
    task: TaskSection
    cost: CostSection
    bounds: BoundsSection
    solver: SolverSection
    horizon: HorizonSection
    actuator: ActuatorSection
    plant: PlantSection
    simulation: SimulationSection
    supervisor: SupervisorSection
    faults: FaultsSection

    _source: str | None = PrivateAttr(default=None)
    _overridden: frozenset = PrivateAttr(default=frozenset())

    # -- defaults that depend on the model ------------------------------------------------------
    @model_validator(mode="before")
    @classmethod
    def _fill_defaults(cls, data: Any, info: ValidationInfo):
        if not isinstance(data, Mapping):
            return data
        data = dict(data)
        if isinstance(info.context, dict):
            info.context["raw"] = data  # the given values, for the messages of _check_across
        for name in SECTIONS:
            if name != "model" and data.get(name) is None:
                data[name] = {}
        info_ = data["scenario"]
        default_name = (info.context or {}).get("name", "scenario")
        if isinstance(info_, Mapping) and info_.get("name") is None:
            data["scenario"] = {**info_, "name": default_name}
        model = data.get("model")
        spec = SPECS.get(model.get("kind")) if isinstance(model, Mapping) and isinstance(
            model.get("kind"), str) else None
        if spec is None:
            return data
        if model.get("passive_index") is None:
            data["model"] = {**model, "passive_index": spec.tracked_body}
        for name, section in SECTIONS.items():
            raw = data.get(name)
            if name == "model" or not isinstance(raw, Mapping):
                continue
            filled = {}
            for k in section_keys(name, spec.name):
                if k.fill is not None and raw.get(k.name) is None:
                    filled[k.name] = (k.fill,) * spec.length(k.length)
            if filled:
                data[name] = {**raw, **filled}
        return data

    # -- rules across keys ----------------------------------------------------------------------
    @model_validator(mode="after")
    def _check_across(self, info: ValidationInfo):
        spec = self.spec
        kind = spec.name
        raw = (info.context or {}).get("raw") or {}

        def given(section: str, name: str, value):
            sec = raw.get(section)
            return sec.get(name, value) if isinstance(sec, Mapping) else value

        for name in SECTIONS:
            obj = getattr(self, name)
            for k in type(obj).keys() if name != "model" else obj.keys():
                v = getattr(obj, k.name)
                if k.models:
                    owners = _owners(k.dotted)
                    if kind not in owners:
                        if k.name in obj.model_fields_set and v is not None:
                            allowed = [a.name for a in section_keys(name, kind)]
                            raise ScenarioError(
                                f"not a key of model.kind = {kind!r} (only for "
                                f"{', '.join(repr(o) for o in owners)}){suggest(k.name, allowed)}",
                                key=k.dotted)
                        continue
                    if v is None:
                        raise ScenarioError(f"missing; expected {k.expected()}", key=k.dotted)
                if k.length is not None:
                    k.check_length(v, spec.length(k.length), kind, given=given(name, k.name, v))
        if not self.scenario.name:
            raise ScenarioError("expected a non-empty string, got ''", key="scenario.name")
        if self.model.passive_index >= spec.n_bodies:
            raise ScenarioError(
                f"expected a body index 0..{spec.n_bodies - 1} (model {kind!r} has "
                f"{spec.n_bodies} bodies), got {self.model.passive_index}", key="model.passive_index")
        if self.faults.stuck_index >= spec.nu:
            raise ScenarioError(
                f"expected a thruster index 0..{spec.nu - 1} (model {kind!r} has {spec.nu} "
                f"inputs), got {self.faults.stuck_index}", key="faults.stuck_index")
        b = self.bounds
        for i, (lo, hi) in enumerate(zip(b.u_min_N, b.u_max_N)):
            if not lo < hi:
                raise ScenarioError(
                    f"element {i}: expected u_min_N < u_max_N, got u_min_N[{i}] = {num(lo)} N "
                    f">= u_max_N[{i}] = {num(hi)} N", key="bounds.u_min_N")
        a = self.actuator
        if a.deadband_N > a.u_max_N:
            raise ScenarioError(
                f"expected a deadband <= actuator.u_max_N = {num(a.u_max_N)} N "
                f"(the thrusters would never fire), got {num(a.deadband_N)}", key="actuator.deadband_N")
        if a.kind == "schmitt" and a.off_N > a.deadband_N:
            raise ScenarioError(
                f"expected a switch-off level <= actuator.deadband_N = {num(a.deadband_N)} N "
                f"(the switch-on level), got {num(a.off_N)}", key="actuator.off_N")
        if a.pwpf_off >= a.pwpf_on:
            raise ScenarioError(
                f"expected a switch-off level < actuator.pwpf_on = {num(a.pwpf_on)}, "
                f"got {num(a.pwpf_off)}", key="actuator.pwpf_off")
        if self.cost.input_mode == "signed" and self.cost.w_opposing > 0:
            raise ScenarioError(
                "expected 0 with cost.input_mode = 'signed' (one signed input has no opposing pair), "
                f"got {num(self.cost.w_opposing)}", key="cost.w_opposing")
        sim = self.simulation
        if spec.planar and sim.record_every > 1:
            raise ScenarioError(
                f"expected 1 for a planar model (its metrics need every sample), got {sim.record_every}",
                key="simulation.record_every")
        if sim.duration_s < sim.dt_s:
            raise ScenarioError(
                f"expected at least one sample (>= simulation.dt_s = {num(sim.dt_s)} s), "
                f"got {num(sim.duration_s)}", key="simulation.duration_s")
        return self

    def __setattr__(self, name, value):
        if name.startswith("_"):  # where it came from (private attributes)
            return super().__setattr__(name, value)
        raise AttributeError(f"Scenario is frozen: {name!r} cannot be set (use Scenario.updated)")

    # -- identity -------------------------------------------------------------------------------
    def __eq__(self, other) -> bool:  # values only: where a scenario came from is not compared
        return isinstance(other, Scenario) and self.to_dict() == other.to_dict()

    def __hash__(self) -> int:
        return hash(repr(self.to_dict()))

    @property
    def source(self) -> str | None:
        """The file, built-in name or ``"<string>"`` it was read from."""
        return self._source

    @property
    def overridden(self) -> frozenset[str]:
        """Dotted keys given by ``--set`` overrides."""
        return self._overridden

    def source_of(self, key: str) -> str | None:
        """``"--set"`` if ``key`` was given by an override, else the file / built-in name."""
        return "--set" if key in self._overridden else self._source

    def _with_origin(self, source: str | None, overridden) -> "Scenario":
        self._source = source
        self._overridden = frozenset(overridden)
        return self

    # -- derived values -------------------------------------------------------------------------
    @property
    def name(self) -> str:
        return self.scenario.name

    @property
    def spec(self) -> ModelSpec:
        """The :class:`~spacempc.models.ModelSpec` of the model (sizes, names, metrics, figures)."""
        return SPECS[self.model.kind]

    @property
    def kind(self) -> ModelSpec:
        """Alias of :attr:`spec`."""
        return self.spec

    @property
    def zeta(self) -> float:
        """The continuation gain as a number (``"1/dt"`` resolved)."""
        z = self.solver.zeta
        return 1.0 / self.simulation.dt_s if isinstance(z, str) else float(z)

    @property
    def passive_position_index(self) -> int:
        """Index in x of the objective body's position."""
        return self.spec.position_index[self.model.passive_index]

    def value(self, dotted: str) -> Any:
        """The value of a dotted key, e.g. ``s.value("solver.N")``."""
        section, _, name = dotted.partition(".")
        obj = getattr(self, section, None)
        if not isinstance(obj, Section) or name not in type(obj).model_fields:
            raise ScenarioError(f"unknown key{suggest(dotted, [k.dotted for k in all_keys()])}",
                                key=dotted)
        return getattr(obj, name)

    # -- serialisation --------------------------------------------------------------------------
    def to_dict(self) -> dict[str, dict[str, Any]]:
        """Plain nested dict (TOML types only: str, int, float, list of float), every key
        present that applies to the model kind, defaults filled. ``from_dict`` of it is equal."""
        kind = self.model.kind
        out: dict[str, dict[str, Any]] = {}
        for name in SECTIONS:
            obj = getattr(self, name)
            sec: dict[str, Any] = {}
            for k in section_keys(name, kind):
                v = getattr(obj, k.name)
                sec[k.name] = list(v) if isinstance(v, tuple) else v
            out[name] = sec
        return out

    def to_toml(self, *, comments: bool = True) -> str:
        """The fully resolved scenario as TOML text, with a unit/doc comment per key."""
        from .render import scenario_toml

        return scenario_toml(self, comments=comments)

    def updated(self, **sections: Mapping[str, Any]) -> "Scenario":
        """A validated copy with some keys changed: ``s.updated(solver={"N": 100})``.

        Values are typed (numbers, lists, strings as in the TOML); the whole scenario is checked
        again, and a mistake raises :class:`ScenarioError` naming the dotted key.
        """
        from .loading import from_dict

        data = self.to_dict()
        for section, values in sections.items():
            if section not in data:
                raise ScenarioError(f"unknown section{suggest(section, data)}", key=section)
            if not isinstance(values, Mapping):
                from .errors import show

                raise ScenarioError(f"expected a mapping of keys, got {show(values)}", key=section)
            data[section].update(values)
        return from_dict(data, source=self._source, name=self.name, overridden=self._overridden)

    replace = updated

    def with_values(self, values: Mapping[str, Any]) -> "Scenario":
        """A validated copy with typed values at dotted keys: ``s.with_values({"solver.N": 100})``
        (the keys count as overridden for error messages)."""
        from .loading import from_dict, set_dotted

        data = self.to_dict()
        for key, value in values.items():
            if not isinstance(key, str) or "." not in key:
                raise ScenarioError(f"expected a dotted key section.key, got {key!r}")
            set_dotted(data, key, value)
        return from_dict(data, source=self._source, name=self.name,
                         overridden=self._overridden | set(values))

    def with_overrides(self, overrides) -> "Scenario":
        """A new scenario with ``section.key=value`` strings applied (the ``--set`` boundary)."""
        from .loading import apply_overrides, from_dict, override_keys

        overrides = list(overrides)
        data = apply_overrides(self.to_dict(), overrides)
        return from_dict(data, source=self._source, name=self.name,
                         overridden=self._overridden | override_keys(overrides))
