"""Closed-loop results: time-major histories with names and units; tables, saving and figures.

A :class:`Result` is what :func:`spacempc.sim.simulate.simulate` returns. Sample ``k`` covers
``[t[k], t[k] + dt)``: ``x[k]`` is the true state at its start, ``u_mpc[k]`` the controller's
continuous input, ``u[k]`` the mean force applied over the sample, and rows
``k*substeps .. (k+1)*substeps - 1`` of ``u_profile`` the forces actually held over its
sub-intervals. The state at the end of the last sample is ``x_final`` (at ``t_final``).

Metrics (:mod:`spacempc.sim.metrics`) are computed for an :class:`~spacempc.sim.metrics.Objective`
(which body must go where, and which gaps to keep); ``Task`` is its older name.
"""

from __future__ import annotations

import json
import math
import os
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .metrics import Metrics, Objective, compute, objective_for

__all__ = ["Result", "Task", "Objective", "Metrics", "to_jsonable"]

#: The older name of :class:`~spacempc.sim.metrics.Objective`.
Task = Objective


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
        if "t_final" in self.meta:  # a decimated run (simulation.record_every > 1)
            return float(self.meta["t_final"])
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
    def metrics(self, task: Objective | None = None, *, passive_index: int | None = None,
                target_m: float | None = None, start_m: float | None = None, gaps=None,
                nominal_gap_m: float | None = None) -> Metrics:
        """Figures of merit of the run (:class:`~spacempc.sim.metrics.Metrics`, read like a dict).

        Either pass an :class:`~spacempc.sim.metrics.Objective`, or its fields as keywords
        (``passive_index``, ``target_m``, ``start_m``, ``gaps``, ``nominal_gap_m``), or nothing:
        then the objective comes from the result's model (``meta["model"]``: its spec's tracked
        body and gap pairs; an unknown model: state 0, no gaps), the target from
        ``meta["x_target"]`` and the start from ``x[0]``. Keywords override the task's fields.

        Examples
        --------
        >>> m = result.metrics(passive_index=0, target_m=25.0)    # doctest: +SKIP
        >>> m["final_error_m"] < 0.1                              # doctest: +SKIP
        True
        """
        if int(self.meta.get("record_every", 1)) > 1 and "metrics" in self.meta:
            # a decimated run: its metrics were computed on every sample while it ran
            return Metrics.from_dict(self.meta["metrics"])
        base = task if task is not None else objective_for(self)
        if not isinstance(base, Objective):
            raise TypeError(f"task: expected a Task or None, got {type(base).__name__}")
        over = {k: v for k, v in dict(passive_index=passive_index, target_m=target_m, start_m=start_m,
                                      gaps=gaps, nominal_gap_m=nominal_gap_m).items() if v is not None}
        if over:
            kwargs = {f: getattr(base, f) for f in base.__dataclass_fields__}
            if "gaps" in over or "nominal_gap_m" in over:
                kwargs["gaps"] = over.get("gaps", [g[:2] for g in base.gaps])
            kwargs.update(over)
            base = Objective(**kwargs)
        return compute(self, base)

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
        from spacempc.io import atomic_dir

        out = Path(out_dir)
        if out.exists() and not overwrite:
            raise FileExistsError(f"out_dir: {out} exists (pass overwrite=True to replace it)")
        with atomic_dir(out, check=False) as tmp:
            self._write_into(tmp, task, extra_files, figures)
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
        from spacempc.io import write_json

        write_json(d / "metrics.json", self.metrics(task).to_dict(), sort_keys=False)
        info = {
            "meta": self.meta, "dt": self.dt, "substeps": self.substeps, "n_samples": self.n,
            "t_final": self.t_final, "x_final": self.x_final,
            "state_names": self.state_names, "input_names": self.input_names,
            "state_units": self.state_units, "input_units": self.input_units,
            "columns": self.units(),
        }
        if task is not None:
            info["task"] = {f: getattr(task, f) for f in task.__dataclass_fields__}
        write_json(d / "meta.json", info, sort_keys=False)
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
