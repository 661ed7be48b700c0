"""Monte Carlo campaigns: many closed loops with dispersed parameters and faults, in parallel.

A campaign spec (TOML) names a scenario, the overrides every run shares, the dispersed keys and
their distributions, and the criteria a run must meet to count as a success::

    [campaign]
    name = "direct"
    scenario = "direct"                  # built-in name, or a path relative to this file
    seed = 2017                          # one seed makes the whole campaign reproducible
    runs = 200                           # default for --runs
    set = ["faults.noise_std=[0.01, 0.0]"]   # --set overrides applied to every run

    [criteria]                           # a run succeeds when every stated criterion holds
    final_error_m_max = 0.5
    settling_time_s_max = 30.0
    require_clean = true

    [[dispersion]]
    key = "faults.mass_scale"            # any scenario key; "key[i]" disperses one element
    dist = "uniform"                     # uniform (low, high) | normal (mean, std[, low, high])
    low = 0.9                            # | choice (values)
    high = 1.1

Reproducibility: run ``i`` draws its values from ``numpy.random.default_rng(SeedSequence(seed,
spawn_key=(i, 0)))`` and gets the measurement-noise seed ``faults.noise_seed`` from
``SeedSequence(seed, spawn_key=(i, 1))``, so run ``i`` is the same whatever the order, the number
of workers or the scheduler. Every row keeps the run's ``overrides`` (the ``--set`` list that
reproduces it with ``spacempc run``).

Output folder (``--out DIR``)
----------------------------
``campaign.json``
    The manifest (name, seed, hash of everything that determines the runs).
``spec.toml``
    A copy of the spec.
``runs/run-NNNNNN.json``
    One committed row per finished run (written atomically as soon as the run ends): the
    campaign resumes from these, skipping run ids already done; a run that raised is recorded
    with ``status = "error"`` and its message (``--retry-failed`` runs those again).
``runs.parquet``
    All rows, merged at the end (one row of metrics per run).
``summary.json``
    Success rate against the criteria, percentiles, worst cases with their seeds and overrides.
``hist_<metric>.png``
    Histograms of final error, impulse, firings and settling time.

Every file is written to a temporary name and renamed into place, so an interrupted campaign
never leaves a half-written file.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import logging
import math
import os
import sys
import tempfile
import time
import tomllib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from spacempc import config
from spacempc.config.errors import ScenarioError, num, show, suggest
from spacempc.config.loading import looks_like_path, set_dotted
from spacempc.config.render import toml_literal
from spacempc.factories import build
from spacempc.io import OutputError, atomic_write, write_json
from spacempc.progress import progress as progress_bar
from spacempc.sim import metrics as mx

__all__ = ["CampaignError", "CampaignSpec", "Dispersion", "Criteria", "load_spec", "loads_spec",
           "list_builtin", "run_campaign", "run_one", "summarize", "plot_campaign", "METRIC_COLUMNS",
           "DISTRIBUTIONS"]

#: Distributions of a dispersion.
DISTRIBUTIONS = ("uniform", "normal", "choice")

log = logging.getLogger("spacempc")

#: Metrics kept per run (the :class:`~spacempc.sim.metrics.Metrics` shown by ``"campaign"``).
METRIC_COLUMNS = mx.names("campaign")
_BOOL_COLS = ("success", *(m for m in METRIC_COLUMNS if mx.kind(m) == "bool"))
_INT_COLS = ("run_id", "seed", *(m for m in METRIC_COLUMNS if mx.kind(m) == "int"))
_HIST_METRICS = mx.names("histogram")
_PCT_METRICS = mx.names("percentile")


class CampaignError(ScenarioError):
    """A campaign spec, its output folder or its scheduler is not usable (one line, names the key)."""


def _err(message: str, key: str | None = None, source: str | None = None) -> CampaignError:
    return CampaignError(message, key=key, source=source)


# ----------------------------------------------------------------------------------------------
# Spec
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Dispersion:
    """One dispersed scenario key.

    Parameters
    ----------
    key : str
        Dotted scenario key (``"faults.mass_scale"``), optionally with an element index
        (``"faults.mass_scale[1]"``). A vector key without index gets one independent draw per
        element from ``uniform``/``normal``.
    dist : {"uniform", "normal", "choice"}
    low, high : float, optional
        ``uniform``: the interval (``low < high``); ``normal``: optional clipping bounds.
    mean, std : float, optional
        ``normal``: mean and standard deviation (``std >= 0``).
    values : list, optional
        ``choice``: the candidates (any TOML values, e.g. ``[[0.9, 1.0], [1.0, 0.9]]``), drawn
        with equal probability.
    """

    key: str
    dist: str
    low: float | None = None
    high: float | None = None
    mean: float | None = None
    std: float | None = None
    values: tuple | None = None

    @property
    def path(self) -> str:
        return self.key.split("[", 1)[0]

    @property
    def index(self) -> int | None:
        return int(self.key[self.key.index("[") + 1: -1]) if "[" in self.key else None

    def draw(self, rng: np.random.Generator, size: int | None):
        """One value (``size`` None) or a list of ``size`` independent values."""
        if self.dist == "choice":
            return _plain(self.values[int(rng.integers(len(self.values)))])
        n = 1 if size is None else size
        if self.dist == "uniform":
            v = rng.uniform(self.low, self.high, n)
        else:
            v = rng.normal(self.mean, self.std, n)
            if self.low is not None or self.high is not None:
                v = np.clip(v, -np.inf if self.low is None else self.low,
                            np.inf if self.high is None else self.high)
        out = [float(e) for e in v]
        return out[0] if size is None else out


def _plain(v):
    if isinstance(v, tuple):
        return [_plain(e) for e in v]
    if isinstance(v, list):
        return [_plain(e) for e in v]
    return v


@dataclass(frozen=True)
class Criteria:
    """What a run must achieve to count as a success (None: not a criterion).

    Parameters
    ----------
    final_error_m_max : float, optional
        ``final_error_m <= this`` (m).
    settling_time_s_max : float, optional
        Settles (2 % band of the scenario) and ``settling_time_s <= this`` (s).
    final_speed_mps_max : float, optional
        ``final_speed_mps <= this`` (m/s).
    max_gap_error_m_max : float, optional
        ``max_gap_error_m <= this`` (m), for models with gaps.
    require_completed : bool, default True
        The closed loop ran to the end.
    require_clean : bool, default False
        No degraded or failed controller update.
    """

    final_error_m_max: float | None = None
    settling_time_s_max: float | None = None
    final_speed_mps_max: float | None = None
    max_gap_error_m_max: float | None = None
    require_completed: bool = True
    require_clean: bool = False

    def check(self, row: Mapping[str, Any]) -> tuple[bool, list[str]]:
        """``(success, reasons)`` for one run's row."""
        if row.get("status") != "done":
            return False, [f"error: {row.get('error', '')}"]
        why = []
        if self.require_completed and not row.get("completed"):
            why.append("did not complete")
        if self.require_clean and not row.get("clean"):
            why.append(f"not clean ({row.get('n_degraded')} degraded, {row.get('n_failed')} failed updates)")
        for f in dataclasses.fields(self):
            if not f.name.endswith("_max"):
                continue
            name, lim = f.name[: -len("_max")], getattr(self, f.name)
            if lim is None:
                continue
            v = row.get(name)
            if v is None or (isinstance(v, float) and not math.isfinite(v)):
                if name == "max_gap_error_m" and "max_gap_error_m" not in row:
                    continue
                why.append(f"{name} is missing (never reached)")
            elif v > lim:
                why.append(f"{name} = {v:.4g} > {lim:g}")
        return not why, why

    def describe(self) -> dict:
        return {k: v for k, v in dataclasses.asdict(self).items() if v is not None}


