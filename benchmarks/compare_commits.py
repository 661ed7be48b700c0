"""Update time of every C/GMRES variant, this working tree beside another commit, in one run.

Each side runs in its own subprocesses (its own sources on ``PYTHONPATH``, its own kernel
cache), rounds interleaved so that a change in the machine's load hits both alike. Every probe
runs the paper's scenarios in closed loop with ideal actuators and records the wall time of the
public ``update(t, x)``. The table gives the median over rounds of the per-round medians, and
the ratio this tree / base.

``--set KEY=VALUE`` overrides a scenario key on both sides (e.g. the planar scenarios at one
``solver.kmax``); ``--scenarios servicer2`` (1-3 links) runs bench_multibody's servicer instead
(N from ``--N``, kmax 5, from rest toward its target). Run: ``python benchmarks/compare_commits.py --base 9077367`` (about 3 minutes, more with
compiling). Used for the cost of issue 8's changes (no ``reassoc`` fast-math, scaled FD steps)
and for issue 13's (``--base f21fe2a --N 50,100``; the last two columns are each variant's
time over single/fd's on the same side, scenario and N).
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

#: Python source each side runs in its own subprocess (with that side's spacempc): the median
#: wall time of the public ``update(t, x)`` over ``n`` closed-loop samples of one scenario and
#: variant (ideal actuators, the RK4 plant), optionally through the supervisor. Shared with
#: bench_overhead.py.
MEDIAN_UPDATE = r'''
import json, sys, time
import numpy as np
import spacempc as smp
from spacempc import scenario as sc


def median_update(name, variant, N, n, supervised=False, overrides=()):
    shoot, der = variant.split("/")
    if name.startswith("servicer"):  # servicer1..3: spacempc.multibody.examples (bench_multibody's)
        from spacempc.multibody.examples import servicer_ocp
        ocp = servicer_ocp(int(name[8:])).ocp
        ctrl = smp.CGMRES(ocp, smp.Horizon(2.0, 1.0),
                          smp.SolverSettings(dt=0.01, N=N, kmax=5, shooting=shoot, derivatives=der))
        x = np.zeros(ocp.nx)
    else:
        s = sc.load(name, [f"solver.shooting={shoot}", f"solver.derivatives={der}", "actuator.kind=ideal",
                           f"solver.N={N}", *overrides])
        ocp = sc.build_ocp(s)
        ctrl = smp.CGMRES(ocp, sc.build_horizon(s), sc.build_settings(s))
        x = np.array(s.task.x0, dtype=float)
    if supervised:
        from spacempc.solver.supervisor import Supervisor
        ctrl = Supervisor(ctrl)
    plant = smp.RK4Plant(ocp)
    dt = ctrl.dt
    ctrl.init(0.0, x)
    ts = np.empty(n)
    for k in range(n):
        t = k * dt
        tic = time.perf_counter()
        u = ctrl.update(t, x)
        ts[k] = time.perf_counter() - tic
        x = plant.step(t, x, u[None, :], dt)
    return float(np.median(ts))
'''

PROBE = MEDIAN_UPDATE + r'''
names, variants, n = sys.argv[1].split(","), sys.argv[2].split(","), int(sys.argv[3])
Ns = [int(v) for v in sys.argv[4].split(",")]
over = json.loads(sys.argv[5]) if len(sys.argv) > 5 else []
print(json.dumps({f"{name} N={N} {v}": median_update(name, v, N, n, overrides=over)
                  for name in names for N in Ns for v in variants}))
'''


def run_probe(src: Path, cache: Path, probe: str, *args) -> dict:
    """Run ``probe`` (Python source printing one JSON object) against the sources ``src`` with
    the kernel cache ``cache``; its JSON."""
    env = dict(os.environ, PYTHONPATH=str(src), SPACEMPC_CACHE_DIR=str(cache), MPLBACKEND="Agg")
    r = subprocess.run([sys.executable, "-c", probe, *map(str, args)], env=env, capture_output=True, text=True,
                       check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


def _probe(src: Path, cache: Path, names, variants, n, Ns, overrides=()) -> dict:
    return run_probe(src, cache, PROBE, ",".join(names), ",".join(variants), n, ",".join(map(str, Ns)),
                     json.dumps(list(overrides)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True, help="the commit to compare against (any git revision)")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds per side (default 3)")
    ap.add_argument("--samples", type=int, default=2000, help="updates per probe (default 2000)")
    ap.add_argument("--scenarios", default="direct,cooperative")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--N", default="50", help="horizon grid sizes, comma separated (default 50)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="scenario override for both sides (repeatable), e.g. --set solver.kmax=5")
    ap.add_argument("--caches", help="folder for the two sides' kernel caches, kept between runs "
                    "(default: a temporary one, so both sides compile first)")
    a = ap.parse_args(argv)
    names, variants, Ns = a.scenarios.split(","), a.variants.split(","), [int(v) for v in a.N.split(",")]
    with tempfile.TemporaryDirectory(prefix="spacempc-cmp-") as tmp:
        tmp = Path(tmp)
        caches = Path(a.caches) if a.caches else tmp
        base_tree = tmp / "base"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(base_tree), a.base], check=True)
        try:
            sides = {"base": (base_tree / "src", caches / "cache-base"), "this": (ROOT / "src", caches / "cache-this")}
            for src, cache in sides.values():  # compile once, outside the timed rounds
                _probe(src, cache, names, variants, 10, Ns[:1], a.set)
            runs = {k: [] for k in sides}
            for _ in range(a.rounds):
                for k, (src, cache) in sides.items():
                    runs[k].append(_probe(src, cache, names, variants, a.samples, Ns, a.set))
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base_tree)], check=False)
    load = os.getloadavg()
    print(f"{a.rounds} interleaved rounds of {a.samples} closed-loop updates per case; load average "
          f"{load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} (1 / 5 / 15 min) at the end.\n")
    med = {k: {case: float(np.median([r[case] for r in runs[k]])) * 1e6 for case in runs[k][0]} for k in runs}
    print(f"| case (median update, µs) | base {a.base} | this tree | this / base | base / its single/fd | this / its single/fd |")
    print("|---|---|---|---|---|---|")
    for case in runs["base"][0]:
        b, t = med["base"][case], med["this"][case]
        ref = case.rsplit(" ", 1)[0] + " single/fd"
        rb = f"{b / med['base'][ref]:.2f}" if ref in med["base"] else "—"
        rt = f"{t / med['this'][ref]:.2f}" if ref in med["this"] else "—"
        print(f"| {case} | {b:.1f} | {t:.1f} | {t / b:.2f} | {rb} | {rt} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
