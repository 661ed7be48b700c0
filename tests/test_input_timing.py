"""solver.input_timing (issue 8): which input update(t, x) returns, in C/GMRES, the IPOPT
baseline, simulate and the scenarios; explicit initial guesses; the CLI's not-clean warning."""

import numpy as np
import pytest

import spacempc as smp
from spacempc import cli
from spacempc import scenario as sc
from spacempc.solver.ipopt import IpoptNMPC


def _ctrl(problem, timing, **kw):
    return smp.CGMRES(problem, smp.Horizon(3.0, 1.0), smp.SolverSettings(N=20, input_timing=timing, **kw))


@pytest.mark.parametrize("shooting", ["single", "multiple"])
def test_current_returns_u0_before_the_advance_and_advanced_after(rigid_problem, shooting):
    x = np.array([3.0, 0.2])
    cur, adv = _ctrl(rigid_problem, "current", shooting=shooting), _ctrl(rigid_problem, "advanced", shooting=shooting)
    for c in (cur, adv):
        c.init(0.0, x)
    for k in range(5):
        t = 0.01 * k
        before = cur.U[:2].copy()
        u_cur = cur.update(t, x)
        u_adv = adv.update(t, x)
        np.testing.assert_array_equal(u_cur, before)       # u_0 of U(t)
        np.testing.assert_array_equal(u_adv, adv.U[:2])    # u_0 of U(t + dt)
        # the same solution underneath: only the returned input differs
        np.testing.assert_array_equal(cur.U, adv.U)
        assert not np.array_equal(u_cur, u_adv) or k == 0 and np.allclose(u_cur, u_adv)


def test_settings_reject_an_unknown_timing():
    with pytest.raises(ValueError, match="input_timing"):
        smp.SolverSettings(input_timing="late")


def test_ipopt_current_returns_the_previous_plan_for_now(rigid_problem):
    x = np.array([3.0, 0.2])
    cur = IpoptNMPC(rigid_problem, smp.Horizon(3.0, 1.0), smp.SolverSettings(N=10, input_timing="current"))
    adv = IpoptNMPC(rigid_problem, smp.Horizon(3.0, 1.0), smp.SolverSettings(N=10, input_timing="advanced"))
    cur.init(0.0, x)
    adv.init(0.0, x)
    u0 = cur.U[:2].copy()
    np.testing.assert_allclose(cur.update(0.0, x), u0)          # the initial solution's u_0
    plan = cur.U[:2].copy()                                      # converged at t = 0
    np.testing.assert_allclose(adv.update(0.0, x), plan, atol=1e-9)  # advanced: the fresh u_0
    np.testing.assert_allclose(cur.update(0.01, x), plan)        # one sample of delay


def test_scenario_key_reaches_the_solver():
    s = sc.load("direct", ["solver.input_timing=advanced"])
    assert sc.build_settings(s).input_timing == "advanced"
    assert sc.build_settings(sc.load("direct")).input_timing == "current"
    with pytest.raises(sc.ScenarioError, match="solver.input_timing"):
        sc.load("direct", ["solver.input_timing=sometimes"])


def test_simulate_with_an_initial_guess_of_ones_own(rigid_problem):
    from spacempc.solver.init import zero_horizon_newton

    x0 = np.zeros(2)
    ref = _ctrl(rigid_problem, "current")
    r_ref = smp.simulate(ref, smp.RK4Plant(rigid_problem), smp.Ideal(), x0, 0.2)
    # the same start, set explicitly: the zero-horizon solution copied to every stage
    c = _ctrl(rigid_problem, "current")
    z, _, _ = zero_horizon_newton(rigid_problem, 0.0, x0, c.p, None, 1e-10, 50)
    c.set_solution(0.0, x0, z)
    r = smp.simulate(c, smp.RK4Plant(rigid_problem), smp.Ideal(), x0, 0.2, initialise=False)
    np.testing.assert_array_equal(r.x, r_ref.x)
    # z0 and init_solve reach init: a fully converged start changes the first input
    c2 = _ctrl(rigid_problem, "current")
    r2 = smp.simulate(c2, smp.RK4Plant(rigid_problem), smp.Ideal(), x0, 0.2, z0=z, init_solve=True)
    assert r2.residual[0] < 1e-6 and np.all(np.isfinite(r2.x))


def test_simulate_refuses_an_uninitialised_controller(rigid_problem):
    c = _ctrl(rigid_problem, "current")
    with pytest.raises(ValueError, match="initialise=False"):
        smp.simulate(c, smp.RK4Plant(rigid_problem), smp.Ideal(), np.zeros(2), 0.1, initialise=False)


def test_set_solution_checks_its_arguments(rigid_problem):
    c = _ctrl(rigid_problem, "current")
    with pytest.raises(ValueError, match=r"U: expected shape \(6,\), \(20, 6\) or \(120,\)"):
        c.set_solution(0.0, [0.0, 0.0], np.zeros(5))
    with pytest.raises(ValueError, match="finite"):
        c.set_solution(0.0, [0.0, 0.0], np.full(6, np.nan))
    c.set_solution(0.0, [0.0, 0.0], np.ones((20, 6)), dU=np.zeros(120))
    assert c.initialised and np.all(c.stages == 1.0)


def test_cli_warns_in_one_line_when_a_run_is_not_clean(capsys):
    metrics = {"clean": False, "n_samples": 3000, "n_degraded": 128, "n_failed": 0, "completed": True}
    cli._warn_if_not_clean("direct", metrics)
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "spacempc: warning: direct: run not clean: 128 degraded, 0 failed of 3000 samples" in err
    cli._warn_if_not_clean("direct", {"clean": True})
    assert capsys.readouterr().err == ""


def test_cli_run_prints_the_warning_for_a_degraded_run(tmp_path, capsys):
    rc = cli.main(["run", "direct", "--set", "simulation.duration_s=0.2", "--set", "supervisor.residual_limit=1e-3",
                   "--no-figures", "--out", str(tmp_path / "run")])
    out, err = capsys.readouterr()
    assert rc == 0
    assert "spacempc: warning: direct: run not clean:" in err and "failed of 20 samples" in err
