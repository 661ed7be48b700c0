"""The multibody front end with one translational degree of freedom per body reproduces the
paper's 1-D models (rigid, eq. 2-3; chain, eq. 6-11): the same plants to 1e-9 m open loop,
and the same closed loops within the loop's own measured round-off sensitivity."""

import math

import numpy as np

import spacempc as smp
from mb_models import CHAIN_PERM, chain_1d
from spacempc.models import flexible_chain, rigid_body
from spacempc.multibody import PlanarSystem
from spacempc.sim.actuators import Ideal
from spacempc.sim.plant import RK4Plant
from spacempc.sim.simulate import simulate

SETTINGS = dict(dt=0.01, N=50, kmax=5, h=1e-6)


def _closed_loop(ocp, x0, duration_s):
    ctrl = smp.CGMRES(ocp, smp.Horizon(3.0, 1.0), smp.SolverSettings(**SETTINGS))
    res = simulate(ctrl, RK4Plant(ocp), Ideal(), np.asarray(x0, float), duration_s)
    return res


def test_rigid_body_reproduced():
    ref = rigid_body()
    s = PlanarSystem("rigid_mb")
    b = s.free_body("stack", mass_kg=90.0, inertia_kgm2=1.0, dofs="x")
    s.thruster(b, (0.0, 0.0), 0.0, 50.0)       # u1 pushes +x, in [0, 50] N
    s.thruster(b, (0.0, 0.0), math.pi, 50.0)   # u2 pushes -x: the paper's -u2, also in [0, 50] N
    m = s.build()
    m.tracking_cost(x_target=[25.0, 0.0], Q=[900.0, 5e3], R=[1.0, 1.0], g1=1.0)
    assert m.ocp.is_implicit and not ref.is_implicit
    # open loop: the same plant to 1e-9 m under the same (mirrored) thrust history
    pr, pm = smp.compile_ocp(ref), smp.compile_ocp(m.ocp)
    prof = np.zeros((800, pr.nuc))
    prof[:, 0] = 50.0 * (np.arange(800) % 7 < 3)
    prof[:, 1] = -50.0 * (np.arange(800) % 5 < 2)
    profm = np.zeros((800, pm.nuc))
    profm[:, 0], profm[:, 1] = prof[:, 0], -prof[:, 1]
    xa = pr.core("integrate").rk4(0.0, np.zeros(2), prof, 0.01, 1, pr.p_default)
    xc = pm.core("integrate").rk4(0.0, np.zeros(2), profm, 0.01, 1, pm.p_default)
    assert np.abs(xa - xc).max() < 1e-9
    # closed loop: the same trajectories within the loop's own round-off sensitivity, measured
    # as for the chain below (the two kernels round their last bits differently: the implicit
    # one solves M a = r, the explicit one divides by m, and the continuation amplifies that)
    a = _closed_loop(ref, [0.0, 0.0], 8.0)
    c = _closed_loop(m.ocp, [0.0, 0.0], 8.0)
    b = _closed_loop(ref, [0.0, 1e-16], 8.0)
    floor_x, floor_u = np.abs(b.x - a.x).max(), np.abs(b.u - a.u).max()
    assert np.abs(a.x - c.x).max() < max(1e-9, 10 * floor_x)
    assert np.abs(a.u[:, 0] - c.u[:, 0]).max() < max(1e-6, 10 * floor_u)
    assert np.abs(a.u[:, 1] + c.u[:, 1]).max() < max(1e-6, 10 * floor_u)
    assert a.x[-1, 0] > 5.0  # it moved


def test_flexible_chain_reproduced():
    ref = flexible_chain()
    _, m = chain_1d()
    ocp = m.ocp
    perm = CHAIN_PERM
    x0_ref = np.array([1.5, 0.0, 0.0, 0.0, -1.5, 0.0])
    # open loop: the same plant to 1e-9 m under the same (mirrored) thrust history
    pr, pm = smp.compile_ocp(ref), smp.compile_ocp(ocp)
    prof = np.zeros((2000, pr.nuc))
    prof[:, 0] = 50.0 * (np.arange(2000) % 7 < 3)
    prof[:, 1] = -50.0 * (np.arange(2000) % 5 < 2)
    profm = np.zeros((2000, pm.nuc))
    profm[:, 0], profm[:, 1] = prof[:, 0], -prof[:, 1]
    xa = pr.core("integrate").rk4(0.0, x0_ref, prof, 0.01, 1, pr.p_default)
    xc = pm.core("integrate").rk4(0.0, x0_ref[perm], profm, 0.01, 1, pm.params(**{
        k: v for k, v in zip(ref.param_names, ref.param_defaults) if k in ocp.param_names}))
    assert np.abs(xa[perm] - xc).max() < 1e-9
    # closed loop: the same trajectories, within the loop's own round-off sensitivity. That
    # floor is measured: the reference loop itself moves by ~4e-7 m within 5 s when its
    # initial velocity changes by 1e-16 m/s (forward-difference C/GMRES amplifies the last bit
    # of F), so 1e-9 m is reachable only by bit-identical arithmetic (as for the rigid body).
    a = _closed_loop(ref, x0_ref, 5.0)
    c = _closed_loop(ocp, x0_ref[perm], 5.0)
    x0_b = x0_ref.copy()
    x0_b[3] += 1e-16
    floor = np.abs(_closed_loop(ref, x0_b, 5.0).x - a.x).max()
    assert np.abs(a.x[:, perm] - c.x).max() < max(1e-9, 10 * floor)
    assert a.x[-1, 2] > 0.5
