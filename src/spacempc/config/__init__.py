"""Configuration, declared once: every scenario key is a pydantic field with its type, default,
unit, bounds and description (:mod:`~spacempc.config.sections`, and the ``[model]`` sections of
:mod:`spacempc.models`); checks, messages, ``spacempc show``, the TOML writer and the docs are
read from that declaration.

    >>> from spacempc import config
    >>> s = config.load("direct", overrides=["solver.N=100"])   # strings at the boundary only
    >>> s.updated(actuator={"kind": "ideal"}).actuator.kind      # typed edits inside
    'ideal'
    >>> config.loads(s.to_toml()) == s
    True

Modules: :mod:`~spacempc.config.errors` (:class:`ScenarioError`), :mod:`~spacempc.config.fields`
(how a key is declared and checked), :mod:`~spacempc.config.sections` (the shared sections),
:mod:`~spacempc.config.scenario` (:class:`Scenario`, the cross-field rules),
:mod:`~spacempc.config.loading` (files, ``--set``), :mod:`~spacempc.config.render` (TOML, docs).
"""

from __future__ import annotations

import importlib

__all__ = ["ScenarioError", "Scenario", "load", "loads", "from_dict", "apply_overrides",
           "parse_override", "list_builtin", "builtin_path", "all_keys", "section_keys",
           "SECTIONS", "reference_markdown", "scenario_toml", "json_schema"]

# Loaded lazily: the model modules import config.fields while spacempc.models is being imported,
# and the Scenario needs every registered model.
_WHERE = {
    "ScenarioError": "errors", "Scenario": "scenario", "all_keys": "scenario",
    "section_keys": "scenario", "SECTIONS": "scenario", "load": "loading", "loads": "loading",
    "from_dict": "loading", "apply_overrides": "loading", "parse_override": "loading",
    "list_builtin": "loading", "builtin_path": "loading", "reference_markdown": "render",
    "scenario_toml": "render",
}


def json_schema() -> dict:
    """The JSON Schema of a scenario (pydantic's, from the same declaration)."""
    from .scenario import Scenario

    return Scenario.model_json_schema()


def __getattr__(name):
    if name in _WHERE:
        return getattr(importlib.import_module(f"{__name__}.{_WHERE[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_WHERE))
