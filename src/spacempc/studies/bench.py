"""Benchmarks (issue 3): C/GMRES against the exact NMPC baseline (IPOPT), side by side.

:func:`run_benchmark` runs, in one process and one cell after the other, every combination of

* scenario (the paper's ``direct`` and ``cooperative``),
* horizon grid ``N`` and GMRES size ``kmax``,
* single or multiple shooting, forward-difference (``fd``) or ``exact`` directional derivatives,

as a closed loop with ideal actuators (by default) and the scenario's own duration, and the
IPOPT baseline (:class:`spacempc.solver.ipopt.IpoptNMPC`, the same discretised OCP solved to
convergence at every sample) once per scenario and ``N`` (it has no ``kmax``). It returns a
:class:`BenchmarkResult` whose :attr:`~BenchmarkResult.table` has one row per cell; it also
measures the start-up cost in fresh subprocesses (:func:`measure_startup`).

Definitions
-----------
Update time
    Wall time of the public ``controller.update(t, x)`` (``controller.stats.update_time_s``),
    the same for C/GMRES and IPOPT; median, 99th percentile and maximum over all samples of the
    run. Each C/GMRES variant is run once for 0.1 s before its cells so that numba's
    just-in-time compilation (or the load of its cached machine code) is not timed.
``||F||``
    The optimality residual of the solution held at each sample (``controller.stats.residual``),
    median and maximum over the run; ``F_max_final`` is the maximum over the last
    :data:`FINAL_WINDOW` (20 %) of the run.
Closed-loop cost
    ``J_cl = sum_k dt * 1/2 [ (x_k - x_f)' Q (x_k - x_f) + u_k' R u_k + w_gap sum_gaps
    (x_i - x_j - gap)^2 ]`` along the recorded closed loop: ``x_k`` the plant state at the start
    of sample ``k``, ``u_k`` the force applied over ``[t_k, t_k + dt)`` (with ideal actuators, the
    MPC output), ``Q``, ``R``, ``w_gap``, ``gap`` and ``x_f`` the scenario's ``[cost]`` and
    ``[task]`` values (the gap terms only for the chain). The solver-internal dummy-input and
    multiplier terms (``r3 u3^2 + r4 u4^2 + g1 (u3 + u4)``) are *not* part of it: they are the
    solver's device for the bounds, not a cost of the task. ``J_ratio = J_cl / J_cl(IPOPT, same
    scenario and N)``; ``J_diff_pct = 100 (J_ratio - 1)``.
Final error
    ``|x_final[passive] - target|`` (m) of the passive body at the end of the run
    (:meth:`spacempc.sim.result.Result.metrics`); ``final_error_diff_m`` is that minus IPOPT's.
Speed-up
    ``median update time of IPOPT / median update time of the cell`` (same scenario and N).
Diverged
    ``diverged`` is True and ``reason`` says why when any of these holds (several reasons are
    joined by ``"; "``):

    * ``non-finite``: the controller returned a non-finite input or the state became non-finite
      (the run stopped early), or ``||F||`` became non-finite;
    * ``residual blow-up``: ``||F|| > BLOWUP_ANYWHERE`` (1e6) at any sample, or, for runs of at
      least :data:`BLOWUP_FINAL_MIN_DURATION_S`, ``F_max_final > BLOWUP_FINAL`` (1.0): the
      continuation did not get back to the optimum by the end of the run (transients of ``||F||``
      at start-up and where an input leaves its bound are normal and are not flagged);
    * ``target missed``: the run covers the scenario's full duration and the final error exceeds
      the scenario's settling band (``settle_band * |move|``, 0.5 m for both paper scenarios), or
      the final error exceeds IPOPT's (same scenario and N) by more than that band;
    * ``exception: ...``: building or running the cell raised (the benchmark goes on).

Numerics only: this module never imports matplotlib at module level (the figure is drawn by
:func:`plot_update_time_vs_N`, which imports it when called) and writes files only in
:meth:`BenchmarkResult.save`.

Examples
--------
>>> from spacempc.studies.bench import run_benchmark
>>> res = run_benchmark(scenarios=("direct",), N=(10,), kmax=(3,), duration_s=0.5,
...                     startup=False, progress=False)                      # doctest: +SKIP
>>> print(res.to_markdown())                                                # doctest: +SKIP
>>> res.save("benchmarks/results")                                          # doctest: +SKIP
"""

from __future__ import annotations

import io
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # pandas is imported where a table is built (keeps `spacempc --help` fast)
    import pandas as pd

__all__ = [
    "run_benchmark",
    "BenchmarkResult",
    "measure_startup",
    "machine_info",
    "closed_loop_cost",
    "plot_update_time_vs_N",
    "linearity",
    "QUICK",
    "COLUMNS",
    "FINAL_WINDOW",
    "BLOWUP_FINAL",
    "BLOWUP_ANYWHERE",
]

#: ``F_max_final`` is the largest ``||F||`` over this last fraction of the run.
FINAL_WINDOW = 0.2
#: Largest ``F_max_final`` accepted (a tracking run ends with ``||F||`` ~ 1e-3; transients while
#: the growing horizon builds up and while an input leaves its bound reach 10-5e3 but recover).
BLOWUP_FINAL = 1.0
#: The final-window check applies to runs of at least this duration (s): shorter runs end
#: inside the start-up transient.
BLOWUP_FINAL_MIN_DURATION_S = 10.0
#: Largest ``||F||`` accepted at any sample, transients included (converged runs: < 5e3).
BLOWUP_ANYWHERE = 1e6

#: Quick mode (``spacempc bench --quick``, ``benchmarks/bench_solvers.py --quick``).
QUICK: dict[str, Any] = dict(N=(25, 50), kmax=(5,), duration_s=2.0, startup=False)

