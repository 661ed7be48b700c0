"""The multibody front end against independent answers: MuJoCo's H(q) and C(q, q'), virtual work
of the grasp springs by MuJoCo's kinematics, conservation laws, the Clohessy-Wiltshire solution."""

import math

import numpy as np
import pytest

import spacempc as smp
from mb_models import servicer_system

mujoco = pytest.importorskip("mujoco")

from spacempc.multibody.mujoco import to_mjcf  # noqa: E402

RNG = np.random.default_rng(7)


def _mj(system, model):
    mj = mujoco.MjModel.from_xml_string(to_mjcf(system, model.ocp))  # the MuJoCo plant's own writer
    # MuJoCo's dof order must be ours: check by joint names
    names = [mujoco.mj_id2name(mj, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(mj.njnt)]
    assert names == [str(q) for q in model.q]
    return mj, mujoco.MjData(mj)


@pytest.mark.parametrize("two", [False, True], ids=["servicer_2link", "two_servicers_grasping"])
def test_mass_matrix_and_bias_forces_match_mujoco(two):
    system = servicer_system(2, two=two)
    model = system.build()
    mj, d = _mj(system, model)
    Hf = model.numeric(model.H)
    Cf = model.numeric(model.C)
    p = model.ocp.param_defaults
    n = len(model.q)
    for _ in range(5):
        q = RNG.uniform(-2, 2, n)
        qd = RNG.normal(0, 1, n)
        d.qpos[:] = q
        d.qvel[:] = qd
        mujoco.mj_forward(mj, d)
        M = np.zeros((mj.nv, mj.nv))
        mujoco.mj_fullM(mj, d, M)  # MuJoCo >= 3.3 signature (model, data, dst)
        x = np.concatenate([q, qd])
        H = np.asarray(Hf(x, p), dtype=float)
        C = np.asarray(Cf(x, p), dtype=float).ravel()
        np.testing.assert_allclose(H, M, rtol=1e-10, atol=1e-10 * np.abs(M).max())
        np.testing.assert_allclose(C, d.qfrc_bias, rtol=1e-10, atol=1e-10 * max(1.0, np.abs(d.qfrc_bias).max()))


def test_grasp_forces_are_minus_gradient_of_spring_energy_by_mujoco_kinematics():
    """Q of the grasp springs (q' = 0, no inputs) = -dV/dq with V computed from MuJoCo's frames."""
    system = servicer_system(2, two=True)
    model = system.build()
    mj, d = _mj(system, model)
    ids = {b.name: mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, b.name) for b in system.bodies}

    def point(name, local):
        R = d.xmat[ids[name]].reshape(3, 3)
        return d.xpos[ids[name]][:2] + R[:2, :2] @ np.asarray(local)

    def angle(name):
        R = d.xmat[ids[name]].reshape(3, 3)
        return math.atan2(R[1, 0], R[0, 0])

    def V(q):
        d.qpos[:] = q
        mujoco.mj_kinematics(mj, d)
        e = 0.0
        for g in system.grasps:
            phb = angle(g.b.name)
            R = np.array([[math.cos(phb), math.sin(phb)], [-math.sin(phb), math.cos(phb)]])
            dd = R @ (point(g.a.name, g.pa) - point(g.b.name, g.pb))
            dth = math.remainder(angle(g.a.name) - phb - g.rest_angle_rad, 2 * math.pi)
            e += 0.5 * (g.k[0] * dd[0] ** 2 + g.k[1] * dd[1] ** 2 + g.k[2] * dth**2)
        return e

    Qf = model.numeric(model.Q.subs({u: 0 for u in model.u}))
    n = len(model.q)
    p = model.ocp.param_defaults
    for _ in range(3):
        q = RNG.uniform(-0.5, 0.5, n)
        q[[str(v) for v in model.q].index("s2b_th")] += math.pi  # servicer 2 faces the body
        eps = 1e-6
        g = np.array([(V(q + eps * e) - V(q - eps * e)) / (2 * eps) for e in np.eye(n)])
        Q = np.asarray(Qf(np.concatenate([q, np.zeros(n)]), p), dtype=float).ravel()
        np.testing.assert_allclose(Q, -g, rtol=1e-6, atol=1e-6 * np.abs(g).max())


