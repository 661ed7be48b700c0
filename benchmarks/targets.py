"""Issue 3's targets for the solver benchmark (reported against, never asserted), and the
report that quotes them. The library (:mod:`spacempc.studies.bench`) measures; this file says
what the measurements are compared with.

    python benchmarks/bench_solvers.py --quick       # the report, with this table of targets
"""

from __future__ import annotations

from typing import Any

TARGET_UPDATE_US = {"direct": 15.0, "cooperative": 25.0}
TARGET_SPEEDUP = 100.0
TARGET_COST_PCT = 1.0
TARGET_FIRST_RUN_S = 10.0
TARGET_CACHED_S = 1.0
TARGET_LINEAR_R2 = 0.98


def markdown(result, full: bool = True) -> str:
    """The benchmark report with the targets section."""
    return result.to_markdown(full=full, targets=evaluate(result))


def save(result, out_dir) -> None:
    """Save the result with the targeted report and the target lines in the figure."""
    result.save(out_dir, markdown=markdown(result), targets_us=TARGET_UPDATE_US)


def evaluate(result) -> list[dict[str, Any]]:
    """Issue 3's targets with the measured values of a
    :class:`~spacempc.studies.bench.BenchmarkResult`: ``{"target", "measured", "met"}`` (met:
    True, False or None where the run did not measure it)."""
    table, startup, lin = result.table, result.startup, result.linearity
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
