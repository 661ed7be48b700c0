"""The MuJoCo plant (plant.kind = "mujoco") against spacempc's own: the same bodies, joints,
grasps, actuators and orbit terms written as MJCF by spacempc.multibody.mujoco and stepped by
MuJoCo. Checks: MuJoCo's accelerations equal the symbolic model's (no kernels compiled), the
open-loop trajectories of the two plants agree to 1e-6 m over 30 s under the same inputs, a
C/GMRES closed loop reaches the same target with the same metrics, the scenario key and its
errors."""

import math

import numpy as np
import pytest
import sympy as sp

import spacempc as smp
from mb_models import chain_1d, servicer_system
from spacempc.multibody import PlanarSystem

mujoco = pytest.importorskip("mujoco")

from spacempc.multibody.mujoco import MujocoPlant, attach, system_of, to_mjcf  # noqa: E402

RNG = np.random.default_rng(12)
N_ORBIT = 1.13e-3  # rad/s, a 400 km orbit


def small_system(orbit=True):
    """Every element kind on few coordinates: a base (x, y, th) with an off-centre mass centre,
    a welded panel, a spinning reaction wheel, an ideal torque, an arm link with an offset joint
    point, stiffness, damping and a motor, thrusters, and a passive body (x, y, th) with its own
    thruster held by an anisotropic compliant grasp at a rest angle; optionally on an orbit."""
    s = PlanarSystem("mjsmall", orbit=orbit, mean_motion_rad_s=N_ORBIT if orbit else 0.0)
    b = s.free_body("base", 100.0, 12.0, com_m=(0.05, -0.03))
    s.weld("panel", b, 2.0, 0.1, at_m=(-0.5, 0.0), child_at_m=(0.1, 0.0), com_m=(0.05, 0.1), angle_rad=0.7)
    s.reaction_wheel(b, 0.5, 0.05)
    s.reaction_wheel(b, 0.2, spin_state=False)
    arm = s.revolute("arm", b, 5.0, 0.4, at_m=(0.5, 0.1), child_at_m=(0.1, 0.05), com_m=(0.5, 0.02),
                     offset_rad=0.3, stiffness_Nm_per_rad=3.0, damping_Nms_per_rad=0.5, motor_max_Nm=10.0)
    arm.points["tip"] = (1.0, 0.0)
    for pt, d in (((-0.5, 0.5), 0.0), ((0.5, -0.5), math.pi), ((0.0, -0.5), math.pi / 2)):
        s.thruster(b, pt, d, 10.0)
    tgt = s.free_body("tgt", 400.0, 100.0, com_m=(0.1, 0.0))
    s.thruster(tgt, (0.3, 0.2), 1.0, 5.0)
    s.grasp(arm, (1.0, 0.0), tgt, (-1.0, 0.0), (1e3, 2e3, 1e2), (50.0, 30.0, 5.0), rest_angle_rad=0.4)
    return s


def _built(system):
    m = system.build()
    attach(m.ocp, system)
    return m


def _symbolic_qdd(model):
    ocp = model.ocp
    Hf = sp.lambdify([ocp.x, model.u, ocp.p], model.H, "numpy")
    Ff = sp.lambdify([ocp.x, model.u, ocp.p], model.Q - model.C, "numpy")
    return lambda x, u, p: np.linalg.solve(np.asarray(Hf(x, u, p), float), np.asarray(Ff(x, u, p), float).ravel())


