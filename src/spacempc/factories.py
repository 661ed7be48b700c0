"""From a validated :class:`~spacempc.config.Scenario` to the objects of one closed loop: the
OCP, the controller (with its supervisor), the actuator, the plant (with its faults) and the
metrics' objective. Nothing here reads TOML or tests a model's name: the model's
:class:`~spacempc.models.ModelSpec` says how to build it.

    >>> from spacempc import config, factories
    >>> built = factories.build(config.load("direct"))       # doctest: +SKIP
    >>> result = built.simulate()                            # doctest: +SKIP
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from spacempc.config.errors import ScenarioError
from spacempc.config.scenario import Scenario

__all__ = ["Built", "build", "build_ocp", "build_controller", "build_settings", "build_horizon",
           "build_actuator", "build_plant", "build_supervisor", "build_faults", "build_task"]


@dataclass(frozen=True)
class Built:
    """Everything one closed-loop run needs, built from a :class:`Scenario` by :func:`build`."""

    scenario: Scenario
    ocp: Any  # spacempc.ocp.OCP
    controller: Any  # spacempc.protocols.Controller
    plant: Any  # spacempc.protocols.Plant
    actuator: Any  # spacempc.protocols.Actuator
    x0: Any  # (nx,) float64
    x_target: Any  # (nx,) float64
    duration_s: float
    dt_s: float
    task: Any  # spacempc.sim.metrics.Objective: what the metrics measure

    @property
    def meta(self) -> dict[str, Any]:
        """Copied into ``result.meta`` by :meth:`simulate`."""
        s = self.scenario
        meta = {"scenario": s.name, "model": s.model.kind, "description": s.scenario.description}
        if s.task.gap_m is not None:
            meta["nominal_gap_m"] = s.task.gap_m
        meta["isp_s"] = s.actuator.isp_s
        if s.spec.planar:  # what the planar figures draw (sizes, lengths)
            meta["model_values"] = {k: (list(v) if isinstance(v, tuple) else v)
                                    for k, v in s.model.model_dump().items()}
        return meta

    def simulate(self):
        """Run the closed loop once and return the :class:`~spacempc.sim.result.Result`."""
        from spacempc.sim.simulate import simulate

        check_memory(self.scenario, substeps=int(getattr(self.actuator, "substeps", 1) or 1))
        every = self.scenario.simulation.record_every
        result = simulate(
            self.controller, self.plant, self.actuator, self.x0.copy(), self.duration_s,
            x_target=self.x_target.copy(), meta=self.meta, record_every=every,
            objective=self.task if every > 1 else None,
        )
        spec = self.scenario.spec
        if spec.planar:  # columns named after the coordinates with their units, and each actuator
            result.state_names = list(spec.state_names)
            result.input_names = list(spec.input_names)
        if every == 1:
            result.meta.update(monitored(self.ocp, result))
        return result

    def prediction_check(self):
        """The horizon's Euler step ``T_f / N`` against the model's modes at ``x0``
        (:func:`spacempc.solver.discretisation.check_controller`; :func:`simulate` records it
        in the metrics), or ``None`` for a controller without a compiled problem and a horizon."""
        from spacempc.solver.discretisation import check_controller

        return check_controller(self.controller, self.x0)


def monitored(ocp, result) -> dict:
    """What the metrics read from the OCP over a run (every sample, nominal parameters):
    ``max_constraint_violation`` (largest general-inequality value ``g(x, u, p)``, 0 when
    ``g <= 0`` throughout; in the inequality's own units) when the OCP has inequalities (slack
    form or barriers), and the
    maxima of the model's ``ocp.monitors`` expressions (e.g. ``grasp_force_N``: key
    ``max_grasp_force_N``), plus ``max_joint_torque_Nm`` over the inputs named ``tau_joint*``."""
    import numpy as np
    import sympy as sp

    out: dict = {}
    n = result.n
    if not n:
        return out
    xs = [result.x[:, i] for i in range(result.nx)]
    us = [result.u[:, i] for i in range(result.nu)]
    p = [float(v) for v in ocp.param_defaults]
    ineq = list(getattr(ocp, "all_inequalities", None) or getattr(ocp, "inequalities", []) or [])
    if ineq:
        f = sp.lambdify([ocp.x, ocp.u, ocp.p], [q.g for q in ineq], "numpy")
        g = np.array([np.broadcast_to(np.asarray(v, dtype=float), (n,)) for v in f(xs, us, p)])
        out["max_constraint_violation"] = max(0.0, float(np.nanmax(g))) if np.isfinite(g).any() else None
    for name, exprs in (getattr(ocp, "monitors", None) or {}).items():
        f = sp.lambdify([ocp.x, ocp.p], list(exprs), "numpy")
        v = np.array([np.broadcast_to(np.asarray(e, dtype=float), (n,)) for e in f(xs, p)])
        out[f"max_{name}"] = float(np.nanmax(np.abs(v))) if np.isfinite(v).any() else None
    joints = [i for i, nm in enumerate(result.input_names) if nm.startswith("tau_joint")]
    if joints:
        out["max_joint_torque_Nm"] = float(np.max(np.abs(result.u_profile[:, joints])))
    return out


#: Bytes one recorded sample costs through the run and its saving (arrays of the result, the
#: table and the CSV text written from it), per float of the sample: measured ~2.6x for a 30 s
#: direct run (issue 9); 4x keeps a margin.
_BYTES_PER_FLOAT = 8 * 4


def memory_estimate(scenario: Scenario, substeps: int = 1) -> tuple[int, int]:
    """``(recorded samples, bytes)`` a run of ``scenario`` needs (its result and its saving)."""
    sim = scenario.simulation
    n = int(round(sim.duration_s / sim.dt_s))
    kept = -(-n // sim.record_every)
    spec = scenario.spec
    floats = 5 + spec.nx + spec.nu * (2 + substeps)  # t, x, u_mpc, u, u_profile, residual, its, time, status
    buffer = min(n, 65536) if sim.record_every > 1 else 0
    return kept, kept * floats * _BYTES_PER_FLOAT + buffer * floats * 8  # the buffer: arrays only


def available_memory_bytes() -> int | None:
    """MemAvailable of /proc/meminfo (bytes), or None where unknown."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        import psutil

        return int(psutil.virtual_memory().available)
    except Exception:  # pragma: no cover - no psutil and no /proc
        return None


