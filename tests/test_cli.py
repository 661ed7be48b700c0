"""Command line: list, show, run, reproduce, and one-line errors (never a traceback)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tomllib

import pytest

from spacempc import cli
from spacempc import scenario as sc


def run_main(capsys, *argv):
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def _solver_available() -> bool:
    try:
        import spacempc.plotting  # noqa: F401
        import spacempc.sim.simulate  # noqa: F401
        import spacempc.solver  # noqa: F401
    except ImportError:
        return False
    return True


needs_solver = pytest.mark.skipif(not _solver_available(), reason="solver stack not importable")


# ----------------------------------------------------------------------------------------------
# Cheap commands
# ----------------------------------------------------------------------------------------------


def test_list(capsys):
    rc, out, err = run_main(capsys, "list")
    assert rc == 0 and err == ""
    for word in ("direct", "cooperative", "rigid", "chain"):
        assert word in out


@pytest.mark.parametrize("name", ["direct", "cooperative"])
def test_show_is_the_resolved_scenario(capsys, name):
    rc, out, err = run_main(capsys, "show", name, "--set", "solver.N=7", "--set", "actuator.kind=ideal")
    assert rc == 0 and err == ""
    data = tomllib.loads(out)
    assert data["solver"]["N"] == 7 and data["actuator"]["kind"] == "ideal"
    assert sc.loads(out) == sc.load(name, ["solver.N=7", "actuator.kind=ideal"])


def test_show_file_and_no_comments(capsys, tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text(sc.load("direct").to_toml())
    rc, out, _ = run_main(capsys, "show", path, "--no-comments")
    assert rc == 0 and "#" not in out
    assert sc.loads(out) == sc.load("direct")


def test_help_exits_zero(capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(["--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    for name in ("run", "reproduce", "list", "show"):
        assert name in out


def test_registry_is_extensible(capsys, monkeypatch):
    monkeypatch.setattr(cli, "COMMANDS", dict(cli.COMMANDS))

    @cli.command("hello", "say hello", lambda p: p.add_argument("--who", default="world"))
    def _hello(args):
        print(f"hello {args.who}")
        return 0

    rc, out, _ = run_main(capsys, "hello", "--who", "space")
    assert rc == 0 and out == "hello space\n"


# ----------------------------------------------------------------------------------------------
# User mistakes: exit 2, one line on stderr, no traceback
# ----------------------------------------------------------------------------------------------

ERRORS = [
    ("no-command", [], "missing COMMAND"),
    ("unknown-command", ["frob"], "frob"),
    ("unknown-scenario", ["show", "directt"], "did you mean 'direct'"),
    ("missing-file", ["show", "nope/missing.toml"], "no such scenario file"),
    ("bad-set-syntax", ["show", "direct", "--set", "solverN"], "KEY=VALUE"),
    ("bad-set-key", ["show", "direct", "--set", "solver.NN=3"], "solver.NN"),
    ("bad-set-value", ["show", "direct", "--set", "solver.N=0"], "solver.N"),
    ("bad-set-literal", ["show", "direct", "--set", "cost.Q=[1,"], "cost.Q"),
    ("run-missing-out", ["run", "direct"], "--out"),
    ("run-bad-set", ["run", "direct", "--set", "model.mass_kg=-1", "--out", "{tmp}/r"], "model.mass_kg"),
    ("run-out-is-file", ["run", "direct", "--out", "{tmp}/afile"], "not a directory"),
    ("run-out-foreign-dir", ["run", "direct", "--out", "{tmp}/foreign"], "not a spacempc result"),
    ("run-out-under-file", ["run", "direct", "--out", "{tmp}/afile/sub"], "is a file"),
    ("reproduce-bad-set", ["reproduce", "--set", "solver.kmax=0", "--out", "{tmp}/r"], "solver.kmax"),
    ("unknown-option", ["list", "--bogus"], "--bogus"),
]


@pytest.mark.parametrize("case", ERRORS, ids=[c[0] for c in ERRORS])
def test_user_errors(case, capsys, tmp_path):
    _, argv, culprit = case
    (tmp_path / "afile").write_text("x")
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / "precious.txt").write_text("keep me")
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    rc, out, err = run_main(capsys, *argv)
    assert rc == 2
    assert err.startswith("spacempc: error: ") and err.count("\n") == 1, err
    assert culprit in err
    assert "Traceback" not in err
    assert (tmp_path / "foreign" / "precious.txt").read_text() == "keep me"
    assert not (tmp_path / "r").exists()


def test_unwritable_out(capsys, tmp_path):
    if os.geteuid() == 0:
        pytest.skip("root can write anywhere")
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        rc, _, err = run_main(capsys, "run", "direct", "--out", locked / "r")
    finally:
        locked.chmod(0o700)
    assert rc == 2 and "not writable" in err and "Traceback" not in err


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="needs Linux /proc")
def test_out_where_nothing_can_be_written(capsys):
    rc, _, err = run_main(capsys, "run", "direct", "--out", "/proc/spacempc-test-out")
    assert rc == 2 and err.startswith("spacempc: error: --out /proc/spacempc-test-out: ")
    assert "Traceback" not in err


def test_python_dash_m_error_has_no_traceback():
    proc = subprocess.run([sys.executable, "-m", "spacempc", "show", "direct", "--set", "solver.N=-1"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.startswith("spacempc: error: --set: solver.N:")
    assert "Traceback" not in proc.stderr and proc.stderr.count("\n") == 1


def test_python_dash_m_list():
    proc = subprocess.run([sys.executable, "-m", "spacempc", "list"], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0 and "cooperative" in proc.stdout


# ----------------------------------------------------------------------------------------------
# run / reproduce (real closed loops, short)
# ----------------------------------------------------------------------------------------------


@needs_solver
def test_run_writes_everything(capsys, tmp_path):
    out_dir = tmp_path / "direct"
    rc, out, err = run_main(capsys, "run", "direct", "--set", "simulation.duration_s=0.5",
                            "--out", out_dir)
    assert rc == 0, err
    for name in ("trajectory.csv", "metrics.json", "scenario.toml"):
        assert (out_dir / name).is_file(), name
    assert list(out_dir.glob("*.png")), "figures"
    assert sc.load(out_dir / "scenario.toml") == sc.load("direct", ["simulation.duration_s=0.5"])
    metrics = json.loads((out_dir / "metrics.json").read_text())
    assert metrics["n_samples"] == 50 and metrics["completed"] is True
    assert "final_error_m" in out
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp leftovers


@needs_solver
def test_run_replaces_a_previous_result(capsys, tmp_path):
    out_dir = tmp_path / "r"
    base = ["run", "cooperative", "--no-figures", "--out", out_dir]
    assert run_main(capsys, *base, "--set", "simulation.duration_s=0.2")[0] == 0
    assert run_main(capsys, *base, "--set", "simulation.duration_s=0.3")[0] == 0
    assert json.loads((out_dir / "metrics.json").read_text())["n_samples"] == 30


@needs_solver
def test_failed_run_leaves_no_half_result(tmp_path, monkeypatch):
    import spacempc.plotting

    out_dir = tmp_path / "r"
    sc.run_to_dir("direct", out_dir, ["simulation.duration_s=0.2"], figures=False)
    before = sorted(p.name for p in out_dir.iterdir())

    def boom(*a, **k):
        raise RuntimeError("figure failed")

    monkeypatch.setattr(spacempc.plotting, "save_figures", boom)
    with pytest.raises(RuntimeError, match="figure failed"):
        sc.run_to_dir("direct", out_dir, ["simulation.duration_s=0.3"], figures=True)
    assert sorted(p.name for p in out_dir.iterdir()) == before  # the old result, untouched
    assert json.loads((out_dir / "metrics.json").read_text())["n_samples"] == 20
    with pytest.raises(RuntimeError):
        sc.run_to_dir("direct", tmp_path / "fresh", ["simulation.duration_s=0.2"], figures=True)
    assert not (tmp_path / "fresh").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


@needs_solver
def test_reproduce_short(capsys, tmp_path):
    out_dir = tmp_path / "paper"
    rc, out, err = run_main(capsys, "reproduce", "--set", "simulation.duration_s=0.2", "--no-figures",
                            "--out", out_dir)
    assert rc == 0, err
    summary = json.loads((out_dir / "summary.json").read_text())
    assert set(summary) == {"direct", "cooperative"}
    for name in summary:
        assert (out_dir / name / "trajectory.csv").is_file()
        assert (out_dir / name / "metrics.json").is_file()
        assert sc.load(out_dir / name / "scenario.toml").name == name
        assert name in out


@needs_solver
def test_reproduce_api_failure_is_atomic(tmp_path, monkeypatch):
    calls = []
    real = sc.build

    def flaky(s):
        calls.append(s.name)
        if s.name == "cooperative":
            raise RuntimeError("solver blew up")
        return real(s)

    from spacempc import runs

    monkeypatch.setattr(runs, "build", flaky)  # reproduce lives in spacempc.runs
    with pytest.raises(RuntimeError):
        sc.reproduce(tmp_path / "paper", ["simulation.duration_s=0.2"], figures=False)
    assert calls == ["direct", "cooperative"]
    assert list(tmp_path.iterdir()) == []
