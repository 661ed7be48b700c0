"""Closed-loop cost of scenarios with this tree's spacempc: the number that a solver change must
keep (issue 13: within 0.01 %).

For each scenario and actuator kind it runs the full closed loop (``spacempc.runs.run_scenario``)
and prints ``J_cl`` (``spacempc.studies.bench.closed_loop_cost``: the OCP's stage cost along the
closed loop). To compare two commits, run it with each one's sources first
on ``PYTHONPATH``, e.g. ``PYTHONPATH=/path/to/other/checkout/src python
benchmarks/closed_loop_cost.py``, and compare the tables.

Run: ``python benchmarks/closed_loop_cost.py`` (direct and cooperative, ideal and the
scenario's ON-OFF actuators; about a minute with cached kernels).
"""

from __future__ import annotations

import argparse
import subprocess
from pathlib import Path

import spacempc
from spacempc import scenario as sc
from spacempc.runs import run_scenario
from spacempc.studies.bench import closed_loop_cost


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", default="direct,cooperative")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="scenario override (repeatable)")
    a = ap.parse_args(argv)
    src = Path(spacempc.__file__).resolve().parents[2]
    try:
        rev = subprocess.run(["git", "-C", str(src), "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                             check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        rev = "unknown"
    print(f"spacempc from {src} (commit {rev}; uncommitted changes are not shown)")
    print("| scenario | actuators | J_cl |")
    print("|---|---|---|")
    for name in a.scenarios.split(","):
        for kind in ("ideal", None):
            over = list(a.set) + ([f"actuator.kind={kind}"] if kind else [])
            s = sc.load(name, over)
            r = run_scenario(s)
            print(f"| {name} | {kind or s.actuator.kind} | {closed_loop_cost(r, s):.12g} |")


if __name__ == "__main__":
    main()
