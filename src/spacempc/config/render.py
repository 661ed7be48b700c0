"""Rendered from the declaration: the resolved scenario as commented TOML (``spacempc show``,
``scenario.toml`` of every result) and the reference of every key (``docs/configuration.md``).

Values are written by ``tomli-w``; the layout (one key per line, its unit and description as a
comment) is ours, since TOML writers do not keep comments.
"""

from __future__ import annotations

import re
from typing import Any

import tomli_w

from .fields import KeySpec
from .scenario import MODEL_SECTIONS, SECTIONS, section_keys

__all__ = ["toml_literal", "override_string", "scenario_toml", "reference_markdown"]

_BARE = re.compile(r"[A-Za-z_][A-Za-z0-9_/\-]*")


def toml_literal(v: Any) -> str:
    """One TOML value on one line (lists inline), as tomli-w writes each element."""
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_literal(e) for e in v) + "]"
    return tomli_w.dumps({"v": v}).split("=", 1)[1].strip()


def override_string(key: str, value: Any) -> str:
    """``"section.key=value"`` as ``--set`` takes it (a plain word unquoted), for the lines that
    reproduce a run; inside the program values stay typed."""
    if isinstance(value, str) and _BARE.fullmatch(value) and value not in ("true", "false", "inf", "nan"):
        return f"{key}={value}"
    return f"{key}={toml_literal(value)}"


def _comment(k: KeySpec) -> str:
    return f"[{k.unit}] {k.doc}" if k.unit else k.doc


def scenario_toml(scenario, *, comments: bool = True) -> str:
    """The fully resolved ``scenario`` as TOML text, a unit/doc comment per key (``comments``)."""
    data = scenario.to_dict()
    kind = scenario.model.kind
    lines = []
    if comments:
        lines += [
            "# spacempc scenario, fully resolved (every default filled in).",
            "# Load it with `spacempc run FILE.toml` or spacempc.scenario.load(path).",
            "",
        ]
    for section, values in data.items():
        head = f"[{section}]"
        if comments and SECTIONS[section].DOC:
            head += f"  # {SECTIONS[section].DOC}"
        lines.append(head)
        keys = {k.name: k for k in section_keys(section, kind)}
        width = min(40, max((len(f"{k} = {toml_literal(v)}") for k, v in values.items()), default=0))
        for name, v in values.items():
            text = f"{name} = {toml_literal(v)}"
            if comments and name in keys:
                text = f"{text.ljust(width)}  # {_comment(keys[name])}"
            lines.append(text)
        lines.append("")
    return "\n".join(lines)


def _default(k: KeySpec) -> str:
    if k.required:
        return "required"
    if k.default is None:
        if k.fill is not None:
            return f"{k.fill:g} each"
        return "from the model" if k.section != "scenario" else "the file name"
    return f"`{toml_literal(k.default)}`"


def reference_markdown() -> str:
    """Markdown reference of every section and key: type/range, unit, default, description."""
    out = ["# Scenario reference", "",
           "Generated from the declaration in `spacempc.config` (`spacempc.config.render."
           "reference_markdown()`); every key of every section, with what it accepts, its unit "
           "and its default. Vector lengths come from the model (`nx` states, `nu` inputs, "
           "`nbodies` bodies, `nlinks` links).", ""]
    for section, cls in SECTIONS.items():
        out += [f"## [{section}]", "", cls.DOC, ""]
        if section == "model":
            groups = [(f"`kind = \"{name}\"`", c.keys()) for name, c in MODEL_SECTIONS.items()]
        else:
            groups = [(None, cls.keys())]
        for title, keys in groups:
            if title:
                out += [f"### {title}", ""]
            out += ["| key | accepts | default | description |", "|---|---|---|---|"]
            for k in keys:
                extra = " (only for the models that own it)" if k.models else ""
                out.append(f"| `{k.dotted}` | {k.expected()} | {_default(k)} | {k.doc}{extra} |")
            out.append("")
    return "\n".join(out)
