"""Reading scenarios at the boundary: built-in names, ``.toml`` files, TOML text, mappings and
``--set`` override strings; pydantic's errors turned into one-line :class:`ScenarioError`.

Overrides are dotted keys ``section.key=value`` whose value is parsed as a TOML literal
(``1e-6``, ``[1, 2]``, ``"ideal"``, ``true``); a bare word such as ``ideal`` or ``1/dt`` is taken
as a string. Values are never evaluated as Python. Inside the program, use
:meth:`Scenario.updated` with typed values instead.
"""

from __future__ import annotations

import os
import re
import tomllib
from collections.abc import Iterable, Mapping
from importlib import resources
from pathlib import Path
from typing import Any

import pydantic

from .errors import ScenarioError, clip, show, suggest
from .scenario import MODEL_SECTIONS, SECTIONS, Scenario, section_keys

__all__ = ["load", "loads", "from_dict", "apply_overrides", "parse_override", "override_keys",
           "list_builtin", "builtin_path", "looks_like_path", "set_dotted"]


# ----------------------------------------------------------------------------------------------
# Built-in scenarios
# ----------------------------------------------------------------------------------------------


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
            f"unknown built-in scenario {name!r}{suggest(name, names)}; built-ins: "
            f"{', '.join(names) or 'none'}; or give a path to a .toml file")
    return _builtin_dir().joinpath(f"{name}.toml")


def looks_like_path(s: str) -> bool:
    """Whether a scenario reference is a file path rather than a built-in name."""
    return s.endswith(".toml") or os.sep in s or (os.altsep is not None and os.altsep in s)


# ----------------------------------------------------------------------------------------------
# Loading
# ----------------------------------------------------------------------------------------------


def load(name_or_path: str | os.PathLike, overrides: Iterable[str] = ()) -> Scenario:
    """Load a built-in scenario by name or a scenario file by path, apply ``overrides``
    (``"section.key=value"`` strings), validate, and return a :class:`Scenario`."""
    overrides = list(overrides)
    if isinstance(name_or_path, os.PathLike) or looks_like_path(str(name_or_path)):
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
        raw = builtin_path(name).read_bytes()
        source = f"{name} (built-in)"
        default_name = name
    data = parse_toml_bytes(raw, source)
    return from_dict(data, overrides, source=source, name=default_name)


def loads(text: str, overrides: Iterable[str] = (), *, source: str = "<string>",
          name: str = "scenario") -> Scenario:
    """Like :func:`load`, from TOML text."""
    if not isinstance(text, str):
        raise ScenarioError(f"expected TOML text (str), got {type(text).__name__}", source=source)
    return from_dict(parse_toml_text(text, source), overrides, source=source, name=name)


def from_dict(data: Mapping[str, Any], overrides: Iterable[str] = (), *, source: str | None = None,
              name: str = "scenario", overridden: Iterable[str] = ()) -> Scenario:
    """Validate an already parsed mapping (TOML shape) into a :class:`Scenario`."""
    if not isinstance(data, Mapping):
        raise ScenarioError(f"expected a mapping of sections, got {show(data)}", source=source)
    overrides = list(overrides)
    if overrides:
        data = apply_overrides(data, overrides)
    keys = set(overridden) | override_keys(overrides)
    try:
        try:
            out = Scenario.model_validate(data, context={"name": name})
        except pydantic.ValidationError as e:
            raise _first_error(e, data) from None
        except ScenarioError as e:  # raised before validation proper (never wrapped)
            raise e from None
        return out._with_origin(source, keys)
    except ScenarioError as e:
        if e.key and any(e.key == k or e.key.startswith(k + ".") or k.startswith(e.key + ".")
                         for k in keys):
            raise e.with_source("--set") from None
        raise e.with_source(source) from None


