#!/usr/bin/env python
"""Benchmark C/GMRES against IPOPT on planar multibody servicers (implicit dynamics, eq. 1).

For each system (one servicer with 1, 2, 3 arm links and 4 thrusters; two servicers with
2-link arms, 5 thrusters and a reaction wheel each grasping a passive body: 13 DOF, nx 26,
16 inputs; :mod:`spacempc.multibody.examples`, with a speed limit, a joint limit and a keep-out
disc as general inequalities): the first run (model build, derivation, code generation,
compilation, first update; fresh process, empty kernel cache) and the cached start (the same
in a fresh process with that cache), then a closed loop with ideal actuators and the RK4
plant, timing every ``update`` of C/GMRES (single shooting, FD and exact) and of IPOPT on the
same OCP, N = 50, kmax = 5, dt = 0.01 s, growing horizon T_f = 2 s. Where the time goes: the
generated kernels' cost per call (``time.thread_time`` over a compiled loop, median of 7),
their operation counts (multiplications/divisions, additions, ``sincos`` pairs, read from
the kernels' printed bodies) and the kernels' share of an update (single/fd evaluates
F = N (f_keep + hxhu_kept), the sweeps' kernels with the stage cache, kmax + 2 times per update;
single/exact the kept directional kernels ``f_dir_store`` (forcing) or ``f_dir_kept`` (products) and
``hxhu_dir_kept``, kmax + 1 times).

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
KW = {"2x2": {"thrusters": 5, "wheel": "torque"}}
KERNELS = ("f", "hxhu", "f_keep", "hxhu_kept", "f_dir", "hxhu_dir", "f_dir_store", "f_dir_kept", "hxhu_dir_kept")


def _model(key):
    from spacempc.multibody.examples import servicer_ocp

    n_links, two = SYSTEMS[key]
    return servicer_ocp(n_links, two=two, **KW.get(key, {}))


def start(key, m) -> tuple[np.ndarray, dict]:
    """Initial state and parameter overrides of a system's closed loop. One servicer: x = 0
    toward the base target (1 m, 0.5 m, 0.2 rad), as the OCP's defaults say. Two servicers:
    from the assembled rest state (first base at the origin, arms straight; grasps unloaded,
    :meth:`MultibodyModel.rest_state`) to the same assembly with the first base at that target
    (every body's pose targeted), the keep-out disc moved off the arm tip's path; from x = 0
    the grasps would start stretched by metres and the loop diverges."""
    if not SYSTEMS[key][1]:
        return np.zeros(m.ocp.nx), {}
    names = [str(q) for q in m.q]
    joints = {n: 0.0 for n in names if n.endswith("_q")}
    x0 = m.rest_state(fix={"s1b_x": 0.0, "s1b_y": 0.0, "s1b_th": 0.0, **joints})
    xf = m.rest_state(fix={"s1b_x": 1.0, "s1b_y": 0.5, "s1b_th": 0.2, **joints}, guess=x0)
    params = {f"xf{i + 1}": float(v) for i, v in enumerate(xf)}
    params.update(obs_x=2.0, obs_y=1.2)
    return x0, params


def kernel_profile(prob) -> dict:
    """ns per call of the big kernels and their operation counts."""
    from numba import njit

    pm = prob.problem
    rng = np.random.default_rng(0)
    nx, nuc = prob.nx, prob.nuc
    x, z, lm = rng.normal(size=nx) * 0.3, np.abs(rng.normal(size=nuc)), rng.normal(size=nx)
    dx, dz, dl = rng.normal(size=nx), rng.normal(size=nuc), rng.normal(size=nx)
    ox, oz, p = np.empty(nx), np.empty(nuc), prob.p_default
    f, hxhu, f_dir, hxhu_dir = pm.f, pm.hxhu, pm.f_dir, pm.hxhu_dir
    f_keep, hxhu_kept, f_dir_kept, hxhu_dir_kept = pm.f_keep, pm.hxhu_kept, pm.f_dir_kept, pm.hxhu_dir_kept
    f_dir_store = pm.f_dir_store
    keep = np.zeros(pm.NK)
    f_keep(0.0, x, z, p, ox, keep)  # a stage cache of this point for hxhu_kept
    f_dir_store(0.0, x, z, p, 0.0, dx, dz, keep, ox)  # and its residual Jacobian for f_dir_kept

    @njit
    def loop(which, K, x, z, lm, dx, dz, dl, ox, oz, p, keep):
        for _ in range(K):
            x[0] += 1e-12
            if which == 0:
                f(0.0, x, z, p, ox)
            elif which == 1:
                hxhu(0.0, x, z, lm, p, ox, oz)
            elif which == 2:
                f_keep(0.0, x, z, p, ox, keep)
            elif which == 3:
                hxhu_kept(0.0, x, z, lm, p, keep, ox, oz)
            elif which == 4:
                f_dir(0.0, x, z, p, 0.0, dx, dz, ox)
            elif which == 5:
                hxhu_dir(0.0, x, z, lm, p, 0.0, dx, dz, dl, ox, oz)
            elif which == 6:
                f_dir_store(0.0, x, z, p, 0.0, dx, dz, keep, ox)
            elif which == 7:
                f_dir_kept(0.0, x, z, p, 0.0, dx, dz, keep, ox)
            else:
                hxhu_dir_kept(0.0, x, z, lm, p, 0.0, dx, dz, dl, keep, ox, oz)

    out = {}
    K = 4000
    for w, name in enumerate(KERNELS):
        loop(w, 10, x, z, lm, dx, dz, dl, ox, oz, p, keep)
        ts = []
        for _ in range(7):
            t0 = time.thread_time()
            loop(w, K, x, z, lm, dx, dz, dl, ox, oz, p, keep)
            ts.append(time.thread_time() - t0)
        out[f"{name}_ns"] = 1e9 * float(np.median(ts)) / K
        out[f"{name}_ops"] = _ops(getattr(pm, f"_{name}_body", ""))
        # the derived parameters: computed only when p changes (not per call)
        out[f"{name}_pre_ops"] = _ops(getattr(pm, f"_{name}_pre", ""))
    return out


def _ops(src: str) -> tuple[int, int, int]:
    """(multiplications and divisions, additions and subtractions, sincos pairs) of a body."""
    import ast

    mul = add = sc = 0
    for node in ast.walk(ast.parse(src)):
        if isinstance(node, ast.BinOp):
            if isinstance(node.op, (ast.Mult, ast.Div)):
                mul += 1
            elif isinstance(node.op, (ast.Add, ast.Sub)):
                add += 1
        elif isinstance(node, ast.Call) and getattr(node.func, "id", "") == "_sincos":
            sc += 1
    return mul, add, sc


def first_run(key: str) -> tuple[tuple[float, float], tuple[float, float]]:
    """(wall, CPU) seconds of a fresh subprocess with an empty cache (import, build, derive,
    compile, init, one update), then of another one with that cache (the cached start)."""
    code = (
        "import time; t0 = time.perf_counter()\n"
        "import numpy as np, spacempc as smp\n"
        "from spacempc.multibody.examples import servicer_ocp\n"
        f"m = servicer_ocp({SYSTEMS[key][0]}, two={SYSTEMS[key][1]}, **{KW.get(key, {})!r})\n"
        "c = smp.CGMRES(m.ocp, smp.Horizon(2.0, 1.0), smp.SolverSettings(dt=0.01, N=50, kmax=5))\n"
        "x = np.zeros(m.ocp.nx); c.init(0.0, x); c.update(0.01, x)\n"
        "print(time.perf_counter() - t0)\n"
    )
    import resource

    out = []
    with tempfile.TemporaryDirectory() as d:
        env = dict(os.environ, SPACEMPC_CACHE_DIR=d)
        for _ in range(2):
            r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
            r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
            out.append((float(r.stdout.strip().splitlines()[-1]), cpu))
    return out[0], out[1]


def closed_loop(ctrl, prob, duration_s, x0, params):
    from spacempc.sim.actuators import Ideal
    from spacempc.sim.plant import RK4Plant
    from spacempc.sim.simulate import simulate

    res = simulate(ctrl, RK4Plant(prob, params), Ideal(), x0, duration_s)
    return res


def cpu_update_us(ctrl, res, n=60) -> float:
    """Median CPU time (``time.thread_time``, not counting time the OS gives other processes)
    of ``n`` further updates from the closed loop's last state: the figure that load on a
    shared machine inflates least."""
    x = np.asarray(res.x[-1], dtype=float)
    t = float(res.t[-1])
    ts = []
    for _ in range(n):
        t += ctrl.dt
        t0 = time.thread_time()
        ctrl.update(t, x)
        ts.append(time.thread_time() - t0)
    return 1e6 * float(np.median(ts))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--systems", nargs="+", default=list(SYSTEMS), choices=list(SYSTEMS))
    ap.add_argument("--duration", type=float, default=3.0, help="closed loop of C/GMRES, s")
    ap.add_argument("--ipopt-duration", type=float, default=0.5, help="closed loop of IPOPT, s")
    ap.add_argument("--no-first-run", action="store_true")
    ap.add_argument("--out", type=Path, default=None, help="write the table there")
    ap.add_argument("--name", default="multibody.md", help="file name of the table in --out")
    ap.add_argument("--no-ipopt", nargs="*", default=[], choices=list(SYSTEMS),
                    help="systems to run without IPOPT (its closed loop on the two-servicer system takes long)")
    args = ap.parse_args(argv)

    import spacempc as smp
    from spacempc.solver.ipopt import IpoptNMPC

    rows = []
    for key in args.systems:
        fr, cached = ((float("nan"),) * 2,) * 2 if args.no_first_run else first_run(key)
        tic = time.perf_counter()
        m = _model(key)
        prob = smp.compile_ocp(m.ocp)
        hor = smp.Horizon(2.0, 1.0)
        smp.CGMRES(prob, hor, smp.SolverSettings(dt=0.01, N=50, kmax=5)).init(0.0, np.zeros(prob.nx))
        in_process_s = time.perf_counter() - tic
        x0, params = start(key, m)
        p = prob.params(params)
        row = {"system": key, "nq": len(m.q), "nx": m.ocp.nx, "nu": m.ocp.nu, "ng": m.ocp.ng,
               "nuc": m.ocp.nuc, "first_run_s": fr, "cached_s": cached,
               "in_process_s": in_process_s, "derive_s": prob.derive_s}
        row.update(kernel_profile(prob))
        for variant in ("fd", "exact"):
            c = smp.CGMRES(prob, hor, smp.SolverSettings(dt=0.01, N=50, kmax=5, derivatives=variant), params)
            res = closed_loop(c, prob, args.duration, x0, params)
            ut = res.update_time_s if hasattr(res, "update_time_s") else np.array(res.update_time)
            row[f"cg_{variant}_us"] = 1e6 * float(np.median(ut))
            row[f"cg_{variant}_p90_us"] = 1e6 * float(np.percentile(ut, 90))
            row[f"cg_{variant}_cpu_us"] = cpu_update_us(c, res)
            row[f"cg_{variant}_res"] = float(np.nanmax(res.residual[len(res.residual) // 5:]))
            row[f"cg_{variant}_ok"] = all(s == "ok" for s in res.status)
            # the worst inequality along the closed loop (g <= 0 wanted)
            g = np.zeros(max(m.ocp.ng, 1))
            worst = -np.inf
            for xk, uk in zip(res.x, res.u):
                z = np.zeros(prob.nuc)
                z[: prob.nu] = uk
                prob.g_ineq(0.0, xk, z, p, g)
                worst = max(worst, float(g.max()))
            row[f"cg_{variant}_gmax"] = worst
        if key in args.no_ipopt:
            row["ipopt_us"] = row["ipopt_cpu_us"] = float("nan")
        else:
            ip = IpoptNMPC(prob, hor, smp.SolverSettings(dt=0.01, N=50, kmax=5), params)
            res = closed_loop(ip, prob, args.ipopt_duration, x0, params)
            ut = res.update_time_s if hasattr(res, "update_time_s") else np.array(res.update_time)
            row["ipopt_us"] = 1e6 * float(np.median(ut[1:]))
            row["ipopt_cpu_us"] = cpu_update_us(ip, res, n=5)
        row["speedup_fd"] = row["ipopt_us"] / row["cg_fd_us"]
        # the kernels' share of a single/fd update: kmax + 2 F evaluations of N (f_keep + hxhu_kept)
        row["kernel_share_fd"] = 7 * 50 * (row["f_keep_ns"] + row["hxhu_kept_ns"]) * 1e-3 / row["cg_fd_cpu_us"]
        # and of a single/exact update: the prediction with the forcing sweep, then kmax product
        # sweeps, each N stages of the kept directional kernels
        dirk = row["f_dir_kept_ns"] + row["hxhu_dir_kept_ns"]
        row["kernel_share_exact"] = 50 * (row["f_keep_ns"] + row["hxhu_kept_ns"] + row["f_dir_store_ns"] - row["f_dir_kept_ns"]
                                          + 6 * dirk) * 1e-3 / row["cg_exact_cpu_us"]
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
        "arm tip outside a 0.4 m disc; two servicers: from the assembled rest state (grasps "
        "unloaded, `MultibodyModel.rest_state`) to the same assembly with the first base at that "
        "target, the disc moved off the tip's path",
        "- first run: a fresh subprocess with an empty kernel cache: import, build the model, derive, "
        "generate, compile, init (zero-horizon Newton, warm-up) and one update, wall-clock and CPU "
        "(user + system) seconds; cached: the same in "
        "another fresh subprocess with that cache (import and model build dominate)",
        "- in-process start: build + compile_ocp + CGMRES init in this process (derive s: the "
        "derivation alone)",
        "- g_max: the largest inequality value g (<= 0 wanted) along the closed loop (max violation)",
        "- two servicers: 2-link arms, 5 thrusters and an ideal reaction-wheel torque on each base, "
        "compliant grasps of a 400 kg body (13 DOF, 10 thrusters + 4 joint motors + 2 wheels)",
        "",
        "- CPU us: median `time.thread_time` of 60 further updates (IPOPT: 5) from the closed loop's "
        "last state, the figure least inflated by other processes; wall us: median (p90) of the "
        "closed loop's update times",
        "",
        "| system | nq | nx | nu | ng | first run s wall (CPU) | cached start s wall (CPU) | in-process start s (derive s) | "
        "C/GMRES fd CPU us | fd wall us (p90) | exact CPU us | exact wall us (p90) | IPOPT CPU us (wall) | "
        "speed-up fd (CPU) | max ||F|| (after 20 %) fd / exact | g_max fd / exact |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    names = {"1": "servicer, 1 link", "2": "servicer, 2 links", "3": "servicer, 3 links",
             "2x2": "2 servicers (2 links, wheel) + body"}
    for r in rows:
        lines.append(
            f"| {names[r['system']]} | {r['nq']} | {r['nx']} | {r['nu']} | {r['ng']} | "
            f"{r['first_run_s'][0]:.1f} ({r['first_run_s'][1]:.1f}) | {r['cached_s'][0]:.1f} ({r['cached_s'][1]:.1f}) | "
            f"{r['in_process_s']:.1f} ({r['derive_s']:.1f}) | "
            f"{r['cg_fd_cpu_us']:.0f} | {r['cg_fd_us']:.0f} ({r['cg_fd_p90_us']:.0f}) | "
            f"{r['cg_exact_cpu_us']:.0f} | {r['cg_exact_us']:.0f} ({r['cg_exact_p90_us']:.0f}) | "
            f"{r['ipopt_cpu_us']:.0f} ({r['ipopt_us']:.0f}) | {r['ipopt_cpu_us'] / r['cg_fd_cpu_us']:.0f}x | "
            f"{r['cg_fd_res']:.1e} / {r['cg_exact_res']:.1e} | "
            f"{r['cg_fd_gmax']:.1e} / {r['cg_exact_gmax']:.1e} |")
    lines += [
        "",
        "Where the time goes: generated kernels per call (ns, `time.thread_time` over a compiled loop, "
        "median of 7) and their operations (multiplications and divisions / additions and "
        "subtractions / `sincos` pairs, from the printed kernel bodies); kernels' share of a "
        "single/fd update = 7 F evaluations x N (f_keep + hxhu_kept, the sweeps' kernels with the "
        "stage cache) / fd CPU us; of a single/exact update = N (f_keep + hxhu_kept + f_dir_store + "
        "hxhu_dir_kept + 5 (f_dir_kept + hxhu_dir_kept)) / exact CPU us (the prediction with the forcing "
        "sweep, then kmax = 5 product sweeps, on the stage cache). In brackets after the "
        "counts: the operations of the kernel's derived parameters (parameter-only work, computed "
        "once when p changes, not per call).",
        "",
        "| system | " + " | ".join(f"{k} ns (ops)" for k in KERNELS) + " | kernels' share of an fd / exact update |",
        "|---|" + "---|" * len(KERNELS) + "---|",
    ]
    for r in rows:
        cells = [f"{r[k + '_ns']:.0f} ({'/'.join(str(v) for v in r[k + '_ops'])} "
                 f"[{'/'.join(str(v) for v in r[k + '_pre_ops'])}])" for k in KERNELS]
        lines.append(f"| {names[r['system']]} | " + " | ".join(cells)
                     + f" | {100 * r['kernel_share_fd']:.0f} % / {100 * r['kernel_share_exact']:.0f} % |")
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
