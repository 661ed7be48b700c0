"""First and cached runs of the CLI, this working tree beside another commit, interleaved.

Issue 13's first-run figure: the whole wall time of ``spacempc run direct --set
simulation.duration_s=1`` in a fresh process with empty kernel caches (import, derivation, code
generation, compilation, the loop, the files and figures), then the same command again with the
caches it left (the cached run). Each side runs its own sources (``PYTHONPATH``; the other
commit from a temporary ``git worktree``) with its own empty ``SPACEMPC_CACHE_DIR`` and
``NUMBA_CACHE_DIR`` per probe; the sides alternate probe by probe, so that the VM's changes of
speed (about 2x, for minutes) hit both alike. The table gives each side's median over
``--rounds`` and the median of the per-round ratios this / base. Not a timed test: it measures.

Run: ``python benchmarks/first_run_ab.py --base 813013e`` (about 15 minutes for the four
variants and three rounds on the 2-core VM; ``--variants single/fd --rounds 2`` for a quick look).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
VARIANTS = ["single/fd", "single/exact", "multiple/fd", "multiple/exact"]


def probe(src: Path, variant: str, scenario: str, duration_s: float) -> tuple[float, float]:
    """``(first, cached)`` wall seconds of the CLI run with ``src`` on ``PYTHONPATH``."""
    shoot, der = variant.split("/")
    with tempfile.TemporaryDirectory(prefix="spacempc-first-") as tmp:
        env = dict(os.environ, PYTHONPATH=str(src), SPACEMPC_CACHE_DIR=os.path.join(tmp, "kernels"),
                   NUMBA_CACHE_DIR=os.path.join(tmp, "numba"))
        out = []
        for k in range(2):
            cmd = [sys.executable, "-m", "spacempc", "run", scenario, "--set", f"simulation.duration_s={duration_s}",
                   "--set", f"solver.shooting={shoot}", "--set", f"solver.derivatives={der}",
                   "--out", os.path.join(tmp, f"out{k}")]
            t0 = time.perf_counter()
            r = subprocess.run(cmd, env=env, cwd=tmp, capture_output=True, text=True)
            out.append(time.perf_counter() - t0)
            if r.returncode != 0:
                raise RuntimeError(f"{' '.join(cmd)} (PYTHONPATH={src}) failed:\n{r.stderr[-2000:]}")
        return out[0], out[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True, help="the commit to compare against (any git revision)")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--scenario", default="direct")
    ap.add_argument("--duration", type=float, default=1.0, help="simulation.duration_s (default 1)")
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args(argv)
    rev = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", a.base], capture_output=True, text=True,
                         check=True).stdout.strip()
    with tempfile.TemporaryDirectory(prefix="spacempc-base-") as wt:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "-f", "--detach", wt, rev], check=True,
                       capture_output=True)
        try:
            sides = {"base": Path(wt) / "src", "this": ROOT / "src"}
            res: dict[tuple[str, str], list[tuple[float, float]]] = {}
            for r in range(a.rounds):
                for v in a.variants.split(","):
                    for side, src in sides.items():
                        res.setdefault((v, side), []).append(probe(src, v, a.scenario, a.duration))
                        f, c = res[(v, side)][-1]
                        print(f"round {r + 1} {v:15s} {side:4s} first {f:6.2f} s  cached {c:5.2f} s", file=sys.stderr,
                              flush=True)
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", wt], capture_output=True)
    print(f"`spacempc run {a.scenario} --set simulation.duration_s={a.duration:g}`, wall s, fresh processes, "
          f"{a.rounds} interleaved rounds; load average {os.getloadavg()[0]:.1f} at the end.\n")
    print(f"| variant | first, base {rev} | first, this tree | this / base | cached, base | cached, this | this / base |")
    print("|---|---|---|---|---|---|---|")
    for v in a.variants.split(","):
        b, t = np.array(res[(v, "base")]), np.array(res[(v, "this")])
        print(f"| {v} | {np.median(b[:, 0]):.2f} | {np.median(t[:, 0]):.2f} | {np.median(t[:, 0] / b[:, 0]):.2f} | "
              f"{np.median(b[:, 1]):.2f} | {np.median(t[:, 1]):.2f} | {np.median(t[:, 1] / b[:, 1]):.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