def check_memory(scenario: Scenario, substeps: int = 1) -> int:
    """Refuse (one-line :class:`ScenarioError`) a run whose :func:`memory_estimate` exceeds
    ``simulation.memory_limit_MB`` (0: half the available memory). Returns the estimate (bytes)."""
    from spacempc.config.errors import ScenarioError

    sim = scenario.simulation
    kept, need = memory_estimate(scenario, substeps)
    if sim.memory_limit_MB > 0:
        limit, what = sim.memory_limit_MB * 1e6, f"simulation.memory_limit_MB = {sim.memory_limit_MB:g}"
    else:
        avail = available_memory_bytes()
        if avail is None:
            return need
        limit, what = 0.5 * avail, f"half the {avail / 1e9:.3g} GB available"
    if need > limit:
        n = int(round(sim.duration_s / sim.dt_s))
        raise ScenarioError(
            f"the run needs about {need / 1e6:.4g} MB ({n:.4g} samples of dt_s = {sim.dt_s:g} s over "
            f"duration_s = {sim.duration_s:g} s, {kept:.4g} kept), more than {what}: lower "
            f"simulation.duration_s, raise simulation.dt_s, keep fewer samples with "
            f"simulation.record_every (now {sim.record_every}) or raise simulation.memory_limit_MB",
            key="simulation.duration_s")
    return need


def _needs_own_plant_model(s: Scenario) -> bool:
    """The controller's OCP differs from the plant's (a remedy term or the signed input)."""
    c = s.cost
    if s.spec.planar:  # the cost terms never change a planar model's inputs or dynamics: one OCP
        return False
    return bool(c.input_mode == "signed" or c.w_opposing or c.w_fuel or c.v_cruise_m_per_s or c.huber_m)


