#!/usr/bin/env python
"""C/GMRES against IPOPT on the planar cooperative scenario (13 DOF, nx = 26): speed and
closed-loop cost on the same OCP, side by side in one run.

The scenario's own controller settings (N, kmax, horizon, cost, keep-out barrier) with ideal
actuators and the RK4 plant; both controllers close the loop from the scenario's ``x0`` over
the same window (``--duration``, default 1 s: IPOPT takes seconds per update here). Per
controller: the median wall time of an update over the window, the median thread (CPU) time
of a few more updates from the window's last state (the figure load on a shared machine
inflates least), and the closed-loop cost ``J = sum_k dt L(t_k, x_k, z_k)`` of the stage
cost the OCP minimises (dummy-input and barrier terms included; ``z_k`` the controller's
stage 0, so both are charged with the same function) plus the terminal cost at the end, and
the largest difference of the body's pose between the two closed loops.

    python benchmarks/bench_planar.py --out benchmarks/results          # ~5 min on 2 cores
    python benchmarks/bench_planar.py --duration 0.3                    # quick
    python benchmarks/bench_planar.py --set solver.kmax=5 --name planar_kmax5.md --out benchmarks/results
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np


def closed_loop(built, ctrl, duration_s):
    from spacempc.sim.simulate import simulate

    res = simulate(ctrl, built.plant, built.actuator, built.x0.copy(), duration_s)
    return res


def cpu_update_ms(ctrl, res, n) -> float:
    """Median thread time of ``n`` further updates from the loop's last state (ms)."""
    from bench_multibody import cpu_update_us  # the same measurement as the multibody table

    return 1e-3 * cpu_update_us(ctrl, res, n=n)


def closed_loop_cost(prob, res, stages, dt) -> float:
    p = prob.p_default
    J = 0.0
    for k in range(len(stages)):
        J += dt * float(prob.L(float(res.t[k]), np.ascontiguousarray(res.x[k]), np.ascontiguousarray(stages[k]), p))
    return J + float(prob.phi(float(res.t[-1]), np.ascontiguousarray(res.x[-1]), p))


class _Recording:
    """A controller wrapper that keeps each update's stage 0 ``(u, v, mu)``."""

    def __init__(self, ctrl):
        self.ctrl = ctrl
        self.z0: list[np.ndarray] = []

    def __getattr__(self, name):
        return getattr(self.ctrl, name)

    def update(self, t, x):
        u = self.ctrl.update(t, x)
        self.z0.append(np.array(self.ctrl.stages[0], dtype=float))
        return u


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="planar_cooperative")
    ap.add_argument("--duration", type=float, default=1.0, help="closed-loop window, s (both controllers)")
    ap.add_argument("--cpu-updates", type=int, default=5)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="scenario override (repeatable), e.g. --set solver.kmax=5")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--name", default="planar.md", help="file name of the table in --out")
    args = ap.parse_args(argv)

    from spacempc import config, factories
    from spacempc.solver.ipopt import IpoptNMPC

    over = ["actuator.kind=ideal", "supervisor.enabled=false", "plant.kind=rk4"] + list(args.set)
    built = factories.build(config.load(args.scenario, over))
    cg = built.controller
    prob, hor, settings = cg.problem, cg.horizon, cg.settings
    rows = []
    runs = {}
    for name, make in (("C/GMRES (single, fd)", lambda: cg),
                       ("IPOPT (same OCP)", lambda: IpoptNMPC(prob, hor, settings))):
        ctrl = _Recording(make())
        t0 = time.perf_counter()
        res = closed_loop(built, ctrl, args.duration)
        wall = time.perf_counter() - t0
        ut = np.asarray(res.update_time_s, dtype=float)
        rows.append({"name": name, "wall_ms": 1e3 * float(np.median(ut[1:])),
                     "cpu_ms": cpu_update_ms(ctrl.ctrl, res, args.cpu_updates),
                     "J": closed_loop_cost(prob, res, ctrl.z0, res.t[1] - res.t[0]),
                     "residual_max": float(np.nanmax(res.residual)), "loop_s": wall})
        runs[name] = res
    a, b = rows
    xa, xb = runs[a["name"]].x, runs[b["name"]].x
    n = min(len(xa), len(xb))
    dpose = np.abs(xa[:n, :3] - xb[:n, :3]).max(axis=0)
    lines = [
        f"# spacempc: C/GMRES vs IPOPT on {args.scenario} (nx = {prob.nx}, nuc = {prob.nuc}, "
        f"N = {settings.N}, kmax = {settings.kmax})",
        "",
        f"`python benchmarks/bench_planar.py --duration {args.duration}"
        f"{''.join(f' --set {o}' for o in args.set)}` on {platform.node() or 'this machine'} "
        f"({os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f} at the end); ideal actuators, RK4 plant, "
        f"closed loop {args.duration} s from x0 at dt = {settings.dt} s.",
        "",
        "| controller | update, median wall (ms) | update, median CPU (ms) | CPU ratio | closed-loop cost J | J / J_IPOPT - 1 | max ‖F‖ |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(f"| {r['name']} | {r['wall_ms']:.2f} | {r['cpu_ms']:.2f} | {r['cpu_ms'] / a['cpu_ms']:.0f}x | "
                     f"{r['J']:.7g} | {r['J'] / b['J'] - 1:+.1e} | {r['residual_max']:.2g} |")
    lines += ["", f"IPOPT / C/GMRES CPU time per update: {b['cpu_ms'] / a['cpu_ms']:.0f}x; wall: "
              f"{b['wall_ms'] / a['wall_ms']:.0f}x. Largest difference of the body's pose between the two "
              f"closed loops: x {dpose[0]:.2e} m, y {dpose[1]:.2e} m, theta {dpose[2]:.2e} rad."]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / args.name).write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
