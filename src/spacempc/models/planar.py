"""Planar cooperative-manipulation models (issue 12), built with :mod:`spacempc.multibody`.

Two model families, each a :class:`~spacempc.models.spec.ModelSpec`:

``planar_direct``
    A passive body (default 400 kg, 2 m x 2 m) rigidly held (welds) by two servicers (90 kg,
    1 m x 1 m) on opposite sides, each with four ON-OFF thrusters (50 N): the stack translates in
    x, y and rotates (3 degrees of freedom, nx = 6, nu = 8).
``planar_cooperative``
    The same two servicers, free-floating, each with a two-link arm holding the passive body
    through a compliant grasp; base thrusters (ON-OFF), joint motors and a reaction-wheel torque
    per base (continuous); a keep-out inequality keeps each base's centre at least
    ``keepout_m`` from the passive body's centre; Hill/Clohessy-Wiltshire terms with the mean
    motion ``n`` a runtime parameter (13 degrees of freedom, nx = 26, nu = 14).

Layout (body frames, m; every angle in rad): servicer 1 sits on the passive body's -x side,
servicer 2 on its +x side. Each servicer's four thrusters: two on its outer face pushing
towards the body (at the two corners, so that together they push and alone they also turn),
one on its +y face pushing -y and one on its -y face pushing +y. With both servicers this gives
pure +-x, +-y forces and pure couples from non-negative thrusts.

Every physical value (masses, inertias, attachment and grasp points, stiffness, damping, the
mean motion) is an OCP parameter; the thrust and torque limits (``bounds``) are input boxes.
The numeric forward kinematics here (:func:`outlines`) draw the bodies in the figures.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

from ..config.fields import key
from ._common import paper_cost, remedy_cost, scalar, vector
from .spec import ModelSection, ModelSpec, register

__all__ = ["planar_direct", "planar_cooperative", "PlanarDirectModel", "PlanarCooperativeModel",
           "SPEC_DIRECT", "SPEC_COOPERATIVE", "outlines", "thruster_layout"]


def thruster_layout(side: int, size_m=(1.0, 1.0)):
    """The four thrusters of a servicer on side ``side`` (-1: the passive body's -x side, +1:
    its +x side): ``[(point (m, servicer frame), direction (rad)), ...]``.

    Thrusters 1 and 2 sit at the outer corners and push towards the body (+x for side -1);
    thruster 3 on the +y face pushes -y, thruster 4 on the -y face pushes +y.
    """
    a, b = 0.5 * float(size_m[0]), 0.5 * float(size_m[1])
    out_x = a if side > 0 else -a
    push = math.pi if side > 0 else 0.0
    return [((out_x, b), push), ((out_x, -b), push), ((0.0, b), -math.pi / 2), ((0.0, -b), math.pi / 2)]


def _no_remedies(model: str, w_opposing, signed_input):
    if signed_input:
        raise ValueError(f"cost.input_mode: 'signed' applies to the 1-D thruster pair, not to {model}")
    if w_opposing:
        raise ValueError(f"cost.w_opposing: the {model} model has no single opposing pair; expected 0, "
                         f"got {w_opposing}")


def _boxes(u_min, u_max, nthr: int, nu: int):
    lo = vector("u_min", u_min, nu)
    hi = vector("u_max", u_max, nu)
    for i in range(nthr):
        if lo[i] != 0.0 or not hi[i] > 0.0:
            raise ValueError(f"u_min/u_max: thruster {i + 1} pushes one way: expected u_min[{i}] = 0 and "
                             f"u_max[{i}] > 0 N, got {lo[i]} and {hi[i]}")
    for i in range(nthr, nu):
        if not (lo[i] < 0.0 < hi[i] and lo[i] == -hi[i]):
            raise ValueError(f"u_min/u_max: torque {i + 1 - nthr} is symmetric: expected u_min[{i}] = "
                             f"-u_max[{i}] < 0, got {lo[i]} and {hi[i]} N m")
    return lo, hi


def _cost(model, Q, R, r_dummy, g1, x_target, S_f, w_fuel, fuel_eps_N, v_cruise, cruise_tau_s,
          huber_m, nthr, pairs):
    ocp = model.ocp
    extra = remedy_cost(ocp, model.u[:nthr], w_fuel=w_fuel, fuel_eps_N=fuel_eps_N)
    paper_cost(ocp, ocp.x, model.u, model.v, Q=Q, R=R, r_dummy=r_dummy, g1=g1, x_target=x_target,
               S_f=S_f, extra=extra, pairs=pairs, v_cruise=v_cruise, cruise_tau_s=cruise_tau_s,
               huber_m=huber_m)


# ----------------------------------------------------------------------------------------------
# planar_direct
# ----------------------------------------------------------------------------------------------
def direct_system(body_mass_kg=400.0, body_inertia_kgm2=266.67, body_size_m=(2.0, 2.0),
                  servicer_mass_kg=90.0, servicer_inertia_kgm2=15.0, servicer_size_m=(1.0, 1.0),
                  thrust_N=(50.0,) * 8, mean_motion_rad_s=0.0, name="planar_direct"):
    """The :class:`~spacempc.multibody.PlanarSystem` of ``planar_direct`` (see :func:`planar_direct`)."""
    from ..multibody import PlanarSystem

    thrust = vector("thrust_N", thrust_N, 8, positive=True)
    s = PlanarSystem(name, orbit=True, mean_motion_rad_s=scalar("mean_motion_rad_s", mean_motion_rad_s,
                                                                  nonneg=True))
    body = s.free_body("body", body_mass_kg, body_inertia_kgm2)
    bx = 0.5 * float(body_size_m[0]) + 0.5 * float(servicer_size_m[0])
    for k, side in ((1, -1), (2, +1)):
        sv = s.weld(f"s{k}", body, servicer_mass_kg, servicer_inertia_kgm2, at_m=(side * bx, 0.0))
        for j, (pt, d) in enumerate(thruster_layout(side, servicer_size_m)):
            s.thruster(sv, pt, d, thrust[4 * (k - 1) + j], name=f"thr{k}_{j + 1}")
    return s


def planar_direct(body_mass_kg: float = 400.0, body_inertia_kgm2: float = 266.67,
                  body_size_m=(2.0, 2.0), servicer_mass_kg: float = 90.0,
                  servicer_inertia_kgm2: float = 15.0, servicer_size_m=(1.0, 1.0),
                  mean_motion_rad_s: float = 0.0, *, Q=None, R=None, r_dummy=None, g1: float = 1.0,
                  u_min=None, u_max=None, x_target=None, S_f=None, w_opposing: float = 0.0,
                  w_fuel: float = 0.0, fuel_eps_N: float = 1.0, signed_input: bool = False,
                  v_cruise: float | None = None, cruise_tau_s: float = 5.0,
                  huber_m: float | None = None, name: str = "planar_direct"):
    """The rigid stack: a passive body welded between two servicers, eight thrusters.

    States ``x = (body_x, body_y, body_th, rates)`` (m, m, rad, m/s, m/s, rad/s); inputs
    ``thr1_1..thr1_4, thr2_1..thr2_4`` (N, each in ``[0, u_max]``). Sizes in m, masses in kg,
    inertias about the mass centre in kg m^2; ``mean_motion_rad_s`` the Hill mean motion ``n``
    (0: free space). The cost is the paper's (SPEC 4, :func:`~spacempc.models._common.paper_cost`)
    on every state with the optional speed-limited tracking of issue 5 on the three (position,
    rate) pairs.

    >>> ocp = planar_direct()
    >>> ocp.nx, ocp.nu, ocp.input_names[0]
    (6, 8, 'thr1_1')
    """
    _no_remedies("planar_direct", w_opposing, signed_input)
    nu = 8
    lo, hi = _boxes([0.0] * nu if u_min is None else u_min, [50.0] * nu if u_max is None else u_max, 8, nu)
    s = direct_system(body_mass_kg, body_inertia_kgm2, _size("body_size_m", body_size_m),
                      servicer_mass_kg, servicer_inertia_kgm2, _size("servicer_size_m", servicer_size_m),
                      hi, mean_motion_rad_s, name)
    m = s.build()
    _cost(m, [1.0] * 6 if Q is None else Q, [1.0] * nu if R is None else R,
          [0.0] * nu if r_dummy is None else r_dummy, g1, [0.0] * 6 if x_target is None else x_target,
          S_f, w_fuel, fuel_eps_N, v_cruise, cruise_tau_s, huber_m, 8, [(0, 3), (1, 4), (2, 5)])
    m.ocp.validate()
    return m.ocp


def _size(name, v):
    a, b = vector(name, v, 2, positive=True)
    return (a, b)


class PlanarDirectModel(ModelSection):
    """``[model]`` of ``kind = "planar_direct"``: the welded stack of two servicers and a body."""

    kind: Literal["planar_direct"] = key(doc=ModelSection.KIND_DOC)
    body_mass_kg: float = key(400.0, unit="kg", gt=0.0, doc="mass of the passive body")
    body_inertia_kgm2: float = key(266.67, unit="kg m^2", gt=0.0,
                                   doc="passive body's central inertia about z (2 m x 2 m plate: m (a^2 + b^2) / 12)")
    body_size_m: tuple[float, float] = key((2.0, 2.0), unit="m", doc="passive body's side lengths (x, y), for the layout and the figures")
    servicer_mass_kg: float = key(90.0, unit="kg", gt=0.0, doc="mass of each servicer")
    servicer_inertia_kgm2: float = key(15.0, unit="kg m^2", gt=0.0, doc="each servicer's central inertia about z")
    servicer_size_m: tuple[float, float] = key((1.0, 1.0), unit="m", doc="servicer side lengths (x, y)")
    mean_motion_rad_s: float = key(0.0, unit="rad/s", ge=0.0,
                                   doc="mean motion n of the reference orbit (Hill terms; 0 = free space)")

    def builder_kwargs(self) -> dict:
        return {"body_mass_kg": self.body_mass_kg, "body_inertia_kgm2": self.body_inertia_kgm2,
                "body_size_m": self.body_size_m, "servicer_mass_kg": self.servicer_mass_kg,
                "servicer_inertia_kgm2": self.servicer_inertia_kgm2,
                "servicer_size_m": self.servicer_size_m, "mean_motion_rad_s": self.mean_motion_rad_s}


# ----------------------------------------------------------------------------------------------
# planar_cooperative
# ----------------------------------------------------------------------------------------------
#: Elbow configuration at q = 0 (rad): servicer 1's link 1 at +45 deg from its base, link 2 at
#: -90 deg from link 1 (tip back on the base's axis); servicer 2 mirrored.
ELBOW_RAD = ((math.pi / 4, -math.pi / 2), (3 * math.pi / 4, math.pi / 2))


def cooperative_geometry(body_size_m=(2.0, 2.0), servicer_size_m=(1.0, 1.0), link_length_m=1.0):
    """Where things are at q = 0, in the passive body's frame (m): the base centre of servicer
    ``k`` at ``(-+ base_x, 0)``, its arm mount ``(+- a/2, 0)`` on the base, grasp point ``(-+ A/2, 0)``
    on the body. Returns ``base_x``."""
    reach = 2 * link_length_m * math.cos(math.pi / 4)
    return 0.5 * body_size_m[0] + reach + 0.5 * servicer_size_m[0]


def cooperative_system(body_mass_kg=400.0, body_inertia_kgm2=266.67, body_size_m=(2.0, 2.0),
                       servicer_mass_kg=90.0, servicer_inertia_kgm2=15.0, servicer_size_m=(1.0, 1.0),
                       link_length_m=1.0, link_mass_kg=10.0, joint_damping_Nms_per_rad=0.0,
                       grasp_stiffness=(1e3, 1e3, 100.0), grasp_damping=(100.0, 100.0, 10.0),
                       thrust_N=(50.0,) * 8, joint_torque_Nm=20.0, wheel_torque_Nm=5.0,
                       mean_motion_rad_s=1.13e-3, name="planar_cooperative"):
    """The :class:`~spacempc.multibody.PlanarSystem` of ``planar_cooperative``."""
    from ..multibody import PlanarSystem

    thrust = vector("thrust_N", thrust_N, 8, positive=True)
    jt = vector("joint_torque_Nm", joint_torque_Nm if isinstance(joint_torque_Nm, (list, tuple))
                else [joint_torque_Nm] * 4, 4, positive=True)
    wt = vector("wheel_torque_Nm", wheel_torque_Nm if isinstance(wheel_torque_Nm, (list, tuple))
                else [wheel_torque_Nm] * 2, 2, positive=True)
    s = PlanarSystem(name, orbit=True, mean_motion_rad_s=scalar("mean_motion_rad_s", mean_motion_rad_s,
                                                                  nonneg=True))
    body = s.free_body("body", body_mass_kg, body_inertia_kgm2)
    ax, ay = 0.5 * body_size_m[0], 0.5 * servicer_size_m[0]
    ell = scalar("link_length_m", link_length_m, positive=True)
    # declaration order fixes the state and input order: body, base 1, base 2 (their thrusters
    # first), then the arm joints (their motors), then the wheels
    bases = []
    for k, side in ((1, -1), (2, +1)):
        base = s.free_body(f"s{k}", servicer_mass_kg, servicer_inertia_kgm2)
        bases.append(base)
        for j, (pt, d) in enumerate(thruster_layout(side, servicer_size_m)):
            s.thruster(base, pt, d, thrust[4 * (k - 1) + j], name=f"thr{k}_{j + 1}")
    tips = []
    for k, (side, base) in enumerate(zip((-1, +1), bases)):
        off1, off2 = ELBOW_RAD[k]
        l1 = s.link(f"s{k + 1}_l1", base, (-side * ay, 0.0), ell, link_mass_kg, offset_rad=off1,
                    damping_Nms_per_rad=joint_damping_Nms_per_rad, motor_max_Nm=jt[2 * k])
        l2 = s.link(f"s{k + 1}_l2", l1, (ell, 0.0), ell, link_mass_kg, offset_rad=off2,
                    damping_Nms_per_rad=joint_damping_Nms_per_rad, motor_max_Nm=jt[2 * k + 1])
        tips.append(l2)
    for k, base in enumerate(bases):
        s.reaction_wheel(base, wt[k], spin_state=False, name=f"tau_wheel{k + 1}")
    for k, (side, l2) in enumerate(zip((-1, +1), tips)):
        rest = -math.pi / 4 if side < 0 else 5 * math.pi / 4
        s.grasp(l2, l2.points["tip"], body, (side * ax, 0.0), grasp_stiffness, grasp_damping,
                rest_angle_rad=rest, name=f"grasp{k + 1}")
    return s


def planar_cooperative(body_mass_kg: float = 400.0, body_inertia_kgm2: float = 266.67,
                       body_size_m=(2.0, 2.0), servicer_mass_kg: float = 90.0,
                       servicer_inertia_kgm2: float = 15.0, servicer_size_m=(1.0, 1.0),
                       link_length_m: float = 1.0, link_mass_kg: float = 10.0,
                       joint_damping_Nms_per_rad: float = 0.0, grasp_stiffness=(1e3, 1e3, 100.0),
                       grasp_damping=(100.0, 100.0, 10.0), keepout_m: float = 2.5,
                       keepout_weight: float = 1e-2, mean_motion_rad_s: float = 1.13e-3, *,
                       keepout_method: str = "barrier", keepout_barrier_weight: float = 100.0,
                       keepout_barrier_width_m2: float = 0.5, torque_bounds: str = "dummy",
                       torque_barrier_weight: float = 1.0, torque_barrier_width: float = 0.05, Q=None,
                       R=None, r_dummy=None, g1: float = 1.0, u_min=None, u_max=None, x_target=None,
                       S_f=None, w_opposing: float = 0.0, w_fuel: float = 0.0,
                       fuel_eps_N: float = 1.0, signed_input: bool = False,
                       v_cruise: float | None = None, cruise_tau_s: float = 5.0,
                       huber_m: float | None = None, name: str = "planar_cooperative"):
    """Two free-flying servicers with two-link arms holding the passive body through compliant
    grasps, on a circular orbit (Hill terms, ``n = mean_motion_rad_s`` rad/s).

    Coordinates (13): ``body_x, body_y, body_th``, the bases ``s1_x, s1_y, s1_th, s2_x, s2_y,
    s2_th``, then the joint angles ``s1_l1_q, s1_l2_q, s2_l1_q, s2_l2_q`` (from the elbow
    configuration :data:`ELBOW_RAD`), then their rates: nx = 26. Inputs (14): ``thr1_1..thr2_4`` (N, ON-OFF
    thrusters on the bases), ``tau_joint1..4`` (N m, joint motors), ``tau_wheel1, 2`` (N m,
    reaction-wheel torque on each base, modelled as a torque on the base without the wheel's
    spin state).

    Grasps: spring-dampers between each arm's tip and the middle of the body's side
    (``grasp_stiffness`` = (kx N/m, ky N/m, kth N m/rad), ``grasp_damping`` = (N s/m, N s/m,
    N m s/rad)). Keep-out: ``(x_s - x_b)^2 + (y_s - y_b)^2 >= keepout_m^2`` for each base, a
    general inequality in m^2: with ``keepout_method = "barrier"`` (default) a relaxed log
    barrier (:meth:`~spacempc.ocp.OCP.barrier`, weight ``keepout_barrier_weight``, width
    ``keepout_barrier_width_m2`` m^2; both runtime parameters), with ``"slack"`` the paper's
    slack form (:meth:`~spacempc.ocp.OCP.inequality`, ``keepout_weight`` its dummy weight).
    Torque boxes (joint motors, wheels): ``torque_bounds = "dummy"`` (a dummy input and a
    multiplier each, as the thrusters) or ``"barrier"`` (a relaxed log barrier each, weight
    ``torque_barrier_weight``, width ``torque_barrier_width``; see
    :meth:`~spacempc.multibody.PlanarSystem.build`).
    """
    _no_remedies("planar_cooperative", w_opposing, signed_input)
    nu = 14
    if torque_bounds == "barrier" and r_dummy is not None:
        rdv = vector("r_dummy", r_dummy, nu, nonneg=True)
        if any(rdv[8:]):
            raise ValueError(f"r_dummy: the torques' boxes are barriers (torque_bounds = 'barrier') and have no "
                             f"dummy inputs: expected r_dummy[8:14] = 0, got {list(rdv[8:])}")
    lo, hi = _boxes([0.0] * 8 + [-20.0] * 4 + [-5.0] * 2 if u_min is None else u_min,
                    [50.0] * 8 + [20.0] * 4 + [5.0] * 2 if u_max is None else u_max, 8, nu)
    s = cooperative_system(body_mass_kg, body_inertia_kgm2, _size("body_size_m", body_size_m),
                           servicer_mass_kg, servicer_inertia_kgm2, _size("servicer_size_m", servicer_size_m),
                           link_length_m, link_mass_kg, joint_damping_Nms_per_rad,
                           tuple(vector("grasp_stiffness", grasp_stiffness, 3, nonneg=True)),
                           tuple(vector("grasp_damping", grasp_damping, 3, nonneg=True)),
                           hi[:8], hi[8:12], hi[12:], mean_motion_rad_s, name)
    m = s.build(torque_bounds=torque_bounds, torque_barrier_weight=torque_barrier_weight,
                torque_barrier_width=torque_barrier_width)
    ocp = m.ocp
    nq = len(m.q)
    _cost(m, [1.0] * 2 * nq if Q is None else Q, [1.0] * nu if R is None else R,
          [0.0] * nu if r_dummy is None else r_dummy, g1, [0.0] * 2 * nq if x_target is None else x_target,
          S_f, w_fuel, fuel_eps_N, v_cruise, cruise_tau_s, huber_m, 8, [(0, nq), (1, nq + 1), (2, nq + 2)])
    d = ocp.param("keepout", scalar("keepout_m", keepout_m, positive=True), units="m")
    names = [str(q) for q in m.q]
    bx, by = m.q[names.index("body_x")], m.q[names.index("body_y")]
    if keepout_method not in ("barrier", "slack"):
        raise ValueError(f"keepout_method: expected 'barrier' or 'slack', got {keepout_method!r}")
    if keepout_method == "barrier":
        w = ocp.param("keepout_w", scalar("keepout_barrier_weight", keepout_barrier_weight, positive=True),
                      units="-")
        delta = ocp.param("keepout_delta", scalar("keepout_barrier_width_m2", keepout_barrier_width_m2,
                                                  positive=True), units="m^2")
    for k in (1, 2):
        sx, sy = m.q[names.index(f"s{k}_x")], m.q[names.index(f"s{k}_y")]
        g = d**2 - (sx - bx) ** 2 - (sy - by) ** 2 <= 0
        if keepout_method == "barrier":
            ocp.barrier(g, weight=w, width=delta, name=f"keepout{k}")
        else:
            ocp.inequality(g, dummy_weight=scalar("keepout_weight", keepout_weight, positive=True),
                           name=f"keepout{k}")
    ocp.monitors = _grasp_loads(m)
    ocp.validate()
    return ocp


def _grasp_loads(m) -> dict:
    """Expressions (of x and p) of each grasp's spring-damper force magnitude (N) and torque
    (N m): ``{"grasp_force_N": [...], "grasp_torque_Nm": [...]}`` (the metrics' loads)."""
    import sympy as sp

    ocp = m.ocp
    P = dict(zip(ocp.param_names, ocp.p))
    th = m.angle("body")
    rate = {q: qd for q, qd in zip(m.q, m.qd)}

    def dt(e):
        return sum(sp.diff(e, q) * qd for q, qd in rate.items())

    forces, torques = [], []
    for k in (1, 2):
        g = f"grasp{k}"
        r_a = m.position(f"s{k}_l2", (P[f"{g}_ax"], P[f"{g}_ay"]))
        r_b = m.position("body", (P[f"{g}_bx"], P[f"{g}_by"]))
        c, s_ = sp.cos(th), sp.sin(th)
        dx = c * (r_a[0] - r_b[0]) + s_ * (r_a[1] - r_b[1])
        dy = -s_ * (r_a[0] - r_b[0]) + c * (r_a[1] - r_b[1])
        e = m.angle(f"s{k}_l2") - th - P[f"{g}_th0"]
        fx = P[f"{g}_kx"] * dx + P[f"{g}_cx"] * dt(dx)
        fy = P[f"{g}_ky"] * dy + P[f"{g}_cy"] * dt(dy)
        forces.append(sp.sqrt(fx**2 + fy**2))
        torques.append(P[f"{g}_kth"] * e + P[f"{g}_cth"] * dt(e))
    return {"grasp_force_N": forces, "grasp_torque_Nm": torques}


class PlanarCooperativeModel(ModelSection):
    """``[model]`` of ``kind = "planar_cooperative"``: two servicers with arms and compliant grasps."""

    kind: Literal["planar_cooperative"] = key(doc=ModelSection.KIND_DOC)
    body_mass_kg: float = key(400.0, unit="kg", gt=0.0, doc="mass of the passive body")
    body_inertia_kgm2: float = key(266.67, unit="kg m^2", gt=0.0, doc="passive body's central inertia about z")
    body_size_m: tuple[float, float] = key((2.0, 2.0), unit="m", doc="passive body's side lengths (x, y)")
    servicer_mass_kg: float = key(90.0, unit="kg", gt=0.0, doc="mass of each servicer base")
    servicer_inertia_kgm2: float = key(15.0, unit="kg m^2", gt=0.0, doc="each base's central inertia about z")
    servicer_size_m: tuple[float, float] = key((1.0, 1.0), unit="m", doc="base side lengths (x, y)")
    link_length_m: float = key(1.0, unit="m", gt=0.0, doc="length of every arm link")
    link_mass_kg: float = key(10.0, unit="kg", gt=0.0, doc="mass of every arm link (uniform rod)")
    joint_damping_Nms_per_rad: float = key(0.0, unit="N m s/rad", ge=0.0, doc="viscous damping of every joint")
    grasp_stiffness: tuple[float, float, float] = key(
        (1e3, 1e3, 100.0), unit="N/m, N/m, N m/rad", doc="grasp spring (x, y in the body frame, rotation)")
    grasp_damping: tuple[float, float, float] = key(
        (100.0, 100.0, 10.0), unit="N s/m, N s/m, N m s/rad", doc="grasp damper (x, y, rotation)")
    keepout_m: float = key(2.5, unit="m", gt=0.0,
                           doc="minimum distance between each base's centre and the passive body's centre")
    keepout_method: Literal["barrier", "slack"] = key(
        "barrier", doc="how the keep-out inequalities enter the OCP: 'barrier' (relaxed log barrier in the "
                       "stage cost, no extra unknowns) or 'slack' (the paper's eq. 16-18: a dummy input and a "
                       "multiplier each); see docs/decisions.md")
    keepout_weight: float = key(1e-2, unit="-", gt=0.0, doc="dummy-input weight of the keep-out inequalities "
                                                            "(keepout_method = 'slack')")
    keepout_barrier_weight: float = key(100.0, unit="-", gt=0.0, doc="weight of the keep-out barrier terms in the "
                                                                   "stage cost (keepout_method = 'barrier')")
    keepout_barrier_width_m2: float = key(0.5, unit="m^2", gt=0.0,
                                          doc="margin of d^2 - keepout_m^2 below which the barrier turns quadratic "
                                              "(0.5 m^2: ~0.1 m at 2.5 m; keepout_method = 'barrier')")
    torque_bounds: Literal["dummy", "barrier"] = key(
        "dummy", doc="how the boxes of the joint motors and wheels enter the OCP: 'dummy' (a dummy input and a "
                     "multiplier each, as the thrusters) or 'barrier' (a relaxed log barrier each: no extra "
                     "unknowns, none to lose); see docs/decisions.md")
    torque_barrier_weight: float = key(1.0, unit="-", gt=0.0, doc="weight of each torque box's barrier in the "
                                                                "stage cost (torque_bounds = 'barrier')")
    torque_barrier_width: float = key(0.05, unit="-", gt=0.0,
                                      doc="margin of 1 - (tau / tau_max)^2 below which a torque barrier turns "
                                          "quadratic (0.05: beyond 97.5 % of the bound; torque_bounds = 'barrier')")
    mean_motion_rad_s: float = key(1.13e-3, unit="rad/s", ge=0.0,
                                   doc="mean motion n of the reference orbit (Hill terms; 0 = free space)")

    def builder_kwargs(self) -> dict:
        return {k: getattr(self, k) for k in (
            "body_mass_kg", "body_inertia_kgm2", "body_size_m", "servicer_mass_kg",
            "servicer_inertia_kgm2", "servicer_size_m", "link_length_m", "link_mass_kg",
            "joint_damping_Nms_per_rad", "grasp_stiffness", "grasp_damping", "keepout_m",
            "keepout_weight", "mean_motion_rad_s", "keepout_method", "keepout_barrier_weight",
            "keepout_barrier_width_m2", "torque_bounds", "torque_barrier_weight", "torque_barrier_width")}


# ----------------------------------------------------------------------------------------------
# Numeric forward kinematics (figures, minimum separation)
# ----------------------------------------------------------------------------------------------
def _rot(th):
    c, s = np.cos(th), np.sin(th)
    return c, s


def _box(cx, cy, th, size):
    """Outline (n, 5, 2) of a rectangle of ``size`` (m) centred at (cx, cy) turned by th."""
    a, b = 0.5 * size[0], 0.5 * size[1]
    corners = np.array([(-a, -b), (a, -b), (a, b), (-a, b), (-a, -b)])
    c, s = _rot(th)
    X = cx[:, None] + c[:, None] * corners[None, :, 0] - s[:, None] * corners[None, :, 1]
    Y = cy[:, None] + s[:, None] * corners[None, :, 0] + c[:, None] * corners[None, :, 1]
    return np.stack([X, Y], axis=-1)


def outlines(kind: str, x: np.ndarray, model: dict) -> dict[str, np.ndarray]:
    """Outlines of every body for states ``x`` (n, nx): ``{name: (n, k, 2) polyline, m}``
    (rectangles for the body and the servicers, 2-point segments for the arm links). ``model``:
    the scenario's ``[model]`` values (sizes, lengths)."""
    x = np.atleast_2d(np.asarray(x, dtype=float))
    bs = tuple(model.get("body_size_m", (2.0, 2.0)))
    ss = tuple(model.get("servicer_size_m", (1.0, 1.0)))
    out = {"body": _box(x[:, 0], x[:, 1], x[:, 2], bs)}
    if kind == "planar_direct":
        bx = 0.5 * bs[0] + 0.5 * ss[0]
        c, s = _rot(x[:, 2])
        for k, side in ((1, -1), (2, 1)):
            out[f"s{k}"] = _box(x[:, 0] + c * side * bx, x[:, 1] + s * side * bx, x[:, 2], ss)
        return out
    ell = float(model.get("link_length_m", 1.0))
    for k, side in ((1, -1), (2, 1)):
        i = 3 + 3 * (k - 1)
        px, py, th = (x[:, i + j] for j in range(3))
        q1, q2 = x[:, 9 + 2 * (k - 1)], x[:, 10 + 2 * (k - 1)]
        out[f"s{k}"] = _box(px, py, th, ss)
        c, s = _rot(th)
        jx, jy = px + c * (-side * 0.5 * ss[0]), py + s * (-side * 0.5 * ss[0])
        off1, off2 = ELBOW_RAD[k - 1]
        p1 = th + off1 + q1
        ex, ey = jx + ell * np.cos(p1), jy + ell * np.sin(p1)
        p2 = p1 + off2 + q2
        tx, ty = ex + ell * np.cos(p2), ey + ell * np.sin(p2)
        out[f"s{k}_l1"] = np.stack([np.stack([jx, ex], -1), np.stack([jy, ey], -1)], -1)
        out[f"s{k}_l2"] = np.stack([np.stack([ex, tx], -1), np.stack([ey, ty], -1)], -1)
    return out


# ----------------------------------------------------------------------------------------------
# Specs
# ----------------------------------------------------------------------------------------------
def _rate_name(n: str) -> str:
    return {"x": "vx_m_per_s", "y": "vy_m_per_s", "theta": "omega_rad_per_s"}.get(n, f"{n}_rate_rad_per_s")


def _state_names(coords):
    pos = [f"{b}_{c}_{'m' if c in ('x', 'y') else 'rad'}" for b, c in coords]
    vel = [f"{b}_{_rate_name(c)}" for b, c in coords]
    return tuple(pos + vel)


def _units(coords):
    u = ["m" if c in ("x", "y") else "rad" for _, c in coords]
    return tuple(u + [f"{x}/s" for x in u])


#: The planar metrics' tolerances (task section).
_OWNS = ("task.tolerance_m", "task.tolerance_deg", "task.rest_speed_m_per_s", "task.rest_rate_deg_per_s")
_THR = tuple(f"thr{k}_{j}" for k in (1, 2) for j in (1, 2, 3, 4))
_THR_LABELS = tuple(f"servicer {k} thruster {j}" for k in (1, 2) for j in (1, 2, 3, 4))
_DIRECT_COORDS = [("body", "x"), ("body", "y"), ("body", "theta")]
_COOP_COORDS = (_DIRECT_COORDS + [(f"s{k}", c) for k in (1, 2) for c in ("x", "y", "theta")]
                + [(f"s{k}", c) for k in (1, 2) for c in ("q1", "q2")])

SPEC_DIRECT = register(ModelSpec(
    name="planar_direct",
    description="planar: passive body welded between two servicers, 8 ON-OFF thrusters (x, y, turn)",
    section=PlanarDirectModel,
    builder=planar_direct,
    state_names=_state_names(_DIRECT_COORDS),
    state_units=_units(_DIRECT_COORDS),
    input_names=_THR,
    body_names=("passive body", "servicer 1", "servicer 2"),
    body_of_state=(0,) * 6,
    position_index=(0, 0, 0),
    input_labels=_THR_LABELS,
    tracked_body=0,
    fault_params={"mass_scale": ("body_m", "s1_m", "s2_m"), "inertia_scale": ("body_I", "s1_I", "s2_I")},
    figures=("planar_path", "planar_angles", "planar_firings", "planar_commands", "residual"),
    planar=True,
    thruster_inputs=tuple(range(8)),
    owns=_OWNS,
))

_COOP_BODY_OF = (0, 0, 0, 1, 1, 1, 2, 2, 2, 1, 1, 2, 2)
SPEC_COOPERATIVE = register(ModelSpec(
    name="planar_cooperative",
    description="planar: two servicers with 2-link arms holding the body through compliant grasps, "
                "thrusters, joint motors, reaction wheels, keep-out, Hill orbit",
    section=PlanarCooperativeModel,
    builder=planar_cooperative,
    state_names=_state_names(_COOP_COORDS),
    state_units=_units(_COOP_COORDS),
    input_names=_THR + ("tau_joint1", "tau_joint2", "tau_joint3", "tau_joint4", "tau_wheel1", "tau_wheel2"),
    body_names=("passive body", "servicer 1", "servicer 2"),
    body_of_state=_COOP_BODY_OF * 2,
    position_index=(0, 3, 6),
    input_labels=_THR_LABELS + ("servicer 1 shoulder motor", "servicer 1 elbow motor",
                                "servicer 2 shoulder motor", "servicer 2 elbow motor",
                                "servicer 1 reaction wheel", "servicer 2 reaction wheel"),
    tracked_body=0,
    n_links=2,
    fault_params={"mass_scale": ("body_m", ("s1_m", "s1_l1_m", "s1_l2_m"), ("s2_m", "s2_l1_m", "s2_l2_m")),
                  "inertia_scale": ("body_I", ("s1_I", "s1_l1_I", "s1_l2_I"), ("s2_I", "s2_l1_I", "s2_l2_I")),
                  "stiffness_scale": (("grasp1_kx", "grasp1_ky", "grasp1_kth"), ("grasp2_kx", "grasp2_ky", "grasp2_kth")),
                  "damping_scale": (("grasp1_cx", "grasp1_cy", "grasp1_cth"), ("grasp2_cx", "grasp2_cy", "grasp2_cth"))},
    figures=("planar_path", "planar_angles", "planar_firings", "planar_commands", "residual"),
    planar=True,
    thruster_inputs=tuple(range(8)),
    owns=_OWNS,
    separation_pairs=((3, 4, 0, 1), (6, 7, 0, 1)),
))

