"""GMRES's Arnoldi step of this tree against another commit's, in one process: bits and time.

``solver/gmres.py`` is problem independent, so the other commit's copy can be compiled beside
this tree's (same numba, same fast-math flags). For each vector length both run the same
``kmax`` Arnoldi steps from the same random start; the script checks that every output (basis,
Hessenberg matrix, rotations, orthogonalised vectors) is bit-identical, then times both
interleaved (CPU time, median of ``--rounds`` rounds) and prints the ratio this / other.

Run: ``python benchmarks/arnoldi_ab.py --base 6f3e1a2`` (any revision; a few seconds of
compiling, then about half a minute).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
import types as pytypes
from pathlib import Path

import numpy as np
from numba import njit

import spacempc._jit as jit
import spacempc.solver.gmres  # noqa: F401  (the module; spacempc.solver.gmres the attribute is the function)

ROOT = Path(__file__).resolve().parents[1]
THIS = sys.modules["spacempc.solver.gmres"]


def load_other(rev: str):
    """The ``solver/gmres.py`` of ``rev``, compiled (uncached) under another module name."""
    src = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:src/spacempc/solver/gmres.py"], capture_output=True,
                         text=True, check=True).stdout
    src = src.replace("from .._jit import njit_cached", "from spacempc._jit import njit_cached")
    src = src.replace("from .core.views import row", "from spacempc.solver.core.views import row")
    src = src.replace("njit_cached(", "_njit(")
    mod = pytypes.ModuleType(f"gmres_{rev}")
    mod.__dict__["_njit"] = lambda **o: (lambda f: njit(fastmath=jit.FASTMATH, **o)(f))
    exec(compile(src, f"gmres@{rev}.py", "exec"), mod.__dict__)
    return mod


def run_steps(mod, n: int, kmax: int, seed: int):
    rng = np.random.default_rng(seed)
    V, Hm, small = np.zeros((kmax + 1, n)), np.zeros((kmax + 1, kmax)), np.zeros((4, kmax + 1))
    mod.gmres_start(rng.normal(size=n), V, small[2])
    ws = []
    for k in range(kmax):
        w = rng.normal(size=n) * 10.0 ** rng.uniform(-3, 3) + 0.5 * V[k]
        mod.arnoldi_givens(V, Hm, small[0], small[1], small[2], k, w, 0.0)
        ws.append(w)
    return V, Hm, small, np.array(ws)


def timing_loop(mod):
    arnoldi = mod.arnoldi_givens

    @njit
    def loop(reps, V, Hm, small, W, w, kmax):
        m = 0
        for _ in range(reps):
            for k in range(kmax):
                w[:] = W[k]
                if arnoldi(V, Hm, small[0], small[1], small[2], k, w, 0.0):
                    m += 1
        return m

    return loop


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True, help="the other commit (any git revision)")
    ap.add_argument("--kmax", type=int, default=5)
    ap.add_argument("--n", default="6,30,150,300,600", help="vector lengths (N * nuc), comma separated")
    ap.add_argument("--rounds", type=int, default=15)
    a = ap.parse_args(argv)
    other = load_other(a.base)
    sides = {"this": THIS, a.base: other}
    loops = {k: timing_loop(m) for k, m in sides.items()}
    print(f"{a.kmax} Arnoldi steps, CPU µs per call of all of them (median of {a.rounds} interleaved rounds).\n")
    print(f"| n | bit-identical | this | {a.base} | this / {a.base} |")
    print("|---|---|---|---|---|")
    for n in (int(v) for v in a.n.split(",")):
        outs = [run_steps(m, n, a.kmax, n) for m in sides.values()]
        same = all(np.array_equal(x, y) for x, y in zip(*outs))
        rng = np.random.default_rng(1)
        W = rng.normal(size=(a.kmax, n))
        V, Hm, small, w = np.zeros((a.kmax + 1, n)), np.zeros((a.kmax + 1, a.kmax)), np.zeros((4, a.kmax + 1)), np.zeros(n)
        THIS.gmres_start(rng.normal(size=n), V, small[2])
        reps = max(200, 100000 // n)
        res = {k: [] for k in sides}
        for f in loops.values():
            f(1, V, Hm, small, W, w, a.kmax)
        for _ in range(a.rounds):
            for k, f in loops.items():
                t0 = time.thread_time()
                f(reps, V, Hm, small, W, w, a.kmax)
                res[k].append((time.thread_time() - t0) / reps * 1e6)
        ratio = float(np.median(np.array(res["this"]) / np.array(res[a.base])))
        print(f"| {n} | {'yes' if same else '**no**'} | {np.median(res['this']):.3f} | {np.median(res[a.base]):.3f} | "
              f"{ratio:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
