"""The benchmark's report: :class:`BenchmarkResult` (table, Markdown, CSV, figure, saving) and
the fit of the update time against N. What the numbers are measured against (issue 3's targets)
lives with the study that sets them, ``benchmarks/targets.py``."""

from __future__ import annotations

import io
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from spacempc.io import OutputError, atomic_write, check_writable_dir

if TYPE_CHECKING:  # pandas is imported where a table is built (keeps `spacempc --help` fast)
    import pandas as pd

__all__ = ["BenchmarkResult", "linearity", "plot_update_time_vs_N"]

from spacempc.studies._bench_defs import (BLOWUP_ANYWHERE, BLOWUP_FINAL,  # noqa: E402
                                          BLOWUP_FINAL_MIN_DURATION_S, FINAL_WINDOW)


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
    def diverged(self) -> pd.DataFrame:
        """The rows of the cells that diverged."""
        return self.table[self.table["diverged"].astype(bool)]

    def to_csv(self) -> str:
        """The table as CSV (one line per cell, column names with units)."""
        return self.table.to_csv(index=False, float_format="%.6g")

    def to_markdown(self, full: bool = True, targets: Sequence[Mapping[str, Any]] | None = None) -> str:
        """Markdown report: machine, definitions, (``targets``: rows ``{"target", "measured",
        "met"}`` a study measures against, e.g. ``benchmarks/targets.py``), divergent cells,
        start-up, linearity, and the table."""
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
                 f"duration {_durations(c) if dur is None else f'{dur} s'}; "
                 f"IPOPT {'on' if c.get('ipopt') else 'off'} (once per scenario and N)")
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
              "target missed (full-duration run ending outside the scenario's settling band, or more than "
              "that band behind IPOPT); exception.", ""]
        if targets is not None:
            L += ["## Targets (measured, not asserted)", "", "| target | measured | met |", "|---|---|---|"]
            for t in targets:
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

    def figure_png(self, targets_us: Mapping[str, float] | None = None) -> bytes:
        """The figure of :func:`plot_update_time_vs_N` as PNG bytes."""
        buf = io.BytesIO()
        fig = plot_update_time_vs_N(self.table, targets_us=targets_us)
        try:
            fig.savefig(buf, format="png", dpi=120)
        finally:
            import matplotlib.pyplot as plt

            plt.close(fig)
        return buf.getvalue()

    def save(self, out_dir: str | os.PathLike, figure: bool = True, *,
             markdown: str | None = None, targets_us: Mapping[str, float] | None = None) -> Path:
        """Write ``bench.csv``, ``bench.md`` (``markdown``, default :meth:`to_markdown`),
        ``update_time_vs_N.png`` (and ``startup.csv`` when start-up was measured) into ``out_dir``.

        Everything is rendered in memory first, then each file is written atomically
        (:func:`spacempc.io.atomic_write`), so an error leaves the previous files untouched and a
        reader never sees a partial file. Other files in ``out_dir`` are kept. Returns the
        directory.
        """
        out = check_writable_dir(out_dir)
        files: dict[str, bytes] = {"bench.csv": self.to_csv().encode(),
                                   "bench.md": (self.to_markdown() if markdown is None else markdown).encode()}
        if self.startup is not None and not self.startup.empty:
            files["startup.csv"] = self.startup.to_csv(index=False, float_format="%.6g").encode()
        if figure:
            files["update_time_vs_N.png"] = self.figure_png(targets_us)
        try:
            out.mkdir(parents=True, exist_ok=True)
            for name, data in files.items():
                atomic_write(out / name, data)
        except OSError as e:
            raise OutputError(f"--out {out_dir}: cannot write the benchmark: {e.strerror or e}") from None
        return out


def _durations(config: Mapping[str, Any]) -> str:
    d = config.get("scenario_duration_s") or {}
    return "scenario default (" + ", ".join(f"{k} {v:g} s" for k, v in d.items()) + ")" if d else "scenario default"


# ----------------------------------------------------------------------------------------------
# Figure
# ----------------------------------------------------------------------------------------------


def plot_update_time_vs_N(table: pd.DataFrame, fig=None, targets_us: Mapping[str, float] | None = None):
    """Median update time against N: one column per scenario; top row C/GMRES on linear axes
    (one colour per shooting/derivatives family, one line style per kmax, a thin least-squares
    line through the kmax = 5 points or the middle kmax, extended to N = 0), bottom row the same
    medians with IPOPT on a logarithmic axis; ``targets_us``: a dotted line per scenario at a
    target update time (us). Returns the matplotlib Figure (Agg)."""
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
        lim = (targets_us or {}).get(name)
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
