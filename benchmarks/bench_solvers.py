#!/usr/bin/env python
"""Benchmark C/GMRES (N, kmax, single/multiple shooting, FD/exact derivatives) against IPOPT.

A thin wrapper around :func:`spacempc.studies.bench.run_benchmark` (also ``spacempc bench``): runs the
grid in this process, prints the Markdown report and, with ``--out``, writes ``bench.csv``,
``bench.md``, ``update_time_vs_N.png`` and ``startup.csv``.

    python benchmarks/bench_solvers.py --out benchmarks/results     # full grid, ~10 minutes
    python benchmarks/bench_solvers.py --quick                      # N 25 50, kmax 5, 2 s runs
    python benchmarks/bench_solvers.py --scenario direct --N 50 --kmax 5 --no-startup
"""

from __future__ import annotations

import argparse
import sys

from spacempc.studies.bench import add_arguments, main_from_args


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(parser)
    args = parser.parse_args(argv)
    main_from_args(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
