"""spacempc: fast nonlinear MPC (C/GMRES) for cooperating space robots.

Declare an optimal control problem once, symbolically (:class:`OCP`); spacempc derives and
compiles its derivatives (:func:`compile_ocp`), controls a simulated plant with Ohtsuka's
continuation/GMRES method (:class:`CGMRES`), and records every sample in a :class:`Result`.

Scenarios are declared once in :mod:`spacempc.config` (pydantic), built by
:mod:`spacempc.factories` and run by :mod:`spacempc.runs`; :mod:`spacempc.scenario` gathers them.
Everything the command line does is a library call:

* ``spacempc run``       -> :func:`spacempc.scenario.load` + :func:`spacempc.scenario.run_to_dir`
* ``spacempc reproduce`` -> :func:`spacempc.scenario.reproduce`
* ``spacempc compare``   -> :func:`spacempc.studies.compare.compare_to_dir`
* ``spacempc campaign``  -> :func:`spacempc.studies.campaign.run_campaign`
* ``spacempc bench``     -> :func:`spacempc.studies.bench.run_benchmark`
"""

from . import models
from .codegen import CompiledProblem, compile_ocp
from .horizon import Horizon
from .ocp import OCP
from .settings import SolverSettings
from .sim.actuators import PWM, PWPF, Ideal, OnOffDeadband, Schmitt
from .sim.plant import RK4Plant
from .sim.metrics import Metrics, Objective
from .sim.result import Result, Task
from .sim.simulate import simulate
from .solver import CGMRES, UpdateStats, gmres

__version__ = "0.1.0"

__all__ = [
    "OCP",
    "compile_ocp",
    "CompiledProblem",
    "Horizon",
    "SolverSettings",
    "CGMRES",
    "IpoptNMPC",
    "UpdateStats",
    "gmres",
    "models",
    "Ideal",
    "OnOffDeadband",
    "Schmitt",
    "PWPF",
    "PWM",
    "RK4Plant",
    "simulate",
    "Result",
    "Metrics",
    "Objective",
    "Task",
]


def __getattr__(name):
    # CasADi is only loaded when the IPOPT baseline is asked for.
    if name == "IpoptNMPC":
        from .solver.ipopt import IpoptNMPC

        return IpoptNMPC
    raise AttributeError(f"module 'spacempc' has no attribute {name!r}")