#: Columns of :attr:`BenchmarkResult.table`, in order (units in the names).
COLUMNS: tuple[str, ...] = (
    "scenario", "solver", "N", "kmax", "shooting", "derivatives", "duration_s", "n_updates",
    "update_median_us", "update_p99_us", "update_max_us", "iterations_mean",
    "F_median", "F_max", "F_max_final",
    "J_cl", "J_ratio", "J_diff_pct",
    "final_error_m", "final_error_ipopt_m", "final_error_diff_m",
    "speedup_vs_ipopt", "diverged", "reason", "wall_s",
)

#: Targets of issue 3 (reported against, never asserted).
TARGET_UPDATE_US = {"direct": 15.0, "cooperative": 25.0}
TARGET_SPEEDUP = 100.0
TARGET_COST_PCT = 1.0
TARGET_FIRST_RUN_S = 10.0
TARGET_CACHED_S = 1.0
TARGET_LINEAR_R2 = 0.98

_WARMUP_S = 0.1


# ----------------------------------------------------------------------------------------------
# Helpers
# ----------------------------------------------------------------------------------------------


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


def closed_loop_cost(result, scenario) -> float:
    """``J_cl`` of a recorded run (see the module notes): the task cost without dummy terms.

    ``sum_k dt 1/2 [(x_k - x_f)' Q (x_k - x_f) + u_k' R u_k + w_gap sum (x_i - x_j - gap)^2]``
    with ``x_k = result.x[k]`` and ``u_k = result.u[k]`` (mean applied force over the sample).
    """
    s = scenario
    x = np.asarray(result.x, dtype=float)
    u = np.asarray(result.u, dtype=float)
    if x.shape[0] == 0:
        return float("nan")
    e = x - np.asarray(s.task.x_target, dtype=float)
    stage = e * e @ np.asarray(s.cost.Q, dtype=float) + u * u @ np.asarray(s.cost.R, dtype=float)
    w_gap = getattr(s.cost, "w_gap", None)
    if s.model.kind == "chain" and w_gap:
        gap = s.task.gap_m if s.task.gap_m is not None else 1.5
        for b in range(s.kind.n_links):
            i, j = 2 * b, 2 * (b + 1)
            stage = stage + w_gap * (x[:, i] - x[:, j] - gap) ** 2
    return float(0.5 * result.dt * np.sum(stage))


def _pct(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q)) if a.size else float("nan")


def _finite_or_nan(v) -> float:
    try:
        v = float(v)
    except (TypeError, ValueError):
        return float("nan")
    return v


def _overrides(N: int, kmax: int, shooting: str, derivatives: str, actuator: str,
               duration_s: float | None) -> list[str]:
    ov = [f"solver.N={N}", f"solver.kmax={kmax}", f"solver.shooting={shooting}",
          f"solver.derivatives={derivatives}", f"actuator.kind={actuator}",
          "supervisor.enabled=false"]  # time the bare controller; divergence must show
    if duration_s is not None:
        ov.append(f"simulation.duration_s={float(duration_s)!r}")
    return ov


# ----------------------------------------------------------------------------------------------
# One cell
# ----------------------------------------------------------------------------------------------


def _summarise(result, built, wall_s: float) -> dict[str, Any]:
    s = built.scenario
    upd = np.asarray(result.update_time_s, dtype=float)
    upd = upd[np.isfinite(upd)]
    F = np.asarray(result.residual, dtype=float)
    t = np.asarray(result.t, dtype=float)
    m = result.metrics(built.task)
    n_final = int(math.ceil(FINAL_WINDOW * t.size))
    final = F[t.size - n_final:] if n_final else F[:0]
    its = np.asarray(result.iterations, dtype=float)
    its = its[its >= 0]
    row = {
        "duration_s": float(s.simulation.duration_s),
        "n_updates": int(t.size),
        "update_median_us": _pct(upd, 50) * 1e6,
        "update_p99_us": _pct(upd, 99) * 1e6,
        "update_max_us": float(np.max(upd)) * 1e6 if upd.size else float("nan"),
        "iterations_mean": float(np.mean(its)) if its.size else float("nan"),
        "F_median": float(np.nanmedian(F)) if F.size else float("nan"),
        "F_max": float(np.max(F)) if F.size else float("nan"),
        "F_max_final": float(np.max(final)) if final.size else float("nan"),
        "J_cl": closed_loop_cost(result, s),
        "final_error_m": _finite_or_nan(m.get("final_error_m")),
        "wall_s": wall_s,
    }
    reasons = []
    if not result.meta.get("completed", True) or (F.size and not np.all(np.isfinite(F))) \
            or not np.all(np.isfinite(result.x_final)):
        why = result.meta.get("status", "")
        reasons.append("non-finite" + (f" ({why})" if why and why != "ok" else ""))
    if F.size and np.all(np.isfinite(F)):
        if row["F_max"] > BLOWUP_ANYWHERE:
            reasons.append(f"residual blow-up (||F|| max {row['F_max']:.3g} > {BLOWUP_ANYWHERE:g})")
        elif final.size and float(s.simulation.duration_s) >= BLOWUP_FINAL_MIN_DURATION_S \
                and row["F_max_final"] > BLOWUP_FINAL:
            reasons.append(f"residual blow-up (||F|| {row['F_max_final']:.3g} > {BLOWUP_FINAL:g} "
                           f"in the last {100 * FINAL_WINDOW:g} % of the run)")
    row["_band_m"] = built.task.band * abs(built.task.target_m - built.task.start_m)
    row["_reasons"] = reasons
    return row


def _run_cell(built, controller) -> tuple[Any, float]:
    from spacempc.sim.simulate import simulate

    tic = time.perf_counter()
    result = simulate(controller, built.plant, built.actuator, built.x0.copy(), built.duration_s,
                      x_target=built.x_target.copy(), meta=built.meta)
    return result, time.perf_counter() - tic


