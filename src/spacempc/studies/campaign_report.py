"""A campaign's results: the table of rows (``runs.parquet``), the summary (success rate,
percentiles, worst cases with the command that reproduces them) and the histograms. Metric
names come from :class:`spacempc.sim.metrics.Metrics`."""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from spacempc.io import atomic_write
from spacempc.sim import metrics as mx
from spacempc.studies.campaign_spec import CampaignSpec

__all__ = ["METRIC_COLUMNS", "frame", "flat_draws", "summarize", "plot_campaign"]

#: Metrics kept per run (the :class:`~spacempc.sim.metrics.Metrics` shown by ``"campaign"``).
METRIC_COLUMNS = mx.names("campaign")
_BOOL_COLS = ("success", *(m for m in METRIC_COLUMNS if mx.kind(m) == "bool"))
_INT_COLS = ("run_id", "seed", *(m for m in METRIC_COLUMNS if mx.kind(m) == "int"))
_HIST_METRICS = mx.names("histogram")
_PCT_METRICS = mx.names("percentile")


def frame(rows: list[dict]):
    import pandas as pd

    cols = ["run_id", "seed", "status", "error", "success", "reasons", *METRIC_COLUMNS, "wall_s", "overrides"]
    df = pd.DataFrame(rows)
    for c in cols:
        if c not in df:
            df[c] = None
    extra = [c for c in df.columns if c not in cols]
    df = df[cols + extra]
    for c in df.columns:
        if c in _BOOL_COLS:
            df[c] = df[c].astype("boolean")
        elif c in _INT_COLS:
            df[c] = pd.array([None if v is None or (isinstance(v, float) and math.isnan(v)) else int(v)
                              for v in df[c]], dtype="Int64")
        elif c in ("status", "error", "reasons", "overrides"):
            df[c] = df[c].fillna("").astype(str)
        else:
            df[c] = pd.to_numeric(df[c], errors="coerce").astype(float)
    return df.sort_values("run_id").reset_index(drop=True)


def flat_draws(values: Mapping[str, Any]) -> dict:
    """Numeric columns ``set:key`` / ``set:key[i]`` from a run's typed values."""
    out = {}
    for key, value in values.items():
        if isinstance(value, (list, tuple)):
            for i, v in enumerate(value):
                if isinstance(v, (int, float)) and not isinstance(v, bool):
                    out[f"set:{key}[{i}]"] = float(v)
        elif isinstance(value, (int, float)) and not isinstance(value, bool):
            out[f"set:{key}"] = float(value)
    return out


def summarize(df, spec: CampaignSpec, runs: int | None = None, worst: int = 5) -> dict:
    """Success rate, percentiles and worst cases of a campaign's rows (a DataFrame as in
    ``runs.parquet``)."""
    n = int(len(df))
    done = df[df["status"] == "done"]
    succ = int(df["success"].fillna(False).sum()) if n else 0
    pct = {}
    for m in _PCT_METRICS:
        v = done[m].to_numpy(dtype=float, na_value=np.nan) if m in done else np.array([])
        v = v[np.isfinite(v)]
        if v.size:
            p = np.percentile(v, [5, 50, 95])
            pct[m] = {"n": int(v.size), "min": float(v.min()), "p5": float(p[0]), "p50": float(p[1]),
                      "p95": float(p[2]), "max": float(v.max()), "mean": float(v.mean())}
    key = done["final_error_m"].fillna(np.inf) if len(done) else None
    worst_rows = []
    order = []
    failed = df[~df["success"].fillna(False)]
    order += list(failed.sort_values("final_error_m", ascending=False, na_position="first")["run_id"])
    if key is not None:
        order += [i for i in done.assign(_k=key).sort_values("_k", ascending=False)["run_id"] if i not in order]
    by_id = df.set_index("run_id")
    for rid in order[:worst]:
        r = {k: _py(v) for k, v in by_id.loc[rid].items()}
        ovr = json.loads(r["overrides"] or "[]")
        worst_rows.append({
            "run_id": int(rid), "seed": r["seed"], "success": bool(r["success"]),
            "status": r["status"], "reasons": r["reasons"], "error": r["error"],
            **{m: r[m] for m in (*mx.names("histogram"), "n_failed")},
            "overrides": ovr,
            "reproduce": _reproduce_cmd(spec, ovr),
        })
    settle = done["settling_time_s"].to_numpy(dtype=float, na_value=np.nan) if len(done) else np.array([])
    return {
        "name": spec.name, "description": spec.description, "scenario": spec.scenario_ref,
        "seed": spec.seed, "runs_requested": runs if runs is not None else spec.runs, "runs": n,
        "n_done": int(len(done)), "n_errors": int((df["status"] == "error").sum()),
        "n_success": succ, "success_rate": (succ / n) if n else None,
        "criteria": spec.criteria.describe(),
        "clean_rate": float(done["clean"].fillna(False).mean()) if len(done) else None,
        "n_unsettled": int(np.sum(~np.isfinite(settle))),
        "shared_overrides": list(spec.overrides),
        "dispersions": [{k: v for k, v in dataclasses.asdict(d).items() if v is not None} for d in spec.dispersions],
        "percentiles": pct,
        "worst": worst_rows,
        "errors": [{"run_id": int(r.run_id), "error": r.error} for r in df[df["status"] == "error"].itertuples()][:20],
        "run_wall_s_mean": float(done["wall_s"].mean()) if len(done) else None,
    }


def _py(v):
    """A DataFrame cell as a plain Python value (NA/NaN -> None)."""
    import pandas as pd

    if v is None or v is pd.NA or (isinstance(v, float) and math.isnan(v)):
        return None
    if isinstance(v, np.generic):
        return v.item()
    return v


def _reproduce_cmd(spec: CampaignSpec, overrides: Sequence[str]) -> str:
    import shlex

    parts = ["spacempc", "run", spec.scenario_ref]
    for o in (*spec.overrides, *overrides):
        parts += ["--set", o]
    parts += ["--out", "OUT"]
    return " ".join(shlex.quote(p) for p in parts)


def plot_campaign(df, out_dir: str | os.PathLike, prefix: str = "") -> list[Path]:
    """Histograms ``hist_<metric>.png`` of final error, impulse, firings and settling time
    (successful runs and the others stacked). Returns the paths written."""
    from matplotlib.figure import Figure

    out = Path(out_dir)
    paths = []
    done = df[df["status"] == "done"]
    for m in _HIST_METRICS:
        if m not in done:
            continue
        ok = done[done["success"].fillna(False)][m].to_numpy(dtype=float, na_value=np.nan)
        bad = done[~done["success"].fillna(False)][m].to_numpy(dtype=float, na_value=np.nan)
        ok, bad = ok[np.isfinite(ok)], bad[np.isfinite(bad)]
        if not (ok.size or bad.size):
            continue
        fig = Figure(figsize=(6.0, 4.0), layout="constrained")
        ax = fig.subplots()
        allv = np.concatenate([ok, bad])
        bins = np.histogram_bin_edges(allv, bins=min(30, max(5, int(np.sqrt(allv.size)) + 1)))
        ax.hist([ok, bad], bins=bins, stacked=True, label=[f"success ({ok.size})", f"failure ({bad.size})"],
                color=["tab:blue", "tab:red"])
        ax.set_xlabel(mx.label(m))
        ax.set_ylabel("runs")
        ax.set_title(f"{df.attrs.get('name', '')} {m}".strip())
        ax.legend()
        path = atomic_write(out / f"{prefix}hist_{m}.png", lambda p: fig.savefig(p, dpi=100))
        paths.append(path)
    return paths
