"""Scenario 2 model: bodies on a line joined by spring–damper links (SPEC §2.2, eq. 6–11)."""

from __future__ import annotations

from typing import Literal

import sympy as sp

from ..config.fields import NonNegVec, PosVec, key
from ..ocp import OCP
from ._common import bounded_thrusters, paper_cost, remedy_cost, scalar, signed_thruster, vector
from .spec import ModelSection, ModelSpec, register

__all__ = ["flexible_chain", "ChainModel", "SPEC"]


def flexible_chain(
    masses_kg=(90.0, 400.0, 90.0),
    stiffness=(10.0, 10.0),
    damping=(1000.0, 1000.0),
    rest_length_m: float = 1.5,
    Q=(4e3, 1e5, 4e3, 1e5, 4e3, 1e5),
    R=(1.0, 1.0),
    r_dummy=(0.0, 0.0),
    g1: float = 10.0,
    w_gap: float = 200.0,
    gap_m: float = 1.5,
    u_min=(0.0, -50.0),
    u_max=(50.0, 0.0),
    x_target=(26.5, 0.0, 25.0, 0.0, 23.5, 0.0),
    S_f=None,
    thruster_bodies=(0, -1),
    name: str = "chain",
    *,
    w_opposing: float = 0.0,
    w_fuel: float = 0.0,
    fuel_eps_N: float = 1.0,
    signed_input: bool = False,
    split_eps_N: float = 0.5,
    v_cruise: float | None = None,
    cruise_tau_s: float = 5.0,
    huber_m: float | None = None,
) -> OCP:
    """A chain of ``n`` bodies on a line, body ``i+1`` behind body ``i`` by the rest length.

    States ``x_{2i+1}`` (position, m) and ``x_{2i+2}`` (velocity, m/s) of body ``i``. Link ``i``
    joins bodies ``i`` and ``i+1`` with force on body ``i``

        s_i = k_i (pos_{i+1} - pos_i + l) + c_i (vel_{i+1} - vel_i)

    and ``-s_i`` on body ``i+1``; with three bodies this is exactly eq. 6–11 (plus the rest
    length ``l`` of SPEC §7c). Thruster ``j`` pushes body ``thruster_bodies[j]``.

    Parameters
    ----------
    masses_kg : (n,) masses, kg (paper: servicer 90, passive body 400, servicer 90).
    stiffness : (n-1,) link stiffness ``k``, N/m (paper: 10).
    damping : (n-1,) link damping ``c``, N s/m (paper: 1000).
    rest_length_m : float
        Natural length ``l`` of each link, m (SPEC §7c: 1.5).
    Q : (2n,) state weights; R, r_dummy : (nthr,) input and dummy weights; g1 : float.
    w_gap : float
        Weight on ``(pos_i - pos_{i+1} - gap_m)^2`` for every link (paper: 200).
    gap_m : float
        Desired gap between neighbours, m (paper: 1.5).
    u_min, u_max : (nthr,) thrust boxes, N.
    x_target : (2n,) target state.
    S_f : (2n,) terminal weights or None (phi = 0).
    thruster_bodies : sequence of int
        Body pushed by each thruster (default: first and last).
    w_opposing, w_fuel, fuel_eps_N : float
        Optional remedy terms of :func:`~spacempc.models._common.remedy_cost` (default 0: none).
    signed_input : bool, default False
        One signed input ``u1`` in ``[u_min[1], u_max[0]]`` instead of the thruster pair (use
        with :class:`spacempc.sim.actuators.SignedToPair`): its positive part pushes
        ``thruster_bodies[0]``, its negative part ``thruster_bodies[1]``, split smoothly in the
        model as ``u+ = (u + sqrt(u^2 + e^2) - e) / 2``, ``u- = u - u+`` (``e = split_eps_N``, N),
        so the total force is exact. ``R`` and ``r_dummy`` are averaged.
    split_eps_N : float, default 0.5
        Smoothing ``e`` of that split (N), > 0.
    v_cruise, cruise_tau_s, huber_m : float, optional
        Speed-limited tracking of :func:`~spacempc.models._common.cruise_errors` for every body
        (default None: none): velocity error ``vel_i - v_ref(e_i)``, ``v_ref = v_cruise
        tanh(e_i / (v_cruise cruise_tau_s))``, ``e_i`` the body's own distance to its target
        (m/s, s); pseudo-Huber position errors (m).

    Masses ``m1..mn``, ``k1..``, ``c1..``, ``l``, ``w_gap``, ``gap``, the weights and the target
    are OCP parameters (changeable without recompiling).

    Examples
    --------
    >>> ocp = flexible_chain()
    >>> ocp.nx, ocp.nu, ocp.param_names[:3]
    (6, 2, ['m1', 'm2', 'm3'])
    """
    n = len(masses_kg)
    if n < 2:
        raise ValueError(f"masses_kg: expected at least 2 bodies, got {n}")
    mv = vector("masses_kg", masses_kg, n, positive=True)
    kv = vector("stiffness", stiffness, n - 1, nonneg=True)
    cv = vector("damping", damping, n - 1, nonneg=True)
    l_val = scalar("rest_length_m", rest_length_m, nonneg=True)
    wg = scalar("w_gap", w_gap, nonneg=True)
    gp = scalar("gap_m", gap_m, nonneg=True)
    bodies = [int(b) for b in thruster_bodies]
    bodies = [b + n if b < 0 else b for b in bodies]
    if any(not 0 <= b < n for b in bodies):
        raise ValueError(f"thruster_bodies: expected body indices in [0, {n}), got {list(thruster_bodies)}")
    if len(bodies) != len(u_min) or len(bodies) != len(u_max):
        raise ValueError(
            f"thruster_bodies/u_min/u_max: expected one box per thruster ({len(bodies)}), got {len(u_min)} and {len(u_max)}"
        )

    ocp = OCP(name)
    xs = ocp.states(" ".join(f"x{i + 1}" for i in range(2 * n)), units=" ".join(["m", "m/s"] * n))
    pos, vel = xs[0::2], xs[1::2]
    if signed_input:
        if len(bodies) != 2:
            raise ValueError(f"signed_input: needs exactly two thrusters, got {len(bodies)}")
        us, vs = signed_thruster(ocp, u_min, u_max)
        R = [sum(float(r) for r in R) / len(R)]
        r_dummy = [sum(float(r) for r in r_dummy) / len(r_dummy)]
        se = ocp.param("split_eps", scalar("split_eps_N", split_eps_N, positive=True), units="N")
        u_pos = (us[0] + sp.sqrt(us[0] ** 2 + se**2) - se) / 2
        thrusts = [u_pos, us[0] - u_pos]
    else:
        us, vs = bounded_thrusters(ocp, u_min, u_max)
        thrusts = list(us)
    m = [ocp.param(f"m{i + 1}", mv[i], units="kg") for i in range(n)]
    k = [ocp.param(f"k{i + 1}", kv[i], units="N/m") for i in range(n - 1)]
    c = [ocp.param(f"c{i + 1}", cv[i], units="N*s/m") for i in range(n - 1)]
    lr = ocp.param("l", l_val, units="m")
    force = [sp.Integer(0)] * n
    for i in range(n - 1):
        s = k[i] * (pos[i + 1] - pos[i] + lr) + c[i] * (vel[i + 1] - vel[i])
        force[i] += s
        force[i + 1] -= s
    for u, b in zip(thrusts, bodies):
        force[b] += u
    dyn = []
    for i in range(n):
        dyn += [vel[i], force[i] / m[i]]
    ocp.dynamics = dyn
    wgs = ocp.param("w_gap", wg, units="1/m^2")
    gps = ocp.param("gap", gp, units="m")
    gap_cost = sum(wgs * (pos[i] - pos[i + 1] - gps) ** 2 for i in range(n - 1))
    gap_cost += remedy_cost(ocp, us, w_opposing=0.0 if signed_input else w_opposing, w_fuel=w_fuel,
                            fuel_eps_N=fuel_eps_N)
    paper_cost(ocp, list(xs), us, vs, Q=Q, R=R, r_dummy=r_dummy, g1=g1, x_target=x_target, S_f=S_f, extra=gap_cost,
               pairs=[(2 * i, 2 * i + 1) for i in range(n)], v_cruise=v_cruise,
               cruise_tau_s=cruise_tau_s, huber_m=huber_m)
    ocp.validate()
    return ocp