def _failed_row(exc: BaseException) -> dict[str, Any]:
    msg = " ".join(f"{type(exc).__name__}: {exc}".split())[:200]
    return {"_reasons": [f"exception: {msg}"]}


def _ipopt_controller(built):
    from spacempc import scenario as sc
    from spacempc.solver.ipopt import IpoptNMPC

    ctrl = built.controller
    ocp = built.ocp
    params = dict(zip(ocp.param_names, [float(v) for v in ocp.param_defaults]))
    return IpoptNMPC(ctrl.problem, sc.build_horizon(built.scenario), sc.build_settings(built.scenario),
                     params=params)


# ----------------------------------------------------------------------------------------------
# Start-up (subprocesses)
# ----------------------------------------------------------------------------------------------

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
            ov = _overrides(N, kmax, shooting, derivatives, "ideal", None)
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
                print(f"[bench] start-up {name} {shooting}/{derivatives}: first "
                      f"{row.get('first_total_s', float('nan')):.2f} s, cached "
                      f"{row.get('cached_total_s', float('nan')):.2f} s {row['error']}",
                      file=sys.stderr, flush=True)
    return pd.DataFrame(rows)


# ----------------------------------------------------------------------------------------------
# The benchmark
# ----------------------------------------------------------------------------------------------


def _as_tuple(v, typ) -> tuple:
    if isinstance(v, (str, bytes)) or not isinstance(v, Iterable):
        v = (v,)
    return tuple(typ(e) for e in v)


def run_benchmark(scenarios: Sequence[str] = ("direct", "cooperative"),
                  N: Sequence[int] = (25, 50, 100, 200),
                  kmax: Sequence[int] = (3, 5, 10),
                  shooting: Sequence[str] = ("single", "multiple"),
                  derivatives: Sequence[str] = ("fd", "exact"),
                  duration_s: float | None = None,
                  actuator: str = "ideal",
                  ipopt: bool = True,
                  out_dir: str | os.PathLike | None = None,
                  progress: bool = True,
                  startup: bool = True,
                  startup_families: Sequence[tuple[str, str]] | None = None) -> "BenchmarkResult":
    """Run the benchmark grid (see the module notes) and return a :class:`BenchmarkResult`.

    Parameters
    ----------
    scenarios : sequence of str
        Built-in scenario names or scenario files.
    N, kmax : sequence of int
        Horizon grids and GMRES sizes.
    shooting, derivatives : sequence of str
        ``"single"``/``"multiple"`` and ``"fd"``/``"exact"``.
    duration_s : float, optional
        Simulated time of every run (s); default: each scenario's own (30 s and 80 s).
    actuator : str
        ``actuator.kind`` of every run (default ``"ideal"``: the cost comparison is meaningful
        only with ideal actuators).
    ipopt : bool
        Also run the IPOPT baseline, once per scenario and ``N``.
    out_dir : path, optional
        If given, :meth:`BenchmarkResult.save` is called with it (checked before anything runs).
    progress : bool
        One line per cell on stderr.
    startup : bool
        Also measure first-run and cached start-up in subprocesses (:func:`measure_startup`).
    startup_families : sequence of (shooting, derivatives), optional
        Families measured at start-up (default: every family of the grid).

    Returns
    -------
    BenchmarkResult

    Raises
    ------
    spacempc.scenario.ScenarioError
        For an unknown scenario or a value the scenario validation rejects (before any run).
    spacempc.scenario.OutputError
        For an unusable ``out_dir`` (before any run).
    """
    from spacempc import scenario as sc

    scenarios = _as_tuple(scenarios, str)
    Ns, ks = _as_tuple(N, int), _as_tuple(kmax, int)
    shootings, derivs = _as_tuple(shooting, str), _as_tuple(derivatives, str)
    if not (scenarios and Ns and ks and shootings and derivs):
        raise ValueError("run_benchmark: scenarios, N, kmax, shooting and derivatives must not be empty")
    if out_dir is not None:
        _check_out_dir(out_dir)
    # validate every cell's scenario before running any (one clear error, nothing half done)
    loaded: dict[tuple, Any] = {}
    for name in scenarios:
        for n_ in Ns:
            for k in ks:
                for sh in shootings:
                    for de in derivs:
                        loaded[(name, n_, k, sh, de)] = sc.load(
                            name, _overrides(n_, k, sh, de, actuator, duration_s))
    say = (lambda msg: print(f"[bench] {msg}", file=sys.stderr, flush=True)) if progress else (lambda msg: None)
    machine = machine_info()
    t_start = time.perf_counter()
    rows: list[dict[str, Any]] = []
    for name in scenarios:
        # warm-up: compile (or load) every variant's kernels before timing anything
        for sh in shootings:
            for de in derivs:
                try:
                    s = sc.load(name, _overrides(Ns[0], ks[0], sh, de, actuator, _WARMUP_S))
                    sc.build(s).simulate()
                except Exception as e:  # noqa: BLE001 - reported by the cells themselves
                    say(f"warm-up {name} {sh}/{de} failed: {e}")
        for n_ in Ns:
            ipopt_row: dict[str, Any] | None = None
            if ipopt:
                s = loaded[(name, n_, ks[0], shootings[0], derivs[0])]
                base = dict(scenario=s.name, solver="ipopt", N=n_, kmax=None, shooting="-",
                            derivatives="-")
                try:
                    built = sc.build(s)
                    res, wall = _run_cell(built, _ipopt_controller(built))
                    row = {**base, **_summarise(res, built, wall)}
                except Exception as e:  # noqa: BLE001 - a failing cell must not stop the benchmark
                    row = {**base, **_failed_row(e)}
                rows.append(row)
                ipopt_row = row
                say(f"{name} N={n_} ipopt: median {row.get('update_median_us', float('nan')):.0f} us, "
                    f"J_cl {row.get('J_cl', float('nan')):.6g}, wall {row.get('wall_s', float('nan')):.1f} s")
            for k in ks:
                for sh in shootings:
                    for de in derivs:
                        s = loaded[(name, n_, k, sh, de)]
                        base = dict(scenario=s.name, solver="cgmres", N=n_, kmax=k, shooting=sh,
                                    derivatives=de)
                        try:
                            built = sc.build(s)
                            res, wall = _run_cell(built, built.controller)
                            row = {**base, **_summarise(res, built, wall)}
                        except Exception as e:  # noqa: BLE001
                            row = {**base, **_failed_row(e)}
                        row["_ipopt"] = ipopt_row
                        rows.append(row)
                        say(f"{name} N={n_} kmax={k} {sh}/{de}: median "
                            f"{row.get('update_median_us', float('nan')):.1f} us, ||F|| max "
                            f"{row.get('F_max', float('nan')):.3g}, final error "
                            f"{row.get('final_error_m', float('nan')):.4f} m"
                            + (f" DIVERGED: {'; '.join(row['_reasons'])}" if row["_reasons"] else ""))
    grid_s = time.perf_counter() - t_start
    table = _finish_table(rows, full_duration={name: sc.load(name).simulation.duration_s for name in scenarios})
    startup_df = None
    if startup:
        fams = tuple(startup_families) if startup_families is not None else \
            tuple((sh, de) for sh in shootings for de in derivs)
        tic = time.perf_counter()
        startup_df = measure_startup(scenarios, fams, progress=progress)
        startup_wall = time.perf_counter() - tic
    else:
        startup_wall = 0.0
    machine["load_avg_end"] = machine_info().get("load_avg")
    config = dict(scenarios=list(scenarios), N=list(Ns), kmax=list(ks), shooting=list(shootings),
                  derivatives=list(derivs), duration_s=duration_s, actuator=actuator, ipopt=bool(ipopt),
                  startup=bool(startup), grid_wall_s=grid_s, startup_wall_s=startup_wall)
    result = BenchmarkResult(table=table, startup=startup_df, machine=machine, config=config)
    if out_dir is not None:
        result.save(out_dir)
    return result