def parse_toml_bytes(raw: bytes, source: str) -> dict:
    """UTF-8 TOML bytes -> dict, or a :class:`ScenarioError` naming ``source`` and the line."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ScenarioError(f"not UTF-8 text (byte {e.start})", source=source) from None
    return parse_toml_text(text, source)


#: Deepest nesting of tables and lists accepted from a file or --set (the deepest real key is 3).
MAX_DEPTH = 32


def depth(obj: Any) -> int:
    """Nesting depth of tables and lists (iterative: no recursion on a hostile input)."""
    best, stack = 0, [(obj, 0)]
    while stack:
        node, d = stack.pop()
        if isinstance(node, Mapping):
            children = node.values()
        elif isinstance(node, (list, tuple)):
            children = node
        else:
            best = max(best, d)
            continue
        best = max(best, d + 1)
        if best > MAX_DEPTH:
            return best
        stack.extend((c, d + 1) for c in children)
    return best


def check_depth(obj: Any, source: str | None, key: str | None = None) -> Any:
    """``obj``, or a one-line :class:`ScenarioError` if it nests deeper than :data:`MAX_DEPTH`."""
    if depth(obj) > MAX_DEPTH:
        raise ScenarioError(f"nested more than {MAX_DEPTH} levels deep (tables or lists); no scenario "
                            "key needs more than 3", key=key, source=source)
    return obj


def loads_toml(text: str, source: str | None, key: str | None = None) -> dict:
    """``tomllib.loads`` with a leading UTF-8 byte-order mark dropped and hostile nesting refused
    in one line (a ``ValueError`` for invalid TOML is the caller's)."""
    if text.startswith("\ufeff"):  # a BOM (Windows editors): TOML forbids it, we read through it
        text = text[1:]
    try:
        data = tomllib.loads(text)
    except RecursionError:
        raise ScenarioError(f"nested more than {MAX_DEPTH} levels deep (tables or lists); no scenario "
                            "key needs more than 3", key=key, source=source) from None
    return check_depth(data, source, key)


def parse_toml_text(text: str, source: str) -> dict:
    """TOML text -> dict, or a :class:`ScenarioError` naming ``source`` and the line."""
    try:
        return loads_toml(text, source)
    except ValueError as e:  # TOMLDecodeError carries "(at line L, column C)"
        if isinstance(e, ScenarioError):
            raise
        raise ScenarioError(f"invalid TOML: {e}", source=source) from None


# ----------------------------------------------------------------------------------------------
# pydantic's errors, in words
# ----------------------------------------------------------------------------------------------

_ORDER = list(SECTIONS)


def _dotted(loc: tuple) -> tuple[str, list]:
    """The dotted key of an error location (the model's union tag dropped), and the parts."""
    parts = [str(p) for p in loc]
    if len(parts) >= 2 and parts[0] == "model" and parts[1] in MODEL_SECTIONS:
        parts = [parts[0], *parts[2:]]
    return ".".join(parts), parts


def _rank(err: dict) -> tuple:
    _, parts = _dotted(err["loc"])
    if not parts:
        return (2, 0, 0, 0)
    section = parts[0]
    if section not in _ORDER:  # an unknown section first
        return (0, 0, 0, 0)
    first_model = section == "model" or err["type"].startswith("union_tag")
    names = [k.name for k in section_keys(section)]
    pos = names.index(parts[1]) if len(parts) > 1 and parts[1] in names else len(names)
    return (1, 0 if first_model else 1 + _ORDER.index(section),
            0 if err["type"] == "extra_forbidden" else 1, pos)


def _first_error(exc: pydantic.ValidationError, data: Mapping) -> ScenarioError:
    err = min(exc.errors(include_url=False), key=_rank)
    dotted, parts = _dotted(err["loc"])
    typ, given = err["type"], err.get("input")
    ctx_error = (err.get("ctx") or {}).get("error")
    if isinstance(ctx_error, ScenarioError):
        return ScenarioError(ctx_error.message, key=ctx_error.key or dotted or None)
    kinds = list(MODEL_SECTIONS)
    if typ == "union_tag_invalid":
        kind = given.get("kind") if isinstance(given, Mapping) else given
        what = f"{clip(kind)!r}{suggest(kind, kinds)}" if isinstance(kind, str) else show(kind)
        return ScenarioError(f"expected one of {', '.join(map(repr, kinds))}, got {what}",
                             key="model.kind")
    if typ == "union_tag_not_found" and not isinstance(given, Mapping):
        return ScenarioError(f"expected a [model] table, got {show(given)}", key="model")
    if typ == "union_tag_not_found":
        return ScenarioError(f"missing; expected one of {', '.join(map(repr, kinds))}", key="model.kind")
    if len(parts) == 0:
        return ScenarioError(f"expected a mapping of sections, got {show(given)}")
    section = parts[0]
    if len(parts) == 1:
        if typ == "extra_forbidden":
            return ScenarioError(f"unknown section [{section}]{suggest(section, SECTIONS)}; sections: "
                                 f"{', '.join(SECTIONS)}", key=section)
        if typ == "missing":
            return ScenarioError(f"missing section [{section}]", key=section)
        return ScenarioError(f"expected a [{section}] table, got {show(given)}", key=section)
    name = parts[1]
    kind = None
    if section == "model":
        raw = data.get("model")
        kind = raw.get("kind") if isinstance(raw, Mapping) else None
    else:
        raw_model = data.get("model")
        k = raw_model.get("kind") if isinstance(raw_model, Mapping) else None
        kind = k if k in MODEL_SECTIONS else None
    allowed = section_keys(section, kind if kind in MODEL_SECTIONS else None)
    if typ == "extra_forbidden":
        elsewhere = [k for k in section_keys(section) if k.name == name]
        if elsewhere and section == "model":
            owners = [m for m, c in MODEL_SECTIONS.items() if name in c.model_fields]
            return ScenarioError(
                f"not a key of model.kind = {kind!r} (only for {', '.join(map(repr, owners))})"
                f"{suggest(name, [k.name for k in allowed])}", key=dotted)
        return ScenarioError(f"unknown key{suggest(name, [k.name for k in allowed])}; keys of "
                             f"[{section}]: {', '.join(k.name for k in allowed)}", key=dotted)
    spec = next((k for k in section_keys(section, kind if kind in MODEL_SECTIONS else None)
                 if k.name == name), None)
    if typ == "missing" and spec is not None:
        return ScenarioError(f"missing; expected {spec.expected()}", key=dotted)
    if spec is not None:
        return ScenarioError(f"expected {spec.expected()}, got {show(given)}", key=dotted)
    return ScenarioError(err["msg"], key=dotted or None)  # pragma: no cover - not ours


# ----------------------------------------------------------------------------------------------
# Overrides: the --set boundary
# ----------------------------------------------------------------------------------------------

_KEY_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_\-]*(\.[A-Za-z_][A-Za-z0-9_\-]*)+")
_BARE_RE = re.compile(r"[^\s\"'\[\]{},=#]+")


