"""The fixed cost of ``CGMRES.update`` and ``Supervisor.update``: this tree against another
checkout's code, side by side in one process, on one controller object.

The other checkout's ``solver/cgmres.py`` and ``solver/supervisor.py`` are loaded as modules of
this package (``--old-src``: its ``src`` folder, e.g. from ``git worktree add --detach /tmp/old
REV``). Its ``CGMRES.update`` is bound to this tree's controller and its ``Supervisor`` wraps the
same controller, so the four calls share the compiled kernels and the memory: on this VM the
time of one call differs by up to 1.5x from one process to the next, which cross-process A/Bs
cannot resolve. Rows: best of 9 interleaved rounds of 5000 calls, wall µs per call; ratios
new / old. Both supervisors call this tree's ``CGMRES.update``, so "supervisor's own" is each
supervised call less this tree's bare update.

Run: ``python benchmarks/call_cost_ab.py --old-src /tmp/old/src [--scenario direct --N 5]``.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
import types
from pathlib import Path

import numpy as np

import spacempc.solver.cgmres as new_cg
import spacempc.solver.supervisor as new_sup
from spacempc import scenario as sc


def _load(mod: str, file: Path):
    spec = importlib.util.spec_from_file_location(f"spacempc.solver.{mod}", file)
    m = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = m
    spec.loader.exec_module(m)
    return m


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old-src", required=True, type=Path, help="the other checkout's src folder")
    ap.add_argument("--scenario", default="direct")
    ap.add_argument("--N", type=int, default=5)
    ap.add_argument("--calls", type=int, default=5000)
    a = ap.parse_args(argv)
    solver = a.old_src / "spacempc" / "solver"
    if not (solver / "cgmres.py").is_file():
        print(f"--old-src: expected a src folder with spacempc/solver/cgmres.py, got {a.old_src}", file=sys.stderr)
        return 2
    old_sup = _load("_old_supervisor", solver / "supervisor.py")
    old_cg = _load("_old_cgmres", solver / "cgmres.py")
    s = sc.load(a.scenario, ["actuator.kind=ideal", f"solver.N={a.N}"])
    ocp = sc.build_ocp(s)
    x = np.array(s.task.x0, dtype=float)
    c = new_cg.CGMRES(ocp, sc.build_horizon(s), sc.build_settings(s))
    c.init(0.0, x)
    old_update = types.MethodType(old_cg.CGMRES.update, c)
    so, sn = old_sup.Supervisor(c), new_sup.Supervisor(c)
    fns = {"CGMRES.update, old": lambda: old_update(1.0, x), "CGMRES.update, new": lambda: c.update(1.0, x),
           "Supervisor.update, old": lambda: so.update(1.0, x), "Supervisor.update, new": lambda: sn.update(1.0, x)}
    for f in fns.values():
        for _ in range(2000):
            f()
    best = dict.fromkeys(fns, float("inf"))
    for _ in range(9):
        for k, f in fns.items():
            t0 = time.perf_counter()
            for _ in range(a.calls):
                f()
            best[k] = min(best[k], (time.perf_counter() - t0) / a.calls * 1e6)
    print(f"Scenario {a.scenario}, N = {a.N}, {c.settings.shooting}/{c.settings.derivatives}; µs per call\n")
    print("| call | µs |\n|---|---|")
    for k, v in best.items():
        print(f"| {k} | {v:.2f} |")
    ou = best["Supervisor.update, old"] - best["CGMRES.update, new"]  # both wrap the new update
    nu = best["Supervisor.update, new"] - best["CGMRES.update, new"]
    print(f"| supervisor's own, old | {ou:.2f} |\n| supervisor's own, new | {nu:.2f} |")
    print(f"\nratios new / old: CGMRES.update {best['CGMRES.update, new'] / best['CGMRES.update, old']:.2f}, "
          f"Supervisor.update {best['Supervisor.update, new'] / best['Supervisor.update, old']:.2f}, "
          f"supervisor's own {nu / ou:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
