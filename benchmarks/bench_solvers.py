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
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import targets  # noqa: E402  (benchmarks/targets.py: issue 3's targets and the report quoting them)

from spacempc.io import check_writable_dir  # noqa: E402
from spacempc.progress import configure_logging  # noqa: E402
from spacempc.studies.bench import add_arguments, kwargs_from_args, run_benchmark  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(parser)
    args = parser.parse_args(argv)
    kw = kwargs_from_args(args)
    out = kw.pop("out_dir")
    if out is not None:
        check_writable_dir(out)  # before minutes of benchmark
    if kw.get("progress"):
        configure_logging()
    res = run_benchmark(**kw)
    sys.stdout.write(targets.markdown(res))
    if out is not None:
        targets.save(res, out)
        sys.stdout.write(f"wrote {out}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