def parse_override(item: str) -> tuple[str, Any]:
    """Split ``"section.key=value"`` into the dotted key and the parsed value.

    The value is a TOML literal (``1e-6``, ``[1, 2]``, ``"text"``, ``true``); a bare word
    without spaces, quotes, brackets, commas, ``=`` or ``#`` (``ideal``, ``1/dt``) is a string.
    """
    if not isinstance(item, str):
        raise ScenarioError(f"expected a string KEY=VALUE, got {show(item)}", source="--set")
    if "=" not in item:
        raise ScenarioError(f"expected KEY=VALUE (e.g. solver.N=100), got {clip(item)!r}", source="--set")
    key, value = item.split("=", 1)
    key = key.strip()
    value = value.strip()
    if not _KEY_RE.fullmatch(key):
        raise ScenarioError(
            f"expected a dotted key section.key (e.g. solver.N), got {clip(key)!r}", source="--set")
    if value == "":
        raise ScenarioError("missing value after '='", key=key, source="--set")
    try:
        parsed = loads_toml(f"v = {value}", "--set", key)
        if set(parsed) != {"v"}:
            raise tomllib.TOMLDecodeError("trailing text")
        return key, parsed["v"]
    except ScenarioError:
        raise
    except ValueError:  # TOMLDecodeError, or an integer beyond Python's digit limit
        pass
    if _BARE_RE.fullmatch(value):
        return key, value
    raise ScenarioError(
        f"cannot parse value {clip(value)!r} as a TOML literal (numbers 1e-6, lists [1, 2], "
        f'strings "text")', key=key, source="--set")


def override_keys(overrides: Iterable[str]) -> set[str]:
    """The dotted keys named by ``overrides`` (syntax not checked)."""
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
        set_dotted(out, key, value, source="--set")
    return out


def set_dotted(data: dict, key: str, value: Any, *, source: str | None = None) -> dict:
    """Set ``data[a][b] = value`` for ``key = "a.b"`` in place (tables created as needed)."""
    parts = key.split(".")
    node = data
    for i, part in enumerate(parts[:-1]):
        nxt = node.get(part)
        if nxt is None:
            nxt = node[part] = {}
        elif not isinstance(nxt, dict):
            raise ScenarioError(f"{'.'.join(parts[: i + 1])!r} is a value, not a section",
                                key=key, source=source)
        node = nxt
    node[parts[-1]] = value
    return data


def _deepcopy(data):
    if isinstance(data, Mapping):
        return {k: _deepcopy(v) for k, v in data.items()}
    if isinstance(data, (list, tuple)):
        return [_deepcopy(v) for v in data]
    return data