def _finish_table(rows: list[dict[str, Any]], full_duration: dict[str, float]) -> pd.DataFrame:
    import pandas as pd

    out = []
    for r in rows:
        r = dict(r)
        reasons = list(r.pop("_reasons", []))
        band = r.pop("_band_m", None)
        ref = r.pop("_ipopt", None)
        if r["solver"] == "ipopt":
            ok = "J_cl" in r and not reasons
            r["J_ratio"] = 1.0 if ok else float("nan")
            r["J_diff_pct"] = 0.0 if ok else float("nan")
            r["final_error_ipopt_m"] = r.get("final_error_m", float("nan"))
            r["final_error_diff_m"] = 0.0 if ok else float("nan")
            r["speedup_vs_ipopt"] = 1.0 if ok else float("nan")
        else:
            ref_ok = ref is not None and "J_cl" in ref and not ref.get("_reasons")
            if ref_ok and "J_cl" in r:
                r["J_ratio"] = r["J_cl"] / ref["J_cl"] if ref["J_cl"] else float("nan")
                r["J_diff_pct"] = 100.0 * (r["J_ratio"] - 1.0)
                r["final_error_ipopt_m"] = ref["final_error_m"]
                r["final_error_diff_m"] = r["final_error_m"] - ref["final_error_m"]
                r["speedup_vs_ipopt"] = ref["update_median_us"] / r["update_median_us"]
            if band is not None and "final_error_m" in r and not any(x.startswith("non-finite") for x in reasons):
                err = r["final_error_m"]
                full = r.get("duration_s", 0.0) >= full_duration.get(r["scenario"], math.inf) - 1e-9
                if full and not (err <= band):
                    reasons.append(f"target missed (final error {err:.3g} m > band {band:.3g} m)")
                elif ref_ok and not (err - ref["final_error_m"] <= band):
                    reasons.append(f"target missed (final error {err:.3g} m > IPOPT's "
                                   f"{ref['final_error_m']:.3g} m + band {band:.3g} m)")
        if r["solver"] == "ipopt" and band is not None and "final_error_m" in r and not reasons:
            full = r.get("duration_s", 0.0) >= full_duration.get(r["scenario"], math.inf) - 1e-9
            if full and not (r["final_error_m"] <= band):
                reasons.append(f"target missed (final error {r['final_error_m']:.3g} m > band {band:.3g} m)")
        r["diverged"] = bool(reasons)
        r["reason"] = "; ".join(reasons)
        out.append(r)
    df = pd.DataFrame(out)
    for c in COLUMNS:
        if c not in df.columns:
            df[c] = np.nan
    df = df[list(COLUMNS)]
    df["kmax"] = df["kmax"].astype("Int64")
    df["n_updates"] = df["n_updates"].astype("Int64")
    return df


# ----------------------------------------------------------------------------------------------
# Analysis
# ----------------------------------------------------------------------------------------------


def linearity(table: pd.DataFrame) -> pd.DataFrame:
    """Least-squares fit ``median update time = a + b N`` per (scenario, solver, kmax, shooting,
    derivatives) over the N of the table (at least 3 values): ``a_us``, ``b_us_per_N``, ``r2``,
    the largest relative deviation from the fit and ``t(N_max) / t(N_min)``."""
    import pandas as pd

    rows = []
    ok = table[~table["diverged"].astype(bool)]
    keys = ["scenario", "solver", "kmax", "shooting", "derivatives"]
    for key, g in ok.groupby(keys, dropna=False, sort=False):
        g = g.sort_values("N")
        n = g["N"].to_numpy(float)
        y = g["update_median_us"].to_numpy(float)
        m = np.isfinite(y)
        n, y = n[m], y[m]
        if np.unique(n).size < 3:
            continue
        b, a = np.polyfit(n, y, 1)
        fit = a + b * n
        ss_res = float(np.sum((y - fit) ** 2))
        ss_tot = float(np.sum((y - y.mean()) ** 2))
        rows.append({**dict(zip(keys, key)), "N_range": f"{int(n.min())}-{int(n.max())}", "a_us": a,
                     "b_us_per_N": b, "r2": 1.0 - ss_res / ss_tot if ss_tot > 0 else 1.0,
                     "max_rel_dev": float(np.max(np.abs(y - fit) / y)),
                     "ratio_Nmax_Nmin": y[-1] / y[0], "N_ratio": n[-1] / n[0]})
    df = pd.DataFrame(rows)
    if not df.empty:
        df["kmax"] = df["kmax"].astype("Int64")
    return df


