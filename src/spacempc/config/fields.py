"""How a configuration key is declared, and the one check that every key goes through.

A key is a pydantic field of a :class:`Section`; its Python type (the annotation) and
:func:`key` (default, unit, description, bounds, vector length, which models it applies to)
are its whole declaration. Everything else is read from that: the checks and their messages
(:meth:`KeySpec.check`), what a message says is expected (:meth:`KeySpec.expected`), the TOML
comments and the documentation (:mod:`spacempc.config.render`).

Types a key may have:

``float`` (finite; ints are accepted), ``int`` (a float such as ``50.0`` is refused with a
hint), ``bool``, ``str``, ``Literal[...]`` (one of some words), ``Vec`` / ``NonNegVec`` /
``PosVec`` (a list of finite numbers, each bounded by the element type), ``Zeta`` (a number > 0
or the string ``"1/dt"``), any of them ``| None``.
"""

from __future__ import annotations

import functools
import math
import types
import typing
from dataclasses import dataclass
from typing import Annotated, Any, Literal

from annotated_types import Ge, Gt, Le, Lt
from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator
from pydantic_core import PydanticUndefined

from .errors import ScenarioError, clip, num, show, suggest

__all__ = ["Section", "key", "KeySpec", "key_spec", "Vec", "NonNegVec", "PosVec", "Zeta",
           "LENGTH_WORDS"]

Vec = tuple[float, ...]
NonNegVec = tuple[Annotated[float, Ge(0.0)], ...]
PosVec = tuple[Annotated[float, Gt(0.0)], ...]
Zeta = Annotated[float, Gt(0.0)] | Literal["1/dt"]

#: Vector lengths a key may ask for, and the word a message uses for them.
LENGTH_WORDS = {"nx": "states", "nu": "inputs", "nbodies": "bodies", "nlinks": "links"}


def key(default: Any = PydanticUndefined, *, doc: str, unit: str = "", gt=None, ge=None, lt=None,
        le=None, length: str | None = None, models: bool = False, fill: float | None = None):
    """Declare one key of a section.

    Parameters
    ----------
    default : optional
        The default; omitted: the key is required. ``None`` on a key whose default depends on
        the model (filled in by :class:`spacempc.config.Scenario`).
    doc : str
        One line for humans (TOML comment, ``spacempc show``, docs).
    unit : str
        SI unit, ``"-"`` for a pure number.
    gt, ge, lt, le : float, optional
        Bounds of a scalar (a vector's element bounds are in its type).
    length : {"nx", "nu", "nbodies", "nlinks"}, optional
        A vector's length, from the model's spec.
    models : bool
        The key belongs to a shared section but only applies to the models whose spec owns it
        (:attr:`spacempc.models.ModelSpec.owned_keys`).
    fill : float, optional
        A vector key left out (default ``None``) becomes ``length`` copies of ``fill``.
    """
    extra: dict[str, Any] = {"unit": unit}
    if length is not None:
        if length not in LENGTH_WORDS:
            raise ValueError(f"length: expected one of {', '.join(LENGTH_WORDS)}, got {length!r}")
        extra["length"] = length
    if models:
        extra["models"] = True
    if fill is not None:
        extra["fill"] = float(fill)
    return Field(default, description=doc, gt=gt, ge=ge, lt=lt, le=le, json_schema_extra=extra)


# ----------------------------------------------------------------------------------------------
# What a declaration means
# ----------------------------------------------------------------------------------------------


def _bounds(metadata) -> tuple[float | None, bool, float | None, bool]:
    lo = hi = None
    lo_strict = hi_strict = False
    for m in metadata:
        if isinstance(m, Gt):
            lo, lo_strict = float(m.gt), True
        elif isinstance(m, Ge):
            lo, lo_strict = float(m.ge), False
        elif isinstance(m, Lt):
            hi, hi_strict = float(m.lt), True
        elif isinstance(m, Le):
            hi, hi_strict = float(m.le), False
    return lo, lo_strict, hi, hi_strict


def _split(annotation) -> tuple[Any, list]:
    """(base type, its Annotated metadata)."""
    if typing.get_origin(annotation) is Annotated:
        base, *meta = typing.get_args(annotation)
        return base, list(meta)
    return annotation, []


