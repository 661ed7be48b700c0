"""How much of a cached start is numba's own: fresh processes, side by side.

Rows (each a new Python process, best and median of ``--repeats``, wall seconds):

* ``import numpy, numba`` -- the imports alone;
* ``numba floor`` -- those imports, then the first call of one trivial ``cache=True`` function
  whose machine code is already on disk (numba loads its typing registries at the first call;
  its BLAS check imports ``scipy.linalg`` when SciPy is installed);
* ``import spacempc``;
* ``spacempc cached start`` -- ``import spacempc``, load and build the scenario, ``init`` and
  the first ``update``, with the problem's kernels already in the cache (issue 13's "cached
  start").

Not a timed test: it measures. Run: ``python benchmarks/start_floor.py [--scenario direct]``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import textwrap

FLOOR = textwrap.dedent("""
    import time; t0 = time.perf_counter()
    import numpy as np, numba
    @numba.njit(cache=True)
    def f(a):
        return a[0] + 1.0
    f(np.zeros(2))
    print(time.perf_counter() - t0)
""")
IMPORTS = "import time; t0 = time.perf_counter()\nimport numpy, numba\nprint(time.perf_counter() - t0)\n"
IMPORT_PKG = "import time; t0 = time.perf_counter()\nimport spacempc\nprint(time.perf_counter() - t0)\n"
START = textwrap.dedent("""
    import time; t0 = time.perf_counter()
    from spacempc import config, factories
    b = factories.build(config.load({scenario!r}, []))
    b.controller.init(0.0, b.x0)
    b.controller.update(0.0, b.x0)
    print(time.perf_counter() - t0)
""")


def _time(code: str, env: dict, cwd: str) -> float:
    """Run ``code`` as a script file in ``cwd`` (numba caches functions of files only)."""
    script = os.path.join(cwd, f"timed_{abs(hash(code))}.py")
    with open(script, "w") as fh:
        fh.write(code)
    out = subprocess.run([sys.executable, script], env=env, cwd=cwd, capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"a timed process failed:\n{out.stderr[-2000:]}")
    return float(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="direct")
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, NUMBA_CACHE_DIR=os.path.join(tmp, "numba"))
        start = START.format(scenario=a.scenario)
        rows = [("import numpy, numba", IMPORTS), ("numba floor (imports + first cached call)", FLOOR),
                ("import spacempc", IMPORT_PKG), (f"spacempc cached start ({a.scenario})", start)]
        for _, code in rows:  # fill the caches (numba's in tmp, spacempc's where it always is)
            _time(code, env, tmp)
        times = {name: [] for name, _ in rows}
        for _ in range(a.repeats):  # interleaved
            for name, code in rows:
                times[name].append(_time(code, env, tmp))
    print(f"Fresh processes, {a.repeats} interleaved repeats, wall s\n")
    print("| process | best | median |\n|---|---|---|")
    for name, v in times.items():
        print(f"| {name} | {min(v):.2f} | {statistics.median(v):.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
