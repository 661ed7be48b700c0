"""Benchmark library (spacempc.studies.bench), its save(), `spacempc bench` and benchmarks/bench_solvers.py.

Tiny grids only: the timings themselves are reported by the full benchmark, never asserted.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from spacempc import cli
from spacempc.studies import bench
from spacempc import scenario as sc

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def tiny():
    return bench.run_benchmark(scenarios=("direct",), N=(10,), kmax=(3,), duration_s=0.5,
                               ipopt=True, startup=False, progress=False)


def test_table_rows_and_columns(tiny):
    t = tiny.table
    assert list(t.columns) == list(bench.COLUMNS)
    # one IPOPT row + 2 shooting x 2 derivatives C/GMRES rows
    assert len(t) == 5
    assert sorted(t["solver"]) == ["cgmres"] * 4 + ["ipopt"]
    cg = t[t["solver"] == "cgmres"]
    assert set(zip(cg["shooting"], cg["derivatives"])) == {
        ("single", "fd"), ("single", "exact"), ("multiple", "fd"), ("multiple", "exact")}
    assert (t["N"] == 10).all() and (cg["kmax"] == 3).all()
    assert (t["n_updates"] == 50).all()
    assert not t["diverged"].any(), t["reason"].tolist()
    assert (t["reason"] == "").all()
    for col in ("update_median_us", "update_p99_us", "update_max_us", "F_median", "F_max", "J_cl",
                "J_ratio", "final_error_m", "speedup_vs_ipopt"):
        assert np.isfinite(t[col].astype(float)).all(), col
    assert (t["update_median_us"] <= t["update_p99_us"]).all()
    assert (t["update_p99_us"] <= t["update_max_us"] + 1e-9).all()
    ip = t[t["solver"] == "ipopt"].iloc[0]
    assert ip["J_ratio"] == 1.0 and ip["speedup_vs_ipopt"] == 1.0
    # ratios are against the IPOPT run of the same N
    assert np.allclose(cg["J_ratio"], cg["J_cl"] / ip["J_cl"])
    assert np.allclose(cg["final_error_diff_m"], cg["final_error_m"] - ip["final_error_m"])
    # short runs stay far from the target but close to IPOPT: not "target missed"
    assert (t["final_error_m"] > 1.0).all()


def test_markdown_report(tiny):
    md = tiny.to_markdown()
    assert md.startswith("# spacempc benchmark")
    assert "logical cores" in md and "## All cells" in md
    assert "## Targets" not in md  # what the numbers are compared with is the study's (benchmarks/)
    assert "| direct | ipopt | 10 |" in md
    assert md.count("| direct | cgmres | 10 | 3 |") == 4
    # every table line has the same number of cells as its header
    for block in md.split("\n\n"):
        lines = [ln for ln in block.splitlines() if ln.startswith("|")]
        if lines:
            n = lines[0].count(" | ")
            assert all(ln.replace("\\|", "").count(" | ") == n for ln in lines[2:]), block


def _targets_module():
    import importlib.util

    spec = importlib.util.spec_from_file_location("bench_targets", ROOT / "benchmarks" / "targets.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_targets_report(tiny):
    targets = _targets_module()
    rows = targets.evaluate(tiny)
    assert rows and all(set(r) == {"target", "measured", "met"} for r in rows)
    md = targets.markdown(tiny)
    assert "## Targets (measured, not asserted)" in md and "15 us" in md


def test_save_writes_three_files(tiny, tmp_path):
    out = tmp_path / "res"
    tiny.save(out)
    names = sorted(p.name for p in out.iterdir())
    assert names == ["bench.csv", "bench.md", "update_time_vs_N.png"]
    assert (out / "update_time_vs_N.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    import pandas as pd

    back = pd.read_csv(out / "bench.csv")
    assert list(back.columns) == list(bench.COLUMNS) and len(back) == 5
    assert (out / "bench.md").read_text() == tiny.to_markdown()
    tiny.save(out)  # overwrites in place, no temporary files left
    assert sorted(p.name for p in out.iterdir()) == names


def test_save_refuses_a_file(tiny, tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(sc.OutputError):
        tiny.save(f)
    with pytest.raises(sc.OutputError):
        tiny.save(f / "sub")


def test_closed_loop_cost_definition(tiny):
    s = sc.load("direct", ["actuator.kind=ideal", "simulation.duration_s=0.2", "supervisor.enabled=false"])
    b = sc.build(s)
    r = b.simulate()
    e = r.x - np.array(s.task.x_target)
    expect = 0.5 * r.dt * np.sum(e ** 2 @ np.array(s.cost.Q) + r.u ** 2 @ np.array(s.cost.R))
    assert math.isclose(bench.closed_loop_cost(r, s), expect, rel_tol=1e-12)


def test_failing_cell_is_reported_not_raised(monkeypatch):
    real = bench._run_cell

    def flaky(built, controller):
        if built.scenario.solver.shooting == "multiple":
            raise FloatingPointError("boom")
        return real(built, controller)

    monkeypatch.setattr(bench, "_run_cell", flaky)
    res = bench.run_benchmark(scenarios=("direct",), N=(10,), kmax=(3,), derivatives=("fd",),
                              duration_s=0.1, ipopt=False, startup=False, progress=False)
    t = res.table.set_index("shooting")
    assert t.loc["multiple", "diverged"] and "exception: FloatingPointError: boom" in t.loc["multiple", "reason"]
    assert not t.loc["single", "diverged"]
    assert "## Divergent cells" in res.to_markdown() and "boom" in res.to_markdown()


def test_summarise_flags_blow_up_and_non_finite():
    s = sc.load("direct", ["actuator.kind=ideal", "simulation.duration_s=0.1", "supervisor.enabled=false"])
    b = sc.build(s)
    r = b.simulate()
    r.residual[3] = 1e9
    run = bench._summarise(r, b, 0.0)
    assert any("residual blow-up" in x for x in run.reasons)
    r.residual[3] = np.nan
    run = bench._summarise(r, b, 0.0)
    assert any(x.startswith("non-finite") for x in run.reasons)


def test_bad_scenario_fails_before_running():
    with pytest.raises(sc.ScenarioError):
        bench.run_benchmark(scenarios=("nope",), N=(10,), kmax=(3,), progress=False, startup=False)


def test_numerics_do_not_import_matplotlib():
    code = ("import sys, spacempc.studies.bench; "
            "assert 'matplotlib' not in sys.modules and 'pandas' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_cli_bench_tiny(capsys, tmp_path):
    out = tmp_path / "cli"
    rc = cli.main(["bench", "--scenario", "direct", "--N", "10", "--kmax", "3", "--shooting", "single",
                   "--derivatives", "fd", "--duration", "0.3", "--no-startup", "--quiet", "--out", str(out)])
    o, e = capsys.readouterr()
    assert rc == 0, e
    assert "# spacempc benchmark" in o and f"wrote {out}" in o
    assert sorted(p.name for p in out.iterdir()) == ["bench.csv", "bench.md", "update_time_vs_N.png"]


def test_cli_bench_errors_are_one_line(capsys, tmp_path):
    f = tmp_path / "f"
    f.write_text("x")
    rc = cli.main(["bench", "--scenario", "nope", "--quiet", "--no-startup"])
    _, e = capsys.readouterr()
    assert rc == 2 and e.startswith("spacempc: error:") and e.count("\n") == 1
    rc = cli.main(["bench", "--scenario", "direct", "--N", "10", "--out", str(f), "--quiet"])
    _, e = capsys.readouterr()
    assert rc == 2 and "not a directory" in e


def test_cli_bench_quick_smoke(tmp_path):
    """`spacempc bench --quick --out DIR` end to end in a subprocess (one scenario to stay fast)."""
    out = tmp_path / "quick"
    proc = subprocess.run([sys.executable, "-m", "spacempc", "bench", "--quick", "--scenario", "direct",
                           "--quiet", "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "| direct | cgmres | 50 | 5 | single | fd |" in proc.stdout
    assert (out / "bench.csv").exists() and (out / "update_time_vs_N.png").exists()


def test_script_quick_args():
    import argparse

    p = argparse.ArgumentParser()
    bench.add_arguments(p)
    kw = bench.kwargs_from_args(p.parse_args(["--quick", "--kmax", "3", "10"]))
    assert kw["N"] == bench.QUICK["N"] and kw["kmax"] == (3, 10) and kw["startup"] is False
    assert kw["duration_s"] == bench.QUICK["duration_s"]
    kw = bench.kwargs_from_args(p.parse_args([]))
    assert "N" not in kw and "startup" not in kw and kw["ipopt"] is True
    assert (ROOT / "benchmarks" / "bench_solvers.py").exists()
