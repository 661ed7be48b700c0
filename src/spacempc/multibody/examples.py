"""Example planar systems: a free-flying servicer with an arm, and two of them grasping a body.

Used by the tests and by ``benchmarks/bench_multibody.py``; also a template for your own.

>>> m = servicer_ocp(2)
>>> m.ocp.nx, m.ocp.nu, m.ocp.ng
(10, 6, 3)
"""

import math

from .planar import PlanarSystem

__all__ = ["servicer_system", "servicer_ocp"]


def servicer_system(n_links=2, two=False, orbit=False, name=None, thrusters=4, grasp_damping=(50.0, 50.0, 5.0),
                    joint_damping=0.0, joint_stiffness=0.0, offsets=True, with_body=False,
                    grasp_stiffness=(1e3, 1e3, 1e2), wheel=None):
    """A free-flying servicer base (x, y, th) with an ``n_links`` arm, ``thrusters`` thrusters on
    the base (up to 6) and a motor on every joint; with ``two``, a passive body grasped by the
    arms of two such servicers (compliant grasps); with ``with_body`` (one servicer) a passive
    body grasped by its arm. Off-centre mass centres (``offsets``) exercise every term.
    ``wheel``: none (``None``), an ideal reaction-wheel torque on each base (``"torque"``, no
    state) or a spinning wheel with its angle and rate as states (``"spin"``)."""
    s = PlanarSystem(name or f"serv{n_links}{'x2' if two else ''}", orbit=orbit)

    def one(pre):
        base = s.free_body(f"{pre}b", 100.0, 12.0, com_m=(0.05, -0.03) if offsets else (0.0, 0.0))
        par, at = base, (0.5, 0.1 if offsets else 0.0)
        for k in range(n_links):
            par = s.link(f"{pre}l{k + 1}", par, at, 1.0 - 0.1 * k, 5.0 - k, motor_max_Nm=10.0,
                         stiffness_Nm_per_rad=joint_stiffness, damping_Nms_per_rad=joint_damping)
            at = (1.0 - 0.1 * k, 0.0)
        layout = [((-0.5, 0.5), 0.0), ((-0.5, -0.5), 0.0), ((0.5, 0.5), math.pi), ((0.5, -0.5), math.pi),
                  ((0.0, 0.5), -math.pi / 2), ((0.0, -0.5), math.pi / 2)]
        for pt, d in layout[:thrusters]:
            s.thruster(base, pt, d, 10.0)
        if wheel is not None:
            if wheel not in ("torque", "spin"):
                raise ValueError(f"wheel: expected None, 'torque' or 'spin', got {wheel!r}")
            s.reaction_wheel(base, 1.0, spin_state=wheel == "spin")
        return base, par

    b1, e1 = one("s1")
    if with_body and not two:
        body = s.free_body("tgt", 400.0, 100.0)
        s.grasp(e1, e1.points["tip"], body, (-1.0, 0.0), grasp_stiffness, grasp_damping)
    if two:
        body = s.free_body("tgt", 400.0, 100.0)
        b2, e2 = one("s2")
        tip1 = e1.points["tip"] if n_links else (0.5, 0.0)
        tip2 = e2.points["tip"] if n_links else (0.5, 0.0)
        s.grasp(e1, tip1, body, (-1.0, 0.0), grasp_stiffness, grasp_damping)
        s.grasp(e2, tip2, body, (1.0, 0.0), grasp_stiffness, grasp_damping, rest_angle_rad=math.pi)
    return s


def servicer_ocp(n_links=2, two=False, constraints=True, name=None, **kw):
    """:func:`servicer_system` built, with a tracking cost and (``constraints``) a speed limit on
    the base, a joint limit and a keep-out disc for the arm's tip (collision avoidance)."""
    s = servicer_system(n_links, two=two, name=name, **kw)
    m = s.build()
    ocp = m.ocp
    nq = len(m.q)
    target = [0.0] * (2 * nq)
    names = [str(q) for q in m.q]
    target[names.index("s1b_x")] = 1.0
    target[names.index("s1b_y")] = 0.5
    target[names.index("s1b_th")] = 0.2
    Q = [10.0 if n.startswith(("s1b", "s2b", "tgt")) else 1.0 for n in names] + [50.0] * nq
    R = [1e-1 for u in m.u]
    m.tracking_cost(x_target=target, Q=Q, R=R, g1=1e-2, r_dummy=[1e-2] * len(m.u))
    if constraints:
        vx, vy = m.qd[names.index("s1b_x")], m.qd[names.index("s1b_y")]
        vmax = ocp.param("v_max", 0.08, units="m/s")
        ocp.inequality(vx**2 + vy**2 <= vmax**2, dummy_weight=0.1, name="speed")
        if n_links:
            qmax = ocp.param("q_max", 1.2, units="rad")
            q1 = m.q[names.index("s1l1_q")]
            ocp.inequality(q1**2 <= qmax**2, name="joint")
            tip = m.position(f"s1l{n_links}", (1.0 - 0.1 * (n_links - 1), 0.0))
            ox = ocp.param("obs_x", 3.2, units="m")
            oy = ocp.param("obs_y", 0.9, units="m")
            rr = ocp.param("obs_r", 0.4, units="m")
            ocp.inequality((tip[0] - ox) ** 2 + (tip[1] - oy) ** 2 >= rr**2, name="keepout")
    ocp.validate()
    return m
