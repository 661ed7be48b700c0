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

A cell of the grid is a :class:`BenchCell`; the grid is ``itertools.product`` of the axes
(:func:`grid`). Each cell's scenario is the base scenario with the cell's typed values
(:meth:`BenchCell.values`). The report, the table and the figure are in
:mod:`spacempc.studies.bench_report`; what they are measured against (issue 3's targets) in
``benchmarks/targets.py``.

Numerics only: this module never imports matplotlib at module level and writes files only in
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

import itertools
import logging
import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from spacempc import config
from spacempc.factories import build, build_horizon, build_settings
from spacempc.io import check_writable_dir
from spacempc.progress import progress as progress_bar
from spacempc.studies._bench_defs import (BLOWUP_ANYWHERE, BLOWUP_FINAL, BLOWUP_FINAL_MIN_DURATION_S,
                                          FINAL_WINDOW)
from spacempc.studies.bench_env import machine_info, measure_startup
from spacempc.studies.bench_report import BenchmarkResult, linearity, plot_update_time_vs_N

if TYPE_CHECKING:  # pandas is imported where a table is built (keeps `spacempc --help` fast)
    import pandas as pd

__all__ = [
    "BenchCell",
    "grid",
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

log = logging.getLogger("spacempc")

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

_WARMUP_S = 0.1


# ----------------------------------------------------------------------------------------------
# Helpers
# ----------------------------------------------------------------------------------------------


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
    w_gap = s.cost.w_gap
    if w_gap:  # the model's gap pairs (none for a rigid stack)
        for i, j in s.spec.gap_pairs:
            stage = stage + w_gap * (x[:, i] - x[:, j] - s.task.gap_m) ** 2
    return float(0.5 * result.dt * np.sum(stage))


def _pct(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q)) if a.size else float("nan")


def _finite_or_nan(v) -> float:
    try:
        v = float(v)
    except (TypeError, ValueError):
        return float("nan")
    return v


@dataclass(frozen=True)
class BenchCell:
    """One C/GMRES cell of the grid: a scenario and the solver settings it runs with."""

    scenario: str
    N: int
    kmax: int
    shooting: str
    derivatives: str

    def values(self, actuator: str, duration_s: float | None) -> dict[str, Any]:
        """The cell's typed scenario values (dotted keys), on top of the base scenario."""
        v: dict[str, Any] = {"solver.N": self.N, "solver.kmax": self.kmax,
                             "solver.shooting": self.shooting, "solver.derivatives": self.derivatives,
                             "actuator.kind": actuator,
                             "supervisor.enabled": False}  # time the bare controller; divergence must show
        if duration_s is not None:
            v["simulation.duration_s"] = float(duration_s)
        return v


def grid(scenarios: Sequence[str], N: Sequence[int], kmax: Sequence[int], shooting: Sequence[str],
         derivatives: Sequence[str]) -> list[BenchCell]:
    """Every cell, scenario-major then N, kmax, shooting, derivatives (``itertools.product``)."""
    return [BenchCell(*c) for c in itertools.product(scenarios, N, kmax, shooting, derivatives)]




# ----------------------------------------------------------------------------------------------
# One cell
# ----------------------------------------------------------------------------------------------


@dataclass
class CellRun:
    """What one cell measured: its table columns (``row``), why it counts as diverged
    (``reasons``), its settling band (m) and the IPOPT run it is compared with."""

    row: dict[str, Any]
    reasons: list[str] = field(default_factory=list)
    band_m: float | None = None
    ipopt: "CellRun | None" = None


def _summarise(result, built, wall_s: float) -> CellRun:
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
        "final_error_m": _finite_or_nan(m.final_error_m),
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
    return CellRun(row, reasons, band_m=built.task.band * abs(built.task.target_m - built.task.start_m))


def _run_cell(built, controller) -> tuple[Any, float]:
    from spacempc.sim.simulate import simulate

    tic = time.perf_counter()
    result = simulate(controller, built.plant, built.actuator, built.x0.copy(), built.duration_s,
                      x_target=built.x_target.copy(), meta=built.meta)
    return result, time.perf_counter() - tic


def _failed_row(exc: BaseException) -> CellRun:
    msg = " ".join(f"{type(exc).__name__}: {exc}".split())[:200]
    return CellRun({}, [f"exception: {msg}"])


def _ipopt_controller(built):
    from spacempc.solver.ipopt import IpoptNMPC

    ctrl = built.controller
    ocp = built.ocp
    params = dict(zip(ocp.param_names, [float(v) for v in ocp.param_defaults]))
    return IpoptNMPC(ctrl.problem, build_horizon(built.scenario), build_settings(built.scenario),
                     params=params)


# ----------------------------------------------------------------------------------------------
# Start-up (subprocesses)
# ----------------------------------------------------------------------------------------------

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
        A progress bar (on a terminal) and one log line per cell (``logging.getLogger("spacempc")``).
    startup : bool
        Also measure first-run and cached start-up in subprocesses (:func:`measure_startup`).
    startup_families : sequence of (shooting, derivatives), optional
        Families measured at start-up (default: every family of the grid).

    Returns
    -------
    BenchmarkResult

    Raises
    ------
    spacempc.config.ScenarioError
        For an unknown scenario or a value the scenario validation rejects (before any run).
    spacempc.io.OutputError
        For an unusable ``out_dir`` (before any run).
    """
    scenarios = _as_tuple(scenarios, str)
    Ns, ks = _as_tuple(N, int), _as_tuple(kmax, int)
    shootings, derivs = _as_tuple(shooting, str), _as_tuple(derivatives, str)
    if not (scenarios and Ns and ks and shootings and derivs):
        raise ValueError("run_benchmark: scenarios, N, kmax, shooting and derivatives must not be empty")
    if out_dir is not None:
        check_writable_dir(out_dir)
    if ipopt:
        try:
            import casadi  # noqa: F401
        except ImportError:
            raise config.ScenarioError("the IPOPT baseline needs CasADi: pip install 'spacempc[ipopt]' "
                                       "(or run without it: --no-ipopt / ipopt=False)", key="ipopt") from None
    # validate every cell's scenario before running any (one clear error, nothing half done)
    bases = {name: config.load(name) for name in scenarios}
    cells = grid(scenarios, Ns, ks, shootings, derivs)
    loaded = {c: bases[c.scenario].with_values(c.values(actuator, duration_s)) for c in cells}
    say = log.info if progress else (lambda *a: None)
    machine = machine_info()
    t_start = time.perf_counter()
    rows: list[CellRun] = []
    bar = progress_bar(desc="bench", total=len(cells) + (len(scenarios) * len(Ns) if ipopt else 0),
                       unit="cell", enabled=None if progress else False)
    for (name, n_), group in itertools.groupby(cells, key=lambda c: (c.scenario, c.N)):
        group = list(group)
        if n_ == Ns[0]:  # warm-up: compile (or load) every variant's kernels before timing anything
            for sh, de in itertools.product(shootings, derivs):
                try:
                    warm = BenchCell(name, Ns[0], ks[0], sh, de).values(actuator, _WARMUP_S)
                    build(bases[name].with_values(warm)).simulate()
                except Exception as e:  # noqa: BLE001 - reported by the cells themselves
                    say("warm-up %s %s/%s failed: %s", name, sh, de, e)
        ipopt_run: CellRun | None = None
        if ipopt:
            s = loaded[group[0]]
            head = dict(scenario=s.name, solver="ipopt", N=n_, kmax=None, shooting="-", derivatives="-")
            try:
                built = build(s)
                res, wall = _run_cell(built, _ipopt_controller(built))
                run = _summarise(res, built, wall)
            except Exception as e:  # noqa: BLE001 - a failing cell must not stop the benchmark
                run = _failed_row(e)
            run.row = {**head, **run.row}
            rows.append(run)
            ipopt_run = run
            row = run.row
            bar.update(1)
            say("%s N=%d ipopt: median %.0f us, J_cl %.6g, wall %.1f s", name, n_,
                row.get("update_median_us", float("nan")), row.get("J_cl", float("nan")),
                row.get("wall_s", float("nan")))
        for cell in group:
            s = loaded[cell]
            head = dict(scenario=s.name, solver="cgmres", N=cell.N, kmax=cell.kmax,
                        shooting=cell.shooting, derivatives=cell.derivatives)
            try:
                built = build(s)
                res, wall = _run_cell(built, built.controller)
                run = _summarise(res, built, wall)
            except Exception as e:  # noqa: BLE001
                run = _failed_row(e)
            run.row = {**head, **run.row}
            run.ipopt = ipopt_run
            rows.append(run)
            row = run.row
            bar.update(1)
            say("%s N=%d kmax=%d %s/%s: median %.1f us, ||F|| max %.3g, final error %.4f m%s", name,
                cell.N, cell.kmax, cell.shooting, cell.derivatives,
                row.get("update_median_us", float("nan")), row.get("F_max", float("nan")),
                row.get("final_error_m", float("nan")),
                f" DIVERGED: {'; '.join(run.reasons)}" if run.reasons else "")
    bar.close()
    grid_s = time.perf_counter() - t_start
    full_duration = {name: base.simulation.duration_s for name, base in bases.items()}
    table = _finish_table(rows, full_duration=full_duration)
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
    options = dict(scenarios=list(scenarios), N=list(Ns), kmax=list(ks), shooting=list(shootings),
                   derivatives=list(derivs), duration_s=duration_s, actuator=actuator, ipopt=bool(ipopt),
                   startup=bool(startup), grid_wall_s=grid_s, startup_wall_s=startup_wall,
                   scenario_duration_s=full_duration)
    result = BenchmarkResult(table=table, startup=startup_df, machine=machine, config=options)
    if out_dir is not None:
        result.save(out_dir)
    return result


def _finish_table(rows: list[CellRun], full_duration: dict[str, float]) -> pd.DataFrame:
    import pandas as pd

    out = []
    for run in rows:
        r = dict(run.row)
        reasons, band = list(run.reasons), run.band_m
        ref = run.ipopt.row if run.ipopt is not None else None
        ref_reasons = run.ipopt.reasons if run.ipopt is not None else []
        if r["solver"] == "ipopt":
            ok = "J_cl" in r and not reasons
            r["J_ratio"] = 1.0 if ok else float("nan")
            r["J_diff_pct"] = 0.0 if ok else float("nan")
            r["final_error_ipopt_m"] = r.get("final_error_m", float("nan"))
            r["final_error_diff_m"] = 0.0 if ok else float("nan")
            r["speedup_vs_ipopt"] = 1.0 if ok else float("nan")
        else:
            ref_ok = ref is not None and "J_cl" in ref and not ref_reasons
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
