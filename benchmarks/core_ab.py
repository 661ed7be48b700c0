"""The compiled update of this tree's solver core beside another commit's, in one process.

The solver core (``src/spacempc/solver/core/*.py``) is copied into every generated package,
which is named by a digest of those sources; so another commit's core can be generated and
compiled beside this tree's in the same process, with the same problem kernels, the same GMRES
and the same numba. That takes the VM's changes of speed (about 2x, within seconds) out of an
A/B of the core: for each scenario, variant and N, both sides' controllers are brought to the
same closed-loop state (:func:`profile_update._build`: 300 samples with ideal actuators), their
bits compared (the solution after one more update), then each round times ``--reps`` compiled
updates ``step(t, x, S)`` of each side on fresh copies of its buffer (CPU time, the copying timed
alone and subtracted), the sides interleaved. The table gives the median µs over the rounds and
the median of the per-round ratios this / base.

Only the core is swapped: the other commit's core must fit this tree's code generator, problem
kernels and GMRES (true for commits that changed only the core); its ``integrate.py`` (the
plant's RK4, which brings both sides to the closed-loop state and is not timed) is this tree's.
Not a timed test: it measures.

Run: ``python benchmarks/core_ab.py --base 813013e`` (a few minutes with compiling; add
``--scenarios planar_cooperative --N 50 --reps 20`` for the planar model).
"""

from __future__ import annotations

import argparse
import hashlib
import subprocess
import sys
from pathlib import Path

import numpy as np

import spacempc.codegen as cg
from profile_update import _build  # the controller at a closed-loop state (300 samples)
from variant_ratios import VARIANTS, case, interleaved_us

ROOT = Path(__file__).resolve().parents[1]
CORE = "src/spacempc/solver/core"


def core_sources(rev: str) -> dict[str, bytes]:
    """``{file name: source}`` of the solver core at ``rev`` (``__init__.py`` left out, as the
    generator does)."""
    names = subprocess.run(["git", "-C", str(ROOT), "ls-tree", "--name-only", f"{rev}:{CORE}"],
                           capture_output=True, text=True, check=True).stdout.split()
    return {n: subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:{CORE}/{n}"], capture_output=True,
                              check=True).stdout for n in sorted(names) if n.endswith(".py") and n != "__init__.py"}


def build_with_core(sources: dict[str, bytes] | None, name: str, variant: str, N: int):
    """:func:`_build` with the given core sources (``None``: this tree's)."""
    saved = cg._CORE_SOURCES, cg._CORE_DIGEST
    if sources is not None:
        h = hashlib.sha256(saved[1].encode())
        for n, src in sources.items():
            h.update(n.encode())
            h.update(src)
        cg._CORE_SOURCES, cg._CORE_DIGEST = sources, h.hexdigest()[:len(saved[1])]
    try:
        cg.clear_memory_cache()
        return _build(name, variant, N)
    finally:
        cg._CORE_SOURCES, cg._CORE_DIGEST = saved
        cg.clear_memory_cache()


def compare(base: dict[str, bytes], name: str, variant: str, N: int, reps: int, rounds: int):
    """``(base µs, this µs, median ratio this / base, same bits)`` of one case."""
    cases = [case(*build_with_core(src, name, variant, N)) for src in (base, None)]
    same = bool(np.array_equal(cases[0][4], cases[1][4], equal_nan=True))  # the buffers after one update
    rows = interleaved_us(cases, reps, rounds)
    med = np.median(rows, axis=0)
    return med[0], med[1], float(np.median(rows[:, 1] / rows[:, 0])), same


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True, help="the commit whose solver core to compare against")
    ap.add_argument("--scenarios", default="direct,cooperative")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--N", default="50,100", help="horizon grid sizes, comma separated (default 50,100)")
    ap.add_argument("--reps", type=int, help="updates per side and round (default 20000 / N)")
    ap.add_argument("--rounds", type=int, default=31)
    a = ap.parse_args(argv)
    base = core_sources(a.base)
    base["integrate.py"] = cg._CORE_SOURCES["integrate.py"]  # the plant's RK4 (not timed) follows this tree's plant
    print(f"Compiled update, CPU µs (median over {a.rounds} interleaved rounds), this tree's solver core "
          f"against {a.base}'s, in one process; bits: the buffer after one update.\n")
    print(f"| scenario | N | variant | base {a.base} | this tree | this / base | same bits |")
    print("|---|---|---|---|---|---|---|")
    for name in a.scenarios.split(","):
        for N in (int(v) for v in a.N.split(",")):
            for v in a.variants.split(","):
                b, t, r, same = compare(base, name, v, N, a.reps or max(5, 20000 // N), a.rounds)
                print(f"| {name} | {N} | {v} | {b:.2f} | {t:.2f} | {r:.3f} | {'yes' if same else 'NO'} |",
                      flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
