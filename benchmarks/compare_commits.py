"""Update time of every C/GMRES variant, this working tree beside another commit, in one run.

Each side runs in its own subprocesses (its own sources on ``PYTHONPATH``, its own kernel
cache), rounds interleaved so that a change in the machine's load hits both alike. Every probe
runs the paper's scenarios in closed loop with ideal actuators and records the wall time of the
public ``update(t, x)``. The table gives the median over rounds of the per-round medians, and
the ratio this tree / base.

Run: ``python benchmarks/compare_commits.py --base 9077367`` (about 3 minutes, more with
compiling). Used for the cost of issue 8's changes (no ``reassoc`` fast-math, scaled FD steps).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
VARIANTS = ["single/fd", "single/exact", "multiple/fd", "multiple/exact"]

PROBE = r'''
import json, sys, time
import numpy as np
import spacempc as smp
from spacempc import scenario as sc
names, variants, n = sys.argv[1].split(","), sys.argv[2].split(","), int(sys.argv[3])
out = {}
for name in names:
    for v in variants:
        shoot, der = v.split("/")
        s = sc.load(name, [f"solver.shooting={shoot}", f"solver.derivatives={der}", "actuator.kind=ideal"])
        ocp = sc.build_ocp(s)
        ctrl = smp.CGMRES(ocp, sc.build_horizon(s), sc.build_settings(s))
        plant = smp.RK4Plant(ocp)
        x = np.array(s.task.x0, dtype=float)
        dt = ctrl.dt
        ctrl.init(0.0, x)
        ts = np.empty(n)
        for k in range(n):
            t = k * dt
            tic = time.perf_counter()
            u = ctrl.update(t, x)
            ts[k] = time.perf_counter() - tic
            x = plant.step(t, x, u[None, :], dt)
        out[f"{name} {v}"] = float(np.median(ts))
print(json.dumps(out))
'''


def _probe(src: Path, cache: Path, names, variants, n) -> dict:
    env = dict(os.environ, PYTHONPATH=str(src), SPACEMPC_CACHE_DIR=str(cache), MPLBACKEND="Agg")
    r = subprocess.run([sys.executable, "-c", PROBE, ",".join(names), ",".join(variants), str(n)],
                       env=env, capture_output=True, text=True, check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True, help="the commit to compare against (any git revision)")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds per side (default 3)")
    ap.add_argument("--samples", type=int, default=2000, help="updates per probe (default 2000)")
    ap.add_argument("--scenarios", default="direct,cooperative")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    a = ap.parse_args(argv)
    names, variants = a.scenarios.split(","), a.variants.split(",")
    with tempfile.TemporaryDirectory(prefix="spacempc-cmp-") as tmp:
        tmp = Path(tmp)
        base_tree = tmp / "base"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(base_tree), a.base], check=True)
        try:
            sides = {"base": (base_tree / "src", tmp / "cache-base"), "this": (ROOT / "src", tmp / "cache-this")}
            for src, cache in sides.values():  # compile once, outside the timed rounds
                _probe(src, cache, names, variants, 10)
            runs = {k: [] for k in sides}
            for _ in range(a.rounds):
                for k, (src, cache) in sides.items():
                    runs[k].append(_probe(src, cache, names, variants, a.samples))
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base_tree)], check=False)
    print(f"| case (median update, µs) | base {a.base} | this tree | this / base |")
    print("|---|---|---|---|")
    for case in runs["base"][0]:
        b = float(np.median([r[case] for r in runs["base"]])) * 1e6
        t = float(np.median([r[case] for r in runs["this"]])) * 1e6
        print(f"| {case} | {b:.1f} | {t:.1f} | {t / b:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
