"""The shared sections of a scenario, each key declared once (type, default, unit, doc).

The ``[model]`` section is declared by each model module (:mod:`spacempc.models`); its keys
depend on ``model.kind``. Keys declared ``models=True`` exist only for the models whose spec
owns them (e.g. the chain's ``task.gap_m``).
"""

from __future__ import annotations

from typing import Literal

from .fields import NonNegVec, PosVec, Section, Vec, Zeta, key

__all__ = ["ScenarioSection", "TaskSection", "CostSection", "BoundsSection", "SolverSection", "HorizonSection", "ActuatorSection", "PlantSection",
           "SimulationSection", "SupervisorSection", "FaultsSection"]


class ScenarioSection(Section):
    SECTION = "scenario"
    DOC = "identity"
    name: str | None = key(None, doc="short identifier; defaults to the file name")
    description: str = key("", doc="one line for humans")


class TaskSection(Section):
    SECTION = "task"
    DOC = "initial and target states (SPEC 6, 7c)"
    x0: Vec = key(unit="m, m/s", length="nx", doc="initial state")
    x_target: Vec = key(unit="m, m/s", length="nx", doc="target state x_f of the cost")
    gap_m: float | None = key(None, unit="m", ge=0.0, models=True,
                              doc="desired gaps x1 - x3 and x3 - x5 in the w_gap cost term")
    settle_band: float = key(0.02, unit="-", gt=0.0, lt=1.0,
                             doc="settling band of the metrics, fraction of the move (1-D models)")
    tolerance_m: float = key(0.1, unit="m", gt=0.0, models=True,
                             doc="planar: settled when the passive body is this close to its target position")
    tolerance_deg: float = key(1.0, unit="deg", gt=0.0, models=True,
                               doc="planar: ... and its attitude this close to the target attitude")
    rest_speed_m_per_s: float = key(0.01, unit="m/s", gt=0.0, models=True,
                                    doc="planar: at rest at the end below this speed of the passive body")
    rest_rate_deg_per_s: float = key(0.1, unit="deg/s", gt=0.0, models=True,
                                     doc="planar: ... and below this turn rate")


class CostSection(Section):
    SECTION = "cost"
    DOC = "weights of L and phi (SPEC 4, eq. 19-20)"
    Q: NonNegVec = key(unit="-", length="nx", doc="diagonal of the state weight Q")
    R: PosVec = key((1.0, 1.0), unit="1/N^2", length="nu",
                    doc="input weights r1, r2 (R must be positive definite: H_uu is inverted)")
    r_dummy: NonNegVec = key((0.0, 0.0), unit="1/N^2", length="nu", doc="dummy-input weights r3, r4")
    g1: float = key(unit="1/N", ge=0.0, doc="linear dummy-input weight g1 (inside the 1/2)")
    w_gap: float | None = key(None, unit="1/m^2", ge=0.0, models=True, doc="gap-keeping weight")
    S_f: NonNegVec | None = key(None, unit="-", length="nx", fill=0.0,
                                doc="diagonal of the terminal weight S_f (default zeros: phi = 0)")
    input_mode: Literal["pair", "signed"] = key(
        "pair", doc="pair = the paper's two thruster inputs; signed = one signed force mapped onto "
                    "the thruster pair (never both on)")
    w_opposing: float = key(0.0, unit="1/N^2", ge=0.0,
                            doc="weight of -u1*u2 (opposing thrust at once); 0 = paper")
    w_fuel: float = key(0.0, unit="1/N", ge=0.0,
                        doc="weight of sum sqrt(u^2 + eps^2) - eps (smooth |u|, fuel); 0 = paper")
    fuel_eps_N: float = key(1.0, unit="N", gt=0.0, doc="smoothing eps of the fuel term")
    v_cruise_m_per_s: float = key(
        0.0, unit="m/s", ge=0.0,
        doc="cruise speed vc: velocity errors become vel - vc tanh(e / (vc tau)), e = distance "
            "to go of each body (speed-limited reference); 0 = paper")
    cruise_tau_s: float = key(5.0, unit="s", gt=0.0,
                              doc="time constant tau of the arrival (v_ref ~ e / tau near the target)")
    huber_m: float = key(0.0, unit="m", ge=0.0,
                         doc="pseudo-Huber width d: position errors e^2 become 2 d (sqrt(d^2 + e^2) - d) "
                             "(bounded far-away pull); 0 = paper")


class BoundsSection(Section):
    SECTION = "bounds"
    DOC = "input box of eq. 21"
    u_min_N: Vec = key((0.0, -50.0), unit="N", length="nu", doc="lower input bounds")
    u_max_N: Vec = key((50.0, 0.0), unit="N", length="nu", doc="upper input bounds")


