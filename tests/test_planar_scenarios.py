"""The planar cooperative-manipulation scenarios (issue 12): specs, scenarios, actuator, metrics,
figures, animation, outputs; the closed loops that compile kernels are marked slow (the 13-DOF
system) or kept short (the 3-DOF stack)."""

import json
import math

import numpy as np
import pytest

from spacempc import config, factories
from spacempc.models import SPECS
from spacempc.models.planar import outlines, thruster_layout
from spacempc.sim.actuators import Ideal, Mixed, OnOffDeadband, SigmaDelta
from spacempc.sim.metrics import Objective
from spacempc.sim.result import Result

PLANAR = ("planar_direct", "planar_cooperative", "planar_cooperative_free")


# ------------------------------------------------------------------------------------------------
# scenarios and specs (no kernels)
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", PLANAR)
def test_scenarios_load_and_are_listed(name):
    s = config.load(name)
    assert s.spec.planar and s.name == name
    assert name in config.list_builtin()
    # every [model] key carries a unit in its declaration
    for k in type(s.model).keys():
        if k.name not in ("kind", "passive_index", "keepout_method", "torque_bounds"):  # numbers carry units
            assert k.unit, k.name
    # target: 25 m in x, 5 m in y, 90 deg turn of the passive body
    assert s.task.x_target[:3] == pytest.approx((25.0, 5.0, math.pi / 2))
    assert s.task.x0[:3] == pytest.approx((0.0, 0.0, 0.0))
    assert s.task.tolerance_m == 0.1 and s.task.tolerance_deg == 1.0


def test_orbit_differs_only_in_n():
    a, b = config.load("planar_cooperative").to_dict(), config.load("planar_cooperative_free").to_dict()
    assert a["model"]["mean_motion_rad_s"] == pytest.approx(1.13e-3)
    assert b["model"]["mean_motion_rad_s"] == 0.0
    a["model"].pop("mean_motion_rad_s"), b["model"].pop("mean_motion_rad_s")
    a.pop("scenario"), b.pop("scenario")
    assert a == b


def test_planar_refuses_decimation_and_1d_remedies():
    with pytest.raises(config.ScenarioError, match="record_every"):
        config.load("planar_direct", ["simulation.record_every=10"])
    s = config.load("planar_direct", ["cost.w_opposing=1.0"])
    with pytest.raises(config.ScenarioError, match="w_opposing"):
        factories.build_ocp(s)
    # the planar tolerances are not keys of the 1-D models
    with pytest.raises(config.ScenarioError, match="tolerance_m"):
        config.load("direct", ["task.tolerance_m=0.2"])


def test_thruster_layout_gives_pure_forces_and_couples():
    """Non-negative thrust combinations of the 8 thrusters make +-x, +-y and +-z-torque alone."""
    bx = 1.5
    cols = []
    for side, centre in ((-1, -bx), (1, bx)):
        for (px, py), d in thruster_layout(side):
            fx, fy = math.cos(d), math.sin(d)
            cols.append((fx, fy, (px + centre) * fy - py * fx))
    A = np.array(cols).T  # 3 x 8 wrench per unit thrust
    from scipy.optimize import nnls

    for w in np.vstack([np.eye(3), -np.eye(3)]):
        sol, res = nnls(A, w)
        assert res < 1e-9, w


def test_mixed_actuator_modulates_only_the_thrusters():
    act = Mixed(OnOffDeadband(u_max=50.0, deadband=5.0, directions=(1, 1)), [0, 1], 4,
                lower=[0, 0, -20, -5], upper=[50, 50, 20, 5])
    out = act.apply(0.0, [6.0, 4.0, -30.0, 2.0], 0.01)
    assert out.tolist() == [[50.0, 0.0, -20.0, 2.0]]
    with pytest.raises(ValueError, match="modulated"):
        Mixed(OnOffDeadband(directions=(1,)), [5], 4)
    with pytest.raises(TypeError, match="modulator"):
        Mixed("onoff", [0], 2)


def test_build_actuator_for_planar():
    s = config.load("planar_cooperative")
    act = factories.build_actuator(s)
    assert isinstance(act, Mixed) and act.modulated.tolist() == list(range(8))
    assert isinstance(factories.build_actuator(s.with_overrides(["actuator.kind=ideal"])), Ideal)
    assert isinstance(act.modulator, SigmaDelta) and act.modulator.substeps == 2
    direct = factories.build_actuator(config.load("planar_direct"))
    assert isinstance(direct, SigmaDelta) and direct.directions.tolist() == [1] * 8
    paper = factories.build_actuator(config.load("planar_direct", ["actuator.kind=onoff"]))
    assert isinstance(paper, OnOffDeadband) and paper.deadband.tolist() == [5.0] * 8