def build_ocp(scenario: Scenario, *, plant: bool = False):
    """The symbolic :class:`~spacempc.ocp.OCP` of the scenario's model and cost (``plant``: the
    paper's two-thruster model without remedy terms, what the simulated plant integrates)."""
    s = scenario
    remedies = {} if plant else dict(
        w_opposing=s.cost.w_opposing, w_fuel=s.cost.w_fuel, fuel_eps_N=s.cost.fuel_eps_N,
        v_cruise=s.cost.v_cruise_m_per_s, cruise_tau_s=s.cost.cruise_tau_s, huber_m=s.cost.huber_m,
        signed_input=s.cost.input_mode == "signed")
    kwargs = dict(
        Q=s.cost.Q, R=s.cost.R, r_dummy=s.cost.r_dummy, g1=s.cost.g1, u_min=s.bounds.u_min_N,
        u_max=s.bounds.u_max_N, x_target=s.task.x_target, S_f=s.cost.S_f, **remedies,
    )
    spec = s.spec
    kwargs.update(s.model.builder_kwargs())
    kwargs.update({arg: s.value(dotted) for arg, dotted in spec.shared_kwargs.items()})
    try:
        return spec.builder(**kwargs)
    except ScenarioError:
        raise
    except (ValueError, TypeError) as e:
        raise ScenarioError(f"the {s.model.kind!r} model rejected the scenario: {e}",
                            key="model", source=s.source) from e


def build_settings(scenario: Scenario):
    """:class:`~spacempc.settings.SolverSettings` from the [solver] and [simulation] sections."""
    from spacempc.settings import SolverSettings

    s = scenario.solver
    return SolverSettings(
        dt=scenario.simulation.dt_s, N=s.N, kmax=s.kmax,
        zeta=None if isinstance(s.zeta, str) else s.zeta,  # None: 1/dt
        h=s.h, newton_tol=s.newton_tol, newton_maxiter=s.newton_maxiter, shooting=s.shooting,
        derivatives=s.derivatives, input_timing=s.input_timing,
    )


def build_horizon(scenario: Scenario):
    """:class:`~spacempc.horizon.Horizon` from the [horizon] section."""
    from spacempc.horizon import Horizon

    return Horizon(scenario.horizon.T_f_s, scenario.horizon.alpha_per_s)


def _controller_class(scenario: Scenario):
    if scenario.solver.kind == "ipopt":
        try:
            from spacempc.solver.ipopt import IpoptNMPC
        except ImportError as e:
            raise ScenarioError(str(e), key="solver.kind", source=scenario.source_of("solver.kind")) from e
        return IpoptNMPC
    from spacempc.solver import CGMRES

    return CGMRES


def build_controller(scenario: Scenario, ocp=None):
    """The controller named by ``solver.kind`` (``cgmres``: :class:`~spacempc.solver.CGMRES`;
    ``ipopt``: :class:`~spacempc.solver.ipopt.IpoptNMPC`, the exact NMPC of the same OCP),
    wrapped in a :class:`~spacempc.solver.supervisor.Supervisor` when ``supervisor.enabled``."""
    ocp = build_ocp(scenario) if ocp is None else ocp
    solver_cls = _controller_class(scenario)
    # pass the OCP's own parameter values: compiled kernels are shared by problems of the same
    # structure, whose default values may differ (e.g. two fuel weights)
    params = (dict(zip(ocp.param_names, [float(v) for v in ocp.param_defaults]))
              if hasattr(ocp, "param_defaults") else None)
    try:
        ctrl = build_supervisor(scenario, solver_cls(ocp, build_horizon(scenario),
                                                     build_settings(scenario), params=params))
    except NotImplementedError as e:
        key = "solver.shooting" if scenario.solver.shooting != "single" else "solver.derivatives"
        raise ScenarioError(f"not available yet: {e}", key=key, source=scenario.source_of(key)) from e
    if scenario.cost.input_mode == "signed":
        from spacempc.sim.actuators import SignedToPair

        ctrl = SignedToPair(ctrl)
    return ctrl


def build_supervisor(scenario: Scenario, controller):
    """``controller`` wrapped in a :class:`~spacempc.solver.supervisor.Supervisor` configured by
    the [supervisor] section, or ``controller`` itself when ``supervisor.enabled = false``."""
    v = scenario.supervisor
    if not v.enabled:
        return controller
    from spacempc.solver.supervisor import Supervisor

    return Supervisor(controller, policy=v.policy, residual_limit=v.residual_limit,
                      value_limit=v.value_limit, hold_max_samples=v.hold_max_samples,
                      check_costates=v.check_costates, reinit=v.reinit, reinit_solve=v.reinit_solve,
                      check_curvature=v.check_curvature, curvature_patience=v.curvature_patience,
                      curvature_fraction=v.curvature_fraction)


