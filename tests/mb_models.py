"""Planar multibody systems shared by the multibody tests and the benchmark."""

import math

from spacempc.multibody import PlanarSystem


def servicer_system(n_links=2, two=False, orbit=False, name=None, thrusters=4, grasp_damping=(50.0, 50.0, 5.0),
                    joint_damping=0.0, joint_stiffness=0.0, offsets=True, with_body=False,
                    grasp_stiffness=(1e3, 1e3, 1e2)):
    """A free-flying servicer base (x, y, th) with an ``n_links`` arm, ``thrusters`` thrusters on
    the base and a motor on every joint; with ``two``, a passive body grasped by the arms of two
    such servicers (compliant grasps); with ``with_body`` (one servicer) a passive body grasped
    by its arm. Off-centre mass centres (``offsets``) exercise every term."""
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