class ChainModel(ModelSection):
    """``[model]`` of ``kind = "chain"``: servicer 1 - passive body - servicer 3 (eq. 6-11)."""

    kind: Literal["chain"] = key(doc=ModelSection.KIND_DOC)
    masses_kg: PosVec = key(unit="kg", length="nbodies",
                            doc="masses m1, m2, m3 (servicer 1, passive body, servicer 3)")
    stiffness_N_per_m: NonNegVec = key(unit="N/m", length="nlinks", doc="link stiffnesses k2, k3")
    damping_Ns_per_m: NonNegVec = key(unit="N s/m", length="nlinks", doc="link dampings c2, c3")
    rest_length_m: float = key(unit="m", ge=0.0,
                               doc="natural length l of both links (SPEC 7c; 0 = the paper's "
                                   "literal eq. 6-11)")

    def builder_kwargs(self) -> dict:
        return {"masses_kg": self.masses_kg, "stiffness": self.stiffness_N_per_m,
                "damping": self.damping_Ns_per_m, "rest_length_m": self.rest_length_m}


SPEC = register(ModelSpec(
    name="chain",
    description="servicer 1 - passive body - servicer 3 joined by spring-dampers, eq. 6-11",
    section=ChainModel,
    builder=flexible_chain,
    state_names=("x1", "x2", "x3", "x4", "x5", "x6"),
    state_units=("m", "m/s", "m", "m/s", "m", "m/s"),
    input_names=("u1", "u2"),
    body_names=("servicer 1", "passive body", "servicer 3"),
    body_of_state=(0, 0, 1, 1, 2, 2),
    position_index=(0, 2, 4),
    input_labels=("thruster of servicer 1", "thruster of servicer 3"),
    tracked_body=1,
    n_links=2,
    gap_pairs=((0, 2), (2, 4)),  # x1 - x3 and x3 - x5: neighbouring bodies' positions
    shared_kwargs={"w_gap": "cost.w_gap", "gap_m": "task.gap_m"},
    fault_params={"mass_scale": ("m1", "m2", "m3"), "stiffness_scale": ("k1", "k2"),
                  "damping_scale": ("c1", "c2")},
))