def _targets(table: pd.DataFrame, startup: pd.DataFrame | None, lin: pd.DataFrame) -> list[dict[str, Any]]:
    """Issue 3's targets with the measured values: ``{"target", "measured", "met"}`` (met: True,
    False or None where the run did not measure it)."""
    out: list[dict[str, Any]] = []
    cg = table[table["solver"] == "cgmres"]

    def add(target, measured, met):
        out.append({"target": target, "measured": measured, "met": met})

    for name, limit in TARGET_UPDATE_US.items():
        label = "scenario 1" if name == "direct" else "scenario 2"
        sel = cg[(cg["scenario"] == name) & (cg["N"] == 50) & (cg["kmax"] == 5)]
        if sel.empty:
            add(f"{label} ({name}), N=50, kmax=5: median update <= {limit:g} us", "not run", None)
            continue
        parts = [f"{r.shooting}/{r.derivatives} {r.update_median_us:.1f} us" for r in sel.itertuples()]
        best = float(sel["update_median_us"].min())
        paper = sel[(sel["shooting"] == "single") & (sel["derivatives"] == "fd")]
        met = bool((paper if not paper.empty else sel)["update_median_us"].max() <= limit)
        add(f"{label} ({name}), N=50, kmax=5: median update <= {limit:g} us (single/fd)",
            ", ".join(parts) + f" (best {best:.1f} us)", met)
    sp = cg["speedup_vs_ipopt"].astype(float)
    if sp.notna().any():
        worst = cg.loc[sp.idxmin()]
        d = cg[(cg["N"] == 50) & (cg["kmax"] == 5)]
        add(f"C/GMRES >= {TARGET_SPEEDUP:g}x faster per update than IPOPT (same run, every cell)",
            f"min {sp.min():.0f}x ({worst.scenario} N={worst.N} kmax={worst.kmax} "
            f"{worst.shooting}/{worst.derivatives}), median {sp.median():.0f}x"
            + (f", N=50 kmax=5: {d['speedup_vs_ipopt'].min():.0f}-{d['speedup_vs_ipopt'].max():.0f}x"
               if not d.empty else ""),
            bool(sp.min() >= TARGET_SPEEDUP))
    else:
        add(f"C/GMRES >= {TARGET_SPEEDUP:g}x faster than IPOPT", "IPOPT not run", None)
    for name in dict.fromkeys(cg["scenario"]):
        sel = cg[cg["scenario"] == name]["J_diff_pct"].astype(float)
        if sel.notna().any():
            worst = float(sel.abs().max())
            add(f"{name}: closed-loop cost within {TARGET_COST_PCT:g} % of IPOPT (ideal actuators, every cell)",
                f"max abs(J/J_ipopt - 1) {worst:.3f} %, median {float(sel.abs().median()):.3f} %",
                bool(worst <= TARGET_COST_PCT))
        else:
            add(f"{name}: closed-loop cost within {TARGET_COST_PCT:g} % of IPOPT", "IPOPT not run", None)
    lc = lin[lin["solver"] == "cgmres"] if not lin.empty else lin
    if not lc.empty:
        worst = lc.loc[lc["r2"].idxmin()]
        add(f"update time linear in N up to {int(table['N'].max())} (fit a + b N, R^2 >= {TARGET_LINEAR_R2})",
            f"R^2 min {lc['r2'].min():.4f} ({worst.scenario} kmax={worst.kmax} {worst.shooting}/"
            f"{worst.derivatives}), median {lc['r2'].median():.4f}; t(N_max)/t(N_min) "
            f"{lc['ratio_Nmax_Nmin'].min():.2f}-{lc['ratio_Nmax_Nmin'].max():.2f} for N ratio "
            f"{lc['N_ratio'].iloc[0]:.0f}",
            bool(lc["r2"].min() >= TARGET_LINEAR_R2))
    else:
        add("update time linear in N", "fewer than 3 N values", None)
    if startup is not None and not startup.empty and "first_total_s" in startup:
        f, c = startup["first_total_s"].astype(float), startup["cached_total_s"].astype(float)
        add(f"first run (derivation + compile + first update) < {TARGET_FIRST_RUN_S:g} s",
            f"max {f.max():.2f} s, min {f.min():.2f} s (subprocess wall max "
            f"{startup['first_wall_s'].astype(float).max():.2f} s)", bool(f.max() < TARGET_FIRST_RUN_S))
        add(f"cached start (import + build + first update) < {TARGET_CACHED_S:g} s",
            f"max {c.max():.2f} s, min {c.min():.2f} s (subprocess wall max "
            f"{startup['cached_wall_s'].astype(float).max():.2f} s)", bool(c.max() < TARGET_CACHED_S))
    else:
        add("first-run compile < 10 s, cached start < 1 s", "not measured", None)
    dv = table[table["diverged"].astype(bool)]
    add("no divergence in any cell", f"{len(dv)} of {len(table)} cells diverged", bool(dv.empty))
    return out


# ----------------------------------------------------------------------------------------------
# Result object
# ----------------------------------------------------------------------------------------------


def _fmt(v, spec: str = ".3g") -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)) or type(v).__name__ == "NAType":
        return "-"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return format(float(v), spec)
    return str(v).replace("|", "\\|")