def build_faults(scenario: Scenario) -> list:
    """The :mod:`spacempc.sim.faults` objects of the [faults] section, in the order the plant applies
    them: actuation delay, thrust error, stuck thruster (inputs); measurement delay, then noise
    (measurements); parameter mismatch. Empty when nothing is injected."""
    from spacempc.sim import faults as fl

    f = scenario.faults
    out: list = []
    if f.actuation_delay_samples:
        out.append(fl.ActuationDelay(f.actuation_delay_samples))
    if any(e != 1.0 for e in f.thrust_scale):
        out.append(fl.ThrustError(f.thrust_scale))
    if f.stuck != "none":
        i = f.stuck_index
        sign = 1.0 if scenario.bounds.u_max_N[i] > 0 else -1.0  # the thruster's push direction
        out.append(fl.StuckThruster(i, f.stuck, t_from_s=f.stuck_from_s,
                                    on_force_N=sign * scenario.actuator.u_max_N))
    if f.measurement_delay_samples:
        out.append(fl.MeasurementDelay(f.measurement_delay_samples))
    if any(e != 0.0 for e in f.noise_std):
        out.append(fl.MeasurementNoise(f.noise_std, seed=f.noise_seed))
    scale: dict[str, float] = {}
    for key, names in scenario.spec.fault_params.items():  # the model's parameters per scale key
        for n, v in zip(names, getattr(f, key) or ()):
            if v != 1.0:
                scale.update({m: v for m in ((n,) if isinstance(n, str) else n)})
    if scale:
        out.append(fl.ParameterMismatch(scale=scale))
    return out


def build_actuator(scenario: Scenario):
    """The actuator of the [actuator] section: :class:`~spacempc.sim.actuators.OnOffDeadband`
    (eq. 4-5, thruster 1 pushes +x, thruster 2 pushes -x), ``Schmitt``, ``PWPF``, ``PWM``,
    ``SigmaDelta`` or ``Ideal``."""
    from spacempc.sim import actuators

    a = scenario.actuator
    spec = scenario.spec
    if a.kind == "ideal":
        if spec.planar:  # one-way thrusters and bounded motors: never beyond their physical box
            return actuators.Ideal(lower=scenario.bounds.u_min_N, upper=scenario.bounds.u_max_N)
        return actuators.Ideal()
    thr = spec.thruster_inputs
    if thr is not None and len(thr) < spec.nu:  # thrusters modulated, torques applied as commanded
        mod = _modulator(a, (+1,) * len(thr))
        return actuators.Mixed(mod, thr, spec.nu, lower=scenario.bounds.u_min_N,
                               upper=scenario.bounds.u_max_N)
    return _modulator(a, (+1,) * spec.nu if thr is not None else (+1, -1))


def _modulator(a, directions):
    """The modulator of ``actuator.kind`` for thrusters pushing along ``directions``."""
    from spacempc.sim import actuators

    timing = dict(directions=directions, min_on_s=a.min_on_s, min_off_s=a.min_off_s, isp_s=a.isp_s)
    if a.kind == "schmitt":
        return actuators.Schmitt(u_max=a.u_max_N, on_N=a.deadband_N, off_N=a.off_N, **timing)
    if a.kind == "pwpf":
        return actuators.PWPF(u_max=a.u_max_N, gain=a.pwpf_gain, tau_s=a.pwpf_tau_s, on=a.pwpf_on,
                              off=a.pwpf_off, **timing)
    if a.kind == "pwm":
        return actuators.PWM(u_max=a.u_max_N, substeps=a.pwm_slots, **timing)
    if a.kind == "sigma_delta":
        return actuators.SigmaDelta(u_max=a.u_max_N, substeps=a.sigma_delta_slots,
                                    threshold=a.sigma_delta_threshold, **timing)
    return actuators.OnOffDeadband(u_max=a.u_max_N, deadband=a.deadband_N, **timing)