class SolverSection(Section):
    SECTION = "solver"
    DOC = "C/GMRES settings (SPEC 5)"
    kind: Literal["cgmres", "ipopt"] = key(
        "cgmres", doc='controller: "cgmres" (C/GMRES) or "ipopt" (exact NMPC baseline, CasADi + IPOPT)')
    N: int = key(50, ge=1, le=100_000, doc="horizon steps")
    kmax: int = key(5, ge=1, le=10_000, doc="maximum GMRES iterations per update")
    zeta: Zeta = key("1/dt", unit="1/s", doc='continuation gain; "1/dt" = 1 / simulation.dt_s')
    h: float = key(1e-6, unit="-", gt=0.0, lt=1.0, doc="forward-difference step")
    shooting: Literal["single", "multiple"] = key("single", doc="shooting variant")
    derivatives: Literal["fd", "exact"] = key(
        "fd", doc="Jacobian-vector products: forward differences or exact directional derivatives")
    input_timing: Literal["current", "advanced"] = key(
        "current", doc='input held over [t, t + dt): "current" = u_0 of U(t) before the update\'s advance '
                       '(Ohtsuka, autogenu), "advanced" = u_0 of U(t + dt)')
    newton_tol: float = key(1e-10, unit="-", gt=0.0,
                            doc="tolerance of the zero-horizon Newton initialisation")
    newton_maxiter: int = key(50, ge=1, doc="iterations of the initial Newton solve")


class HorizonSection(Section):
    SECTION = "horizon"
    DOC = "horizon law"
    T_f_s: float = key(3.0, unit="s", gt=0.0, doc="final horizon length T_f")
    alpha_per_s: float = key(1.0, unit="1/s", ge=0.0,
                             doc="growth rate: T(t) = T_f (1 - exp(-alpha t)); 0 = fixed horizon T_f")


class ActuatorSection(Section):
    SECTION = "actuator"
    DOC = "what turns u_mpc into forces (SPEC 3)"
    kind: Literal["onoff", "ideal", "schmitt", "pwpf", "pwm", "sigma_delta"] = key(
        "onoff", doc="onoff = ON-OFF thrusters with deadband (eq. 4-5), ideal = u_mpc applied (planar models: clipped to bounds.u_min_N .. u_max_N), "
                     "schmitt = hysteresis, pwpf = pulse-width pulse-frequency, pwm = pulse width, "
                     "sigma_delta = impulse-matching pulses (the delivered impulse within one pulse of the "
                     "commanded one; no dead zone)")
    u_max_N: float = key(50.0, unit="N", gt=0.0, doc="thrust of one ON thruster")
    deadband_N: float = key(5.0, unit="N", ge=0.0,
                            doc="trigger level f_t (onoff; the switch-on level of schmitt)")
    off_N: float = key(2.5, unit="N", ge=0.0, doc="schmitt: switch-off level (<= deadband_N)")
    pwpf_gain: float = key(4.5, unit="-", gt=0.0, doc="pwpf: filter gain K_m")
    pwpf_tau_s: float = key(2.0, unit="s", gt=0.0, doc="pwpf: filter time constant")
    pwpf_on: float = key(0.45, unit="-", ge=0.0, doc="pwpf: switch-on level (fraction of u_max)")
    pwpf_off: float = key(0.15, unit="-", ge=0.0,
                          doc="pwpf: switch-off level (fraction of u_max, < pwpf_on)")
    pwm_slots: int = key(10, ge=1, le=10_000, doc="pwm: valve slots per sampling period")
    sigma_delta_slots: int = key(1, ge=1, le=10_000,
                                 doc="sigma_delta: valve slots per sampling period (one pulse = u_max_N * dt_s / slots)")
    sigma_delta_threshold: float = key(0.5, unit="-", gt=0.0, le=1.0,
                                       doc="sigma_delta: owed impulse that fires a slot, as a fraction of one pulse")
    min_on_s: float = key(0.0, unit="s", ge=0.0, doc="minimum on-time (impulse bit / u_max)")
    min_off_s: float = key(0.0, unit="s", ge=0.0, doc="minimum off-time")
    isp_s: float = key(220.0, unit="s", gt=0.0,
                       doc="specific impulse, for propellant_kg = impulse / (Isp g0)")


class PlantSection(Section):
    SECTION = "plant"
    DOC = "simulated plant (inputs held over each sample)"
    kind: Literal["rk4", "mujoco"] = key(
        "rk4", doc="rk4 = the model's own dynamics kernel integrated with RK4; mujoco = the same bodies, "
                   "joints, grasps, actuators and orbit terms built as a MuJoCo model and stepped by MuJoCo's "
                   "RK4 (multibody models only; pip install 'spacempc[mujoco]')")
    substeps: int = key(1, ge=1, doc="integrator steps per actuator sub-interval (RK4 steps; mujoco: the "
                                     "time step is the sub-interval / substeps)")