@dataclass(frozen=True)
class CampaignSpec:
    """A validated campaign: the base scenario, shared overrides, dispersions, criteria, seed."""

    name: str
    description: str
    scenario_ref: str
    base: dict  # resolved scenario dict (Scenario.to_dict) with the shared overrides applied
    overrides: tuple[str, ...]
    dispersions: tuple[Dispersion, ...]
    criteria: Criteria
    seed: int
    runs: int
    text: str = field(default="", compare=False, repr=False)
    source: str | None = field(default=None, compare=False, repr=False)

    @property
    def scenario(self) -> config.Scenario:
        return config.from_dict(self.base, source=self.scenario_ref)

    def run_seed(self, run_id: int) -> int:
        """The measurement-noise seed of run ``run_id`` (also its identifier in reports)."""
        ss = np.random.SeedSequence(self.seed, spawn_key=(int(run_id), 1))
        return int(ss.generate_state(1, np.uint32)[0])

    def draws(self, run_id: int) -> dict[str, Any]:
        """The dispersed values of run ``run_id``: ``{dotted key: value}``."""
        rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(int(run_id), 0)))
        values: dict[str, Any] = {}
        for d in self.dispersions:
            section, key = d.path.split(".", 1)
            base = values.get(d.path, self.base[section][key])
            if d.index is not None:
                vec = list(base)
                vec[d.index] = d.draw(rng, None)
                values[d.path] = vec
            elif isinstance(base, (list, tuple)) and d.dist != "choice":
                values[d.path] = d.draw(rng, len(base))
            else:
                values[d.path] = d.draw(rng, None)
        return values

    def run_values(self, run_id: int) -> dict[str, Any]:
        """The typed values of run ``run_id`` on top of :attr:`base` (draws, then its noise seed)."""
        return {**self.draws(run_id), "faults.noise_seed": self.run_seed(run_id)}

    def run_overrides(self, run_id: int) -> list[str]:
        """:meth:`run_values` as the ``--set`` list that reproduces the run with ``spacempc run``."""
        return [f"{k}={toml_literal(v)}" for k, v in self.run_values(run_id).items()]

    def run_scenario(self, run_id: int) -> config.Scenario:
        """The validated scenario of run ``run_id``."""
        return scenario_with(self.base, self.run_values(run_id), source=self.scenario_ref)

    def fingerprint(self) -> str:
        """Hash of everything that determines the runs (not the criteria nor ``runs``)."""
        blob = json.dumps({"base": self.base, "dispersions": [dataclasses.asdict(d) for d in self.dispersions],
                           "seed": self.seed, "version": 1}, sort_keys=True, default=list)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