def test_cooperative_keepout_by_barrier_or_slack():
    """The keep-out is a barrier by default (no dummies: nuc = 3 nu) with runtime weight and
    width; ``keepout_method = "slack"`` gives the paper's slack form (a dummy and a multiplier
    per base); anything else is refused naming the key."""
    from spacempc.models.planar import planar_cooperative

    ocp = planar_cooperative()
    assert [b.name for b in ocp.barriers] == ["keepout1", "keepout2"] and ocp.ng == 0
    assert ocp.nuc == 3 * ocp.nu
    assert {"keepout_w", "keepout_delta"} <= set(ocp.param_names)
    slack = planar_cooperative(keepout_method="slack")
    assert slack.ng == 2 and not slack.barriers and slack.nuc == 3 * slack.nu + 4
    with pytest.raises(ValueError, match="keepout_method"):
        planar_cooperative(keepout_method="penalty")
    s = config.load("planar_cooperative")
    assert s.model.keepout_method == "barrier" and s.model.keepout_barrier_weight == 200.0


def test_cooperative_torque_boxes_by_dummy_or_barrier():
    """``torque_bounds = "barrier"`` (the scenarios' choice) turns the six torque boxes into
    barriers named after their inputs, with runtime weight and width: 12 unknowns fewer, the
    thrusters keep their dummies; the default keeps the dummies (and its kernels' hash); a
    dummy weight on a barrier torque and unknown values are refused, naming the key."""
    from spacempc.codegen import _package_name
    from spacempc.models.planar import planar_cooperative

    dummy = planar_cooperative()
    ocp = planar_cooperative(torque_bounds="barrier", torque_barrier_weight=2.0, torque_barrier_width=0.1)
    assert (dummy.nv, dummy.nuc) == (14, 42) and (ocp.nv, ocp.nuc) == (8, 30)
    assert [b.u for b in ocp.bounds] == ocp.u[:8]
    names = [b.name for b in ocp.barriers]
    assert names[-2:] == ["keepout1", "keepout2"] and len(names) == 8
    assert all(n.endswith("_tau_box") or n.startswith("tau_wheel") for n in names[:6])
    vals = dict(zip(ocp.param_names, ocp.param_defaults))
    assert vals["torque_box_w"] == 2.0 and vals["torque_box_delta"] == 0.1
    # g = (u / u_max)^2 - 1: -1 at zero torque, 0 at either bound (20 N m motors, 5 N m wheels)
    for b, umax in zip(ocp.barriers[:6], [20.0] * 4 + [5.0] * 2):
        (u,) = b.g.free_symbols
        assert float(b.g.subs(u, 0.0)) == -1.0 and abs(float(b.g.subs(u, -umax))) < 1e-15
    assert _package_name(planar_cooperative(torque_bounds="dummy")) == _package_name(dummy)
    with pytest.raises(ValueError, match="torque_bounds"):
        planar_cooperative(torque_bounds="soft")
    with pytest.raises(ValueError, match=r"r_dummy\[8:14\]"):
        planar_cooperative(torque_bounds="barrier", r_dummy=[0.0] * 8 + [0.1] * 6)
    with pytest.raises(ValueError, match="torque_barrier_weight"):
        planar_cooperative(torque_bounds="barrier", torque_barrier_weight=0.0)
    s = config.load("planar_cooperative")
    assert s.model.torque_bounds == "barrier"


