"""Issue 9, item 2: a run's memory is estimated before it starts, and long runs keep every k-th
sample while their metrics still see every sample."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spacempc import cli
from spacempc.factories import build, check_memory, memory_estimate
from spacempc.scenario import ScenarioError, load
from spacempc.sim.simulate import simulate

MEDIANS = {"median_residual", "update_time_median_s", "update_time_max_s"}  # timing, medians: kept samples


@pytest.mark.parametrize("name, sets", [
    ("direct", ["simulation.duration_s=4.0", "faults.noise_std=[0.01, 0.0]"]),
    ("cooperative", ["simulation.duration_s=3.0"]),
])
def test_decimated_metrics_equal_the_full_runs(name, sets):
    built = build(load(name, sets))
    full = built.simulate()
    m_full = full.metrics(built.task)
    dec = simulate(built.controller, built.plant, built.actuator, built.x0.copy(), built.duration_s,
                   x_target=built.x_target.copy(), meta=built.meta, record_every=7, objective=built.task,
                   chunk=37)
    assert dec.n == math.ceil(full.n / 7) and dec.meta["record_every"] == 7
    np.testing.assert_array_equal(dec.x, full.x[::7])
    np.testing.assert_array_equal(dec.t, full.t[::7])
    assert dec.t_final == full.t_final
    m_dec = dec.metrics(built.task)
    assert m_full["firings"] > 0
    for k, v in m_full.items():
        if k in MEDIANS:
            continue
        w = m_dec[k]
        if isinstance(v, float):
            assert w == pytest.approx(v, rel=1e-12, abs=1e-12), k
        else:
            assert w == v, k


def test_a_run_that_cannot_fit_is_refused_before_anything(tmp_path, capsys):
    out = tmp_path / "r"
    rc = cli.main(["run", "direct", "--set", "simulation.dt_s=1e-9", "--set", "simulation.duration_s=1",
                   "--out", str(out)])
    _, err = capsys.readouterr()
    assert rc == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert "simulation.duration_s" in err and "MB" in err and "simulation.record_every" in err
    assert not out.exists()
    rc = cli.main(["run", "direct", "--set", "simulation.duration_s=1e12", "--out", str(out)])
    _, err = capsys.readouterr()
    assert rc == 2 and err.count("\n") == 1 and "1e+14 samples" in err, err


def test_memory_estimate_and_limit():
    s = load("direct", ["simulation.duration_s=100", "simulation.memory_limit_MB=2"])
    kept, need = memory_estimate(s)
    assert kept == 10000 and need > 1e6
    with pytest.raises(ScenarioError, match="simulation.memory_limit_MB = 2"):
        check_memory(s)
    s2 = s.with_values({"simulation.record_every": 100})
    assert memory_estimate(s2)[0] == 100 and check_memory(s2) <= 2e6


def test_run_out_follows_a_symlink_to_a_directory(tmp_path, capsys):
    target = tmp_path / "target"
    target.mkdir()
    link = tmp_path / "l"
    link.symlink_to(target)
    argv = ["run", "direct", "--set", "simulation.duration_s=0.5", "--out", str(link), "--no-figures"]
    assert cli.main(argv) == 0
    assert cli.main(argv) == 0  # and replaces the previous result there
    capsys.readouterr()
    assert link.is_symlink() and (target / "metrics.json").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["l", "target"]  # no .l.old-* left


@pytest.mark.parametrize("kind", ["dangling", "mount"])
def test_run_out_dangling_link_or_mount_point_is_refused_before_simulating(tmp_path, capsys, monkeypatch, kind):
    import spacempc.factories as fx

    if kind == "dangling":
        out = tmp_path / "l"
        out.symlink_to(tmp_path / "nowhere")
    else:
        out = "/proc"
    monkeypatch.setattr(fx.Built, "simulate", lambda self: pytest.fail("simulated before checking --out"))
    rc = cli.main(["run", "direct", "--set", "simulation.duration_s=0.5", "--out", str(out)])
    _, err = capsys.readouterr()
    assert rc == 2 and err.count("\n") == 1
    assert ("dangling symbolic link" if kind == "dangling" else "mount point") in err, err


def test_the_cli_gives_each_run_a_verdict_beside_the_solver_health(tmp_path, capsys):
    stuck = ["--set", "faults.stuck=off", "--set", "faults.stuck_index=1", "--set", "faults.stuck_from_s=5"]
    rc = cli.main(["run", "direct", *stuck, "--out", str(tmp_path / "a"), "--no-figures"])
    out, err = capsys.readouterr()
    assert rc == 0
    assert "verdict: target NOT reached (final error" in out and "solver clean" in out
    assert "warning: direct: target not reached" in err
    rc = cli.main(["run", "direct", "--out", str(tmp_path / "b"), "--no-figures"])
    out, err = capsys.readouterr()
    assert rc == 0 and "verdict: target reached" in out and "target not reached" not in err
    import json
    assert json.loads((tmp_path / "b" / "metrics.json").read_text())["target_reached"] is True