def _md_table(df: pd.DataFrame, cols: Sequence[tuple[str, str, str]]) -> list[str]:
    lines = ["| " + " | ".join(h for _, h, _ in cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    for r in df.to_dict("records"):
        lines.append("| " + " | ".join(_fmt(r.get(k), spec) for k, _, spec in cols) + " |")
    return lines


_MD_COLS = (
    ("scenario", "scenario", ""), ("solver", "solver", ""), ("N", "N", ""), ("kmax", "kmax", ""),
    ("shooting", "shooting", ""), ("derivatives", "deriv.", ""),
    ("update_median_us", "update median (us)", ".1f"), ("update_p99_us", "p99 (us)", ".1f"),
    ("update_max_us", "max (us)", ".0f"), ("F_median", "‖F‖ median", ".2e"), ("F_max", "‖F‖ max", ".2e"),
    ("J_diff_pct", "J_cl vs IPOPT (%)", "+.3f"), ("final_error_m", "final error (m)", ".4f"),
    ("final_error_diff_m", "Δ final error vs IPOPT (m)", "+.1e"),
    ("speedup_vs_ipopt", "speed-up vs IPOPT", ".0f"), ("diverged", "diverged", ""), ("reason", "reason", ""),
)


@dataclass
class BenchmarkResult:
    """What :func:`run_benchmark` measured.

    Attributes
    ----------
    table : pandas.DataFrame
        One row per cell (C/GMRES) and per (scenario, N) for IPOPT; columns :data:`COLUMNS`.
    startup : pandas.DataFrame or None
        First-run and cached start-up per scenario and family (:func:`measure_startup`).
    machine : dict
        CPU model, cores, load average at start and end, versions, git commit.
    config : dict
        The grid and options of the run, and its wall times.
    """

    table: pd.DataFrame
    startup: pd.DataFrame | None = None
    machine: dict[str, Any] = field(default_factory=dict)
    config: dict[str, Any] = field(default_factory=dict)

    @property
    def linearity(self) -> pd.DataFrame:
        """Linear fits of the median update time against N (:func:`linearity`)."""
        return linearity(self.table)

    @property
    def targets(self) -> list[dict[str, Any]]:
        """Issue 3's targets with the measured values (reported, not asserted)."""
        return _targets(self.table, self.startup, self.linearity)

    @property
    def diverged(self) -> pd.DataFrame:
        """The rows of the cells that diverged."""
        return self.table[self.table["diverged"].astype(bool)]

    def to_csv(self) -> str:
        """The table as CSV (one line per cell, column names with units)."""
        return self.table.to_csv(index=False, float_format="%.6g")

    def to_markdown(self, full: bool = True) -> str:
        """Markdown report: machine, definitions, targets, start-up, linearity, and the table."""
        m, c = self.machine, self.config
        L: list[str] = ["# spacempc benchmark: C/GMRES vs IPOPT", ""]
        L.append(f"- machine: {m.get('cpu', '?')}, {m.get('cores', '?')} logical cores; load average at "
                 f"start {m.get('load_avg', '?')}, at end {m.get('load_avg_end', '?')} (shared machine: "
                 "medians and p99 are the robust figures)")
        L.append(f"- software: Python {m.get('python')}, numpy {m.get('numpy')}, numba {m.get('numba')}, "
                 f"CasADi {m.get('casadi')}; commit {m.get('commit', '?')}")
        dur = c.get("duration_s")
        L.append(f"- grid: scenarios {c.get('scenarios')}, N {c.get('N')}, kmax {c.get('kmax')}, shooting "
                 f"{c.get('shooting')}, derivatives {c.get('derivatives')}; actuator `{c.get('actuator')}`; "
                 f"duration {'scenario default (direct 30 s, cooperative 80 s)' if dur is None else f'{dur} s'}; "
                 f"dt 0.01 s; IPOPT {'on' if c.get('ipopt') else 'off'} (once per scenario and N)")
        if c.get("grid_wall_s") is not None:
            L.append(f"- wall time: grid {c['grid_wall_s']:.0f} s, start-up probes "
                     f"{c.get('startup_wall_s', 0.0):.0f} s; cells run sequentially in one process")
        L += ["", "Definitions: update time = wall time of the public `update(t, x)` "
              "(`controller.stats.update_time_s`), the same for IPOPT, after a 0.1 s warm-up run per "
              "variant (numba compilation not timed); ‖F‖ = optimality residual of the held solution; "
              "J_cl = Σ_k dt · ½[(x_k−x_f)ᵀQ(x_k−x_f) + u_kᵀRu_k (+ w_gap Σ(x_i−x_j−gap)², chain)] along "
              "the closed loop, without the solver's dummy-input terms, compared with the IPOPT run "
              "of the same scenario and N; final error = |x_final(passive body) − target|; speed-up = "
              "IPOPT median / cell median. Diverged: non-finite input/state/‖F‖; residual blow-up "
              f"(‖F‖ > {BLOWUP_ANYWHERE:g} anywhere, or > {BLOWUP_FINAL:g} in the last "
              f"{100 * FINAL_WINDOW:g} % of a run of >= {BLOWUP_FINAL_MIN_DURATION_S:g} s); "
              "target missed (full-duration run ending outside the 2 % settling band, 0.5 m, or more than "
              "that band behind IPOPT); exception.", ""]
        L += ["## Targets (measured, not asserted)", "", "| target | measured | met |", "|---|---|---|"]
        for t in self.targets:
            met = "n/a" if t["met"] is None else ("**yes**" if t["met"] else "**NO**")
            L.append(f"| {t['target']} | {t['measured']} | {met} |")
        L.append("")
        dv = self.diverged
        L.append("## Divergent cells")
        L.append("")
        if dv.empty:
            L.append("None.")
        else:
            L += _md_table(dv, [(k, h, s) for k, h, s in _MD_COLS if k in (
                "scenario", "solver", "N", "kmax", "shooting", "derivatives", "F_max", "final_error_m", "reason")])
        L.append("")
        if self.startup is not None and not self.startup.empty:
            L += ["## Start-up (fresh subprocess, N=50, kmax=5)", "",
                  "First run: empty `SPACEMPC_CACHE_DIR` and `NUMBA_CACHE_DIR` (derivation, code generation, "
                  "numba compilation, first update); cached: the same again in a new process. In-process "
                  "phases, then the whole subprocess (interpreter start-up included).", ""]
            cols = [("scenario", "scenario", ""), ("shooting", "shooting", ""), ("derivatives", "deriv.", ""),
                    ("first_derive_s", "derive (s)", ".2f"), ("first_build_s", "first: build (s)", ".2f"),
                    ("first_first_update_s", "first: init+update (s)", ".2f"),
                    ("first_total_s", "first: total (s)", ".2f"), ("first_wall_s", "first: wall (s)", ".2f"),
                    ("cached_import_s", "cached: import (s)", ".2f"), ("cached_build_s", "cached: build (s)", ".2f"),
                    ("cached_first_update_s", "cached: init+update (s)", ".3f"),
                    ("cached_total_s", "cached: total (s)", ".2f"), ("cached_wall_s", "cached: wall (s)", ".2f"),
                    ("error", "error", "")]
            L += _md_table(self.startup, [x for x in cols if x[0] in self.startup.columns])
            L.append("")
        lin = self.linearity
        if not lin.empty:
            L += ["## Update time against N (fit: median = a + b N)", ""]
            L += _md_table(lin, [("scenario", "scenario", ""), ("solver", "solver", ""), ("kmax", "kmax", ""),
                                 ("shooting", "shooting", ""), ("derivatives", "deriv.", ""),
                                 ("a_us", "a (us)", ".2f"), ("b_us_per_N", "b (us/N)", ".3f"),
                                 ("r2", "R²", ".4f"), ("max_rel_dev", "max rel. dev.", ".3f"),
                                 ("ratio_Nmax_Nmin", "t(N_max)/t(N_min)", ".2f")])
            L.append("")
        L += ["## All cells", ""]
        tab = self.table if full else self.table[(self.table["N"] == 50) | (self.table["solver"] == "ipopt")]
        L += _md_table(tab, _MD_COLS)
        L += ["", "Machine-readable: `bench.csv` (every column, including ‖F‖ max over the last 20 % of the run, "
              "J_cl itself, mean GMRES iterations, cell wall time); figure: `update_time_vs_N.png`.", ""]
        return "\n".join(L)

    def figure_png(self) -> bytes:
        """The figure of :func:`plot_update_time_vs_N` as PNG bytes."""
        buf = io.BytesIO()
        fig = plot_update_time_vs_N(self.table)
        try:
            fig.savefig(buf, format="png", dpi=120)
        finally:
            import matplotlib.pyplot as plt

            plt.close(fig)
        return buf.getvalue()

    def save(self, out_dir: str | os.PathLike, figure: bool = True) -> Path:
        """Write ``bench.csv``, ``bench.md``, ``update_time_vs_N.png`` (and ``startup.csv`` when
        start-up was measured) into ``out_dir``.

        Everything is rendered in memory first, then each file is written to a temporary file in
        ``out_dir`` and renamed over its final name, so an error leaves the previous files
        untouched and a reader never sees a partial file. Other files in ``out_dir`` are kept.
        Returns the directory.
        """
        from spacempc.scenario import OutputError

        out = _check_out_dir(out_dir)
        files: dict[str, bytes] = {"bench.csv": self.to_csv().encode(), "bench.md": self.to_markdown().encode()}
        if self.startup is not None and not self.startup.empty:
            files["startup.csv"] = self.startup.to_csv(index=False, float_format="%.6g").encode()
        if figure:
            files["update_time_vs_N.png"] = self.figure_png()
        tmps: list[tuple[str, Path]] = []
        try:
            out.mkdir(parents=True, exist_ok=True)
            for name, data in files.items():
                fd, tmp = tempfile.mkstemp(prefix=f".{name}.", suffix=".tmp", dir=out)
                tmps.append((name, Path(tmp)))
                with os.fdopen(fd, "wb") as fh:
                    fh.write(data)
                os.chmod(tmp, 0o666 & ~_umask())
            for name, tmp in tmps:
                os.replace(tmp, out / name)
        except OSError as e:
            for _, tmp in tmps:
                tmp.unlink(missing_ok=True)
            raise OutputError(f"--out {out_dir}: cannot write the benchmark: {e.strerror or e}") from None
        return out


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _check_out_dir(out_dir: str | os.PathLike) -> Path:
    from spacempc.scenario import OutputError

    out = Path(out_dir).expanduser().absolute()
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out_dir}: exists and is not a directory")
    for anc in (out, *out.parents):
        if anc.exists():
            if not anc.is_dir():
                raise OutputError(f"--out {out_dir}: {anc} is a file, not a directory")
            if not os.access(anc, os.W_OK | os.X_OK):
                raise OutputError(f"--out {out_dir}: {anc} is not writable")
            break
    return out


# ----------------------------------------------------------------------------------------------
# Figure
# ----------------------------------------------------------------------------------------------


def plot_update_time_vs_N(table: pd.DataFrame, fig=None):
    """Median update time against N: one column per scenario; top row C/GMRES on linear axes
    (one colour per shooting/derivatives family, one line style per kmax, a thin least-squares
    line through the kmax = 5 points or the middle kmax, extended to N = 0), bottom row the same
    medians with IPOPT on a logarithmic axis. Returns the matplotlib Figure (Agg)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    scen = list(dict.fromkeys(table["scenario"]))
    if fig is None:
        fig, axes = plt.subplots(2, len(scen), figsize=(6.0 * len(scen), 8.0), squeeze=False)
    else:
        axes = np.array(fig.subplots(2, len(scen), squeeze=False))
    cg = table[(table["solver"] == "cgmres") & ~table["diverged"].astype(bool)]
    ip = table[(table["solver"] == "ipopt") & ~table["diverged"].astype(bool)]
    fams = list(dict.fromkeys(zip(cg["shooting"], cg["derivatives"])))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    ks = sorted(int(k) for k in cg["kmax"].dropna().unique())
    styles = ["-", "--", ":", "-."]
    k_fit = 5 if 5 in ks else (ks[len(ks) // 2] if ks else None)
    for j, name in enumerate(scen):
        top, bottom = axes[0, j], axes[1, j]
        for fi, fam in enumerate(fams):
            col = colours[fi % len(colours)]
            for ki, k in enumerate(ks):
                g = cg[(cg["scenario"] == name) & (cg["shooting"] == fam[0]) & (cg["derivatives"] == fam[1])
                       & (cg["kmax"] == k)].sort_values("N")
                if g.empty:
                    continue
                n = g["N"].to_numpy(float)
                y = g["update_median_us"].to_numpy(float)
                label = f"{fam[0]}/{fam[1]} kmax={k}"
                top.plot(n, y, styles[ki % len(styles)], color=col, marker="o", ms=3, label=label)
                if k == k_fit:
                    if n.size >= 2:
                        b, a = np.polyfit(n, y, 1)
                        nn = np.linspace(0, n.max(), 50)
                        top.plot(nn, a + b * nn, color=col, lw=0.6, alpha=0.6)
                bottom.semilogy(n, y, styles[ki % len(styles)], color=col, marker="o", ms=3)
        g = ip[ip["scenario"] == name].sort_values("N")
        if not g.empty:
            bottom.semilogy(g["N"], g["update_median_us"], "k-s", ms=4, label="IPOPT (exact NMPC)")
        lim = TARGET_UPDATE_US.get(name)
        if lim is not None:
            top.axhline(lim, color="grey", lw=0.8, ls=":")
            top.annotate(f"target {lim:g} us at N=50", (0.01, lim), xycoords=("axes fraction", "data"),
                         fontsize=7, color="grey", va="bottom")
        top.set_title(f"{name}: C/GMRES median update time (thin: linear fit, kmax={k_fit})", fontsize=9)
        top.set_xlabel("N (horizon steps)")
        top.set_ylabel("update time (us)")
        top.set_xlim(left=0)
        top.set_ylim(bottom=0)
        top.grid(True, alpha=0.3)
        bottom.set_title(f"{name}: C/GMRES and IPOPT (log scale)", fontsize=9)
        bottom.set_xlabel("N (horizon steps)")
        bottom.set_ylabel("update time (us)")
        bottom.grid(True, which="both", alpha=0.3)
        top.legend(fontsize=6, ncol=2)
        if not g.empty:
            bottom.legend(fontsize=7)
    fig.tight_layout()
    return fig


# ----------------------------------------------------------------------------------------------
# Command-line helper shared by `spacempc bench` and benchmarks/bench_solvers.py
# ----------------------------------------------------------------------------------------------


def add_arguments(p) -> None:
    """The options of ``spacempc bench`` / ``benchmarks/bench_solvers.py`` on an argparse parser."""
    p.add_argument("--quick", action="store_true",
                   help=f"quick mode: N {QUICK['N']}, kmax {QUICK['kmax']}, {QUICK['duration_s']:g} s runs, "
                        "no start-up probes (explicit options still win)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="write bench.csv, bench.md, update_time_vs_N.png (and startup.csv) into DIR")
    p.add_argument("--scenario", nargs="+", default=None, metavar="NAME",
                   help="scenarios (default: direct cooperative)")
    p.add_argument("--N", nargs="+", type=int, default=None, metavar="N", help="horizon grids (default: 25 50 100 200)")
    p.add_argument("--kmax", nargs="+", type=int, default=None, metavar="K", help="GMRES sizes (default: 3 5 10)")
    p.add_argument("--shooting", nargs="+", default=None, choices=("single", "multiple"),
                   help="default: single multiple")
    p.add_argument("--derivatives", nargs="+", default=None, choices=("fd", "exact"), help="default: fd exact")
    p.add_argument("--duration", dest="duration_s", type=float, default=None, metavar="SECONDS",
                   help="simulated time of every run (default: the scenario's; quick: 2 s)")
    p.add_argument("--actuator", default="ideal", choices=("ideal", "onoff"), help="actuator kind (default ideal)")
    p.add_argument("--no-ipopt", dest="ipopt", action="store_false", help="skip the IPOPT baseline")
    p.add_argument("--no-startup", dest="startup", action="store_false", default=None,
                   help="skip the first-run/cached start-up probes")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")


def kwargs_from_args(args) -> dict[str, Any]:
    """:func:`run_benchmark` keyword arguments from parsed :func:`add_arguments` options."""
    kw: dict[str, Any] = dict(QUICK) if args.quick else {}
    for key, val in (("scenarios", args.scenario), ("N", args.N), ("kmax", args.kmax),
                     ("shooting", args.shooting), ("derivatives", args.derivatives),
                     ("duration_s", args.duration_s)):
        if val is not None:
            kw[key] = tuple(val) if isinstance(val, list) else val
    if args.startup is not None:
        kw["startup"] = args.startup
    kw.update(actuator=args.actuator, ipopt=args.ipopt, out_dir=args.out, progress=not args.quiet)
    return kw


def main_from_args(args, write: Callable[[str], Any] | None = None) -> BenchmarkResult:
    """Run the benchmark for parsed options, print the Markdown report, return the result."""
    write = sys.stdout.write if write is None else write
    res = run_benchmark(**kwargs_from_args(args))
    write(res.to_markdown())
    if args.out:
        write(f"wrote {args.out}\n")
    return res