# ------------------------------------------------------------------------------------------------
# metrics on a hand-made planar trajectory
# ------------------------------------------------------------------------------------------------
def _planar_result(final=(25.05, 5.0, math.pi / 2 + math.radians(0.5)), rate=0.0):
    n = 5
    x = np.zeros((n, 6))
    x[:, 0] = [0.0, 10.0, 24.0, 25.2, 25.05]
    x[:, 1] = [0.0, 2.0, 4.9, 5.0, 5.0]
    x[:, 2] = [0.0, 1.0, 1.5, math.pi / 2, math.pi / 2]
    prof = np.zeros((n, 3))
    prof[:, 0] = [50, 50, 0, 0, 50]   # a thruster: 2 firings
    prof[:, 1] = [0, 0, 50, 0, 0]      # a thruster: 1 firing
    prof[:, 2] = [-3, 3, -3, 3, -3]    # a torque: never counted as impulse or firing
    xf = np.array([*final, 0.0, 0.0, rate])
    return Result(t=np.arange(n), x=x, u_mpc=prof, u=prof, u_profile=prof, residual=np.zeros(n),
                  iterations=np.full(n, 5), update_time_s=np.full(n, 1e-4),
                  state_names=list(SPECS["planar_direct"].state_names)[:6], input_names=["thr1_1", "thr1_2", "tau_joint1"],
                  state_units=["m", "m", "rad", "m/s", "m/s", "rad/s"], input_units=["N", "N", "N*m"],
                  dt=1.0, x_final=xf, meta={"max_constraint_violation": 0.25, "max_grasp_force_N": 12.0})


def _objective(**kw):
    return Objective(passive_index=0, target_m=25.0, start_m=0.0, planar=True, target_y_m=5.0,
                     target_attitude_rad=math.pi / 2, thrusters=(0, 1), separations=((0, 1, 3, 4),),
                     opposing=(), **kw)


def test_planar_metrics_known_answers():
    m = _planar_result().metrics(_objective())
    assert m["final_error_m"] == pytest.approx(0.05)
    assert m["final_attitude_error_deg"] == pytest.approx(0.5)
    # inside 0.1 m and 1 deg from sample 4 (t = 4 s) on (sample 3 is 0.2 m off)
    assert m["settling_time_s"] == pytest.approx(4.0)
    assert m["target_reached"] is True
    assert m["impulse_Ns"] == pytest.approx(4 * 50.0)  # the torque column is left out
    assert m["impulse_per_thruster_Ns"] == pytest.approx([150.0, 50.0])
    assert m["firings_per_thruster"] == [2, 1] and m["firings"] == 3
    # overshoot along the move direction (25, 5)/|.|: sample 3 is 0.2 m past in x
    assert m["overshoot_m"] == pytest.approx(0.2 * 25 / math.hypot(25, 5))
    # the distance between (x, y) and (vx, vy) columns (zero velocities): the body's distance to 0
    assert m["min_separation_m"] == pytest.approx(0.0)
    assert m["max_constraint_violation"] == 0.25 and m["max_grasp_force_N"] == 12.0
    assert "max_gap_error_m" not in m


def test_planar_metrics_not_at_rest_or_outside():
    assert _planar_result(rate=math.radians(0.5)).metrics(_objective())["target_reached"] is False
    m = _planar_result(final=(25.0, 5.0, math.pi / 2 + math.radians(2.0))).metrics(_objective())
    assert m["settling_time_s"] is None and m["target_reached"] is False


def test_one_d_metrics_keys_unchanged():
    """The 1-D models' metrics.json keys: none of the planar ones."""
    from spacempc.sim.metrics import names

    r = _planar_result()
    m = r.metrics(Objective(passive_index=0, target_m=25.0))
    planar_only = {"final_attitude_error_deg", "final_rate_deg_s", "impulse_per_thruster_Ns",
                   "min_separation_m", "max_joint_torque_Nm", "max_grasp_torque_Nm"}
    assert not planar_only & set(m)
    assert set(names()) >= planar_only


# ------------------------------------------------------------------------------------------------
# kinematics of the figures against the multibody model (symbolic, no kernels)
# ------------------------------------------------------------------------------------------------
def test_direct_outlines_match_the_multibody_model():
    from spacempc.models.planar import direct_system

    m = direct_system().build()
    rng = np.random.default_rng(1)
    x = rng.normal(size=(4, 6))
    shapes = outlines("planar_direct", x, {})
    f = m.numeric(m.position("s2", (0.5, 0.5)))  # servicer 2's outer corner
    for k in range(4):
        X, Y = np.asarray(f(x[k], m.ocp.param_defaults), dtype=float).ravel()
        assert np.min(np.hypot(shapes["s2"][k, :, 0] - X, shapes["s2"][k, :, 1] - Y)) < 1e-12


