"""Campaign specs: the TOML that names a scenario, the shared overrides, the dispersed keys and
their distributions, the success criteria and the seed (see :mod:`spacempc.studies.campaign`).
Draws are typed values end to end (:meth:`CampaignSpec.run_values`); the ``--set`` strings
(:meth:`CampaignSpec.run_overrides`) exist only for the lines that reproduce a run."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from spacempc import config
from spacempc.config.errors import ScenarioError, num, show, suggest
from spacempc.config.loading import loads_toml, looks_like_path, set_dotted
from spacempc.config.render import toml_literal

__all__ = ["CampaignError", "CampaignSpec", "Dispersion", "Criteria", "DISTRIBUTIONS", "load_spec",
           "loads_spec", "list_builtin", "scenario_with"]

#: Distributions of a dispersion.
DISTRIBUTIONS = ("uniform", "normal", "choice")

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
    final_attitude_error_deg_max : float, optional
        ``final_attitude_error_deg <= this`` (deg), planar models.
    max_constraint_violation_max : float, optional
        ``max_constraint_violation <= this`` (the inequalities' units), models with inequalities.
    require_completed : bool, default True
        The closed loop ran to the end.
    require_clean : bool, default False
        No degraded or failed controller update.
    """

    final_error_m_max: float | None = None
    settling_time_s_max: float | None = None
    final_speed_mps_max: float | None = None
    max_gap_error_m_max: float | None = None
    final_attitude_error_deg_max: float | None = None
    max_constraint_violation_max: float | None = None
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
        data = loads_toml(text, source)
    except ScenarioError as e:
        raise _err(e.message, key=e.key, source=source) from None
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
    for i, d in enumerate(dispersions):
        _check_support(d, f"dispersion[{i}]", base)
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


def _support_values(d: Dispersion) -> list[tuple[str, Any]]:
    """``(what, value)`` pairs spanning every value ``d`` can draw: the interval's ends, each
    choice; ``±1e300`` stands for an untruncated normal's open side."""
    if d.dist == "choice":
        return [(f"choice {_plain(v)!r}", _plain(v)) for v in d.values]
    if d.dist == "uniform":
        return [("low", d.low), ("high", d.high)]
    lo = ("low", d.low) if d.low is not None else ("an untruncated normal's low tail (no low)", -1e300)
    hi = ("high", d.high) if d.high is not None else ("an untruncated normal's high tail (no high)", 1e300)
    return [lo, hi]


def _check_support(d: Dispersion, where: str, base: dict) -> None:
    """Every value ``d`` can draw must be valid for its key (not only run 0's draw)."""
    section, key = d.path.split(".", 1)
    for what, v in _support_values(d):
        cur = base[section][key]
        if d.index is not None:
            value = list(cur)
            value[d.index] = v
        elif isinstance(cur, (list, tuple)) and d.dist != "choice":
            value = [v] * len(cur)
        else:
            value = v
        try:
            scenario_with(base, {d.path: value})
        except ScenarioError as e:
            hint = (" (add low/high: the draws are clipped to [low, high])" if "untruncated" in what else "")
            raise _err(f"{d.key}: {what} is not a valid value: {e.message}{hint}", key=where) from None


def _freeze(v):
    return tuple(_freeze(e) for e in v) if isinstance(v, list) else v


def scenario_with(base: Mapping, values: Mapping[str, Any], source: str | None = None) -> config.Scenario:
    """``base`` (a resolved scenario dict) with typed ``values`` (``{dotted key: value}``) set,
    validated; a mistake names the key and ``source``."""
    data = json.loads(json.dumps(base))  # a deep copy of plain data
    for key, value in values.items():
        set_dotted(data, key, value, source=source)
    return config.from_dict(data, source=source, overridden=set(values))