_SPEC_KEYS = {
    "campaign": {"name", "description", "scenario", "seed", "runs", "set"},
    "criteria": {f.name for f in dataclasses.fields(Criteria)},
    "dispersion": None,
}
_DIST_KEYS = {"uniform": {"low", "high"}, "normal": {"mean", "std", "low", "high"}, "choice": {"values"}}


def _builtin_dir():
    return resources.files("spacempc.studies").joinpath("campaigns")


def list_builtin() -> list[str]:
    """Names of the campaign specs shipped with the package."""
    try:
        return sorted(e.name[:-5] for e in _builtin_dir().iterdir() if e.name.endswith(".toml"))
    except (FileNotFoundError, NotADirectoryError):  # pragma: no cover
        return []


def load_spec(name_or_path: str | os.PathLike) -> CampaignSpec:
    """Load a campaign spec: a built-in name (:func:`list_builtin`) or a path to a TOML file."""
    text_path = str(name_or_path)
    if not isinstance(name_or_path, os.PathLike) and text_path in list_builtin() and not Path(text_path).is_file():
        res = _builtin_dir().joinpath(f"{text_path}.toml")
        return loads_spec(res.read_text(encoding="utf-8"), source=f"{text_path} (built-in campaign)",
                          base_dir=None)
    path = Path(name_or_path)
    source = str(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        names = list_builtin()
        hint = f"; built-in campaigns: {', '.join(names)}" if names else ""
        raise _err(f"no such campaign spec file{suggest(text_path, names)}{hint}", source=source) from None
    except IsADirectoryError:
        raise _err("is a directory, expected a .toml file", source=source) from None
    except OSError as e:
        raise _err(f"cannot read: {e.strerror or e}", source=source) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise _err(f"not UTF-8 text (byte {e.start})", source=source) from None
    return loads_spec(text, source=source, base_dir=path.parent)


def loads_spec(text: str, *, source: str = "<string>", base_dir: str | os.PathLike | None = None) -> CampaignSpec:
    """Validate campaign TOML text. ``base_dir``: where a relative scenario path is looked up."""
    if not isinstance(text, str):
        raise _err(f"expected TOML text (str), got {type(text).__name__}", source=source)
    try:
        data = tomllib.loads(text)
    except ValueError as e:
        raise _err(f"invalid TOML: {e}", source=source) from None
    try:
        spec = _validate_spec(data, base_dir)
    except ScenarioError as e:
        if isinstance(e, CampaignError):
            raise e.with_source(source) if not e.source else e
        raise _err(e.message, key=e.key, source=e.source or source) from None
    return dataclasses.replace(spec, text=text, source=source)


def _table(data, name, required=False) -> dict:
    v = data.get(name)
    if v is None:
        if required:
            raise _err(f"missing section [{name}]", key=name)
        return {}
    if not isinstance(v, Mapping):
        raise _err(f"expected a [{name}] table, got {show(v)}", key=name)
    return dict(v)


def _unknown(table: Mapping, allowed: Iterable[str], where: str) -> None:
    allowed = sorted(allowed)
    for k in table:
        if k not in allowed:
            raise _err(f"unknown key{suggest(k, allowed)}; keys: {', '.join(allowed)}", key=f"{where}.{k}")


def _number(v, key, *, lo=None, strict=False, integer=False, none_ok=False):
    if v is None and none_ok:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or (integer and not isinstance(v, int)):
        what = "an integer" if integer else "a number"
        raise _err(f"expected {what}{'' if lo is None else (' >' if strict else ' >=') + ' ' + num(lo)}, "
                   f"got {show(v)}", key=key)
    if not integer:
        if not math.isfinite(float(v)):
            raise _err(f"expected a finite number, got {show(v)}", key=key)
        v = float(v)
    if lo is not None and (v <= lo if strict else v < lo):
        raise _err(f"expected a number {'>' if strict else '>='} {num(lo)}, got {show(v)}", key=key)
    return v


def _validate_spec(data: Mapping, base_dir) -> CampaignSpec:
    for s in data:
        if s not in _SPEC_KEYS:
            raise _err(f"unknown section [{s}]{suggest(s, _SPEC_KEYS)}; sections: "
                       f"{', '.join(_SPEC_KEYS)}", key=str(s))
    camp = _table(data, "campaign", required=True)
    _unknown(camp, _SPEC_KEYS["campaign"], "campaign")
    ref = camp.get("scenario")
    if not isinstance(ref, str) or not ref:
        raise _err(f"expected a built-in scenario name or a .toml path, got "
                   f"{'nothing' if ref is None else show(ref)}", key="campaign.scenario")
    seed = _number(camp.get("seed", 0), "campaign.seed", lo=0, integer=True)
    if seed >= 2**128:
        raise _err(f"expected an integer < 2**128, got {seed}", key="campaign.seed")
    runs = _number(camp.get("runs", 100), "campaign.runs", lo=1, integer=True)
    if runs > 10**7:
        raise _err(f"expected at most 10000000 runs, got {runs}", key="campaign.runs")
    overrides = camp.get("set", [])
    if not isinstance(overrides, list) or not all(isinstance(o, str) for o in overrides):
        raise _err(f'expected a list of "section.key=value" strings, got {show(overrides)}',
                   key="campaign.set")
    name = camp.get("name", Path(ref).stem)
    desc = camp.get("description", "")
    for k, v in (("name", name), ("description", desc)):
        if not isinstance(v, str) or (k == "name" and not v):
            raise _err(f"expected a non-empty string, got {show(v)}", key=f"campaign.{k}")

    # the scenario, with the shared overrides
    scen_path = ref
    if looks_like_path(ref) and base_dir is not None and not Path(ref).is_absolute():
        scen_path = str(Path(base_dir) / ref)
    try:
        scenario = config.load(scen_path, overrides)
    except ScenarioError as e:
        raise _err(f"campaign.scenario = {ref!r}: {e}", key=None) from None
    base = scenario.to_dict()

    crit_raw = _table(data, "criteria")
    _unknown(crit_raw, _SPEC_KEYS["criteria"], "criteria")
    crit = {}
    for f in dataclasses.fields(Criteria):
        if f.name not in crit_raw:
            continue
        v = crit_raw[f.name]
        if f.name.startswith("require_"):
            if not isinstance(v, bool):
                raise _err(f"expected true or false, got {show(v)}", key=f"criteria.{f.name}")
            crit[f.name] = v
        else:
            crit[f.name] = _number(v, f"criteria.{f.name}", lo=0.0)
    criteria = Criteria(**crit)

    disp_raw = data.get("dispersion", [])
    if not isinstance(disp_raw, list):
        raise _err(f"expected [[dispersion]] tables, got {show(disp_raw)}", key="dispersion")
    dispersions = []
    for i, d in enumerate(disp_raw):
        where = f"dispersion[{i}]"
        if not isinstance(d, Mapping):
            raise _err(f"expected a table, got {show(d)}", key=where)
        dispersions.append(_validate_dispersion(dict(d), where, base, scenario))
    seen = set()
    for d in dispersions:
        if d.key in seen:
            raise _err(f"key {d.key!r} is dispersed twice", key="dispersion")
        seen.add(d.key)
    spec = CampaignSpec(name=name, description=desc, scenario_ref=ref, base=base,
                        overrides=tuple(overrides), dispersions=tuple(dispersions), criteria=criteria,
                        seed=seed, runs=runs)
    # a first draw must give a valid scenario (types and lengths of the drawn values)
    try:
        scenario_with(base, spec.run_values(0))
    except ScenarioError as e:
        raise _err(f"run 0 draws an invalid scenario: {e.message}", key=e.key) from None
    return spec


def _validate_dispersion(d: dict, where: str, base: dict, scenario) -> Dispersion:
    key = d.get("key")
    if not isinstance(key, str):
        raise _err(f"expected a dotted scenario key, e.g. \"faults.mass_scale\", got "
                   f"{'nothing' if key is None else show(key)}", key=f"{where}.key")
    import re

    m = re.fullmatch(r"([A-Za-z_]\w*)\.([A-Za-z_]\w*)(?:\[(\d+)\])?", key)
    if not m:
        raise _err(f"expected section.key or section.key[i], got {key!r}", key=f"{where}.key")
    section, name, idx = m.group(1), m.group(2), m.group(3)
    if section not in base:
        raise _err(f"unknown scenario section {section!r}{suggest(section, base)}", key=f"{where}.key")
    if name not in base[section]:
        raise _err(f"unknown key {section}.{name}{suggest(name, base[section])} for a "
                   f"{scenario.model.kind!r} scenario", key=f"{where}.key")
    value = base[section][name]
    if idx is not None:
        if not isinstance(value, (list, tuple)):
            raise _err(f"{section}.{name} is not a vector, it cannot be indexed", key=f"{where}.key")
        if int(idx) >= len(value):
            raise _err(f"index {idx} out of range: {section}.{name} has {len(value)} elements",
                       key=f"{where}.key")
    dist = d.get("dist")
    if dist not in DISTRIBUTIONS:
        raise _err(f"expected one of {', '.join(map(repr, DISTRIBUTIONS))}, got "
                   f"{'nothing' if dist is None else show(dist)}"
                   f"{suggest(dist, DISTRIBUTIONS) if isinstance(dist, str) else ''}", key=f"{where}.dist")
    _unknown(d, {"key", "dist"} | _DIST_KEYS[dist], where)
    kw: dict[str, Any] = {}
    if dist == "uniform":
        for k in ("low", "high"):
            if k not in d:
                raise _err("missing; expected a number", key=f"{where}.{k}")
            kw[k] = _number(d[k], f"{where}.{k}")
        if not kw["low"] < kw["high"]:
            raise _err(f"expected low < high, got low = {kw['low']:g} >= high = {kw['high']:g}",
                       key=f"{where}.low")
    elif dist == "normal":
        for k in ("mean", "std"):
            if k not in d:
                raise _err("missing; expected a number", key=f"{where}.{k}")
        kw["mean"] = _number(d["mean"], f"{where}.mean")
        kw["std"] = _number(d["std"], f"{where}.std", lo=0.0)
        kw["low"] = _number(d.get("low"), f"{where}.low", none_ok=True)
        kw["high"] = _number(d.get("high"), f"{where}.high", none_ok=True)
        if kw["low"] is not None and kw["high"] is not None and not kw["low"] < kw["high"]:
            raise _err(f"expected low < high, got low = {kw['low']:g} >= high = {kw['high']:g}",
                       key=f"{where}.low")
    else:
        vals = d.get("values")
        if not isinstance(vals, list) or not vals:
            raise _err(f"expected a non-empty list of candidate values, got "
                       f"{'nothing' if vals is None else show(vals)}", key=f"{where}.values")
        kw["values"] = tuple(_freeze(v) for v in vals)
    return Dispersion(key=key, dist=dist, **kw)


def _freeze(v):
    return tuple(_freeze(e) for e in v) if isinstance(v, list) else v


# ----------------------------------------------------------------------------------------------
# One run (executed in a worker)
# ----------------------------------------------------------------------------------------------


def scenario_with(base: Mapping, values: Mapping[str, Any], source: str | None = None) -> config.Scenario:
    """``base`` (a resolved scenario dict) with typed ``values`` (``{dotted key: value}``) set,
    validated; a mistake names the key and ``source``."""
    data = json.loads(json.dumps(base))  # a deep copy of plain data
    for key, value in values.items():
        set_dotted(data, key, value, source=source)
    return config.from_dict(data, source=source, overridden=set(values))


def run_one(base: Mapping, overrides: Mapping[str, Any] | Sequence[str], run_id: int, seed: int,
            source: str | None = None) -> dict:
    """Run one closed loop of a campaign and return its row (never raises for a failed run).

    Parameters
    ----------
    base : mapping
        Resolved scenario dict (:attr:`CampaignSpec.base`).
    overrides : mapping or sequence of str
        The run's typed values (:meth:`CampaignSpec.run_values`), or its ``--set`` list
        (:meth:`CampaignSpec.run_overrides`).
    run_id, seed : int
        Stored in the row.

    Returns
    -------
    dict
        ``run_id, seed, status ("done" | "error"), error, wall_s, overrides`` (JSON text of the
        ``--set`` list that reproduces the run) and the :data:`METRIC_COLUMNS`.
    """
    tic = time.perf_counter()
    typed = isinstance(overrides, Mapping)
    strings = ([f"{k}={toml_literal(v)}" for k, v in overrides.items()] if typed else list(overrides))
    row: dict[str, Any] = {"run_id": int(run_id), "seed": int(seed), "status": "done", "error": "",
                           "overrides": json.dumps(strings)}
    try:
        s = (scenario_with(base, overrides, source) if typed
             else config.from_dict(base, strings, source=source))
        built = build(s)
        result = built.simulate()
        m = result.metrics(built.task)
        for k in METRIC_COLUMNS:
            row[k] = getattr(m, k)
    except Exception as e:  # a crashing run is recorded, it does not stop the campaign
        row.update({k: None for k in METRIC_COLUMNS})
        row["status"] = "error"
        row["error"] = " ".join(f"{type(e).__name__}: {e}".split())[:2000]
    row["wall_s"] = time.perf_counter() - tic
    return row


def _strings(values: Mapping[str, Any]) -> list[str]:
    return [f"{k}={toml_literal(v)}" for k, v in values.items()]


def _run_task(payload: tuple) -> dict:
    base, overrides, run_id, seed, source = payload
    return run_one(base, overrides, run_id, seed, source)


# ----------------------------------------------------------------------------------------------
# The campaign folder
# ----------------------------------------------------------------------------------------------


def _run_file(runs_dir: Path, run_id: int) -> Path:
    return runs_dir / f"run-{run_id:06d}.json"


def _prepare_out(out: Path, spec: CampaignSpec) -> Path:
    """Create or reopen the campaign folder; refuse a foreign or different campaign's folder."""
    out = Path(out).expanduser().absolute()
    manifest = out / "campaign.json"
    want = {"name": spec.name, "scenario": spec.scenario_ref, "seed": spec.seed,
            "fingerprint": spec.fingerprint(), "format": 1}
    try:
        if out.exists():
            if not out.is_dir():
                raise OutputError(f"--out {out}: exists and is not a directory")
            if manifest.is_file():
                try:
                    have = json.loads(manifest.read_text(encoding="utf-8"))
                except (ValueError, OSError) as e:
                    raise OutputError(f"--out {out}: unreadable campaign.json ({e}); choose a new folder") from None
                if have.get("fingerprint") != want["fingerprint"]:
                    raise OutputError(
                        f"--out {out}: holds a different campaign (name {have.get('name')!r}, seed "
                        f"{have.get('seed')}, fingerprint {have.get('fingerprint')} != {want['fingerprint']}); "
                        "resume only with the same spec and seed, or choose a new folder")
            elif any(out.iterdir()):
                raise OutputError(f"--out {out}: is a non-empty directory that is not a spacempc campaign; "
                                  "refusing to write there (choose a new or empty directory)")
        (out / "runs").mkdir(parents=True, exist_ok=True)
        if not manifest.is_file():
            atomic_write(manifest, json.dumps(want, indent=2) + "\n")
            atomic_write(out / "spec.toml", spec.text or "")
        probe = tempfile.mkstemp(prefix=".probe-", dir=out / "runs")
        os.close(probe[0])
        os.unlink(probe[1])
    except OutputError:
        raise
    except PermissionError:
        raise OutputError(f"--out {out}: not writable") from None
    except OSError as e:
        raise OutputError(f"--out {out}: cannot write: {e.strerror or e}") from None
    return out


def _read_rows(runs_dir: Path) -> dict[int, dict]:
    rows = {}
    for p in sorted(runs_dir.glob("run-*.json")):
        try:
            row = json.loads(p.read_text(encoding="utf-8"))
            rows[int(row["run_id"])] = row
        except (ValueError, KeyError, OSError):
            continue  # never committed completely (cannot happen with atomic writes): redo it
    return rows


def _commit(runs_dir: Path, row: dict) -> None:
    write_json(_run_file(runs_dir, row["run_id"]), row, indent=None, sort_keys=True)


# ----------------------------------------------------------------------------------------------
# Execution back-ends
# ----------------------------------------------------------------------------------------------


def _execute_serial(payloads, on_row):
    for p in payloads:
        on_row(_run_task(p))


def _execute_processes(payloads, on_row, workers: int):
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    # forkserver: workers fork from a clean server process (no inherited threads, Dask clients or
    # numba state of this process) and, unlike spawn, work when __main__ is not a file (stdin, REPL)
    # (a __main__ read from stdin cannot be re-imported by either: fall back to fork there)
    main_file = getattr(sys.modules.get("__main__"), "__file__", None)
    if main_file is not None and not os.path.isfile(main_file):
        ctx = multiprocessing.get_context("fork")
    else:
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(["spacempc.studies.campaign"])
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx)
    got_one = False
    try:
        futures = {pool.submit(_run_task, p): p for p in payloads}
        for fut in as_completed(futures):
            try:
                row = fut.result()
                got_one = True
            except BrokenProcessPool as e:  # a worker died (killed, out of memory, segfault)
                if not got_one:  # before any run finished: the set-up is broken, not a run
                    raise _err("the worker processes died before finishing any run (running from a "
                               "script? put the call under `if __name__ == \"__main__\":`; or use "
                               "workers=1)", key="--workers") from None
                _, _, run_id, seed, _ = futures[fut]
                row = {"run_id": run_id, "seed": seed, "status": "error",
                       "error": f"worker process died: {e}", "overrides": json.dumps(_strings(futures[fut][1])),
                       "wall_s": None, **{k: None for k in METRIC_COLUMNS}}
            on_row(row)
    except BaseException:
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def _execute_dask(payloads, on_row, scheduler):
    try:
        from distributed import Client, as_completed
    except ImportError:  # pragma: no cover - an optional dependency
        raise _err("running on a Dask scheduler needs dask[distributed]: pip install 'spacempc[dask]'",
                   key="--scheduler") from None
    own = not isinstance(scheduler, Client)
    if own:
        try:
            client = Client(scheduler, timeout=30, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as e:
            raise _err(f"cannot connect to the Dask scheduler {scheduler!r}: {' '.join(str(e).split())}",
                       key="--scheduler") from None
    else:
        client = scheduler
    futures = []
    try:
        stamp = f"{os.getpid()}-{time.time_ns()}"
        by_key = {}
        for p in payloads:
            fut = client.submit(_run_task, p, pure=False, key=f"spacempc-run-{p[2]}-{stamp}")
            futures.append(fut)
            by_key[fut.key] = p
        for fut in as_completed(futures, loop=client.loop):
            try:
                row = fut.result()
            except Exception as e:  # the worker died or the task was lost
                _, ovr, run_id, seed, _ = by_key[fut.key]
                row = {"run_id": run_id, "seed": seed, "status": "error",
                       "error": f"dask task failed: {type(e).__name__}: {e}", "overrides": json.dumps(_strings(ovr)),
                       "wall_s": None, **{k: None for k in METRIC_COLUMNS}}
            on_row(row)
    except BaseException:
        with contextlib.suppress(Exception):
            client.cancel(futures)
        raise
    finally:
        if own:
            with contextlib.suppress(Exception):
                client.close()


# ----------------------------------------------------------------------------------------------
# The campaign
# ----------------------------------------------------------------------------------------------


def run_campaign(spec: CampaignSpec | str | os.PathLike, out_dir: str | os.PathLike, *,
                 runs: int | None = None, workers: int | None = None, scheduler=None,
                 progress: bool = True, figures: bool = True, retry_failed: bool = False,
                 on_row: Callable[[dict], None] | None = None) -> dict:
    """Run (or resume) a Monte Carlo campaign into ``out_dir``; return the summary.

    Parameters
    ----------
    spec : CampaignSpec, str or os.PathLike
        A spec, a built-in campaign name or a spec file.
    out_dir : str or os.PathLike
        Campaign folder (see the module docstring). Runs already committed there are skipped.
    runs : int, optional
        Number of runs (run ids ``0 .. runs-1``); default ``spec.runs``.
    workers : int, optional
        Local worker processes; default ``os.cpu_count()``. 1 runs in this process.
    scheduler : str or distributed.Client, optional
        Address of a Dask distributed scheduler (``"tcp://host:8786"``) or a Client: the runs go
        there instead of local processes.
    progress : bool, default True
        Show a tqdm progress bar on stderr.
    figures : bool, default True
        Write the histograms.
    retry_failed : bool, default False
        Run again the runs recorded with ``status = "error"``.
    on_row : callable, optional
        Called with each row right after it is committed (a hook for progress or tests; an
        exception it raises, KeyboardInterrupt included, stops the campaign, which can be resumed).

    Returns
    -------
    dict
        The summary (also in ``summary.json``).
    """
    if not isinstance(spec, CampaignSpec):
        spec = load_spec(spec)
    n = spec.runs if runs is None else runs
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 1 <= n <= 10**7:
        raise _err(f"expected an integer number of runs in 1..10000000, got {n!r}", key="--runs")
    n = int(n)
    if workers is None:
        workers = max(1, os.cpu_count() or 1)
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise _err(f"expected an integer number of worker processes >= 1, got {workers!r}", key="--workers")
    out = _prepare_out(Path(out_dir), spec)
    runs_dir = out / "runs"
    done = _read_rows(runs_dir)
    skip = {i for i, r in done.items() if i < n and (r.get("status") == "done" or not retry_failed)}
    todo = [i for i in range(n) if i not in skip]
    payloads = [(spec.base, spec.run_values(i), i, spec.run_seed(i), spec.scenario_ref) for i in todo]
    log.debug("campaign %s: %d runs to do, %d already done", spec.name, len(todo), n - len(todo))

    tic = time.perf_counter()
    bar = progress_bar(desc=spec.name, total=n, unit="run", enabled=None if progress else False)
    bar.update(n - len(todo))

    def commit(row):
        _commit(runs_dir, row)
        bar.update(1)
        if on_row is not None:
            on_row(row)

    try:
        if todo:
            if scheduler is not None:
                _execute_dask(payloads, commit, scheduler)
            elif workers == 1 or len(todo) == 1:
                _execute_serial(payloads, commit)
            else:
                _execute_processes(payloads, commit, min(workers, len(todo)))
    finally:
        bar.close()
    wall = time.perf_counter() - tic
    return finalize(spec, out, n, figures=figures, wall_s=wall, executed=len(todo))


def _frame(rows: list[dict]):
    import pandas as pd

    cols = ["run_id", "seed", "status", "error", "success", "reasons", *METRIC_COLUMNS, "wall_s", "overrides"]
    df = pd.DataFrame(rows)
    for c in cols:
        if c not in df:
            df[c] = None
    extra = [c for c in df.columns if c not in cols]
    df = df[cols + extra]
    for c in df.columns:
        if c in _BOOL_COLS:
            df[c] = df[c].astype("boolean")
        elif c in _INT_COLS:
            df[c] = pd.array([None if v is None or (isinstance(v, float) and math.isnan(v)) else int(v)
                              for v in df[c]], dtype="Int64")
        elif c in ("status", "error", "reasons", "overrides"):
            df[c] = df[c].fillna("").astype(str)
        else:
            df[c] = pd.to_numeric(df[c], errors="coerce").astype(float)
    return df.sort_values("run_id").reset_index(drop=True)


def _flat_draws(values: Mapping[str, Any]) -> dict:
    """Numeric columns ``set:key`` / ``set:key[i]`` from a run's typed values."""
    out = {}
    for key, value in values.items():
        if isinstance(value, (list, tuple)):
            for i, v in enumerate(value):
                if isinstance(v, (int, float)) and not isinstance(v, bool):
                    out[f"set:{key}[{i}]"] = float(v)
        elif isinstance(value, (int, float)) and not isinstance(value, bool):
            out[f"set:{key}"] = float(value)
    return out


def finalize(spec: CampaignSpec, out_dir: str | os.PathLike, runs: int, *, figures: bool = True,
             wall_s: float | None = None, executed: int | None = None) -> dict:
    """Merge the committed rows of ``out_dir`` into ``runs.parquet``, write ``summary.json`` and
    the histograms; return the summary. Only run ids ``< runs`` are merged."""
    out = Path(out_dir)
    rows = [r for i, r in sorted(_read_rows(out / "runs").items()) if i < runs]
    for r in rows:
        ok, why = spec.criteria.check(r)
        r["success"] = ok
        r["reasons"] = "; ".join(why)
        r.update(_flat_draws(spec.run_values(int(r["run_id"]))))
    df = _frame(rows)
    atomic_write(out / "runs.parquet", lambda p: df.to_parquet(p, index=False))
    summary = summarize(df, spec, runs)
    if wall_s is not None:
        summary["wall_s"] = wall_s
        summary["executed_now"] = executed
    write_json(out / "summary.json", summary)
    if figures and len(df):
        plot_campaign(df, out)
    return summary


def summarize(df, spec: CampaignSpec, runs: int | None = None, worst: int = 5) -> dict:
    """Success rate, percentiles and worst cases of a campaign's rows (a DataFrame as in
    ``runs.parquet``)."""
    n = int(len(df))
    done = df[df["status"] == "done"]
    succ = int(df["success"].fillna(False).sum()) if n else 0
    pct = {}
    for m in _PCT_METRICS:
        v = done[m].to_numpy(dtype=float, na_value=np.nan) if m in done else np.array([])
        v = v[np.isfinite(v)]
        if v.size:
            p = np.percentile(v, [5, 50, 95])
            pct[m] = {"n": int(v.size), "min": float(v.min()), "p5": float(p[0]), "p50": float(p[1]),
                      "p95": float(p[2]), "max": float(v.max()), "mean": float(v.mean())}
    key = done["final_error_m"].fillna(np.inf) if len(done) else None
    worst_rows = []
    order = []
    failed = df[~df["success"].fillna(False)]
    order += list(failed.sort_values("final_error_m", ascending=False, na_position="first")["run_id"])
    if key is not None:
        order += [i for i in done.assign(_k=key).sort_values("_k", ascending=False)["run_id"] if i not in order]
    by_id = df.set_index("run_id")
    for rid in order[:worst]:
        r = {k: _py(v) for k, v in by_id.loc[rid].items()}
        ovr = json.loads(r["overrides"] or "[]")
        worst_rows.append({
            "run_id": int(rid), "seed": r["seed"], "success": bool(r["success"]),
            "status": r["status"], "reasons": r["reasons"], "error": r["error"],
            **{m: r[m] for m in (*mx.names("histogram"), "n_failed")},
            "overrides": ovr,
            "reproduce": _reproduce_cmd(spec, ovr),
        })
    settle = done["settling_time_s"].to_numpy(dtype=float, na_value=np.nan) if len(done) else np.array([])
    return {
        "name": spec.name, "description": spec.description, "scenario": spec.scenario_ref,
        "seed": spec.seed, "runs_requested": runs if runs is not None else spec.runs, "runs": n,
        "n_done": int(len(done)), "n_errors": int((df["status"] == "error").sum()),
        "n_success": succ, "success_rate": (succ / n) if n else None,
        "criteria": spec.criteria.describe(),
        "clean_rate": float(done["clean"].fillna(False).mean()) if len(done) else None,
        "n_unsettled": int(np.sum(~np.isfinite(settle))),
        "shared_overrides": list(spec.overrides),
        "dispersions": [{k: v for k, v in dataclasses.asdict(d).items() if v is not None} for d in spec.dispersions],
        "percentiles": pct,
        "worst": worst_rows,
        "errors": [{"run_id": int(r.run_id), "error": r.error} for r in df[df["status"] == "error"].itertuples()][:20],
        "run_wall_s_mean": float(done["wall_s"].mean()) if len(done) else None,
    }


def _py(v):
    """A DataFrame cell as a plain Python value (NA/NaN -> None)."""
    import pandas as pd

    if v is None or v is pd.NA or (isinstance(v, float) and math.isnan(v)):
        return None
    if isinstance(v, np.generic):
        return v.item()
    return v


def _reproduce_cmd(spec: CampaignSpec, overrides: Sequence[str]) -> str:
    import shlex

    parts = ["spacempc", "run", spec.scenario_ref]
    for o in (*spec.overrides, *overrides):
        parts += ["--set", o]
    parts += ["--out", "OUT"]
    return " ".join(shlex.quote(p) for p in parts)


def plot_campaign(df, out_dir: str | os.PathLike, prefix: str = "") -> list[Path]:
    """Histograms ``hist_<metric>.png`` of final error, impulse, firings and settling time
    (successful runs and the others stacked). Returns the paths written."""
    from matplotlib.figure import Figure

    out = Path(out_dir)
    paths = []
    done = df[df["status"] == "done"]
    for m in _HIST_METRICS:
        if m not in done:
            continue
        ok = done[done["success"].fillna(False)][m].to_numpy(dtype=float, na_value=np.nan)
        bad = done[~done["success"].fillna(False)][m].to_numpy(dtype=float, na_value=np.nan)
        ok, bad = ok[np.isfinite(ok)], bad[np.isfinite(bad)]
        if not (ok.size or bad.size):
            continue
        fig = Figure(figsize=(6.0, 4.0), layout="constrained")
        ax = fig.subplots()
        allv = np.concatenate([ok, bad])
        bins = np.histogram_bin_edges(allv, bins=min(30, max(5, int(np.sqrt(allv.size)) + 1)))
        ax.hist([ok, bad], bins=bins, stacked=True, label=[f"success ({ok.size})", f"failure ({bad.size})"],
                color=["tab:blue", "tab:red"])
        ax.set_xlabel(mx.label(m))
        ax.set_ylabel("runs")
        ax.set_title(f"{df.attrs.get('name', '')} {m}".strip())
        ax.legend()
        path = atomic_write(out / f"{prefix}hist_{m}.png", lambda p: fig.savefig(p, dpi=100))
        paths.append(path)
    return paths