def _integrate(prob, x0, p, dt, steps):
    rk4 = prob.core("integrate").rk4
    profile = np.zeros((steps, prob.nuc))
    xs = [x0]
    x = x0.copy()
    chunk = 100
    for k in range(0, steps, chunk):
        x = rk4(k * dt, x, profile[k:k + chunk], dt, 1, p)
        xs.append(x)
    return x, np.array(xs)


def test_momentum_and_energy_conserved_without_inputs():
    system = servicer_system(2, with_body=True, grasp_damping=(0.0, 0.0, 0.0), joint_stiffness=1.0,
                             grasp_stiffness=(10.0, 10.0, 5.0))
    model = system.build()
    prob = smp.compile_ocp(model.ocp)
    p = prob.p_default
    n = len(model.q)
    names = [str(q) for q in model.q]
    x0 = np.concatenate([RNG.uniform(-0.05, 0.05, n), RNG.normal(0, 0.05, n)])
    x0[names.index("tgt_x")] += 0.5 + 1.0 + 0.9 + 1.0  # the body near the arm's tip (grasp at rest)
    x0[names.index("tgt_y")] += 0.1
    mom = [model.numeric(e) for e in model.momentum]
    En = model.numeric(model.energy)
    errs = {}
    for dt in (0.004, 0.002):
        x1, _ = _integrate(prob, x0, p, dt, int(round(100.0 / dt)))
        for k, f in enumerate(mom):
            assert abs(f(x1, p) - f(x0, p)) < 1e-9, (k, dt, f(x1, p) - f(x0, p))
        errs[dt] = abs(En(x1, p) - En(x0, p))
    # energy: RK4's order (error / 16 for half the step; allow 10 for the roundoff floor)
    assert errs[0.002] < errs[0.004] / 10 or errs[0.002] < 1e-12 * abs(En(x0, p)), errs
    assert errs[0.002] < 1e-9 * max(1.0, abs(En(x0, p))), errs


def test_hcw_closed_relative_orbit():
    from spacempc.multibody import PlanarSystem

    n_rad_s = 1.13e-3
    s = PlanarSystem("hcw", orbit=True, mean_motion_rad_s=n_rad_s)
    b = s.free_body("b", 50.0, 5.0, com_m=(0.0, 0.0))
    s.thruster(b, (0.0, 0.0), 0.0, 1.0)
    model = s.build()
    prob = smp.compile_ocp(model.ocp)
    x0_m, y0_m, vx0 = 10.0, -3.0, 0.004
    x0 = np.array([x0_m, y0_m, 0.3, vx0, -2 * n_rad_s * x0_m, 0.01])
    period = 2 * math.pi / n_rad_s
    steps = 5000
    dt = period / steps
    _, xs = _integrate(prob, x0, prob.p_default, dt, steps)
    t = np.arange(0, steps + 1, 100) * dt
    c, sn = np.cos(n_rad_s * t), np.sin(n_rad_s * t)
    x_an = x0_m * c + vx0 / n_rad_s * sn
    y_an = y0_m - 2 * x0_m * sn - 2 * vx0 / n_rad_s * (1 - c)
    assert np.abs(xs[:, 0] - x_an).max() < 1e-6
    assert np.abs(xs[:, 1] - y_an).max() < 1e-6
    assert abs(xs[-1, 0] - x0_m) < 1e-6 and abs(xs[-1, 1] - y0_m) < 1e-6
    # the attitude rate is untouched by the orbit terms (no gravity-gradient torque)
    np.testing.assert_allclose(xs[:, 5], 0.01, atol=1e-12)