def _rest_state(model, system):
    """Coordinates that put every grasp near rest (bodies where the arms hold them), small rates."""
    names = [str(q) for q in model.q]
    q = RNG.uniform(-0.02, 0.02, len(names))
    if system.name == "chain_mb":  # the paper's chain at rest: 1.5 m gaps
        q += np.array([1.5, 0.0, -1.5])
    elif "tgt_x" in names and system.name == "mjsmall":  # base 0, arm at 0.3 rad, tip at 1 m, body 1 m on
        c, s_ = math.cos(0.3), math.sin(0.3)
        q[names.index("tgt_x")] += 0.5 - (c * 0.1 - s_ * 0.05) + c * 1.0 + 1.0
        q[names.index("tgt_y")] += 0.1 - (s_ * 0.1 + c * 0.05) + s_ * 1.0
        q[names.index("tgt_th")] += 0.3 - 0.4
    elif "tgt_x" in names and "s2b_x" in names:  # two servicers facing each other
        q[names.index("tgt_x")] += 0.5 + 1.0 + 0.9 + 1.0
        q[names.index("tgt_y")] += 0.1
        q[names.index("s2b_x")] += 2 * (0.5 + 1.0 + 0.9 + 1.0)
        q[names.index("s2b_y")] += 0.2
        q[names.index("s2b_th")] += math.pi
    elif "tgt_x" in names:
        q[names.index("tgt_x")] += 0.5 + 1.0 + 0.9 + 1.0
        q[names.index("tgt_y")] += 0.1
    return np.concatenate([q, RNG.normal(0, 0.02, len(names))])


# ------------------------------------------------------------------- the model, no kernels
@pytest.mark.parametrize("which, orbit", [
    ("small", False), ("small", True), ("two_servicers", True), ("chain_1d", False),
    pytest.param("two_servicers", False, marks=pytest.mark.slow)],  # n = 0 of the orbit case, ~20 s
    ids=["small-free", "small-orbit", "two_servicers-orbit", "chain_1d", "two_servicers-free"])
def test_mujoco_accelerations_equal_the_symbolic_model(which, orbit):
    """q'' by MuJoCo (mass matrix, bias, tendons, joint springs, actuators, callback forces)
    against H^-1 (Q - C) of the SymPy model at random states and inputs: 1e-12 relative."""
    if which == "chain_1d":
        system, model = chain_1d()
    else:
        system = small_system(orbit) if which == "small" else servicer_system(2, two=True, orbit=orbit)
        model = _built(system)
    ocp = model.ocp
    p = np.array(ocp.param_defaults, float)
    if orbit:
        p[ocp.param_names.index("n")] = 0.05  # exaggerated so that the orbit terms weigh
    plant = MujocoPlant(ocp, params=p)
    qdd = _symbolic_qdd(model)
    n = len(model.q)
    for _ in range(4):
        x = np.concatenate([RNG.uniform(-1.5, 1.5, n), RNG.normal(0, 1, n)])
        u = RNG.uniform(-5, 5, len(model.u))
        ref = qdd(x, u, p)
        got = plant.accelerations(x, u)
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12 * max(1.0, np.abs(ref).max()))


def test_mjcf_names_and_values():
    system = small_system()
    model = _built(system)
    ocp = model.ocp
    p = np.array(ocp.param_defaults, float)
    p[ocp.param_names.index("base_m")] = 123.5
    xml = to_mjcf(system, ocp, p)
    m = mujoco.MjModel.from_xml_string(xml)
    joints = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(m.njnt)]
    assert sorted(joints) == sorted(str(q) for q in model.q)
    acts = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, j) for j in range(m.nu)]
    assert acts == ocp.input_names
    base = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "base")
    wheel = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "base_rw1")
    # the massless wheel's stand-in mass is taken off its parent: the pair weighs what the OCP says
    assert m.body_mass[base] + m.body_mass[wheel] == pytest.approx(123.5, rel=1e-15)
    assert m.body_mass[wheel] > 0
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert system_of(ocp) is system


