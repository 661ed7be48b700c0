"""A hash of each variant's closed loop, to check that a change left the numbers bit for bit.

Runs each scenario as it is declared (Supervisor + C/GMRES, its actuators, the RK4 plant) for
``--duration`` seconds with each solver variant, and prints a short SHA-1 of every float column
of ``Result.to_dataframe()`` except the timings (states, inputs, commands, residuals, ...). Run it
with each tree's sources on ``PYTHONPATH`` (and its own ``SPACEMPC_CACHE_DIR``) and compare the
lines: equal hashes are equal closed loops. Not a test: a tool for A/B checks.

Run: ``python benchmarks/closed_loop_bits.py`` (about two minutes with cached kernels).
"""

from __future__ import annotations

import argparse
import hashlib
import sys

import numpy as np

from spacempc import runs

VARIANTS = ["single/fd", "single/exact", "multiple/fd", "multiple/exact"]
TIMINGS = {"update_time_s", "wall_time_s"}


def loop_hash(scenario: str, variant: str, duration_s: float) -> str:
    shoot, der = variant.split("/")
    s = runs._as_scenario(scenario, [f"simulation.duration_s={duration_s}", f"solver.shooting={shoot}",
                                     f"solver.derivatives={der}"])
    df = runs.build(s).simulate().to_dataframe()
    cols = [c for c in df.columns if c not in TIMINGS and df[c].dtype.kind == "f"]
    return hashlib.sha1(np.ascontiguousarray(df[cols].to_numpy()).tobytes()).hexdigest()[:12]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", default="direct,cooperative")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--duration", type=float, default=15.0, help="simulated seconds (default 15)")
    a = ap.parse_args(argv)
    for name in a.scenarios.split(","):
        for v in a.variants.split(","):
            print(f"{name} {v} {loop_hash(name, v, a.duration)}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
