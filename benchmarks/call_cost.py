"""Where the fixed cost of one ``update`` call goes: Python, numba's dispatch, the compiled work.

At a small grid (default N = 5 on the direct scenario) it times, best of 5 repeats of
``--calls`` calls (wall time, ``time.perf_counter``):

* ``Supervisor.update`` and ``CGMRES.update`` (the public calls);
* the compiled entry ``step_fd(t, x, S)`` called directly (``S`` the controller's buffer);
* compiled no-ops taking ``step_fd``'s three arguments, six arguments (the entry's list before
  the solution and parameters moved into ``S``) and one scalar (numba's dispatch alone);
* the Python statements of ``CGMRES.update`` one by one (``timeit``).

Differences between rows say what each layer costs. Not a timed test: it measures.

Run: ``python benchmarks/call_cost.py`` (about a minute with cached kernels).
"""

from __future__ import annotations

import argparse
import sys
import time
import timeit

import numpy as np
from numba import njit

import spacempc as smp
from spacempc import scenario as sc
from spacempc.solver.supervisor import Supervisor


@njit
def _noop6(t, x, U, dU, p, S):
    return 0.0, 1, 0.0, 0.0, 0.0, 0.0


@njit
def _noop3(t, x, S):
    return 0.0, 1, 0.0, 0.0, 0.0, 0.0


@njit
def _noop1(t):
    return 0.0


def _best_us(fn, calls: int) -> float:
    out = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        out.append((time.perf_counter() - t0) / calls)
    return 1e6 * min(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="direct")
    ap.add_argument("--N", type=int, default=5)
    ap.add_argument("--calls", type=int, default=20000)
    a = ap.parse_args(argv)
    s = sc.load(a.scenario, ["actuator.kind=ideal", f"solver.N={a.N}"])
    ocp = sc.build_ocp(s)
    ctrl = smp.CGMRES(ocp, sc.build_horizon(s), sc.build_settings(s))
    x = np.array(s.task.x0, dtype=float)
    ctrl.init(0.0, x)
    sup = Supervisor(ctrl)
    U, dU, p, S = ctrl.U, ctrl.dU, ctrl.p, ctrl._S
    step = ctrl._core.step_fd
    _noop6(1.0, x, U, dU, p, S)
    _noop3(1.0, x, S)
    _noop1(1.0)
    n = a.calls
    rows = [
        ("Supervisor.update(t, x)", _best_us(lambda: sup.update(1.0, x), n)),
        ("CGMRES.update(t, x)", _best_us(lambda: ctrl.update(1.0, x), n)),
        ("compiled step_fd(t, x, S)", _best_us(lambda: step(1.0, x, S), n)),
        ("compiled no-op, the same 3 arguments", _best_us(lambda: _noop3(1.0, x, S), n)),
        ("compiled no-op, 6 arguments (t, x, U, dU, p, S)", _best_us(lambda: _noop6(1.0, x, U, dU, p, S), n)),
        ("compiled no-op, 1 float argument", _best_us(lambda: _noop1(1.0), n)),
        ("empty Python lambda", _best_us(lambda: None, n)),
    ]
    g = {"ctrl": ctrl, "x": x, "np": np, "time": time}
    stmts = ["np.array(x, dtype=np.float64)", "x.shape != ctrl._xshape", "ctrl._u0.copy()",
             "time.perf_counter()", "st = ctrl.stats; st.residual = 1.0; st.iterations = 3; st.status = 'ok'"]
    for stmt in stmts:
        rows.append((f"`{stmt}`", min(timeit.repeat(stmt, globals=g, number=n, repeat=5)) / n * 1e6))
    print(f"Scenario {a.scenario}, N = {a.N}, single/fd; best of 5 x {n} calls, µs per call.\n")
    print("| call | µs |")
    print("|---|---|")
    for name, us in rows:
        print(f"| {name} | {us:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
