#!/usr/bin/env python
"""The MuJoCo plant against spacempc's RK4 plant, open loop: agreement and cost per sample.

For each system (:mod:`spacempc.multibody.examples`: one servicer with a 2-link arm holding a
passive body through a compliant grasp; two such servicers holding the body on a 400 km orbit,
the scenarios' system), the same piecewise-constant input history (thrusters ON-OFF at random,
joint and wheel torques random in their boxes, a new draw every 0.5 s) drives

* ``rk4 xS``: :class:`spacempc.sim.plant.RK4Plant` (the generated kernel, RK4, S steps a sample),
* ``mujoco xS``: :class:`spacempc.multibody.mujoco.MujocoPlant` (MuJoCo's RK4, S steps a sample),

from the same state for ``--duration`` s at dt = 0.01 s, every plant stepped in turn each sample
(so the machine's load falls on all alike). The table gives the largest differences from
``rk4 x1`` (positions m, angles rad, rates) and from a fine reference (``rk4 x16``), and the
median thread time of one sample.

    python benchmarks/bench_mujoco_plant.py                     # both systems, 30 s
    python benchmarks/bench_mujoco_plant.py --systems body --duration 5
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time

import numpy as np

import spacempc as smp
from spacempc.multibody.examples import servicer_system
from spacempc.multibody.mujoco import MujocoPlant, attach
from spacempc.sim.plant import RK4Plant

SYSTEMS = {"body": dict(n_links=2, with_body=True), "two_orbit": dict(n_links=2, two=True, orbit=True)}


def _start(names, two):
    rng = np.random.default_rng(0)
    q = rng.uniform(-0.02, 0.02, len(names))
    reach = 0.5 + 1.0 + 0.9 + 1.0
    q[names.index("tgt_x")] += reach
    q[names.index("tgt_y")] += 0.1
    if two:
        q[names.index("s2b_x")] += 2 * reach
        q[names.index("s2b_y")] += 0.2
        q[names.index("s2b_th")] += math.pi
    return np.concatenate([q, rng.normal(0, 0.02, len(names))])


def run(key: str, duration_s: float, dt: float) -> list[tuple]:
    kw = SYSTEMS[key]
    system = servicer_system(kw["n_links"], two=kw.get("two", False), orbit=kw.get("orbit", False),
                             with_body=kw.get("with_body", False))
    model = system.build()
    attach(model.ocp, system)
    prob = smp.compile_ocp(model.ocp)
    plants = {"rk4 x1": RK4Plant(prob), "rk4 x4": RK4Plant(prob, substeps=4), "rk4 x16": RK4Plant(prob, substeps=16),
              "mujoco x1": MujocoPlant(prob), "mujoco x4": MujocoPlant(prob, substeps=4)}
    rng = np.random.default_rng(1)
    n = int(round(duration_s / dt))
    hold = max(1, int(round(0.5 / dt)))
    prof = np.zeros((n, prob.nu))
    for j, a in enumerate(system.actuators):
        d = rng.uniform(0, 1, n // hold + 1)
        vals = a.upper * (d < 0.3) if a.kind == "thruster" else a.lower + (a.upper - a.lower) * d
        prof[:, j] = np.repeat(vals, hold)[:n]
    names = [str(q) for q in model.q]
    x0 = _start(names, kw.get("two", False))
    xs = {k: x0.copy() for k in plants}
    traj = {k: np.empty((n, len(x0))) for k in plants}
    times = {k: np.empty(n) for k in plants}
    for i in range(n):
        for k, pl in plants.items():
            t0 = time.thread_time()
            xs[k] = pl.step(i * dt, xs[k], prof[i], dt)
            times[k][i] = time.thread_time() - t0
            traj[k][i] = xs[k]
    nq = len(names)
    lin = [i for i, s in enumerate(names) if s.endswith(("_x", "_y"))]
    ang = [i for i in range(nq) if i not in lin]
    rows = []
    for k in plants:
        d1 = np.abs(traj[k] - traj["rk4 x1"])
        dr = np.abs(traj[k] - traj["rk4 x16"])
        rows.append((key, k, d1[:, lin].max(), d1[:, ang].max(), d1[:, nq:].max(), dr[:, lin].max(),
                     dr[:, ang].max(), 1e6 * float(np.median(times[k]))))
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--systems", nargs="+", default=list(SYSTEMS), choices=list(SYSTEMS))
    ap.add_argument("--duration", type=float, default=30.0, help="simulated time, s")
    ap.add_argument("--dt", type=float, default=0.01, help="sample, s")
    args = ap.parse_args(argv)
    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cores, load "
          f"{os.getloadavg()[0]:.1f}; {args.duration:g} s at dt = {args.dt:g} s")
    print("| system | plant | vs rk4 x1: pos m | angle rad | rates | vs rk4 x16: pos m | angle rad "
          "| median sample µs |")
    print("|---|---|---|---|---|---|---|---|")
    for key in args.systems:
        for r in run(key, args.duration, args.dt):
            print(f"| {r[0]} | {r[1]} | {r[2]:.2e} | {r[3]:.2e} | {r[4]:.2e} | {r[5]:.2e} | {r[6]:.2e} | {r[7]:.0f} |",
                  flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
