"""The benchmark's surroundings: the machine it ran on (:func:`machine_info`) and the start-up
cost of a fresh process, first run and cached (:func:`measure_startup`)."""

from __future__ import annotations

import json
import logging
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from spacempc.config.render import override_string

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["machine_info", "measure_startup"]

log = logging.getLogger("spacempc")


def machine_info() -> dict[str, Any]:
    """CPU model (``lscpu``), logical cores, load average, Python/numba/CasADi versions, git commit."""
    info: dict[str, Any] = {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count()}
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=10).stdout
        for line in out.splitlines():
            key, _, val = line.partition(":")
            if key.strip() == "Model name":
                info["cpu"] = val.strip()
            elif key.strip() == "CPU(s)":
                info["cores"] = int(val.strip())
    except (OSError, ValueError, subprocess.SubprocessError):
        pass
    try:
        info["load_avg"] = [round(v, 2) for v in os.getloadavg()]
    except OSError:  # pragma: no cover
        pass
    info["python"] = platform.python_version()
    for mod in ("numpy", "numba", "casadi"):
        try:
            info[mod] = __import__(mod).__version__
        except Exception:  # pragma: no cover
            info[mod] = None
    try:
        here = Path(__file__).resolve().parent
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=here, capture_output=True,
                                text=True, timeout=10)
        if commit.returncode == 0:
            dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                                   capture_output=True, text=True, timeout=10).stdout.strip()
            info["commit"] = commit.stdout.strip() + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):  # pragma: no cover
        pass
    return info


_STARTUP_CODE = r"""
import json, sys, time
t0 = time.perf_counter()
from spacempc import scenario as sc
t1 = time.perf_counter()
s = sc.load(sys.argv[1], json.loads(sys.argv[2]))
b = sc.build(s)
t2 = time.perf_counter()
c = b.controller
c.init(0.0, b.x0)
u = c.update(0.0, b.x0)
t3 = time.perf_counter()
p = getattr(c, "problem", None)
print("SPACEMPC_STARTUP " + json.dumps({"import_s": t1 - t0, "build_s": t2 - t1,
      "first_update_s": t3 - t2, "total_s": t3 - t0, "derive_s": getattr(p, "derive_s", None),
      "cached": getattr(p, "cached", None), "u_finite": bool(all(v == v for v in u))}))
"""


def _startup_once(scenario: str, overrides: list[str], env: dict, timeout_s: float) -> dict[str, Any]:
    tic = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", _STARTUP_CODE, scenario, json.dumps(overrides)],
                          env=env, capture_output=True, text=True, timeout=timeout_s)
    wall = time.perf_counter() - tic
    for line in proc.stdout.splitlines():
        if line.startswith("SPACEMPC_STARTUP "):
            out = json.loads(line[len("SPACEMPC_STARTUP "):])
            out["wall_s"] = wall
            return out
    tail = " ".join((proc.stderr or proc.stdout).split())[-300:]
    raise RuntimeError(f"start-up probe failed (exit {proc.returncode}): {tail}")


def cell_values(scenario: str, N: int, kmax: int, shooting: str, derivatives: str) -> dict[str, Any]:
    """The typed values of a start-up probe (the bench cell's, ideal actuators)."""
    from spacempc.studies.bench import BenchCell

    return BenchCell(scenario, N, kmax, shooting, derivatives).values("ideal", None)


def measure_startup(scenarios: Sequence[str] = ("direct", "cooperative"),
                    families: Sequence[tuple[str, str]] = (("single", "fd"),),
                    N: int = 50, kmax: int = 5, timeout_s: float = 300.0,
                    progress: bool = False) -> pd.DataFrame:
    """First-run and cached start-up, each in a fresh Python subprocess.

    For every scenario and ``(shooting, derivatives)`` family, with a fresh temporary kernel cache
    (``SPACEMPC_CACHE_DIR``) and numba cache (``NUMBA_CACHE_DIR``):

    * first run: import + build (SymPy derivation, code generation) + ``init`` and the first
      ``update`` (numba compilation of every kernel that update needs);
    * cached start: the same again in a new process, now loading the generated package and
      numba's cached machine code.

    Returns one row per (scenario, family): ``first_*`` and ``cached_*`` columns with the phases
    measured inside the subprocess (``import_s``, ``build_s``, ``first_update_s``, ``total_s`` =
    their sum, ``derive_s``) and ``*_wall_s`` (the subprocess as a whole, interpreter start-up
    included).
    """
    import pandas as pd

    rows = []
    for name in scenarios:
        for shooting, derivatives in families:
            row: dict[str, Any] = {"scenario": name, "shooting": shooting, "derivatives": derivatives}
            ov = [override_string(k, v) for k, v in cell_values(name, N, kmax, shooting, derivatives).items()]
            with tempfile.TemporaryDirectory(prefix="spacempc-bench-cache-") as tmp:
                env = dict(os.environ, SPACEMPC_CACHE_DIR=os.path.join(tmp, "kernels"),
                           NUMBA_CACHE_DIR=os.path.join(tmp, "numba"))
                try:
                    for phase in ("first", "cached"):
                        r = _startup_once(name, ov, env, timeout_s)
                        for k, v in r.items():
                            row[f"{phase}_{k}"] = v
                    row["error"] = ""
                except (RuntimeError, subprocess.SubprocessError, OSError, ValueError) as e:
                    row["error"] = " ".join(str(e).split())[:300]
            rows.append(row)
            if progress:
                log.info("start-up %s %s/%s: first %.2f s, cached %.2f s %s", name, shooting,
                         derivatives, row.get("first_total_s", float("nan")),
                         row.get("cached_total_s", float("nan")), row["error"])
    return pd.DataFrame(rows)
