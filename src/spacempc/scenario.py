"""Scenarios: TOML files that hold every parameter of one closed-loop run.

This module is the one-stop import of the scenario layer; the pieces live in their own modules:

* :mod:`spacempc.config` -- the declaration of every key (pydantic), loading, ``--set``
  overrides, validation, the resolved TOML;
* :mod:`spacempc.factories` -- :func:`build` and the ``build_*`` factories (OCP, controller,
  actuator, plant, faults, metrics objective);
* :mod:`spacempc.runs` -- :func:`run_scenario`, :func:`run_to_dir`, :func:`reproduce`;
* :mod:`spacempc.io` -- atomic writers and the ``--out`` checks.

    >>> from spacempc import scenario
    >>> s = scenario.load("direct", overrides=["solver.N=100", "actuator.kind=ideal"])
    >>> s.solver.N
    100
    >>> s.updated(solver={"kmax": 9}).solver.kmax      # typed edits inside the program
    9
    >>> text = s.to_toml()             # fully resolved, defaults filled, round-trips
    >>> scenario.loads(text) == s
    True

Every mistake raises one exception type, :class:`ScenarioError` (a ``ValueError``), with one line
naming the source, the key, what was expected and what was given.
"""

from __future__ import annotations

from spacempc.config.errors import ScenarioError
from spacempc.config.loading import (apply_overrides, builtin_path, from_dict, list_builtin, load,
                                     loads, override_keys, parse_override)
from spacempc.config.scenario import SECTIONS, Scenario, all_keys, section_keys
from spacempc.factories import (Built, build, build_actuator, build_controller, build_faults,
                                build_horizon, build_ocp, build_plant, build_settings,
                                build_supervisor, build_task)
from spacempc.io import OutputError, check_output_dir
from spacempc.io import atomic_dir as atomic_output_dir
from spacempc.models import SPECS as MODEL_KINDS
from spacempc.models import ModelSpec as ModelKind
from spacempc.runs import reproduce, run_scenario, run_to_dir, save_run

__all__ = [
    "ScenarioError", "OutputError", "Scenario", "ModelKind", "MODEL_KINDS", "Built", "load",
    "loads", "from_dict", "apply_overrides", "parse_override", "override_keys", "list_builtin",
    "builtin_path", "SECTIONS", "all_keys", "section_keys", "build", "run_scenario", "save_run", "run_to_dir",
    "reproduce", "build_ocp", "build_controller", "build_settings", "build_horizon",
    "build_actuator", "build_plant", "build_supervisor", "build_faults", "build_task",
    "atomic_output_dir", "check_output_dir",
]
