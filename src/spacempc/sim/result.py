"""Closed-loop results: time-major histories with names and units, metrics, atomic saving.

A :class:`Result` is what :func:`spacempc.sim.simulate.simulate` returns. Sample ``k`` covers
``[t[k], t[k] + dt)``: ``x[k]`` is the true state at its start, ``u_mpc[k]`` the controller's
continuous input, ``u[k]`` the mean force applied over the sample, and rows
``k*substeps .. (k+1)*substeps - 1`` of ``u_profile`` the forces actually held over its
sub-intervals. The state at the end of the last sample is ``x_final`` (at ``t_final``).

Metrics are computed for a :class:`Task` (which body must go where, and which gaps to keep).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["Result", "Task", "to_jsonable"]


# ------------------------------------------------------------------------------------------------
# Task description for metrics
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Task:
    """What the closed loop must achieve, for :meth:`Result.metrics`.

    Parameters
    ----------
    passive_index : int
        Index in the state vector of the passive body's position (0 for the rigid model's
        ``x1``, 2 for the chain's ``x3``).
    target_m : float or None
        Target position of the passive body (m); ``None``: no position metrics.
    start_m : float, default 0.0
        Start position (m); the move is ``|target_m - start_m|``.
    gaps : sequence of (i, j) or (i, j, nominal_m), default ()
        Position index pairs whose gap ``x[i] - x[j]`` should stay at a nominal value (m);
        a pair without its own nominal uses ``nominal_gap_m``. Empty for a rigid system.
    nominal_gap_m : float, default 1.5
        Nominal gap (m) for pairs given without one.
    band : float, default 0.02
        Settling band as a fraction of the move (2 %).
    velocity_index : int or None
        Index of the passive body's velocity (m/s); ``None``: ``passive_index + 1`` when that is
        a valid index (the paper's position-then-velocity ordering).
    opposing : sequence of (i, j), default ((0, 1),)
        Input index pairs of opposing thrusters, for ``time_both_on_s``. Pairs outside the input
        range are ignored.
    on_threshold_N : float, default 1e-9
        A thruster counts as on when ``|force| > on_threshold_N`` (N).

    Examples
    --------
    >>> rigid = Task(passive_index=0, target_m=25.0)
    >>> chain = Task(passive_index=2, target_m=25.0, gaps=[(0, 2), (2, 4)], nominal_gap_m=1.5)
    """

    passive_index: int = 0
    target_m: float | None = None
    start_m: float = 0.0
    gaps: Sequence = ()
    nominal_gap_m: float = 1.5
    band: float = 0.02
    velocity_index: int | None = None
    opposing: Sequence = ((0, 1),)
    on_threshold_N: float = 1e-9

    def __post_init__(self):
        if isinstance(self.passive_index, bool) or not isinstance(self.passive_index, (int, np.integer)) \
                or self.passive_index < 0:
            raise ValueError(f"passive_index: expected a state index >= 0, got {self.passive_index!r}")
        if self.target_m is not None and not math.isfinite(float(self.target_m)):
            raise ValueError(f"target_m: expected a finite position (m) or None, got {self.target_m!r}")
        if not math.isfinite(float(self.start_m)):
            raise ValueError(f"start_m: expected a finite position (m), got {self.start_m!r}")
        if not (0.0 < float(self.band) < 1.0):
            raise ValueError(f"band: expected a fraction of the move in (0, 1), got {self.band!r}")
        if not (float(self.on_threshold_N) >= 0.0):
            raise ValueError(f"on_threshold_N: expected a force >= 0 N, got {self.on_threshold_N!r}")
        gaps = []
        for g in self.gaps or ():
            g = tuple(g)
            if len(g) not in (2, 3):
                raise ValueError(f"gaps: expected (i, j) or (i, j, nominal_m) entries, got {g!r}")
            nominal = float(g[2]) if len(g) == 3 else float(self.nominal_gap_m)
            gaps.append((int(g[0]), int(g[1]), nominal))
        object.__setattr__(self, "gaps", tuple(gaps))
        object.__setattr__(self, "opposing", tuple(tuple(int(i) for i in pr) for pr in (self.opposing or ())))


def _default_task(result: "Result") -> Task:
    """Infer a task from the result: rigid (nx=2) or chain (nx=6) per the paper's numbering."""
    nx = result.x.shape[1]
    if nx == 6:
        pi, gaps = 2, ((0, 2), (2, 4))
    else:
        pi, gaps = 0, ()
    target = None
    xt = result.meta.get("x_target")
    if xt is not None and len(xt) == nx and xt[pi] is not None:
        target = float(xt[pi])
    x0 = result.x[0, pi] if len(result.t) else 0.0
    nominal = float(result.meta.get("nominal_gap_m", 1.5))
    return Task(passive_index=pi, target_m=target, start_m=float(x0), gaps=gaps, nominal_gap_m=nominal)


# ------------------------------------------------------------------------------------------------
# JSON helpers
# ------------------------------------------------------------------------------------------------
def to_jsonable(obj):
    """Convert numpy scalars/arrays, paths and tuples to JSON types; NaN and +-inf become ``None``.

    Examples
    --------
    >>> to_jsonable({"a": np.float64("nan"), "b": np.arange(2)})
    {'a': None, 'b': [0, 1]}
    """
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if obj is None or isinstance(obj, str):
        return obj
    return str(obj)


def _dump_json(obj, path: Path) -> None:
    text = json.dumps(to_jsonable(obj), indent=2, sort_keys=False, allow_nan=False)
    path.write_text(text + "\n", encoding="utf-8")


def _runs(on: np.ndarray):
    """(start, stop) index pairs of the True runs in a 1-D boolean array."""
    if on.size == 0:
        return np.empty(0, int), np.empty(0, int)
    d = np.diff(np.concatenate(([0], on.astype(np.int8), [0])))
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def _nan_stat(fn, a) -> float | None:
    a = np.asarray(a, dtype=float)
    a = a[np.isfinite(a)]
    return float(fn(a)) if a.size else None


# ------------------------------------------------------------------------------------------------
# Result
# ------------------------------------------------------------------------------------------------
@dataclass
class Result:
    """A closed-loop run, sample by sample (time-major arrays, SI units).

    Attributes
    ----------
    t : numpy.ndarray, shape (n,)
        Start time of each sample (s).
    x : numpy.ndarray, shape (n, nx)
        True state at the start of each sample.
    u_mpc : numpy.ndarray, shape (n, nu)
        Continuous controller input (N).
    u : numpy.ndarray, shape (n, nu)
        Mean force applied over each sample (N), from ``u_profile``.
    u_profile : numpy.ndarray, shape (n * substeps, nu)
        Forces held over each of the ``substeps`` equal sub-intervals of each sample (N).
    residual : numpy.ndarray, shape (n,)
        Optimality residual ``||F||`` after each update (NaN if the controller has none).
    iterations : numpy.ndarray, shape (n,)
        GMRES iterations of each update (-1 if unknown).
    update_time_s : numpy.ndarray, shape (n,)
        Wall time of each controller update (s).
    state_names, input_names, state_units, input_units : list of str
    dt : float
        Sampling period (s).
    x_final : numpy.ndarray, shape (nx,)
        State at ``t_final = t[-1] + dt`` (the end of the last sample).
    meta : dict
        Free-form description (scenario name, ``x_target``, ``status``, ...), saved as JSON.
    status : numpy.ndarray of str, shape (n,)
        Controller status of each update (``"ok"``, ``"degraded"``, ``"failed"``; see
        :class:`spacempc.solver.supervisor.Supervisor`), ``"unknown"`` where the controller
        reports none. Column ``status`` of ``trajectory.csv``.
    """

    t: np.ndarray
    x: np.ndarray
    u_mpc: np.ndarray
    u: np.ndarray
    u_profile: np.ndarray
    residual: np.ndarray
    iterations: np.ndarray
    update_time_s: np.ndarray
    state_names: list
    input_names: list
    state_units: list
    input_units: list
    dt: float
    x_final: np.ndarray | None = None
    meta: dict = field(default_factory=dict)
    status: np.ndarray | None = None

    def __post_init__(self):
        self.t = np.asarray(self.t, dtype=float).reshape(-1)
        n = self.t.size
        self.x = np.asarray(self.x, dtype=float).reshape(n, -1)
        self.u_mpc = np.asarray(self.u_mpc, dtype=float).reshape(n, -1)
        self.u = np.asarray(self.u, dtype=float).reshape(n, -1)
        nu = self.u.shape[1]
        self.u_profile = np.asarray(self.u_profile, dtype=float).reshape(-1, nu)
        self.residual = np.asarray(self.residual, dtype=float).reshape(n)
        self.iterations = np.asarray(self.iterations, dtype=int).reshape(n)
        self.update_time_s = np.asarray(self.update_time_s, dtype=float).reshape(n)
        self.dt = float(self.dt)
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt: expected a sampling period > 0 s, got {self.dt!r}")
        nx = self.x.shape[1]
        if self.u_mpc.shape[1] != nu:
            raise ValueError(f"u_mpc: expected {nu} inputs like u, got {self.u_mpc.shape[1]}")
        if n and self.u_profile.shape[0] % n:
            raise ValueError(f"u_profile: expected n * substeps rows (n = {n}), got {self.u_profile.shape[0]}")
        self.state_names = list(self.state_names) if self.state_names else [f"x{i + 1}" for i in range(nx)]
        self.input_names = list(self.input_names) if self.input_names else [f"u{i + 1}" for i in range(nu)]
        self.state_units = list(self.state_units) if self.state_units else [""] * nx
        self.input_units = list(self.input_units) if self.input_units else ["N"] * nu
        for name, lst, k in (("state_names", self.state_names, nx), ("input_names", self.input_names, nu),
                             ("state_units", self.state_units, nx), ("input_units", self.input_units, nu)):
            if len(lst) != k:
                raise ValueError(f"{name}: expected {k} entries, got {len(lst)}")
        if self.x_final is not None:
            self.x_final = np.asarray(self.x_final, dtype=float).reshape(nx)
        self.meta = dict(self.meta or {})
        if self.status is None:
            self.status = np.full(n, "unknown", dtype=object)
        self.status = np.asarray(self.status, dtype=object).reshape(-1)
        if self.status.size != n:
            raise ValueError(f"status: expected {n} entries (one per sample), got {self.status.size}")
        self.status = np.array(["unknown" if (v is None or (isinstance(v, float) and v != v)) else str(v)
                                for v in self.status], dtype=object)

    # -- shapes -----------------------------------------------------------------------------------
    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.t.size)

    @property
    def nx(self) -> int:
        return int(self.x.shape[1])

    @property
    def nu(self) -> int:
        return int(self.u.shape[1])

    @property
    def substeps(self) -> int:
        """Rows of ``u_profile`` per sample."""
        return self.u_profile.shape[0] // self.n if self.n else 1

    @property
    def t_final(self) -> float:
        """End of the last sample (s)."""
        return float(self.t[-1] + self.dt) if self.n else float(self.meta.get("t0", 0.0))

    @property
    def t_profile(self) -> np.ndarray:
        """Start time of each ``u_profile`` row (s), shape (n * substeps,)."""
        s = self.substeps
        return (self.t[:, None] + self.dt * np.arange(s)[None, :] / s).reshape(-1)

    def x_with_final(self) -> tuple[np.ndarray, np.ndarray]:
        """Times (s) and states including the final state: shapes (n+1,) and (n+1, nx)."""
        if self.x_final is None:
            return self.t, self.x
        return np.append(self.t, self.t_final), np.vstack([self.x, self.x_final[None, :]])

    # -- tables -----------------------------------------------------------------------------------
    def columns(self) -> list[str]:
        """Column names of :meth:`to_dataframe` / ``trajectory.csv``."""
        return (["t"] + list(self.state_names) + [f"{n}_mpc" for n in self.input_names]
                + list(self.input_names) + ["residual", "update_time_s", "iterations", "status"])

    def units(self) -> dict[str, str]:
        """Units of each column (SI), e.g. ``{"t": "s", "x1": "m", ...}``."""
        out = {"t": "s"}
        out.update(dict(zip(self.state_names, self.state_units)))
        out.update({f"{n}_mpc": u for n, u in zip(self.input_names, self.input_units)})
        out.update(dict(zip(self.input_names, self.input_units)))
        out.update({"residual": "-", "update_time_s": "s", "iterations": "-", "status": "-"})
        return out

    def to_dataframe(self):
        """One row per sample: ``t, x1..xn, u1_mpc.., u1.., residual, update_time_s, iterations,
        status``.

        Returns
        -------
        pandas.DataFrame
            Column units are in :meth:`units` and in ``df.attrs["units"]``.

        Examples
        --------
        >>> df = result.to_dataframe()          # doctest: +SKIP
        >>> df[["t", "x1"]].tail(1)             # doctest: +SKIP
        """
        import pandas as pd

        cols = self.columns()
        if len(set(cols)) != len(cols):
            raise ValueError(f"state_names/input_names: column names collide: {cols}")
        data = np.column_stack([self.t, self.x, self.u_mpc, self.u, self.residual, self.update_time_s])
        df = pd.DataFrame(data, columns=cols[:-2])
        df["iterations"] = self.iterations
        df["status"] = self.status
        df.attrs["units"] = self.units()
        return df

    # -- metrics ----------------------------------------------------------------------------------
    def metrics(self, task: Task | None = None, *, passive_index: int | None = None,
                target_m: float | None = None, start_m: float | None = None, gaps=None,
                nominal_gap_m: float | None = None) -> dict:
        """Figures of merit of the run.

        Either pass a :class:`Task`, or its fields as keywords (``passive_index``, ``target_m``,
        ``start_m``, ``gaps``, ``nominal_gap_m``), or nothing: then the task is inferred from the
        paper's numbering (``nx == 6``: chain, passive body ``x3`` (index 2), gaps
        ``x1 - x3`` and ``x3 - x5``; otherwise passive body at index 0, no gaps), the target from
        ``meta["x_target"]`` and the start from ``x[0]``. Keywords override the task's fields.

        Returns
        -------
        dict
            Values are floats, ints or ``None`` (not applicable / never reached):

            ``final_error_m``
                ``|x_final[passive] - target|`` (m).
            ``settling_time_s``
                Time from ``t[0]`` of the last entry into the band ``band * |target - start|``
                around the target, after which the position stays inside up to ``t_final``
                (``None`` if it ends outside).
            ``overshoot_m``
                Largest excursion beyond the target in the direction of the move (m, >= 0).
            ``final_speed_mps``
                ``|x_final[velocity_index]|`` (m/s).
            ``impulse_Ns``
                ``sum |u_profile| * dt / substeps`` over all thrusters (N s), a fuel proxy.
            ``firings``
                OFF->ON switches over all thrusters, from ``u_profile`` (a thruster is off before
                ``t[0]``, so one on from the start counts once).
            ``firings_per_thruster``
                The same, per input (list).
            ``on_time_s``
                Total time each thruster is on (list, s).
            ``shortest_pulse_s``
                Shortest complete ON run (s) (runs still on at the end are not complete);
                ``None`` if none.
            ``time_both_on_s``
                Time during which both thrusters of an opposing pair are on (s), summed over pairs.
            ``propellant_kg``
                ``impulse_Ns / (Isp g0)`` (kg), only when ``meta["isp_s"]`` (s) is given.
            ``max_gap_error_m``
                ``max |x[i] - x[j] - nominal|`` over time and pairs (m); omitted without gaps.
            ``max_residual``, ``final_residual``, ``median_residual``
                Of ``||F||``.
            ``update_time_median_s``, ``update_time_max_s``
                Controller wall time per update (s).
            ``iterations_mean``
                Mean GMRES iterations.
            ``n_samples``, ``duration_s``, ``completed``
            ``n_ok``, ``n_degraded``, ``n_failed``
                Updates per controller status (see :attr:`status`).
            ``clean``
                True when the run completed and no update was degraded or failed.

        Examples
        --------
        >>> m = result.metrics(passive_index=0, target_m=25.0)    # doctest: +SKIP
        >>> m["final_error_m"] < 0.1                              # doctest: +SKIP
        True
        """
        base = task if task is not None else _default_task(self)
        if not isinstance(base, Task):
            raise TypeError(f"task: expected a Task or None, got {type(base).__name__}")
        over = {k: v for k, v in dict(passive_index=passive_index, target_m=target_m, start_m=start_m,
                                      gaps=gaps, nominal_gap_m=nominal_gap_m).items() if v is not None}
        if over:
            kwargs = {f: getattr(base, f) for f in base.__dataclass_fields__}
            if "gaps" in over or "nominal_gap_m" in over:
                kwargs["gaps"] = over.get("gaps", [g[:2] for g in base.gaps])
            kwargs.update(over)
            base = Task(**kwargs)
        return self._metrics(base)

    def _metrics(self, task: Task) -> dict:
        nx, nu, n = self.nx, self.nu, self.n
        pi = task.passive_index
        if pi >= nx:
            raise ValueError(f"passive_index: expected a state index < {nx}, got {pi}")
        for i, j, _ in task.gaps:
            if not (0 <= i < nx and 0 <= j < nx):
                raise ValueError(f"gaps: expected state indices in [0, {nx}), got ({i}, {j})")
        vi = task.velocity_index
        if vi is None and pi + 1 < nx:
            vi = pi + 1
        m: dict = {"n_samples": n, "duration_s": n * self.dt,
                   "completed": bool(self.meta.get("completed", True))}
        st = self.status
        m["n_ok"] = int(np.sum(st == "ok"))
        m["n_degraded"] = int(np.sum(st == "degraded"))
        m["n_failed"] = int(np.sum(st == "failed"))
        m["clean"] = bool(m["completed"] and m["n_degraded"] == 0 and m["n_failed"] == 0)
        tt, xx = self.x_with_final()
        xf = self.x_final if self.x_final is not None else (self.x[-1] if n else None)

        # position metrics
        if task.target_m is not None and xf is not None and tt.size:
            target, start = float(task.target_m), float(task.start_m)
            pos = xx[:, pi]
            m["final_error_m"] = abs(float(xf[pi]) - target)
            move = target - start
            band = task.band * abs(move) if move != 0 else task.band
            inside = np.abs(pos - target) <= band
            if not np.all(np.isfinite(pos)) or not inside[-1]:
                m["settling_time_s"] = None
            else:
                outside = np.flatnonzero(~inside)
                k = 0 if outside.size == 0 else int(outside[-1]) + 1
                m["settling_time_s"] = float(tt[k] - tt[0])
            sgn = np.sign(move)
            excess = (pos - target) * sgn if sgn != 0 else np.abs(pos - target)
            m["overshoot_m"] = max(0.0, float(np.nanmax(excess))) if np.isfinite(excess).any() else None
        else:
            m["final_error_m"] = m["settling_time_s"] = m["overshoot_m"] = None
        m["final_speed_mps"] = abs(float(xf[vi])) if (vi is not None and xf is not None) else None

        # actuator metrics from the fine profile
        s = self.substeps
        h = self.dt / s
        prof = self.u_profile
        on = np.abs(prof) > task.on_threshold_N
        m["impulse_Ns"] = float(np.sum(np.abs(prof)) * h)
        firings, on_time, pulses = [], [], []
        for i in range(nu):
            starts, stops = _runs(on[:, i])
            firings.append(int(starts.size))
            on_time.append(float(on[:, i].sum() * h))
            complete = stops < on.shape[0]
            pulses.extend(((stops - starts)[complete] * h).tolist())
        m["firings"] = int(sum(firings))
        m["firings_per_thruster"] = firings
        m["on_time_s"] = on_time
        m["shortest_pulse_s"] = float(min(pulses)) if pulses else None
        pairs = [(a, b) for a, b in task.opposing if 0 <= a < nu and 0 <= b < nu and a != b]
        m["time_both_on_s"] = float(sum(np.sum(on[:, a] & on[:, b]) for a, b in pairs) * h) if pairs else None
        isp = self.meta.get("isp_s")
        if isp is not None and np.isfinite(float(isp)) and float(isp) > 0:
            from spacempc.sim.actuators import propellant_kg

            m["propellant_kg"] = propellant_kg(m["impulse_Ns"], float(isp))

        # gaps
        if task.gaps:
            errs = [np.abs(xx[:, i] - xx[:, j] - nom) for i, j, nom in task.gaps]
            m["max_gap_error_m"] = _nan_stat(np.max, np.concatenate(errs)) if errs[0].size else None

        # solver
        m["max_residual"] = _nan_stat(np.max, self.residual)
        m["final_residual"] = float(self.residual[-1]) if n and math.isfinite(self.residual[-1]) else None
        m["median_residual"] = _nan_stat(np.median, self.residual)
        m["update_time_median_s"] = _nan_stat(np.median, self.update_time_s)
        m["update_time_max_s"] = _nan_stat(np.max, self.update_time_s)
        it = self.iterations[self.iterations >= 0]
        m["iterations_mean"] = float(it.mean()) if it.size else None
        return to_jsonable(m)

    # -- saving -----------------------------------------------------------------------------------
    def save(self, out_dir, *, task: Task | None = None, extra_files: Mapping | None = None,
             figures: bool = False, overwrite: bool = True) -> Path:
        """Write the run to ``out_dir`` atomically.

        Everything is first written to a temporary directory next to ``out_dir`` (same file
        system) and renamed into place only once complete; on any error the temporary directory
        is removed and an existing ``out_dir`` is left as it was. JSON never contains NaN
        (non-finite numbers are written as ``null``); in the CSV they are empty fields.

        Files
        -----
        ``trajectory.csv``
            :meth:`to_dataframe`, one row per sample.
        ``final_state.csv``
            ``t_final`` and ``x_final`` (one row), when known.
        ``u_profile.csv``
            The fine force profile, only when ``substeps > 1``.
        ``metrics.json``
            :meth:`metrics` for ``task`` (flat dict).
        ``meta.json``
            ``meta``, names, units, ``dt``, ``substeps``, the task.
        figures (optional)
            PNGs from :func:`spacempc.plotting.save_figures` when ``figures=True``.

        Parameters
        ----------
        out_dir : str or os.PathLike
            Destination directory (its parent is created if needed).
        task : Task, optional
            Passed to :meth:`metrics`.
        extra_files : mapping of str to (str, bytes, os.PathLike or callable), optional
            More files to include, by relative name: ``str`` is written as UTF-8 text, ``bytes``
            as is, a path is copied, a callable is called with the destination ``Path`` and must
            write it (e.g. ``lambda p: fig.savefig(p)``).
        figures : bool, default False
            Also draw and save the figures.
        overwrite : bool, default True
            Replace an existing ``out_dir``; if False, an existing one raises FileExistsError.

        Returns
        -------
        pathlib.Path
            ``out_dir``.

        Examples
        --------
        >>> result.save("out/direct", extra_files={"scenario.toml": text})   # doctest: +SKIP
        """
        out = Path(out_dir)
        if out.exists() and not overwrite:
            raise FileExistsError(f"out_dir: {out} exists (pass overwrite=True to replace it)")
        if out.exists() and not out.is_dir():
            raise NotADirectoryError(f"out_dir: expected a directory path, got an existing file {out}")
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
        try:
            self._write_into(tmp, task, extra_files, figures)
            if out.exists():
                backup = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
                backup.rmdir()
                os.replace(out, backup)
                try:
                    os.replace(tmp, out)
                except BaseException:
                    os.replace(backup, out)
                    raise
                shutil.rmtree(backup, ignore_errors=True)
            else:
                os.replace(tmp, out)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return out

    @classmethod
    def load(cls, out_dir) -> "Result":
        """Read a result written by :meth:`save` (``trajectory.csv``, ``meta.json``, and
        ``final_state.csv`` / ``u_profile.csv`` where present).

        Values saved as ``null`` / empty fields come back as NaN.

        Examples
        --------
        >>> r = Result.load("out/direct")       # doctest: +SKIP
        >>> r.plot("out/direct/replot")          # doctest: +SKIP
        """
        import pandas as pd

        d = Path(out_dir)
        for name in ("trajectory.csv", "meta.json"):
            if not (d / name).is_file():
                raise FileNotFoundError(f"out_dir: expected a saved result with {name}, not found in {d}")
        info = json.loads((d / "meta.json").read_text(encoding="utf-8"))
        df = pd.read_csv(d / "trajectory.csv")
        sn, inn = info["state_names"], info["input_names"]
        prof_path = d / "u_profile.csv"
        u = df[inn].to_numpy(float)
        prof = pd.read_csv(prof_path)[inn].to_numpy(float) if prof_path.is_file() else u
        xf = None
        if (d / "final_state.csv").is_file():
            xf = pd.read_csv(d / "final_state.csv")[sn].to_numpy(float)[0]

        def nanify(v):
            return [np.nan if e is None else e for e in v] if isinstance(v, list) else v

        meta = {k: nanify(v) for k, v in (info.get("meta") or {}).items()}
        return cls(t=df["t"].to_numpy(float), x=df[sn].to_numpy(float),
                   u_mpc=df[[f"{n}_mpc" for n in inn]].to_numpy(float), u=u, u_profile=prof,
                   residual=df["residual"].to_numpy(float), iterations=df["iterations"].to_numpy(int),
                   update_time_s=df["update_time_s"].to_numpy(float), state_names=sn, input_names=inn,
                   state_units=info["state_units"], input_units=info["input_units"], dt=info["dt"],
                   x_final=xf, meta=meta,
                   status=df["status"].to_numpy(object) if "status" in df else None)

    def _write_into(self, d: Path, task, extra_files, figures) -> None:
        df = self.to_dataframe()
        df.to_csv(d / "trajectory.csv", index=False, float_format="%.17g", na_rep="")
        if self.x_final is not None:
            import pandas as pd

            pd.DataFrame([[self.t_final, *self.x_final]], columns=["t", *self.state_names]).to_csv(
                d / "final_state.csv", index=False, float_format="%.17g", na_rep="")
        if self.substeps > 1:
            import pandas as pd

            pd.DataFrame(np.column_stack([self.t_profile, self.u_profile]),
                         columns=["t", *self.input_names]).to_csv(
                d / "u_profile.csv", index=False, float_format="%.17g", na_rep="")
        _dump_json(self.metrics(task), d / "metrics.json")
        info = {
            "meta": self.meta, "dt": self.dt, "substeps": self.substeps, "n_samples": self.n,
            "t_final": self.t_final, "x_final": self.x_final,
            "state_names": self.state_names, "input_names": self.input_names,
            "state_units": self.state_units, "input_units": self.input_units,
            "columns": self.units(),
        }
        if task is not None:
            info["task"] = {f: getattr(task, f) for f in task.__dataclass_fields__}
        _dump_json(info, d / "meta.json")
        if figures:
            from spacempc.plotting import save_figures

            save_figures(self, d)
        for name, content in (extra_files or {}).items():
            rel = Path(name)
            if rel.is_absolute() or ".." in rel.parts or not rel.parts:
                raise ValueError(f"extra_files: expected relative file names inside out_dir, got {name!r}")
            dest = d / rel
            dest.parent.mkdir(parents=True, exist_ok=True)
            if isinstance(content, str):
                dest.write_text(content, encoding="utf-8")
            elif isinstance(content, (bytes, bytearray)):
                dest.write_bytes(bytes(content))
            elif isinstance(content, os.PathLike):
                shutil.copyfile(content, dest)
            elif callable(content):
                content(dest)
            else:
                raise TypeError(
                    f"extra_files[{name!r}]: expected str, bytes, a path or a callable, got {type(content).__name__}"
                )

    # -- figures ----------------------------------------------------------------------------------
    def plot(self, out_dir=None, prefix: str = "", which: Sequence[str] | None = None):
        """Draw the paper's figures (see :mod:`spacempc.plotting`).

        Parameters
        ----------
        out_dir : str or os.PathLike, optional
            If given, save one PNG per figure there and return the list of paths; otherwise
            return a dict of name -> :class:`matplotlib.figure.Figure`.
        prefix : str
            File-name prefix, e.g. ``"direct_"``.
        which : sequence of str, optional
            Subset of :data:`spacempc.plotting.FIGURES`.
        """
        from spacempc import plotting

        if out_dir is None:
            return plotting.make_figures(self, which=which)
        return plotting.save_figures(self, out_dir, prefix=prefix, which=which)