@dataclass(frozen=True)
class KeySpec:
    """One key as its declaration defines it (read from the pydantic field)."""

    section: str
    name: str
    type: str  # "float" | "int" | "bool" | "str" | "vec" | "number_or_word"
    default: Any
    required: bool
    unit: str
    doc: str
    optional: bool = False
    choices: tuple[str, ...] | None = None
    lo: float | None = None
    lo_strict: bool = False
    hi: float | None = None
    hi_strict: bool = False
    length: str | None = None
    models: bool = False
    fill: float | None = None

    @property
    def dotted(self) -> str:
        return f"{self.section}.{self.name}"

    def expected(self) -> str:
        """What the key accepts, in words, e.g. ``"a number > 0 (kg)"``."""
        if self.type == "str":
            text = "one of " + ", ".join(repr(c) for c in self.choices) if self.choices else "a string"
        elif self.type == "bool":
            text = "true or false"
        else:
            base = {"float": "a number", "int": "an integer", "vec": "a list of numbers",
                    "number_or_word": "a number"}[self.type]
            text = f"a list of {self.length} numbers" if self.type == "vec" and self.length else base
            rng = []
            if self.lo is not None:
                rng.append(f"{'>' if self.lo_strict else '>='} {num(self.lo)}")
            if self.hi is not None:
                rng.append(f"{'<' if self.hi_strict else '<='} {num(self.hi)}")
            if rng:
                text += (" each " if self.type == "vec" else " ") + " and ".join(rng)
        if self.unit:
            text += f" ({self.unit})"
        if self.type == "number_or_word":
            text += " or " + " or ".join(f'the string "{c}"' for c in self.choices)
        return text

    # -- the check ------------------------------------------------------------------------------
    def _fail(self, message: str):
        return ScenarioError(message)  # the key is added from pydantic's error location

    def _in_range(self, v: float) -> bool:
        return not ((self.lo is not None and (v <= self.lo if self.lo_strict else v < self.lo))
                    or (self.hi is not None and (v >= self.hi if self.hi_strict else v > self.hi)))

    def _finite(self, v: Any, what: str = "") -> float:
        try:
            f = float(v)
        except OverflowError:
            raise self._fail(f"{what}expected a finite number, got an integer beyond the float "
                             "range") from None
        if not math.isfinite(f):
            raise self._fail(f"{what}expected a finite number, got {show(f)}")
        return f

    def _number(self, v: Any) -> float:
        if not _is_number(v):
            raise self._fail(f"expected {self.expected()}, got {show(v)}")
        f = self._finite(v)
        if not self._in_range(f):
            raise self._fail(f"expected {self.expected()}, got {show(v)}")
        return f

    def check(self, v: Any) -> Any:
        """The value normalised (ints to float where a float is declared, lists to tuples), or a
        :class:`ScenarioError` saying what was expected and what was given."""
        if v is None and self.optional:
            return None
        t = self.type
        if t == "float":
            return self._number(v)
        if t == "int":
            if isinstance(v, bool) or not isinstance(v, int):
                hint = (f" (write {int(v)})" if isinstance(v, float) and math.isfinite(v)
                        and v.is_integer() else "")
                raise self._fail(f"expected {self.expected()}, got {show(v)}{hint}")
            if not self._in_range(v):
                raise self._fail(f"expected {self.expected()}, got {show(v)}")
            return int(v)
        if t == "bool":
            if not isinstance(v, bool):
                raise self._fail(f"expected {self.expected()}, got {show(v)}")
            return v
        if t == "str":
            if not isinstance(v, str):
                raise self._fail(f"expected {self.expected()}, got {show(v)}")
            if self.choices is not None and v not in self.choices:
                raise self._fail(f"expected {self.expected()}, got {clip(v)!r}{suggest(v, self.choices)}")
            return v
        if t == "number_or_word":
            if isinstance(v, str):
                word = v.replace(" ", "")
                if word not in self.choices:
                    raise self._fail(f"expected {self.expected()}, got {show(v)}")
                return word
            return self._number(v)
        if t == "vec":
            if not isinstance(v, (list, tuple)):
                raise self._fail(f"expected {self.expected()}, got {show(v)}")
            out = []
            for i, e in enumerate(v):
                if not _is_number(e):
                    raise self._fail(f"element {i}: expected a number, got {show(e)}")
                e = self._finite(e, f"element {i}: ")
                if not self._in_range(e):
                    raise self._fail(f"element {i}: expected {self.expected()}, got {show(v)}")
                out.append(e)
            return tuple(out)
        raise TypeError(f"{self.dotted}: no check for type {t!r}")  # pragma: no cover

    def check_length(self, v: Any, n: int, model: str, given: Any = None) -> None:
        """Raise (naming the model) unless the vector ``v`` has ``n`` elements (``given``: the
        value as written, for the message)."""
        if self.type == "vec" and v is not None and len(v) != n:
            raise ScenarioError(
                f"expected {n} values (model {model!r} has {n} {LENGTH_WORDS[self.length]}), "
                f"got {len(v)}: {show(v if given is None else given)}", key=self.dotted)


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _spec_from_field(section: str, name: str, info) -> KeySpec:
    ann = info.annotation
    optional = False
    if isinstance(ann, types.UnionType) or typing.get_origin(ann) is typing.Union:
        args = [a for a in typing.get_args(ann) if a is not type(None)]
        optional = len(args) < len(typing.get_args(ann))
        ann = args[0] if len(args) == 1 else typing.Union[tuple(args)]
    extra = info.json_schema_extra or {}
    common = dict(section=section, name=name, unit=extra.get("unit", ""),
                  doc=info.description or "", optional=optional, length=extra.get("length"),
                  models=bool(extra.get("models")), fill=extra.get("fill"), required=info.is_required(),
                  default=None if info.is_required() else info.default)
    base, meta = _split(ann)
    if base is bool:
        return KeySpec(type="bool", **common)
    if base is int:
        return KeySpec(type="int", **common, **_bkw(info.metadata))
    if base is float:
        return KeySpec(type="float", **common, **_bkw(info.metadata))
    if base is str:
        return KeySpec(type="str", **common)
    if typing.get_origin(base) is Literal:
        return KeySpec(type="str", choices=tuple(typing.get_args(base)), **common)
    if typing.get_origin(base) is tuple:
        elem, elem_meta = _split(typing.get_args(base)[0])
        return KeySpec(type="vec", **common, **_bkw(elem_meta))
    if typing.get_origin(base) in (typing.Union, types.UnionType):
        args = typing.get_args(base)
        nums = [a for a in args if _split(a)[0] is float]
        words = [w for a in args if typing.get_origin(a) is Literal for w in typing.get_args(a)]
        if len(nums) == 1 and words:
            return KeySpec(type="number_or_word", choices=tuple(words), **common,
                           **_bkw(_split(nums[0])[1]))
    raise TypeError(f"{section}.{name}: cannot declare a key of type {ann!r}")