def build_plant(scenario: Scenario, problem=None):
    """The plant of the [plant] section for the scenario's model (``problem``: an OCP or an
    already compiled problem, to share the controller's kernels).

    ``plant.kind = "rk4"``: :class:`~spacempc.sim.plant.RK4Plant` (a
    :class:`~spacempc.sim.faults.FaultyPlant` when the [faults] section injects anything);
    ``"mujoco"``: :class:`~spacempc.multibody.mujoco.MujocoPlant`, the model's
    :class:`~spacempc.multibody.PlanarSystem` (recorded on its OCP by
    :func:`spacempc.multibody.mujoco.attach`) stepped by MuJoCo, with the same faults."""
    from spacempc.sim.plant import RK4Plant

    problem = build_ocp(scenario) if problem is None else problem
    faults = build_faults(scenario)
    kind = getattr(scenario.plant, "kind", "rk4")
    if kind == "mujoco":
        return _mujoco_plant(scenario, problem, faults)
    if faults:
        from spacempc.sim.faults import FaultyPlant

        try:
            return FaultyPlant(problem, faults=faults, substeps=scenario.plant.substeps)
        except (KeyError, ValueError, TypeError) as e:
            raise ScenarioError(f"the plant rejected the faults: {e}", key="faults",
                                source=scenario.source) from e
    return RK4Plant(problem, substeps=scenario.plant.substeps)


def _mujoco_plant(scenario: Scenario, problem, faults):
    """:class:`~spacempc.multibody.mujoco.MujocoPlant` of a multibody model, or a one-line
    :class:`ScenarioError` naming ``plant.kind`` (no MuJoCo, or not a multibody model)."""
    src = scenario.source_of("plant.kind")
    try:
        from spacempc.multibody import mujoco as mbmj

        mbmj.require_mujoco()
    except ImportError as e:
        raise ScenarioError(str(e), key="plant.kind", source=src) from e
    system = mbmj.system_of(problem)
    if system is None:
        raise ScenarioError(
            f"'mujoco' needs a multibody model (one built with spacempc.multibody.PlanarSystem); "
            f"model {scenario.model.kind!r} is not one: use 'rk4'", key="plant.kind", source=src)
    try:
        return mbmj.MujocoPlant(problem, system, substeps=scenario.plant.substeps, faults=faults)
    except (KeyError, ValueError, TypeError) as e:
        raise ScenarioError(f"the MuJoCo plant rejected the scenario: {e}", key="plant.kind", source=src) from e


def build_task(scenario: Scenario):
    """:class:`~spacempc.sim.metrics.Objective` of the metrics: the tracked body's position
    index, target and start, the model's gap pairs, the settling band."""
    from spacempc.sim.metrics import Objective

    s = scenario
    i = s.passive_position_index
    spec = s.spec
    if spec.planar:
        x0, xt = s.task.x0, s.task.x_target
        return Objective(
            passive_index=i, target_m=xt[i], start_m=x0[i], planar=True, target_y_m=xt[i + 1],
            start_y_m=x0[i + 1], target_attitude_rad=xt[i + 2], tolerance_m=s.task.tolerance_m,
            tolerance_deg=s.task.tolerance_deg, rest_speed_mps=s.task.rest_speed_m_per_s,
            rest_rate_deg_s=s.task.rest_rate_deg_per_s, thrusters=spec.thruster_inputs,
            separations=spec.separation_pairs, opposing=(), band=s.task.settle_band)
    return Objective(
        passive_index=i,
        target_m=s.task.x_target[i],
        start_m=s.task.x0[i],
        gaps=s.spec.gap_pairs,
        nominal_gap_m=s.task.gap_m if s.task.gap_m is not None else Objective.nominal_gap_m,
        band=s.task.settle_band,
    )


def build(scenario: Scenario) -> Built:
    """Turn a scenario into its OCP, controller, plant, actuator and metrics objective (nothing
    is run). Raises :class:`ScenarioError` where the library rejects a value validation let
    through."""
    import numpy as np

    if not isinstance(scenario, Scenario):
        raise TypeError(f"build() expects a Scenario, got {type(scenario).__name__}")
    ocp = build_ocp(scenario)
    controller = build_controller(scenario, ocp)
    plant_problem = (build_ocp(scenario, plant=True) if _needs_own_plant_model(scenario)
                     else getattr(controller, "problem", ocp))
    return Built(
        scenario=scenario,
        ocp=ocp,
        controller=controller,
        plant=build_plant(scenario, plant_problem),
        actuator=build_actuator(scenario),
        x0=np.asarray(scenario.task.x0, dtype=np.float64),
        x_target=np.asarray(scenario.task.x_target, dtype=np.float64),
        duration_s=scenario.simulation.duration_s,
        dt_s=scenario.simulation.dt_s,
        task=build_task(scenario),
    )
