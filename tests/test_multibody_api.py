"""Declarations and bad input of the implicit-dynamics, inequality and multibody APIs (no compile)."""

import math

import pytest
import sympy as sp

import spacempc as smp
from spacempc.multibody import PlanarSystem


def _implicit_ocp():
    ocp = smp.OCP("imp")
    q, qd = ocp.states("q qd", units="rad rad/s")
    (tau,) = ocp.inputs("tau", units="N*m")
    (a,) = ocp.accelerations("qdd")
    ocp.dynamics = [qd, a]
    return ocp, q, qd, tau, a


def test_implicit_validation_names_the_culprit():
    ocp, q, qd, tau, a = _implicit_ocp()
    with pytest.raises(ValueError, match="no mass_matrix"):
        ocp.validate()
    ocp.mass_matrix = sp.Matrix([[1 + tau**2]])
    ocp.forcing = [tau]
    with pytest.raises(ValueError, match=r"mass_matrix\[0, 0\] uses undeclared or disallowed symbols: tau"):
        ocp.validate()
    ocp.mass_matrix = sp.Matrix([[1, q], [0, 1]])
    with pytest.raises(ValueError, match="shape"):
        ocp.validate()
    ocp.mass_matrix = sp.Matrix([[2 + sp.cos(q)]])
    ocp.forcing = [tau, tau]
    with pytest.raises(ValueError, match="forcing has 2 entries"):
        ocp.validate()
    ocp.forcing = [tau]
    ocp.stage_cost = a**2
    with pytest.raises(ValueError, match="stage_cost uses undeclared or disallowed symbols: qdd"):
        ocp.validate()
    ocp.stage_cost = q**2
    ocp.validate()
    assert ocp.is_implicit


def test_asymmetric_mass_matrix_rejected():
    ocp = smp.OCP("asym")
    q1, q2, w1, w2 = ocp.states("q1 q2 w1 w2")
    (u,) = ocp.inputs("u")
    a1, a2 = ocp.accelerations("a1 a2")
    ocp.dynamics = [w1, w2, a1, a2]
    ocp.mass_matrix = sp.Matrix([[2, sp.cos(q1)], [sp.sin(q1), 2]])
    ocp.forcing = [u, 0]
    with pytest.raises(ValueError, match="not symmetric"):
        ocp.validate()


def test_inequality_forms_and_errors():
    ocp = smp.OCP("ineq")
    x1, x2 = ocp.states("x1 x2")
    (u,) = ocp.inputs("u")
    v1 = ocp.inequality(x1 <= 2.0)
    v2 = ocp.inequality(x2 >= -1.0, name="vmin")
    v3 = ocp.inequality(u**2 - 4)
    assert [g.g for g in ocp.inequalities] == [x1 - 2.0, -1.0 - x2, u**2 - 4]
    assert ocp.v == [v1, v2, v3] and ocp.nv == 3 and ocp.nc == 3 and ocp.ng == 3
    assert [m.name for m in ocp.mu] == ["mu_g1", "mu_vmin", "mu_g3"]
    with pytest.raises(ValueError, match="dummy_weight must be finite and > 0"):
        ocp.inequality(x1 <= 1, dummy_weight=0.0)
    with pytest.raises(ValueError, match="always True"):
        ocp.inequality(sp.true)
    y = sp.Symbol("y", real=True)
    with pytest.raises(ValueError, match="not states, inputs or parameters: y"):
        ocp.inequality(y <= 1)
    with pytest.raises(ValueError, match="expected <=, <, >= or >"):
        ocp.inequality(sp.Eq(x1, 1))


def test_explicit_problem_hash_unchanged_by_the_new_features():
    from spacempc.models import flexible_chain, rigid_body

    # digests of the 1-D models before issue 11 (their compiled packages keep these names)
    assert rigid_body().hash() == "856f69b29810a9df2c25"
    assert flexible_chain().hash() == "fc9db2f117d1cef70814"


