#!/usr/bin/env python
"""Benchmark C/GMRES against IPOPT on planar multibody servicers (implicit dynamics, eq. 1).

For each system (one servicer with 1, 2, 3 arm links; two servicers with 2-link arms grasping a
passive body; :mod:`spacempc.multibody.examples`, with a speed limit, a joint limit and a
keep-out disc as general inequalities): the first run (derivation, code generation, numba
compilation, first update; empty kernel cache), then a closed loop with ideal actuators and
the RK4 plant, timing every ``update`` of C/GMRES (single shooting, FD and exact) and of
IPOPT on the same OCP, N = 50, kmax = 5, dt = 0.01 s, growing horizon T_f = 2 s.

    python benchmarks/bench_multibody.py --out benchmarks/results     # ~15 min on 2 cores
    python benchmarks/bench_multibody.py --systems 2 --duration 1     # one system, quick
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SYSTEMS = {"1": (1, False), "2": (2, False), "3": (3, False), "2x2": (2, True)}


def first_run(key: str) -> float:
    """Seconds of a fresh subprocess (empty cache): build, derive, compile, init, one update."""
    code = (
        "import time; t0 = time.perf_counter()\n"
        "import numpy as np, spacempc as smp\n"
        "from spacempc.multibody.examples import servicer_ocp\n"
        f"m = servicer_ocp({SYSTEMS[key][0]}, two={SYSTEMS[key][1]})\n"
        "c = smp.CGMRES(m.ocp, smp.Horizon(2.0, 1.0), smp.SolverSettings(dt=0.01, N=50, kmax=5))\n"
        "x = np.zeros(m.ocp.nx); c.init(0.0, x); c.update(0.01, x)\n"
        "print(time.perf_counter() - t0)\n"
    )
    with tempfile.TemporaryDirectory() as d:
        env = dict(os.environ, SPACEMPC_CACHE_DIR=d)
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def closed_loop(ctrl, prob, duration_s):
    from spacempc.sim.actuators import Ideal
    from spacempc.sim.plant import RK4Plant
    from spacempc.sim.simulate import simulate

    res = simulate(ctrl, RK4Plant(prob), Ideal(), np.zeros(prob.nx), duration_s)
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--systems", nargs="+", default=list(SYSTEMS), choices=list(SYSTEMS))
    ap.add_argument("--duration", type=float, default=3.0, help="closed loop of C/GMRES, s")
    ap.add_argument("--ipopt-duration", type=float, default=0.5, help="closed loop of IPOPT, s")
    ap.add_argument("--no-first-run", action="store_true")
    ap.add_argument("--out", type=Path, default=None, help="write the table there")
    ap.add_argument("--name", default="multibody.md", help="file name of the table in --out")
    args = ap.parse_args(argv)

    import spacempc as smp
    from spacempc.multibody.examples import servicer_ocp
    from spacempc.solver.ipopt import IpoptNMPC

    rows = []
    for key in args.systems:
        n_links, two = SYSTEMS[key]
        fr = float("nan") if args.no_first_run else first_run(key)
        tic = time.perf_counter()
        m = servicer_ocp(n_links, two=two)
        prob = smp.compile_ocp(m.ocp)
        hor = smp.Horizon(2.0, 1.0)
        smp.CGMRES(prob, hor, smp.SolverSettings(dt=0.01, N=50, kmax=5)).init(0.0, np.zeros(prob.nx))
        in_process_s = time.perf_counter() - tic
        row = {"system": key, "nq": len(m.q), "nx": m.ocp.nx, "nu": m.ocp.nu, "ng": m.ocp.ng,
               "nuc": m.ocp.nuc, "first_run_s": fr,
               "in_process_s": in_process_s, "derive_s": prob.derive_s}
        for variant in ("fd", "exact"):
            c = smp.CGMRES(prob, hor, smp.SolverSettings(dt=0.01, N=50, kmax=5, derivatives=variant))
            res = closed_loop(c, prob, args.duration)
            ut = res.update_time_s if hasattr(res, "update_time_s") else np.array(res.update_time)
            row[f"cg_{variant}_us"] = 1e6 * float(np.median(ut))
            row[f"cg_{variant}_p90_us"] = 1e6 * float(np.percentile(ut, 90))
            row[f"cg_{variant}_res"] = float(np.nanmax(res.residual[len(res.residual) // 5:]))
            row[f"cg_{variant}_ok"] = all(s == "ok" for s in res.status)
            # the worst inequality along the closed loop (g <= 0 wanted)
            g = np.zeros(max(m.ocp.ng, 1))
            worst = -np.inf
            for xk, uk in zip(res.x, res.u):
                z = np.zeros(prob.nuc)
                z[: prob.nu] = uk
                prob.g_ineq(0.0, xk, z, prob.p_default, g)
                worst = max(worst, float(g.max()))
            row[f"cg_{variant}_gmax"] = worst
        ip = IpoptNMPC(prob, hor, smp.SolverSettings(dt=0.01, N=50, kmax=5))
        res = closed_loop(ip, prob, args.ipopt_duration)
        ut = res.update_time_s if hasattr(res, "update_time_s") else np.array(res.update_time)
        row["ipopt_us"] = 1e6 * float(np.median(ut[1:]))
        row["speedup_fd"] = row["ipopt_us"] / row["cg_fd_us"]
        rows.append(row)
        print(row, flush=True)

    import numba
    import casadi

    lines = [
        "# spacempc multibody benchmark: C/GMRES vs IPOPT on planar servicers (implicit dynamics)",
        "",
        f"- command: `python benchmarks/bench_multibody.py {' '.join(argv if argv is not None else sys.argv[1:])}`",
        f"- machine: {platform.processor() or platform.machine()}, {os.cpu_count()} logical cores, load "
        f"{[round(v, 2) for v in os.getloadavg()]} at the end (shared machine)",
        f"- software: Python {platform.python_version()}, numpy {np.__version__}, numba {numba.__version__}, "
        f"CasADi {casadi.__version__}; commit {_commit()}",
        f"- N = 50, kmax = 5, dt = 0.01 s, T(t) = 2 s (1 - exp(-t)); C/GMRES single shooting; closed loop "
        f"{args.duration} s (IPOPT {args.ipopt_duration} s) with ideal actuators from x = 0 toward the "
        "base target (1 m, 0.5 m, 0.2 rad); inequalities: base speed <= 0.08 m/s, |q1| <= 1.2 rad, "
        "arm tip outside a 0.4 m disc",
        "- first run: a fresh subprocess with an empty kernel cache: import, build the model, derive, "
        "generate, numba-compile, init (zero-horizon Newton, warm-up) and one update",
        "- in-process start: build + compile_ocp + CGMRES init in this process (with an empty cache for "
        "this code version: derivation (derive s) + numba compilation; with `--no-first-run` the only "
        "first-run figure)",
        "- g_max: the largest inequality value g (<= 0 wanted) along the closed loop (max violation)",
        "",
        "| system | nq | nx | nu | ng | first run s | in-process start s (derive s) | C/GMRES fd median us (p90) | exact median us (p90) | "
        "IPOPT median us | speed-up (fd) | max ||F|| (after 20 %) fd / exact | g_max fd / exact |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    names = {"1": "servicer, 1 link", "2": "servicer, 2 links", "3": "servicer, 3 links",
             "2x2": "2 servicers (2 links) + body"}
    for r in rows:
        lines.append(
            f"| {names[r['system']]} | {r['nq']} | {r['nx']} | {r['nu']} | {r['ng']} | {r['first_run_s']:.1f} | "
            f"{r['in_process_s']:.1f} ({r['derive_s']:.1f}) | "
            f"{r['cg_fd_us']:.0f} ({r['cg_fd_p90_us']:.0f}) | {r['cg_exact_us']:.0f} ({r['cg_exact_p90_us']:.0f}) | "
            f"{r['ipopt_us']:.0f} | {r['speedup_fd']:.0f}x | {r['cg_fd_res']:.1e} / {r['cg_exact_res']:.1e} | "
            f"{r['cg_fd_gmax']:.1e} / {r['cg_exact_gmax']:.1e} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / args.name).write_text(text)
    return 0


def _commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=Path(__file__).parent).stdout.strip()
    except OSError:
        return "?"


if __name__ == "__main__":
    sys.exit(main())