class SimulationSection(Section):
    SECTION = "simulation"
    DOC = "closed loop"
    dt_s: float = key(0.01, unit="s", gt=0.0, doc="sampling period T_s (controller and plant)")
    duration_s: float = key(unit="s", gt=0.0, doc="simulated time")
    record_every: int = key(1, ge=1, doc="keep every k-th sample in the result (trajectory.csv, figures); "
                                         "the metrics still see every sample (medians: the kept ones)")
    memory_limit_MB: float = key(0.0, unit="MB", ge=0.0, doc="refuse a run whose estimated memory exceeds "
                                                             "this; 0 = half the memory available at start")


class SupervisorSection(Section):
    """The [supervisor] section (see :class:`spacempc.solver.supervisor.Supervisor`)."""

    SECTION = "supervisor"
    DOC = "solver health checks and fallback (spacempc.solver.supervisor)"
    enabled: bool = key(True, doc="wrap the controller in spacempc.solver.supervisor.Supervisor")
    policy: Literal["off", "hold"] = key(
        "off", doc="command on a failed update: off = thrusters off, hold = last good input")
    residual_limit: float = key(1e6, unit="-", gt=0.0, doc="||F|| above this is a failure")
    value_limit: float = key(1e9, unit="-", gt=0.0, doc="|u|, |U| or |lambda| above this is a failure")
    hold_max_samples: int = key(100, ge=0, le=10**9,
                                doc="policy hold: failed updates holding the last input before switching off")
    check_costates: bool = key(True, doc="also check the costates every update")
    reinit: bool = key(True, doc="re-initialise (zero-horizon Newton) at the current state after a failure")
    reinit_solve: bool = key(
        True, doc="after the zero-horizon Newton of a re-initialisation, also converge the full horizon "
                  "(Newton-GMRES on N stages; minutes on a 13-DOF model); false: continue from the "
                  "zero-horizon solution at every stage")
    check_curvature: bool = key(
        True, doc="a spurious branch (most of the horizon at a maximum in a dummy input) is a failure")
    curvature_patience: int = key(20, ge=1, le=10**9,
                                  doc="consecutive updates on a spurious branch before that counts as a failure")
    curvature_fraction: float = key(
        0.5, unit="-", gt=0.0, le=1.0,
        doc="fraction of the horizon at a maximum in a dummy input that makes a spurious branch")


class FaultsSection(Section):
    """The [faults] section (see :mod:`spacempc.sim.faults`); the defaults inject nothing."""

    SECTION = "faults"
    DOC = "faults injected in the plant, not in the controller's model (spacempc.sim.faults)"
    stuck: Literal["none", "off", "on"] = key(
        "none", doc="thruster stuck_index stuck off (0 N) or on (full thrust) from stuck_from_s")
    stuck_index: int = key(0, ge=0, doc="0-based thruster of the stuck fault (0: u1)")
    stuck_from_s: float = key(0.0, unit="s", ge=0.0, doc="time the thruster gets stuck")
    thrust_scale: NonNegVec | None = key(None, unit="-", fill=1.0, length="nu",
                                         doc="plant thrust / commanded thrust per thruster (0.9 = 10 % weak)")
    mass_scale: PosVec | None = key(None, unit="-", fill=1.0, length="nbodies", doc="plant masses / model masses per body")
    inertia_scale: PosVec | None = key(None, unit="-", fill=1.0, length="nbodies", models=True,
                                       doc="plant inertias / model inertias per body (planar models)")
    stiffness_scale: NonNegVec | None = key(None, unit="-", fill=1.0, length="nlinks", models=True,
                                            doc="plant / model link stiffness")
    damping_scale: NonNegVec | None = key(None, unit="-", fill=1.0, length="nlinks", models=True,
                                          doc="plant / model link damping")
    noise_std: NonNegVec | None = key(None, unit="m, m/s", fill=0.0, length="nx",
                                      doc="standard deviation of additive Gaussian measurement noise per state")
    noise_seed: int = key(0, ge=0, le=2**63 - 1, doc="seed of the measurement noise")
    measurement_delay_samples: int = key(0, ge=0, le=100_000,
                                         doc="the controller sees the state of this many samples ago")
    actuation_delay_samples: int = key(0, ge=0, le=100_000,
                                       doc="forces act this many samples after they are commanded")

    @property
    def active(self) -> bool:
        """True if any fault changes the plant or the measurement."""
        def ones(v):
            return v is None or all(e == 1.0 for e in v)

        return (self.stuck != "none" or not ones(self.thrust_scale) or not ones(self.mass_scale)
                or not ones(self.inertia_scale)
                or not ones(self.stiffness_scale) or not ones(self.damping_scale)
                or any(e != 0.0 for e in (self.noise_std or ())) or self.measurement_delay_samples > 0
                or self.actuation_delay_samples > 0)