def test_planar_system_bad_input():
    s = PlanarSystem("bad")
    with pytest.raises(ValueError, match="mass_kg: expected a value > 0"):
        s.free_body("b", -1.0, 1.0)
    b = s.free_body("b", 10.0, 1.0)
    with pytest.raises(ValueError, match="already used"):
        s.free_body("b", 10.0, 1.0)
    with pytest.raises(ValueError, match="dofs must be distinct names"):
        s.free_body("c", 10.0, 1.0, dofs="x z")
    with pytest.raises(ValueError, match="parent: expected a body of this system"):
        s.link("l", "b", (0, 0), 1.0, 1.0)
    with pytest.raises(ValueError, match="f_max_N: expected a value > 0"):
        s.thruster(b, (0, 0), 0.0, 0.0)
    with pytest.raises(TypeError, match="at_m: expected two numbers"):
        s.thruster(b, 1.0, 0.0, 1.0)
    with pytest.raises(ValueError, match="no actuators declared"):
        s.build()
    with pytest.raises(ValueError, match="mean_motion_rad_s: given without orbit=True"):
        PlanarSystem("o", mean_motion_rad_s=1e-3)
    c = s.free_body("c", 10.0, 1.0)
    with pytest.raises(ValueError, match="need 3 values"):
        s.grasp(b, (0, 0), c, (0, 0), (1.0, 1.0), (1.0, 1.0, 1.0))


def test_planar_system_structure_and_parameters():
    s = PlanarSystem("st", orbit=True, mean_motion_rad_s=1.13e-3)
    base = s.free_body("base", 100.0, 10.0)
    s.link("l1", base, (0.5, 0.0), 1.0, 4.0, motor_max_Nm=5.0, stiffness_Nm_per_rad=2.0)
    s.reaction_wheel(base, 0.2, inertia_kgm2=0.05)
    s.thruster(base, (-0.5, 0.0), math.pi / 2, 10.0)
    m = s.build()
    ocp = m.ocp
    assert [str(q) for q in m.q] == ["base_x", "base_y", "base_th", "l1_q", "base_rw1_q"]
    assert ocp.input_names == ["l1_tau", "base_rw1_tau", "base_thr1"]
    assert list(ocp.input_lower) == [-5.0, -0.2, 0.0] and list(ocp.input_upper) == [5.0, 0.2, 10.0]
    p = dict(zip(ocp.param_names, ocp.param_defaults))
    assert p["n"] == 1.13e-3 and p["l1_m"] == 4.0 and p["l1_I"] == pytest.approx(4.0 / 12)
    assert p["l1_k"] == 2.0 and p["base_thr1_dir"] == pytest.approx(math.pi / 2)
    # the mass matrix is symmetric and positive definite at a random state
    import numpy as np

    H = np.asarray(m.numeric(m.H)(np.full(ocp.nx, 0.3), ocp.param_defaults), float)
    assert np.allclose(H, H.T) and np.linalg.eigvalsh(H).min() > 0


def test_torque_bounds_as_barriers():
    """``build(torque_bounds="barrier")``: joint motors and wheels get a barrier each (named
    ``<input>_box``, g = 0 at the bounds, -1 at the centre) instead of a dummy and a multiplier,
    ``MultibodyModel.v`` holds ``None`` there, the thrusters keep their dummies, the tracking
    cost skips the missing dummies, and the stage cost of the dummy form is unchanged."""
    from spacempc.multibody.examples import servicer_system

    plain = servicer_system(1, wheel="torque").build()
    m = servicer_system(1, wheel="torque").build(torque_bounds="barrier", torque_barrier_weight=3.0)
    ocp = m.ocp
    thr = [u for u in m.u if "thr" in str(u)]
    assert len(thr) == 4 and ocp.nu == 6 and ocp.nv == 4 and plain.ocp.nv == 6
    assert [v is None for v in m.v] == [("thr" not in str(u)) for u in m.u]
    assert [b.name for b in ocp.barriers] == ["s1l1_tau_box", "s1b_rw1_box"]
    for b, (lo, hi) in zip(ocp.barriers, [(-10.0, 10.0), (-1.0, 1.0)]):
        (u,) = b.g.free_symbols & set(ocp.u)
        assert float(b.g.subs(u, 0.0)) == -1.0
        assert abs(float(b.g.subs(u, hi))) < 1e-15 and abs(float(b.g.subs(u, lo))) < 1e-15
    assert dict(zip(ocp.param_names, ocp.param_defaults))["torque_box_w"] == 3.0
    nq = len(m.q)
    m.tracking_cost(x_target=[0.0] * 2 * nq, Q=[1.0] * 2 * nq, R=[0.1] * 6, g1=1e-2)
    vs = {str(v) for v in ocp.v}
    used = {str(sy) for sy in ocp.stage_cost.free_symbols}
    assert vs <= used and len(vs) == 4
    ocp.validate()
    # the dummy form is the default and unchanged
    d = servicer_system(1, wheel="torque").build(torque_bounds="dummy")
    assert d.ocp.hash() == plain.ocp.hash() and all(v is not None for v in d.v)
    # a thrusters-only system has nothing to turn into a barrier: no parameters either
    s = PlanarSystem("thr_only")
    b = s.free_body("b", 10.0, 1.0)
    s.thruster(b, (0, 0), 0.0, 1.0)
    t = s.build(torque_bounds="barrier").ocp
    assert t.nv == 1 and not t.barriers and "torque_box_w" not in t.param_names
    with pytest.raises(ValueError, match="torque_bounds: expected 'dummy' or 'barrier'"):
        servicer_system(1).build(torque_bounds="penalty")
    with pytest.raises(ValueError, match="torque_barrier_width"):
        servicer_system(1).build(torque_bounds="barrier", torque_barrier_width=-1.0)