def _bkw(metadata) -> dict:
    lo, lo_strict, hi, hi_strict = _bounds(metadata)
    return dict(lo=lo, lo_strict=lo_strict, hi=hi, hi_strict=hi_strict)


@functools.cache
def key_spec(cls: type["Section"], name: str) -> KeySpec:
    """The :class:`KeySpec` of key ``name`` of section class ``cls``."""
    return _spec_from_field(cls.SECTION, name, cls.model_fields[name])


class Section(BaseModel):
    """A TOML table: frozen, unknown keys refused, every value through :meth:`KeySpec.check`.

    Subclasses set ``SECTION`` (the table's name) and ``DOC`` (one line for the TOML header).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)
    SECTION: typing.ClassVar[str] = ""
    DOC: typing.ClassVar[str] = ""

    def __setattr__(self, name, value):
        raise AttributeError(f"{type(self).__name__} is frozen: {name!r} cannot be set "
                             "(use Scenario.updated(section={...}))")

    @field_validator("*", mode="wrap")
    @classmethod
    def _checked(cls, value, handler, info: ValidationInfo):
        return handler(key_spec(cls, info.field_name).check(value))

    @classmethod
    def keys(cls) -> list[KeySpec]:
        """The declaration of every key, in order."""
        return [key_spec(cls, n) for n in cls.model_fields]
