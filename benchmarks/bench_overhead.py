"""Fixed cost per call: the intercept of the linear fit of update time against N.

For every C/GMRES variant and N in ``--N`` (default 5 ... 200) a subprocess runs the direct
scenario in closed loop (ideal actuators, the RK4 plant) and records the wall time of
``CGMRES.update`` and of the supervised update that ``trajectory.csv`` records
(:class:`spacempc.solver.supervisor.Supervisor` around the same controller). The medians are
fitted by least squares against N; the intercept is the fixed cost of one call (dispatch,
argument checks, health checks), the slope the cost per stage. With ``--base REV`` the same
probes run on another commit too (its own sources and kernel cache), rounds interleaved.

Run: ``python benchmarks/bench_overhead.py --base f21fe2a`` (a few minutes plus compiling).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from compare_commits import MEDIAN_UPDATE, ROOT, VARIANTS, run_probe

PROBE = MEDIAN_UPDATE + r'''
name, variants, Ns, n = sys.argv[1], sys.argv[2].split(","), [int(v) for v in sys.argv[3].split(",")], int(sys.argv[4])
print(json.dumps({f"{v} {'supervised' if sup else 'CGMRES'} {N}": median_update(name, v, N, n, sup)
                  for v in variants for N in Ns for sup in (False, True)}))
'''


def _probe(src: Path, cache: Path, name, variants, Ns, n) -> dict:
    return run_probe(src, cache, PROBE, name, ",".join(variants), ",".join(map(str, Ns)), n)


def fit(Ns, ts):
    """Least-squares ``t = a + b N``: (intercept a, slope b, R^2)."""
    A = np.column_stack([np.ones(len(Ns)), np.asarray(Ns, float)])
    coef, *_ = np.linalg.lstsq(A, np.asarray(ts), rcond=None)
    pred = A @ coef
    ss = float(np.sum((ts - np.mean(ts)) ** 2))
    r2 = 1.0 - float(np.sum((ts - pred) ** 2)) / ss if ss > 0 else 1.0
    return float(coef[0]), float(coef[1]), r2


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", help="also measure this commit (any git revision), rounds interleaved")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds per side (default 3)")
    ap.add_argument("--samples", type=int, default=1500, help="updates per probe (default 1500)")
    ap.add_argument("--scenario", default="direct")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--N", default="5,10,25,50,100,200")
    a = ap.parse_args(argv)
    variants, Ns = a.variants.split(","), [int(v) for v in a.N.split(",")]
    with tempfile.TemporaryDirectory(prefix="spacempc-ovh-") as tmp:
        tmp = Path(tmp)
        sides = {"this": (ROOT / "src", tmp / "cache-this")}
        base_tree = tmp / "base"
        if a.base:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(base_tree), a.base], check=True)
            sides = {"base": (base_tree / "src", tmp / "cache-base"), **sides}
        try:
            for src, cache in sides.values():  # compile once, outside the timed rounds
                _probe(src, cache, a.scenario, variants, Ns[:1], 5)
            runs = {k: [] for k in sides}
            for _ in range(a.rounds):
                for k, (src, cache) in sides.items():
                    runs[k].append(_probe(src, cache, a.scenario, variants, Ns, a.samples))
        finally:
            if a.base:
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base_tree)], check=False)
    print(f"Scenario {a.scenario}; median update time over {a.samples} closed-loop samples, median of {a.rounds} rounds; "
          f"fit t = a + b N over N = {Ns}.\n")
    print("| side | variant | call | intercept a (µs) | slope b (µs per stage) | R² | " + " | ".join(f"N={N}" for N in Ns) + " |")
    print("|---|---|---|---|---|---|" + "---|" * len(Ns))
    for v in variants:
        for call in ("CGMRES", "supervised"):
            for side in runs:
                ts = np.array([np.median([r[f"{v} {call} {N}"] for r in runs[side]]) for N in Ns]) * 1e6
                ia, b, r2 = fit(Ns, ts)
                label = "this tree" if side == "this" else f"base {a.base}"
                print(f"| {label} | {v} | {call} | {ia:.2f} | {b:.3f} | {r2:.4f} | " + " | ".join(f"{t:.1f}" for t in ts) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