def test_rest_state_unloads_every_spring():
    """``MultibodyModel.rest_state``: two servicers grasping a body, the first base and the joint
    angles fixed. At the result no generalised force acts with the inputs off (``Q - C = 0``,
    so ``q'' = 0``), and moving the fixed base by a rigid motion moves the whole assembly by
    the same motion (an independent answer: the grasps only see relative poses)."""
    import numpy as np

    from spacempc.multibody.examples import servicer_ocp

    m = servicer_ocp(2, two=True, thrusters=5, wheel="torque")
    ocp = m.ocp
    names = [str(q) for q in m.q]
    joints = {n: 0.0 for n in names if "_q" in n}
    x0 = m.rest_state(fix={"s1b_x": 0.0, "s1b_y": 0.0, "s1b_th": 0.0, **joints})
    assert x0.shape == (ocp.nx,) and np.all(x0[len(names):] == 0)
    force = sp.lambdify([ocp.x, ocp.u, ocp.p], list(m.Q - m.C))
    assert np.abs(force(x0, np.zeros(ocp.nu), ocp.param_defaults)).max() < 1e-9
    th, d = 0.2, np.array([1.0, 0.5])
    R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    x1 = m.rest_state(fix={"s1b_x": d[0], "s1b_y": d[1], "s1b_th": th, **joints}, guess=x0)
    for b in ("tgt", "s2b"):
        i = names.index(f"{b}_x")
        assert np.allclose(x1[i:i + 2], R @ x0[i:i + 2] + d, atol=1e-9)
        assert x1[i + 2] == pytest.approx(x0[i + 2] + th, abs=1e-9)
    # every coordinate held where the grasps are stretched: no rest state, and the error says why
    with pytest.raises(ValueError, match="springs still push"):
        m.rest_state(fix={n: 0.0 for n in names})
    with pytest.raises(ValueError, match="no coordinate 'nope'"):
        m.rest_state(fix={"nope": 1.0})
    with pytest.raises(ValueError, match="needs 13 coordinates"):
        m.rest_state(guess=[0.0, 1.0])
    with pytest.raises(TypeError, match=r"fix\['s1b_x'\] must be a number"):
        m.rest_state(fix={"s1b_x": "left"})
    with pytest.raises(ValueError, match="tol_N must be a positive number"):
        m.rest_state(tol_N=0.0)
    with pytest.raises(ValueError, match="no parameter 'nope'"):
        m.rest_state(params={"nope": 1.0})


def test_rest_state_unloads_joint_springs():
    """Joint stiffness alone (one servicer, no grasp): only the base fixed, the joints come to
    their springs' rest angle 0 from a bent guess."""
    import numpy as np

    from spacempc.multibody.examples import servicer_ocp

    m = servicer_ocp(2, joint_stiffness=5.0)
    x = m.rest_state(fix={"s1b_x": 0.0, "s1b_y": 0.0, "s1b_th": 0.0}, guess=[0, 0, 0, 0.7, -0.4])
    assert np.allclose(x, 0.0, atol=1e-9)