def test_figures_and_animation_from_a_saved_planar_result(tmp_path):
    from spacempc import plotting, plotting_planar

    r = _planar_result()
    r.meta.update({"model": "planar_direct", "scenario": "planar_direct", "x_target": [25, 5, math.pi / 2, 0, 0, 0],
                   "model_values": {"body_size_m": [2.0, 2.0], "servicer_size_m": [1.0, 1.0]}})
    r.state_names = list(SPECS["planar_direct"].state_names)
    r.input_names = ["thr1_1", "thr1_2", "tau_joint1"]
    figs = plotting.make_figures(r, which=["planar_path", "planar_angles", "planar_firings", "planar_commands"])
    assert set(figs) == {"planar_path", "planar_angles", "planar_firings", "planar_commands"}
    gif = plotting_planar.animate(r, tmp_path / "a.gif", fps=2, speedup=2.0)
    from PIL import Image

    with Image.open(gif) as im:
        assert im.n_frames >= 3
        # every frame is drawn on the kept background: the title (the time) stands above the
        # axes and changes from frame to frame, the outlines move
        bands = []
        for k in (0, im.n_frames - 1):
            im.seek(k)
            a = np.asarray(im.convert("L"), dtype=float)
            bands.append(a[: a.shape[0] // 12])
            assert (bands[-1] < 128).any()
        assert (bands[0] != bands[1]).any()
    with pytest.raises(ValueError, match="planar"):
        plotting_planar.plot_path(Result(t=[0.0], x=[[0.0, 0.0]], u_mpc=[[0.0]], u=[[0.0]], u_profile=[[0.0]],
                                         residual=[0.0], iterations=[1], update_time_s=[0.0],
                                         state_names=None, input_names=None, state_units=None,
                                         input_units=None, dt=1.0, meta={"model": "rigid"}))


# ------------------------------------------------------------------------------------------------
# closed loops (kernels)
# ------------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_planar_direct_short_run_outputs(tmp_path):
    """A 3 s ON-OFF run of planar_direct through run_to_dir: CSV columns, metrics keys, figures,
    animation (slow: compiles the planar_direct kernels, minutes on 2 cores)."""
    from spacempc.runs import run_to_dir

    out = tmp_path / "pd"
    m = run_to_dir("planar_direct", out, ["simulation.duration_s=3.0"], animate=True)
    import pandas as pd

    df = pd.read_csv(out / "trajectory.csv")
    cols = list(df.columns)
    assert cols[:4] == ["t", "body_x_m", "body_y_m", "body_theta_rad"]
    assert "thr1_1" in cols and "thr2_4" in cols and "thr1_1_mpc" in cols
    assert {"residual", "update_time_s", "status"} <= set(cols)
    data = json.loads((out / "metrics.json").read_text())
    for key in ("final_error_m", "settling_time_s", "impulse_Ns", "firings", "clean",
                "update_time_median_s", "final_attitude_error_deg", "impulse_per_thruster_Ns",
                "propellant_kg", "firings_per_thruster"):
        assert key in data, key
    assert len(data["impulse_per_thruster_Ns"]) == 8
    assert data["impulse_Ns"] == pytest.approx(sum(data["impulse_per_thruster_Ns"]))
    assert m["completed"]
    for f in ("planar_path.png", "planar_angles.png", "planar_firings.png", "planar_commands.png",
              "residual.png", "animation.gif"):
        assert (out / f).is_file(), f
    # the body moved towards the target, +x and +y, and turned positively
    assert df["body_x_m"].iloc[-1] > 0 and df["body_y_m"].iloc[-1] > 0 and df["body_theta_rad"].iloc[-1] > 0


@pytest.mark.slow
@pytest.mark.parametrize("actuator", ["ideal", "sigma_delta"])
def test_planar_direct_reaches_the_target(actuator):
    """Ideal thrust, and the scenario's ON-OFF thrusters (5 ms impulse-matching pulses). The
    paper's deadband law ends 0.14-0.31 m from the target depending on bits (docs/decisions.md),
    so it is not asserted."""
    s = config.load("planar_direct", [f"actuator.kind={actuator}"])
    b = factories.build(s)
    m = b.simulate().metrics(b.task)
    assert m["clean"], dict(m)
    assert m["target_reached"], dict(m)
    assert m["final_error_m"] <= 0.1 and m["final_attitude_error_deg"] <= 1.0


@pytest.mark.slow
@pytest.mark.parametrize("name", ["planar_cooperative", "planar_cooperative_free"])
@pytest.mark.parametrize("actuator", ["ideal", "sigma_delta"])
def test_planar_cooperative_reaches_the_target(name, actuator):
    """The scenario's own run (200 s, supervisor on) with ideal torques and thrusts, and with its
    ON-OFF thrusters fired by the impulse-matching modulator (the scenario's default, 5 ms
    pulses); the paper's deadband law does not settle on this model (docs/decisions.md), so it
    is not asserted here."""
    s = config.load(name, [f"actuator.kind={actuator}"])
    b = factories.build(s)
    m = b.simulate().metrics(b.task)
    assert m["clean"], dict(m)
    assert m["target_reached"], dict(m)
    assert m["max_constraint_violation"] <= 1e-2
    assert m["min_separation_m"] >= s.model.keepout_m - 0.05


def test_cli_animate_refuses_a_1d_scenario_before_running(tmp_path, capsys):
    from spacempc.cli import main

    assert main(["run", "direct", "--out", str(tmp_path / "o"), "--animate"]) == 2
    err = capsys.readouterr().err
    assert "animate" in err and "planar" in err and not (tmp_path / "o").exists()


def test_reproduce_all_names_the_planar_scenarios():
    from spacempc.cli import build_parser
    from spacempc.runs import ALL_SCENARIOS, PAPER_SCENARIOS

    assert PAPER_SCENARIOS == ("direct", "cooperative")
    assert set(ALL_SCENARIOS) == set(PAPER_SCENARIOS) | set(PLANAR)
    args = build_parser().parse_args(["reproduce", "--all", "--out", "x"])
    assert args.all is True
    assert build_parser().parse_args(["reproduce", "--out", "x"]).all is False


def test_campaign_spec_for_planar_cooperative_validates():
    from spacempc.studies.campaign_spec import load_spec

    spec = load_spec("planar_cooperative")
    keys = {d.key for d in spec.dispersions}
    assert {"faults.mass_scale", "faults.inertia_scale", "faults.stiffness_scale",
            "faults.thrust_scale"} <= keys
    assert spec.criteria.final_attitude_error_deg_max == 1.0
    ok, why = spec.criteria.check({"status": "done", "completed": True, "clean": True,
                                   "final_error_m": 0.05, "final_attitude_error_deg": 2.0,
                                   "final_speed_mps": 0.0, "max_constraint_violation": 0.0})
    assert not ok and any("final_attitude_error_deg" in w for w in why)


def test_grouped_fault_parameters_scale_every_member():
    s = config.load("planar_cooperative", ["faults.stiffness_scale=[0.5, 1.0]",
                                           "faults.inertia_scale=[1.0, 1.1, 1.0]"])
    (mismatch,) = factories.build_faults(s)
    assert mismatch.scale == {"grasp1_kx": 0.5, "grasp1_ky": 0.5, "grasp1_kth": 0.5,
                              "s1_I": 1.1, "s1_l1_I": 1.1, "s1_l2_I": 1.1}


def test_objective_from_a_planar_result_alone():
    r = _planar_result()
    r.meta.update({"model": "planar_direct", "x_target": [25.0, 5.0, math.pi / 2, 0.0, 0.0, 0.0]})
    m = r.metrics()  # no task: the spec and meta imply the planar objective (default tolerances)
    assert m["final_error_m"] == pytest.approx(0.05) and m["target_reached"] is True
    # 3 inputs, not the spec's 8: which are thrusters is unknown, every column counts
    assert m["impulse_per_thruster_Ns"] == pytest.approx([150.0, 50.0, 15.0])


@pytest.mark.parametrize("name", ["planar_direct", "planar_cooperative"])
def test_ideal_actuators_of_planar_models_stay_in_their_physical_box(name):
    """One-way thrusters never pull and motors never exceed their torque, even when an
    unconverged C/GMRES solution (soft bounds through the dummy inputs) leaves the box."""
    s = config.load(name, ["actuator.kind=ideal"])
    act = factories.build_actuator(s)
    lo, hi = np.asarray(s.bounds.u_min_N, float), np.asarray(s.bounds.u_max_N, float)
    u = np.where(np.arange(lo.size) % 2 == 0, hi + 7.0, lo - 7.0)
    out = act.apply(0.0, u, 0.01)
    assert np.all(out >= lo - 1e-12) and np.all(out <= hi + 1e-12)
    np.testing.assert_array_equal(out[0], np.clip(u, lo, hi))
    # the 1-D models keep the paper's ideal actuator: u_mpc applied as it is
    assert factories.build_actuator(config.load("direct", ["actuator.kind=ideal"])).apply(0.0, [60.0, -3.0], 0.01)[0, 0] == 60.0