# ------------------------------------------------------------------- open loop against RK4Plant
def _inputs(model, system, samples, hold):
    """A piecewise-constant input history: thrusters ON-OFF at random, torques random in their
    boxes, a new draw every ``hold`` samples."""
    nu = len(model.u)
    prof = np.zeros((samples, nu))
    for j, a in enumerate(system.actuators):
        draws = RNG.uniform(0, 1, samples // hold + 1)
        if a.kind == "thruster":
            vals = a.upper * (draws < 0.3)
        else:
            vals = a.lower + (a.upper - a.lower) * draws
        prof[:, j] = np.repeat(vals, hold)[:samples]
    return prof


def _open_loop(system, duration_s=30.0, dt=0.01, params=None, substeps=1, model=None):
    from spacempc.sim.plant import RK4Plant

    model = _built(system) if model is None else model
    prob = smp.compile_ocp(model.ocp)
    rk = RK4Plant(prob, params=params)
    mj = MujocoPlant(prob, params=params, substeps=substeps)
    np.testing.assert_array_equal(rk.p, mj.p)
    samples = int(round(duration_s / dt))
    prof = _inputs(model, system, samples, hold=50)
    x_rk = x_mj = _rest_state(model, system)
    err = np.zeros(len(x_rk))
    for k in range(samples):
        x_rk = rk.step(k * dt, x_rk, prof[k], dt)
        x_mj = mj.step(k * dt, x_mj, prof[k], dt)
        err = np.maximum(err, np.abs(x_rk - x_mj))
    return model, err, x_rk


def _check(model, err, x_end, x_start_moved=0.01):
    names = model.ocp.state_names
    nq = len(model.q)
    metres = [i for i, n in enumerate(names[:nq]) if n.endswith(("_x", "_y"))]
    radians = [i for i in range(nq) if i not in metres]
    assert err[metres].max() < 1e-6, dict(zip(names, err))
    assert not radians or err[radians].max() < 1e-6, dict(zip(names, err))
    assert err[nq:].max() < 1e-6, dict(zip(names, err))
    assert np.abs(x_end[nq:]).max() > x_start_moved  # it moved


def test_open_loop_one_servicer_with_body_matches_rk4_plant():
    """Thrusters, joint motors and an anisotropic compliant grasp with damping (the values are
    parameters: the kernels are the momentum test's)."""
    system = servicer_system(2, with_body=True)
    params = {"grasp1_kx": 800.0, "grasp1_ky": 1500.0, "grasp1_cx": 40.0, "grasp1_cy": 70.0,
              "s1l1_k": 2.0, "s1l1_c": 0.3, "s1l2_c": 0.1}
    model, err, x_end = _open_loop(system, params=params)
    _check(model, err, x_end)


def hcw_system():
    """A free body on the orbit with one thruster: the structure of the HCW test's (its kernels)."""
    s = PlanarSystem("hcw", orbit=True, mean_motion_rad_s=N_ORBIT)
    b = s.free_body("b", 50.0, 5.0, com_m=(0.0, 0.0))
    s.thruster(b, (0.0, 0.0), 0.0, 1.0)
    return s


def test_open_loop_on_the_orbit_matches_rk4_plant():
    """CW terms on a spinning body with an off-centre mass centre pushed off-centre (values
    are parameters: the kernels are the HCW test's); n exaggerated tenfold."""
    params = {"n": 10 * N_ORBIT, "b_cx": 0.2, "b_cy": -0.1, "b_thr1_x": -0.5, "b_thr1_y": 0.3, "b_thr1_dir": 0.4}
    model, err, x_end = _open_loop(hcw_system(), params=params)
    _check(model, err, x_end)


def test_open_loop_1d_chain_matches_rk4_plant():
    """The paper's chain written with the multibody front end (slide joints only)."""
    system, model = chain_1d()
    model_, err, x_end = _open_loop(system, model=model)
    _check(model_, err, x_end)


@pytest.mark.slow
@pytest.mark.parametrize("n_rad_s", [N_ORBIT, 0.0], ids=["orbit", "free_space"])
def test_open_loop_every_element_matches_rk4_plant(n_rad_s):
    """Wheels (spinning and ideal), weld, offset joint, stiffness, damping, thrusters on both
    bodies, anisotropic grasp; with the orbit's CW terms and without (n = 0). Slow: its kernels
    take minutes to compile (the accelerations test above checks the same model, fast)."""
    model, err, x_end = _open_loop(small_system(orbit=True), params={"n": n_rad_s})
    _check(model, err, x_end)


@pytest.mark.slow
@pytest.mark.parametrize("orbit", [True, False], ids=["orbit", "free_space"])
def test_open_loop_two_servicers_grasping_matches_rk4_plant(orbit):
    """The scenarios' system: two servicers with 2-link arms holding a body (big kernels)."""
    model, err, x_end = _open_loop(servicer_system(2, two=True, orbit=orbit))
    _check(model, err, x_end)


# ------------------------------------------------------------------- closed loop
def _rigid_case():
    """The paper's rigid stack by the multibody front end (the reproduce test's OCP and kernels),
    C/GMRES with the paper's settings, 25 m in 30 s; ideal and ON-OFF (5 N deadband) thrusters.

    Returns ``(problem, controller parameters, horizon, settings, x0, x_target, duration_s,
    actuators, passive index)``; a case for another model fits the same test."""
    from spacempc.sim.actuators import Ideal, OnOffDeadband

    s = PlanarSystem("rigid_mb")
    b = s.free_body("stack", mass_kg=90.0, inertia_kgm2=1.0, dofs="x")
    s.thruster(b, (0.0, 0.0), 0.0, 50.0)
    s.thruster(b, (0.0, 0.0), math.pi, 50.0)
    m = s.build()
    m.tracking_cost(x_target=[25.0, 0.0], Q=[900.0, 5e3], R=[1.0, 1.0], g1=1.0)
    attach(m.ocp, s)
    actuators = {"ideal": Ideal, "onoff": lambda: OnOffDeadband(u_max=50.0, deadband=5.0, directions=(1, 1))}
    return (smp.compile_ocp(m.ocp), None, smp.Horizon(3.0, 1.0), smp.SolverSettings(dt=0.01, N=50, kmax=5, h=1e-6),
            np.zeros(2), np.array([25.0, 0.0]), 30.0, actuators, 0)


CLOSED_LOOP_METRICS = ("final_error_m", "settling_time_s", "overshoot_m", "final_speed_mps", "impulse_Ns", "firings")


@pytest.mark.parametrize("case", [_rigid_case], ids=["rigid_1d"])
def test_closed_loop_with_mujoco_plant_reaches_the_same_target(case):
    """C/GMRES with each plant: the same target reached, the metrics within 1 %, the
    trajectories apart by no more than the loop's own sensitivity to a 1e-14 m change of x0
    (measured here, with the RK4 plant) or 1e-6 m."""
    from spacempc.sim.plant import RK4Plant
    from spacempc.sim.simulate import simulate

    prob, params, hor, settings, x0, target, duration, actuators, ip = case()
    x0p = x0.copy()
    x0p[ip] += 1e-14
    for act_name, act in actuators.items():
        runs = {}
        for kind, plant, start in (("rk4", RK4Plant(prob), x0), ("mujoco", MujocoPlant(prob), x0),
                                   ("rk4_perturbed", RK4Plant(prob), x0p)):
            ctrl = smp.CGMRES(prob, hor, settings, params=params)
            runs[kind] = simulate(ctrl, plant, act(), start, duration, x_target=target)
            assert runs[kind].meta["completed"], (act_name, kind, runs[kind].meta["status"])
        met = {k: r.metrics(passive_index=ip, target_m=float(target[ip])) for k, r in runs.items()}
        a, b = met["rk4"], met["mujoco"]
        assert a["final_error_m"] < 0.2 and a["settling_time_s"] is not None, (act_name, dict(a))
        assert a["target_reached"] == b["target_reached"]
        for k in CLOSED_LOOP_METRICS:
            assert abs(a[k] - b[k]) <= 0.01 * abs(a[k]) + 1e-9, (act_name, k, a[k], b[k])
        floor = np.abs(runs["rk4"].x - runs["rk4_perturbed"].x).max()
        assert np.abs(runs["rk4"].x - runs["mujoco"].x).max() <= max(1e-6, 10 * floor), act_name


# ------------------------------------------------------------------- the scenario key and its errors
def test_scenario_key_builds_the_mujoco_plant_for_a_multibody_model():
    from spacempc import config, factories

    system = small_system()
    model = _built(system)
    scenario = config.load("direct", ["plant.kind=mujoco", "plant.substeps=3"])
    plant = factories.build_plant(scenario, model.ocp)
    assert isinstance(plant, MujocoPlant) and plant.kind == "mujoco" and plant.substeps == 3
    x = _rest_state(model, system)
    x1 = plant.step(0.0, x, np.zeros((2, plant.nu)), 0.01)
    assert plant.model.opt.timestep == pytest.approx(0.01 / 2 / 3, rel=1e-15)  # divides each segment
    assert x1.shape == x.shape and np.all(np.isfinite(x1))


def test_non_multibody_model_is_refused_in_one_line_naming_the_key():
    from spacempc import config, factories
    from spacempc.config.errors import ScenarioError
    from spacempc.models import rigid_body

    scenario = config.load("direct", ["plant.kind=mujoco"])
    with pytest.raises(ScenarioError, match=r"plant\.kind.*multibody model.*'rigid'") as e:
        factories.build_plant(scenario, rigid_body())
    assert "\n" not in str(e.value)
    with pytest.raises(ValueError, match="problem: expected an OCP built with spacempc.multibody.PlanarSystem"):
        MujocoPlant(rigid_body())
    other = small_system().build().ocp
    with pytest.raises(ValueError, match="problem: expected the states of system"):
        attach(other, hcw_system())


def test_missing_mujoco_is_one_line_naming_the_extra(monkeypatch, capsys, tmp_path):
    import sys

    from spacempc import config, factories
    from spacempc.cli import main
    from spacempc.config.errors import ScenarioError

    model = _built(hcw_system())
    monkeypatch.setitem(sys.modules, "mujoco", None)  # import mujoco now raises ImportError
    with pytest.raises(ImportError, match=r"pip install 'spacempc\[mujoco\]'"):
        MujocoPlant(model.ocp)
    with pytest.raises(ScenarioError, match=r"plant\.kind.*spacempc\[mujoco\]"):
        factories.build_plant(config.load("direct", ["plant.kind=mujoco"]), model.ocp)
    monkeypatch.setattr(factories, "build_controller", lambda scenario, ocp=None: None)  # no kernels needed
    rc = main(["run", "direct", "--set", "plant.kind=mujoco", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc != 0 and err.count("\n") == 1 and "spacempc[mujoco]" in err and "Traceback" not in err


def test_parameter_faults_and_overrides_reach_the_mjcf():
    from spacempc.sim.faults import MeasurementNoise, ParameterMismatch

    system = small_system()
    model = _built(system)
    plant = MujocoPlant(model.ocp, params={"grasp1_kx": 900.0},
                        faults=[ParameterMismatch(scale={"tgt_m": 1.1}), MeasurementNoise([0.0] * model.ocp.nx)])
    tgt = mujoco.mj_name2id(plant.model, mujoco.mjtObj.mjOBJ_BODY, "tgt")
    assert plant.model.body_mass[tgt] == pytest.approx(440.0, rel=1e-15)
    assert plant.p[model.ocp.param_names.index("grasp1_kx")] == 900.0
    assert plant.p_model[model.ocp.param_names.index("tgt_m")] == 400.0
    x = _rest_state(model, system)
    np.testing.assert_array_equal(plant.measure(0.0, x), x)


# ------------------------------------------------------------------- closed loop, per scenario
#: The planar scenarios (issue 12) where they exist: each runs with plant.kind = rk4 and mujoco.
PLANAR_SCENARIOS = ("planar_direct", "planar_cooperative", "planar_cooperative_free")
#: Not compared: timings, and the solver's ||F|| at the last sample alone (a single draw of a
#: value that every thruster pulse moves: on planar_direct 0.28 with RK4, 0.08 with MuJoCo and
#: 0.24 / 0.29 from x0 + 1e-6 m, while every plant metric agrees).
_NOT_COMPARED = ("update_time", "wall", "_s_per_", "elapsed", "final_residual")
#: The solver's own residual diagnostics over the run: the peak and the median of ||F||, which
#: jumps by 10-100 at each thruster pulse. Compared at 10 % (or the loop's spread): they say how
#: well the continuation follows, not where the plant went (on planar_cooperative the peak is
#: 141.3 with RK4 and 139.5 with MuJoCo, 1.2 %; the perturbed RK4 run happened to give 141.1).
_DIAGNOSTIC = ("max_residual", "median_residual")
#: The body's speed, turn rate, position and attitude errors at the last sample, against the
#: task's at-rest limits and target tolerances: a single draw of a value that the last pulses
#: move. Where both plants leave the body below a tenth of the limit they agree that it is at
#: rest and on target (on planar_cooperative the last-sample rate is 0.0006 deg/s with RK4 and
#: 0.0026 deg/s with MuJoCo, after one pulse more: the limit is 0.1 deg/s; on planar_direct the
#: final attitude error is 0.0034 deg with RK4, 0.0114 deg with MuJoCo and 0.0064 / 0.0026 deg
#: with x0 moved by 1e-6 m: the tolerance is 1 deg); otherwise compared like every metric.
_AT_REST = {"final_rate_deg_s": "rest_rate_deg_per_s", "final_speed_mps": "rest_speed_m_per_s",
            "final_error_m": "tolerance_m", "final_attitude_error_deg": "tolerance_deg"}


def _available(names):
    from spacempc import config

    have = set(config.list_builtin())
    return [n for n in names if n in have]


@pytest.mark.slow
@pytest.mark.parametrize("scenario", _available(PLANAR_SCENARIOS))
def test_scenario_closed_loop_with_mujoco_plant_matches_rk4_plant(scenario):
    """The scenario's own run (its actuator, duration, supervisor) with each plant: the target
    reached or not alike, every metric (``_NOT_COMPARED`` excepted) within 1 % or within the
    loop's own sensitivity. That is measured as the largest change that one of two 1e-6 m changes of x0
    (x, then y of the first body) makes with the RK4 plant: the size of the two plants' own
    open-loop disagreement (tests above). With ON-OFF pulses a difference of that size shifts
    pulses, and the last-sample metrics with them (on planar_cooperative the final error moves
    from 0.062 to 0.086 m). The solver's residual diagnostics are compared at 10 %
    (``_DIAGNOSTIC``)."""
    from spacempc import config, factories

    task = config.load(scenario).task
    x0 = list(task.x0)  # the scenario's own actuators: ON-OFF thrusters
    runs = [("rk4", ["plant.kind=rk4"]), ("mujoco", ["plant.kind=mujoco"])]
    for i in (0, 1):
        xp = list(x0)
        xp[i] += 1e-6
        runs.append((f"rk4, x0[{i}] + 1e-6 m", ["plant.kind=rk4", f"task.x0={xp!r}"]))
    out = {}
    for tag, over in runs:
        built = factories.build(config.load(scenario, over))
        assert getattr(built.plant, "kind", "rk4") == ("mujoco" if tag == "mujoco" else "rk4")
        res = built.simulate()
        assert res.meta["completed"], res.meta["status"]
        out[tag] = dict(res.metrics(built.task))
    a, b = out["rk4"], out["mujoco"]
    probes = [out[tag] for tag, _ in runs[2:]]
    for k, va in a.items():  # shown with -s, and in the captured output of a failure
        print(f"{k:28s}", "  ".join(f"{tag} {out[tag][k]!r:>22.22}" for tag, _ in runs))
    # whether the scenario reaches its target with its own plant is the scenario tests' check;
    # here the MuJoCo run must reach it (or not) as the RK4 run does (target_reached is a flag)
    for k, va in a.items():
        if any(s_ in k for s_ in _NOT_COMPARED) or isinstance(va, (str, dict, list)) or va is None:
            continue
        vb, vc = b[k], [p[k] for p in probes]
        if isinstance(va, bool):
            assert va == vb or any(va != v for v in vc), (k, va, vb, vc)  # flips where the loop's own does
        elif vb is None:
            assert any(v is None for v in vc), (k, va, vb, vc)
        elif k in _AT_REST and max(abs(float(va)), abs(float(vb))) <= 0.1 * float(getattr(task, _AT_REST[k])):
            continue
        else:
            spread = 2.0 * max((abs(float(va) - float(v)) for v in vc if v is not None), default=0.0)
            rel = 0.1 if k in _DIAGNOSTIC else 0.01
            tol = max(rel * abs(float(va)), spread) + 1e-6
            assert abs(float(va) - float(vb)) <= tol, (k, va, vb, vc)
