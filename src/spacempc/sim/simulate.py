"""The closed loop: controller -> actuator -> plant, recorded sample by sample.

Numerics only: this module never imports matplotlib and never touches files.
"""

from __future__ import annotations

import math
import time

import numpy as np

from spacempc.protocols import Actuator, Controller, HasEvents, Measuring, Plant, Resettable, require
from spacempc.sim.result import Result

__all__ = ["simulate"]


def _names(objs, attr: str, n: int, default):
    for o in objs:
        v = getattr(o, attr, None)
        if v is not None and len(v) == n:
            return [str(s) for s in v]
    return default


def _stat(stats, name: str, default):
    if stats is None:
        return default
    if isinstance(stats, dict):
        v = stats.get(name, default)
    else:
        v = getattr(stats, name, default)
    return default if v is None else v


def simulate(controller, plant, actuator, x0, duration_s: float, t0: float = 0.0, x_target=None,
             meta: dict | None = None, stop_on_failure: bool = True, *, initialise: bool = True,
             z0=None, init_solve: bool | None = None) -> Result:
    """Run the closed loop for ``duration_s`` seconds and record every sample.

    The sample time is ``controller.dt``. The loop first calls ``actuator.reset()`` and, unless
    ``initialise=False``, ``controller.init(t0, x0, z0=z0, solve=init_solve)`` (``z0`` and
    ``solve`` are passed only when given), then for each sample ``k = 0 .. n-1`` with
    ``t_k = t0 + k dt``:

    0. (once) ``plant.reset()`` if the plant has one (clears fault memories such as delay lines
       and noise generators, :mod:`spacempc.sim.faults`);
    1. ``y = plant.measure(t_k, x_k)`` if the plant has ``measure`` (sensor hook), else ``x_k``;
    2. ``u_mpc = controller.update(t_k, y)``, then ``controller.stats`` is read
       (``residual``, ``iterations``, ``update_time_s``; missing ones are recorded as NaN / -1 /
       the wall time measured here; ``status`` goes to ``result.status``, "unknown" if absent);
    3. ``profile = actuator.apply(t_k, u_mpc, dt)``;
    4. ``x_{k+1} = plant.step(t_k, x_k, profile, dt)``.

    ``n = round(duration_s / dt)`` samples are recorded, each with the state at its *start*;
    the state at ``t0 + n dt`` is ``result.x_final``.

    Parameters
    ----------
    controller : spacempc.protocols.Controller
        ``init(t, x)``, ``update(t, x) -> (nu,)``, ``stats``, ``nx``, ``nu``, ``dt`` (s),
        e.g. :class:`spacempc.solver.CGMRES`.
    plant : spacempc.protocols.Plant
        ``step(t, x, profile, dt) -> x_next`` (e.g. :class:`spacempc.sim.plant.RK4Plant`).
    actuator : spacempc.protocols.Actuator
        Maps ``u_mpc`` to the applied force profile.
    x0 : array_like, shape (nx,)
        Initial state.
    duration_s : float
        Simulated time (s), at least one sample.
    t0 : float, default 0.0
        Start time (s).
    x_target : array_like, shape (nx,), optional
        Target state, stored in ``result.meta["x_target"]`` (used by metrics and plots).
    meta : dict, optional
        Copied into ``result.meta`` (scenario name, settings, ...). ``simulate`` adds ``t0``,
        ``duration_s``, ``n_requested``, ``completed``, ``status``, ``x_target``, and (unless
        given) ``controller``, ``actuator``, ``plant`` descriptions and the actuator's
        ``deadband_N`` if it has one.
    initialise : bool, default True
        Initialise the controller at ``(t0, x0)`` first. ``False`` runs the controller as it is:
        set its initial guess yourself beforehand (``controller.init(t0, x0, z0=..., solve=...)``
        or :meth:`spacempc.solver.CGMRES.set_solution`); a controller that reports
        ``initialised = False`` is refused.
    z0 : array_like, shape (nuc,), optional
        Starting stage ``(u, v, mu)`` of the controller's zero-horizon Newton initialisation
        (default: the controller's own, the box centres).
    init_solve : bool, optional
        Also converge the full-horizon problem at ``(t0, x0)`` in ``init`` (default: the
        controller's own choice; CGMRES solves only when the horizon is not zero at ``t0``).
    stop_on_failure : bool, default True
        If the controller returns a non-finite input or the plant state becomes non-finite, stop
        and return the samples so far with ``meta["completed"] = False`` and ``meta["status"]``
        saying why; ``meta["solver_status_counts"]`` counts ``controller.stats.status`` values
        when the controller reports them (a non-finite input is not recorded; ``x_final`` is the last finite state; a
        non-finite plant state is kept as ``x_final``). If False, raise FloatingPointError.

    Returns
    -------
    spacempc.sim.result.Result

    Raises
    ------
    ValueError
        For a bad ``x0``, ``duration_s``, ``t0`` or inconsistent sizes/sample times.

    Examples
    --------
    >>> result = simulate(ctrl, RK4Plant(problem), OnOffDeadband(), x0=[0.0, 0.0],
    ...                   duration_s=30.0, x_target=[25.0, 0.0])          # doctest: +SKIP
    >>> result.metrics()["final_error_m"]                                 # doctest: +SKIP
    """
    require(controller, Controller, "controller")
    require(plant, Plant, "plant")
    require(actuator, Actuator, "actuator")
    dt = float(controller.dt)
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"controller: expected an attribute dt > 0 (sampling period, s), got {dt!r}")
    try:
        duration_s = float(duration_s)
        t0 = float(t0)
    except (TypeError, ValueError):
        raise ValueError(f"duration_s, t0: expected numbers (s), got {duration_s!r}, {t0!r}") from None
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"duration_s: expected a finite duration > 0 s, got {duration_s!r}")
    if not math.isfinite(t0):
        raise ValueError(f"t0: expected a finite start time (s), got {t0!r}")
    n = int(round(duration_s / dt))
    if n < 1:
        raise ValueError(f"duration_s: expected at least one sample of dt = {dt} s, got {duration_s} s")
    x = np.array(x0, dtype=float, copy=True)
    nx = int(controller.nx)
    if x.shape != (nx,):
        raise ValueError(f"x0: expected a state of shape ({nx},), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"x0: expected finite values, got {x!r}")
    if plant.nx != nx:
        raise ValueError(f"plant: expected nx = {nx} like the controller, got {plant.nx}")
    nu = int(controller.nu)
    if nu < 1:
        raise ValueError(f"controller: expected an attribute nu >= 1, got {nu!r}")
    if plant.nu != nu:
        raise ValueError(f"plant: expected nu = {nu} like the controller, got {plant.nu}")
    if x_target is not None:
        x_target = np.asarray(x_target, dtype=float)
        if x_target.shape != (nx,):
            raise ValueError(f"x_target: expected shape ({nx},), got {x_target.shape}")

    ts = t0 + dt * np.arange(n)
    X = np.full((n, nx), np.nan)
    U_mpc = np.full((n, nu), np.nan)
    U = np.full((n, nu), np.nan)
    res = np.full(n, np.nan)
    its = np.full(n, -1, dtype=int)
    upd = np.full(n, np.nan)
    sts = np.full(n, "unknown", dtype=object)
    profiles: list[np.ndarray] = []
    measure = plant.measure if isinstance(plant, Measuring) else None
    status, completed = "ok", True
    status_counts: dict[str, int] = {}

    if isinstance(actuator, Resettable):
        actuator.reset()
    if isinstance(plant, Resettable):
        plant.reset()  # fault memories: delay lines, noise generators
    if initialise:
        kwargs = {}
        if z0 is not None:
            kwargs["z0"] = z0
        if init_solve is not None:
            kwargs["solve"] = bool(init_solve)
        controller.init(t0, x.copy(), **kwargs)
    elif getattr(controller, "initialised", True) is False:
        raise ValueError("controller: initialise=False needs an initialised controller "
                         "(call controller.init(t0, x0, ...) or controller.set_solution(...) first)")
    k_done = 0
    for k in range(n):
        t = ts[k]
        X[k] = x
        y = measure(t, x) if measure is not None else x.copy()
        w0 = time.perf_counter()
        u_mpc = np.asarray(controller.update(t, y), dtype=float).reshape(-1)
        wall = time.perf_counter() - w0
        if u_mpc.shape != (nu,):
            raise ValueError(f"controller.update: expected an input of shape ({nu},), got {u_mpc.shape}")
        if not np.all(np.isfinite(u_mpc)):
            status, completed = f"non-finite controller input at t = {t:.6g} s: {u_mpc.tolist()}", False
            if not stop_on_failure:
                raise FloatingPointError(status)
            break
        stats = getattr(controller, "stats", None)
        U_mpc[k] = u_mpc
        res[k] = float(_stat(stats, "residual", np.nan))
        its[k] = int(_stat(stats, "iterations", -1))
        upd[k] = float(_stat(stats, "update_time_s", wall))
        st = _stat(stats, "status", None)
        if st is not None:
            status_counts[str(st)] = status_counts.get(str(st), 0) + 1
            sts[k] = str(st)
        profile = np.asarray(actuator.apply(t, u_mpc, dt), dtype=float).reshape(-1, nu)
        profiles.append(profile)
        U[k] = profile.mean(axis=0)
        x = np.asarray(plant.step(t, x, profile, dt), dtype=float)
        k_done = k + 1
        if not np.all(np.isfinite(x)):
            status, completed = f"non-finite plant state at t = {t + dt:.6g} s", False
            if not stop_on_failure:
                raise FloatingPointError(status)
            break

    sl = slice(0, k_done)
    info = dict(meta or {})
    info.setdefault("controller", type(controller).__name__)
    info.setdefault("actuator", repr(actuator))
    info.setdefault("plant", repr(plant))
    deadband = getattr(actuator, "deadband", None)
    if deadband is not None:
        info.setdefault("deadband_N", np.asarray(deadband, dtype=float).tolist())
    info.update({"t0": t0, "duration_s": duration_s, "n_requested": n, "completed": completed,
                 "status": status})
    if status_counts:
        info["solver_status_counts"] = status_counts
    events = controller.events if isinstance(controller, HasEvents) else None  # the Supervisor
    if isinstance(events, list) and events:
        info["solver_events"] = [list(e) for e in events[:50]]
        info["solver_events_total"] = len(events)
    if x_target is not None:
        info["x_target"] = x_target.tolist()
    state_names = _names((controller, plant), "state_names", nx, None)
    input_names = _names((controller, plant), "input_names", nu, None)
    state_units = _names((controller, plant, getattr(plant, "problem", None)), "state_units", nx, None)
    input_units = _names((controller, plant, getattr(plant, "problem", None)), "input_units", nu, None)
    u_profile = np.vstack(profiles) if profiles else np.empty((0, nu))
    return Result(t=ts[sl], x=X[sl], u_mpc=U_mpc[sl], u=U[sl], u_profile=u_profile, residual=res[sl],
                  iterations=its[sl], update_time_s=upd[sl], state_names=state_names,
                  input_names=input_names, state_units=state_units, input_units=input_units, dt=dt,
                  x_final=x, meta=info, status=sts[sl])
