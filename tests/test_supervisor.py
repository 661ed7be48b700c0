"""Supervisor: poisoned states, broken controllers, fallback policies, recovery, recorded status."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

import spacempc as smp
from spacempc.sim import faults as fl
from spacempc import scenario as sc
from spacempc.sim.simulate import simulate
from spacempc.solver.supervisor import Supervisor


class Poison(fl.Fault):
    """Replace the measurement by ``value`` (NaN, huge) at the given sample times."""

    def __init__(self, times, value, index=0):
        self.times, self.value, self.index = set(np.round(times, 6)), value, index

    def measure(self, t, x):
        if round(t, 6) in self.times:
            x = x.copy()
            x[self.index] = self.value
        return x


def _direct(duration=3.0, policy="off"):
    s = sc.load("direct", [f"simulation.duration_s={duration}", f"supervisor.policy={policy}"])
    return sc.build(s)


def _run_poisoned(value, times, policy="off"):
    b = _direct(policy=policy)
    plant = fl.FaultyPlant(b.plant.problem, [Poison(times, value)])
    return simulate(b.controller, plant, b.actuator, b.x0, b.duration_s, x_target=b.x_target), b


@pytest.mark.parametrize("value", [np.nan, np.inf, 1e12, 1e300], ids=["nan", "inf", "huge", "1e300"])
def test_poisoned_state_fails_safely_and_recovers(value):
    times = [1.0, 1.01, 1.02]
    r, b = _run_poisoned(value, times)
    assert r.meta["completed"] is True and r.n == 300
    for arr in (r.x, r.u_mpc, r.u, r.u_profile, r.x_final):
        assert np.all(np.isfinite(arr))
    k = [int(round(t / 0.01)) for t in times]
    assert set(r.status[k]) <= {"failed", "degraded"}
    assert "failed" in set(r.status[k])
    assert np.all(r.status[:100] == "ok")
    assert np.all(r.status[110:] == "ok")  # recovered
    np.testing.assert_array_equal(r.u_mpc[[i for i in k if r.status[i] == "failed"]], 0.0)  # policy off
    m = r.metrics(b.task)
    assert m["clean"] is False and m["n_failed"] >= 1 and m["n_ok"] + m["n_degraded"] + m["n_failed"] == r.n
    assert r.meta["solver_events_total"] >= 1


def test_poisoned_run_saves_status_and_no_nan(tmp_path):
    r, b = _run_poisoned(np.nan, [0.5])
    out = r.save(tmp_path / "run", task=b.task)
    text = (out / "trajectory.csv").read_text()
    assert "nan" not in text.lower()
    import pandas as pd

    df = pd.read_csv(out / "trajectory.csv")
    assert df["status"].iloc[50] == "failed" and df["status"].iloc[0] == "ok"
    m = json.loads((out / "metrics.json").read_text())
    assert m["clean"] is False and m["n_failed"] == 1
    back = type(r).load(out)
    np.testing.assert_array_equal(back.status, r.status)


def test_clean_run_is_reported_clean():
    b = _direct(duration=1.0)
    r = b.simulate()
    m = r.metrics(b.task)
    assert m["clean"] is True and m["n_ok"] == r.n and set(r.status) == {"ok"}


def test_hold_policy_holds_the_last_good_input():
    r, _ = _run_poisoned(np.nan, [1.0, 1.01, 1.02], policy="hold")
    np.testing.assert_array_equal(r.u_mpc[100], r.u_mpc[99])
    np.testing.assert_array_equal(r.u_mpc[102], r.u_mpc[99])


# ----------------------------------------------------------------------------------------------
# Fake controllers: every failure mode, policies, re-initialisation
# ----------------------------------------------------------------------------------------------


class Fake:
    """A controller whose update output is scripted per call."""

    nx, nu, dt = 2, 2, 0.01

    def __init__(self, script, init_fails=0):
        self.script = list(script)
        self.calls = 0
        self.inits = 0
        self.init_fails = init_fails
        self.stats = SimpleNamespace(residual=0.1, iterations=3, status="ok")
        self.U = np.zeros(4)
        self.state_names = ["a", "b"]

    def init(self, t, x):
        self.inits += 1
        if self.inits > 1 and self.init_fails > 0:
            self.init_fails -= 1
            raise RuntimeError("Newton did not converge")
        self.U[:] = 0.0

    def update(self, t, x):
        what = self.script[self.calls] if self.calls < len(self.script) else "ok"
        self.calls += 1
        self.stats.residual, self.stats.status = 0.1, "ok"
        if what == "raise":
            raise FloatingPointError("overflow")
        if what == "nan-u":
            return np.array([np.nan, 0.0])
        if what == "nan-U":
            self.U[:] = np.nan
        if what == "big-U":
            self.U[:] = 1e12
        if what == "residual":
            self.stats.residual = 1e9
        if what == "nan-residual":
            self.stats.residual = float("nan")
        if what == "status":
            self.stats.status = "failed"
        return np.array([float(self.calls), -1.0])


@pytest.mark.parametrize("what", ["raise", "nan-u", "nan-U", "big-U", "residual", "nan-residual", "status"])
def test_each_failure_is_detected_and_recovered(what):
    ctrl = Fake(["ok", what, what])  # fails on call 2, and again right after re-initialising
    sup = Supervisor(ctrl, policy="off")
    sup.init(0.0, np.zeros(2))
    u1 = sup.update(0.0, np.zeros(2))
    assert sup.stats.status == "ok" and u1[0] == 1.0
    u2 = sup.update(0.01, np.zeros(2))
    assert sup.stats.status == "failed" and sup.stats.fallback and np.all(u2 == 0.0)
    assert sup.stats.reason
    u3 = sup.update(0.02, np.zeros(2))  # re-initialised, next update healthy
    assert sup.stats.status == "degraded" and np.all(np.isfinite(u3)) and u3[0] == 4.0
    sup.update(0.03, np.zeros(2))
    assert sup.stats.status == "ok"
    assert ctrl.inits >= 2
    assert sup.stats.counts["failed"] == 1 and sup.stats.counts["degraded"] == 1


def test_failure_recovered_within_the_same_update():
    ctrl = Fake(["ok", "nan-u"])  # fails once; the re-initialised retry is healthy
    sup = Supervisor(ctrl)
    sup.init(0.0, np.zeros(2))
    sup.update(0.0, np.zeros(2))
    u = sup.update(0.01, np.zeros(2))
    assert sup.stats.status == "degraded" and sup.stats.reinitialised and u[0] == 3.0


def test_hold_policy_times_out_to_off():
    ctrl = Fake(["ok"] + ["raise"] * 20)
    sup = Supervisor(ctrl, policy="hold", hold_max_samples=2, reinit=False)
    sup.init(0.0, np.zeros(2))
    good = sup.update(0.0, np.zeros(2))
    held = [sup.update(0.01 * k, np.zeros(2)) for k in range(1, 5)]
    np.testing.assert_array_equal(held[0], good)
    np.testing.assert_array_equal(held[1], good)
    np.testing.assert_array_equal(held[2], 0.0)
    assert sup.stats.status == "failed"


def test_reinit_that_fails_keeps_failing_safely_then_recovers():
    ctrl = Fake(["ok", "raise"], init_fails=3)
    sup = Supervisor(ctrl)
    sup.init(0.0, np.zeros(2))
    sup.update(0.0, np.zeros(2))
    statuses = []
    for k in range(1, 6):
        u = sup.update(0.01 * k, np.zeros(2))
        assert np.all(np.isfinite(u))
        statuses.append(sup.stats.status)
    assert statuses[:3] == ["failed"] * 3 and statuses[3] == "degraded" and statuses[4] == "ok"
    assert sup.stats.counts["reinit_failed"] == 3
    assert "re-initialisation failed" in sup.events[0][2]


def test_supervisor_passes_the_controller_interface_through():
    ctrl = Fake([])
    sup = Supervisor(ctrl)
    assert (sup.nx, sup.nu, sup.dt, sup.state_names) == (2, 2, 0.01, ["a", "b"])
    with pytest.raises(ValueError, match="shape"):
        sup.update(0.0, np.zeros(3))


def test_supervised_cgmres_checks_the_state_it_passes_through():
    """The fast path hands x to CGMRES unconverted: a list is accepted like an array, a state of
    the wrong shape raises the supervisor's ValueError with nothing changed, a non-finite one is
    a failed update with the fallback."""
    ctrl = smp.CGMRES(smp.models.rigid_body(), smp.Horizon(3.0, 1.0), smp.SolverSettings(N=10))
    sup = Supervisor(ctrl, reinit=False)
    sup.init(0.0, [3.0, 0.4])
    u_list = sup.update(0.0, [3.0, 0.4])
    assert sup.stats.status == "ok" and u_list.shape == (2,)
    U = ctrl.U.copy()
    with pytest.raises(ValueError, match=r"x: expected a state of shape \(2,\), got \(3,\)"):
        sup.update(0.01, np.zeros(3))
    np.testing.assert_array_equal(ctrl.U, U)
    u = sup.update(0.01, [np.nan, 0.4])
    assert sup.stats.status == "failed" and "non-finite measurement" in sup.stats.reason
    np.testing.assert_array_equal(u, np.zeros(2))
    np.testing.assert_array_equal(ctrl.U, U)


def test_residual_warn_marks_degraded_but_applies():
    ctrl = Fake([])
    ctrl.stats.residual = 5.0

    def upd(t, x):
        ctrl.stats.residual = 5.0
        return np.array([1.0, -1.0])

    ctrl.update = upd
    sup = Supervisor(ctrl, residual_warn=1.0, residual_limit=10.0)
    sup.init(0.0, np.zeros(2))
    u = sup.update(0.0, np.zeros(2))
    assert sup.stats.status == "degraded" and u[0] == 1.0


def test_scenario_wraps_or_not():
    assert isinstance(sc.build(sc.load("direct")).controller, Supervisor)
    from spacempc.solver import CGMRES

    b = sc.build(sc.load("direct", ["supervisor.enabled=false"]))
    assert isinstance(b.controller, CGMRES)
    sup = sc.build(sc.load("direct", ["supervisor.policy=hold", "supervisor.residual_limit=50"])).controller
    assert sup.policy == "hold" and sup.residual_limit == 50.0


def test_cgmres_exploding_residual_in_closed_loop_is_caught():
    # a residual limit far below the real one: every update "fails", the loop still completes safely
    b = sc.build(sc.load("direct", ["simulation.duration_s=0.5", "supervisor.residual_limit=1e-12"]))
    r = b.simulate()
    assert r.meta["completed"] and np.all(np.isfinite(r.x)) and np.all(np.isfinite(r.u_mpc))
    assert np.mean(r.status == "ok") < 0.5  # (the zero-horizon start can be exact: ||F|| = 0)
    assert r.metrics(b.task)["clean"] is False


def test_spurious_branch_is_detected_and_recovered():
    """A fast cruise-speed cost makes the continuation lock onto a spurious stationary point in
    its first 0.1 s: most stages at a maximum in a dummy input, u = -50 N, the body pushed the
    wrong way, all with a small ||F||. CGMRES reports the fraction of such stages; the
    supervisor re-initialises and the body moves toward its target."""
    ov = ["cost.input_mode=signed", "cost.v_cruise_m_per_s=0.8", "cost.cruise_tau_s=4.0", "cost.huber_m=1.0",
          "actuator.kind=pwpf", "actuator.pwpf_tau_s=2.0", "simulation.duration_s=5"]
    bare = sc.build(sc.load("cooperative", ov + ["supervisor.enabled=false"]))
    r0 = bare.simulate()
    inner = bare.controller.inner  # SignedToPair wraps the CGMRES (no supervisor here)
    assert inner.stats.dummy_maxima_fraction > 0.5 and inner.stats.dummy_curvature_min < 0
    assert r0.x_final[2] < 0.0 and r0.x_final[3] < 0.0  # the passive body went backwards
    built = sc.build(sc.load("cooperative", ov))
    r1 = built.simulate()
    assert r1.meta["solver_status_counts"].get("degraded", 0) >= 1
    assert any("spurious" in str(e) for e in r1.meta.get("solver_events", []))
    assert r1.x_final[2] > 0.5 and r1.x_final[3] > 0.2  # moving toward 25 m


def test_scenario_key_reinit_solve_reaches_the_supervisor():
    """``supervisor.reinit_solve`` (default true) is what a re-initialisation
    passes to ``init(solve=...)``: false skips the full-horizon Newton solve (minutes on the
    13-DOF cooperative model), so a failure there costs one zero-horizon Newton."""
    from spacempc import config, factories

    for value, expect in (("false", False), ("true", True), (None, True)):
        s = config.load("direct", [] if value is None else [f"supervisor.reinit_solve={value}"])
        sup = factories.build(s).controller
        assert sup.reinit_solve is expect
        calls = []
        inner = sup.controller
        sup.controller = type("Spy", (), {"init": lambda self, t, x, **kw: calls.append(kw.get("solve")),
                                          "U": inner.U})()
        sup._reinitialise(0.0, np.zeros(inner.nx))
        assert calls == [expect]
    assert config.load("planar_cooperative").supervisor.reinit_solve is False


# ----------------------------------------------------------------------------------------------
# The fast path (controllers with update_checks_state, CGMRES) against the general path
# ----------------------------------------------------------------------------------------------


class Checked:
    """A scripted controller keeping the fast path's contract: plain UpdateStats, a fresh float
    (nu,) array, ValueError for a non-finite x before anything changes."""

    update_checks_state = True
    nx, nu, dt = 2, 2, 0.01

    def __init__(self, script, plain=True):
        from dataclasses import asdict

        from spacempc.solver.base import UpdateStats

        self.script, self.calls, self.inits = list(script), 0, 0
        # plain=False: the same fields in a namespace, so the supervisor reads them one by one
        self.stats = UpdateStats() if plain else SimpleNamespace(**asdict(UpdateStats()))
        self.U = np.zeros(4)

    def init(self, t, x):
        self.inits += 1
        if self.script and self.script[0] == "init-fails" and self.inits > 1:
            self.script.pop(0)
            raise RuntimeError("Newton did not converge")

    def update(self, t, x):
        if not np.all(np.isfinite(x)):
            raise ValueError("x: expected a finite state")
        what = self.script.pop(0) if self.script else "ok"
        self.calls += 1
        st = self.stats
        st.residual, st.iterations, st.status = 0.1, 3, "ok"
        st.solution_max, st.costate_max, st.dummy_maxima_fraction = 1.0, 2.0, 0.0
        if what == "raise":
            raise FloatingPointError("overflow")
        u = np.array([float(self.calls), -1.0])
        if what == "nan-u":
            u[0] = np.nan
        if what == "big-u":
            u[1] = 1e12
        if what == "big-U":
            st.solution_max = 1e12
        if what == "nan-U":
            st.solution_max = float("nan")
        if what == "big-lmd":
            st.costate_max = float("inf")
        if what == "residual":
            st.residual = 1e9
        if what == "nan-residual":
            st.residual = float("nan")
        if what == "warn":
            st.residual = 5.0
        if what == "status":
            st.status = "failed"
        if what == "spurious":
            st.dummy_maxima_fraction = 0.9
        return u


SCRIPTS = {
    "each failure": ["ok", "raise", "ok", "nan-u", "ok", "big-u", "big-U", "ok", "nan-U", "big-lmd", "ok",
                     "residual", "nan-residual", "ok", "status", "ok", "warn", "ok"],
    "spurious branch": ["spurious"] * 7 + ["ok"] + ["spurious"] * 9 + ["ok", "ok"],
    "failed re-initialisations": ["ok", "init-fails", "raise"] + ["ok"] * 3,
}


@pytest.mark.parametrize("policy", ["off", "hold"])
@pytest.mark.parametrize("script", sorted(SCRIPTS))
def test_fast_path_decides_exactly_as_the_general_path(script, policy):
    """The same script through the fast path (no scan of x, plain UpdateStats decided in one
    expression) and through the general one (x scanned first, the stats read field by field):
    the same input, status, reason, fallback and counters every update, and the same event log
    (non-finite measurements and times included)."""
    xs = [np.zeros(2)] * 4 + [np.array([np.nan, 0.0]), np.array([0.0, np.inf])] + [np.zeros(2)] * 14
    ts = [0.01 * k for k in range(len(xs))]
    ts[8] = float("nan")
    runs = []
    for fast in (True, False):
        ctrl = Checked(SCRIPTS[script], plain=fast)
        sup = Supervisor(ctrl, policy=policy, residual_warn=1.0, residual_limit=10.0, curvature_patience=3,
                         hold_max_samples=2)
        assert sup._fast
        sup._fast = fast
        sup.init(0.0, np.zeros(2))
        seen = []
        for t, x in zip(ts, xs):
            u = sup.update(t, x)
            st = sup.stats
            seen.append((u.tolist(), st.status, st.reason, st.fallback, st.reinitialised, dict(st.counts),
                         None if st.residual != st.residual else st.residual, st.iterations))
        runs.append((seen, [(None if e[0] != e[0] else e[0],) + e[1:] for e in sup.events], ctrl.calls, ctrl.inits))
    assert runs[0] == runs[1]
    statuses = {s[1] for s in runs[0][0]}
    assert statuses == {"ok", "degraded", "failed"}


def test_cgmres_takes_the_fast_path_and_a_nan_state_is_a_measurement_failure():
    b = _direct(duration=0.05)
    sup = b.controller
    assert sup._fast  # CGMRES keeps the contract
    sup.init(0.0, b.x0)
    sup.update(0.0, b.x0)
    U = sup.controller.U.copy()
    u = sup.update(0.01, np.array([np.nan, 0.0]))
    assert sup.stats.status == "failed" and "non-finite measurement" in sup.stats.reason
    assert np.all(u == 0.0) and not sup.stats.reinitialised
    np.testing.assert_array_equal(sup.controller.U, U)  # the solution was not touched
    sup.update(0.02, b.x0)
    assert sup.stats.status == "ok"


class CostateFake(Fake):
    """A predictive controller that reports neither max |U| nor max |lambda| in its stats (as
    the IPOPT baseline): the supervisor asks it for its predicted costates at (t, x)."""

    def __init__(self, lmd):
        super().__init__([])
        self.lmd = lmd
        self.asked = []

    def residual(self, t, x):
        return 0.0

    def predicted_states(self, t, x):
        return np.zeros((3, 2))

    def predicted_costates(self, t, x):
        self.asked.append((t, np.array(x)))
        return self.lmd


def test_costates_of_a_controller_without_their_maximum_are_checked_at_the_measurement():
    """The costate check of a controller without ``costate_max`` (IPOPT) asks for the costates
    at the update's own (t, x); it used to raise NameError inside the check, so every IPOPT
    update under the supervisor was marked failed."""
    ok = CostateFake(np.ones((3, 2)))
    sup = Supervisor(ok, policy="off")
    x = np.array([0.5, -0.25])
    u = sup.update(0.03, x)
    assert sup.stats.status == "ok" and sup.stats.reason == "" and u.tolist() == [1.0, -1.0]
    assert ok.asked and ok.asked[-1][0] == 0.03 and ok.asked[-1][1].tolist() == x.tolist()
    bad = CostateFake(np.full((3, 2), 1e12))
    sup = Supervisor(bad, policy="off", reinit=False)
    sup.update(0.03, x)
    assert sup.stats.status == "failed" and "costates exploded" in sup.stats.reason
