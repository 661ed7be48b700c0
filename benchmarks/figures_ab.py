#!/usr/bin/env python
"""Drawing a run's figures in one process or two (``save_figures(workers=1)`` vs ``workers=2``).

Runs the scenario once (default ``direct``, its full duration), then saves its figures
``--rounds`` times with each setting, interleaved, into fresh temporary folders, and prints
the wall seconds (median, min) and the ratio two / one. Also checks that both settings wrote
the same bytes. Not a timed test: it measures.

    python benchmarks/figures_ab.py                     # direct, 7 rounds
    python benchmarks/figures_ab.py --scenario planar_direct --rounds 3
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="direct")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="scenario override")
    ap.add_argument("--rounds", type=int, default=7)
    args = ap.parse_args(argv)

    from spacempc.plotting import save_figures
    from spacempc.runs import run_scenario

    res = run_scenario(args.scenario, args.set)
    times: dict[int, list[float]] = {1: [], 2: []}
    files: dict[int, list[bytes]] = {}
    for _ in range(args.rounds):
        for w in (1, 2):
            with tempfile.TemporaryDirectory() as d:
                t0 = time.perf_counter()
                paths = save_figures(res, d, workers=w)
                times[w].append(time.perf_counter() - t0)
                files[w] = [Path(p).read_bytes() for p in paths]
    same = files[1] == files[2]
    print(f"`python benchmarks/figures_ab.py {' '.join(argv if argv is not None else sys.argv[1:])}`: "
          f"{args.scenario}, {res.n} samples, {len(files[1])} figures, {args.rounds} interleaved rounds\n")
    print("| workers | median s | min s |")
    print("|---|---|---|")
    for w in (1, 2):
        print(f"| {w} | {np.median(times[w]):.3f} | {min(times[w]):.3f} |")
    ratios = [b / a for a, b in zip(times[1], times[2])]
    print(f"\ntwo / one: median {np.median(ratios):.2f} (per round {min(ratios):.2f}-{max(ratios):.2f}); "
          f"same bytes: {same}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
