"""Comparison study (issue 5): the paper's ON-OFF deadband against anti-chatter / fuel remedies.

Each *variant* is a named set of typed edits (``{"actuator.kind": "pwpf"}``, applied with
:meth:`spacempc.config.Scenario.with_values`) on top of a base scenario; :func:`compare` runs the paper's
setting and every variant on one or both paper scenarios and returns a
:class:`ComparisonTable` of the figures of merit (final error, settling time, max gap error,
impulse, propellant, firings, shortest pulse, time with both opposing thrusters on).
:func:`compare_to_dir` (``spacempc compare``) also writes the table as Markdown, CSV and JSON
and the figures, atomically.

Numerics only: this module never imports matplotlib (figures come from
:mod:`spacempc.plotting`, imported only when they are drawn).

Examples
--------
>>> table = compare("cooperative", variants=["paper", "signed_pwpf"])   # doctest: +SKIP
>>> print(table.to_markdown())                                          # doctest: +SKIP
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from spacempc import config
from spacempc.config.errors import ScenarioError
from spacempc.config.render import override_string
from spacempc.factories import build
from spacempc.io import atomic_dir, atomic_write, check_output_dir
from spacempc.progress import progress
from spacempc.sim import metrics as mx

__all__ = ["VARIANTS", "PAPER_SCENARIOS", "COLUMNS", "ComparisonTable", "compare", "compare_to_dir",
           "best_variant"]

#: The paper's two scenarios (``compare all`` runs both).
PAPER_SCENARIOS = ("direct", "cooperative")

#: Speed-limited tracking (issue 5): a cruise speed suits one move length and time budget, so
#: the cruise variants' edits depend on the scenario (``"*"``: any other scenario).
_CRUISE = {
    "direct": {"cost.v_cruise_m_per_s": 1.5, "cost.cruise_tau_s": 2.0, "cost.huber_m": 0.5},
    "*": {"cost.v_cruise_m_per_s": 0.5, "cost.cruise_tau_s": 4.0, "cost.huber_m": 0.5},
}
_SIGNED = {"cost.input_mode": "signed"}
_PWPF = {"actuator.kind": "pwpf", "actuator.pwpf_tau_s": 2.0}

#: Built-in variants: name -> (description, edits). ``paper`` is the reference. Edits are typed
#: values at dotted keys (every scenario) or a mapping ``scenario name -> edits`` with ``"*"``
#: for the rest.
VARIANTS: dict[str, tuple[str, Mapping[str, Any]]] = {
    "paper": ("paper: deadband f_t = 5 N (eq. 4-5), thruster pair, +g1 v dummy term", {}),
    "schmitt": ("Schmitt trigger on 5 N / off 2.5 N, min on/off 0.2 s",
                {"actuator.kind": "schmitt", "actuator.off_N": 2.5, "actuator.min_on_s": 0.2,
                 "actuator.min_off_s": 0.2}),
    "pwpf": ("PWPF K_m 4.5, tau 2 s, on 0.45 / off 0.15", {"actuator.kind": "pwpf"}),
    "pwm": ("PWM, 10 slots per sample, min on-time 0.002 s",
            {"actuator.kind": "pwm", "actuator.pwm_slots": 10, "actuator.min_on_s": 0.002}),
    "sigma_delta": ("impulse-matching pulses (sigma-delta), 2 slots of 5 ms per sample, no dead zone",
                    {"actuator.kind": "sigma_delta", "actuator.sigma_delta_slots": 2}),
    "opposing": ("cost + w_opp (-u1 u2), w_opp = 1 1/N^2", {"cost.w_opposing": 1.0}),
    "fuel": ("cost + w_fuel (sqrt(u^2 + eps^2) - eps), w_fuel = 100 1/N, eps = 2 N",
             {"cost.w_fuel": 100.0, "cost.fuel_eps_N": 2.0}),
    "signed": ("one signed force per axis (box [-50, 50] N, barrier centred at 0) + deadband",
               dict(_SIGNED)),
    "signed_pwpf": ("signed force + PWPF (tau 2 s)", {**_SIGNED, **_PWPF}),
    "signed_cruise": ("signed force + deadband, speed-limited velocity reference vel - vc tanh(e / (vc tau)) "
                      "and pseudo-Huber position error (direct: vc 1.5 m/s, tau 2 s; else vc 0.5 m/s, "
                      "tau 4 s; d 0.5 m)",
                      {k: {**_SIGNED, **v} for k, v in _CRUISE.items()}),
    "signed_cruise_pwpf": ("signed_cruise + PWPF (tau 2 s)",
                           {k: {**_SIGNED, **v, **_PWPF} for k, v in _CRUISE.items()}),
}

#: Columns of the table, in order: (key, header with unit).
COLUMNS: tuple[tuple[str, str], ...] = (
    ("scenario", "scenario"),
    ("variant", "variant"),
    *((m, mx.label(m)) for m in mx.names("compare") if m != "completed"),
    ("firings_change_pct", "firings vs paper (%)"),
    ("impulse_change_pct", "impulse vs paper (%)"),
    ("completed", mx.label("completed")),
)


@dataclass
class ComparisonTable:
    """Result of :func:`compare`: one row per (scenario, variant).

    Attributes
    ----------
    rows : list of dict
        Keys of :data:`COLUMNS` (values float, int, bool, str or ``None`` where not applicable)
        plus ``description`` and ``overrides``.
    results : dict
        ``(scenario, variant) -> spacempc.sim.result.Result`` (for figures); not serialised.
    best : dict
        ``scenario -> name of the best variant`` (see :func:`best_variant`).
    """

    rows: list[dict[str, Any]] = field(default_factory=list)
    results: dict[tuple[str, str], Any] = field(default_factory=dict, repr=False)
    best: dict[str, str] = field(default_factory=dict)

    def row(self, scenario: str, variant: str) -> dict[str, Any]:
        """The row of ``variant`` on ``scenario``; KeyError naming them if absent."""
        for r in self.rows:
            if r["scenario"] == scenario and r["variant"] == variant:
                return r
        raise KeyError(f"no row for scenario {scenario!r}, variant {variant!r}")

    @property
    def scenarios(self) -> list[str]:
        return list(dict.fromkeys(r["scenario"] for r in self.rows))

    def to_csv(self) -> str:
        """CSV text: a header of the :data:`COLUMNS` keys (units in the names), one line per row."""
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        keys = [k for k, _ in COLUMNS]
        w.writerow(keys)
        for r in self.rows:
            w.writerow(["" if r.get(k) is None else _csv_value(r.get(k)) for k in keys])
        return buf.getvalue()

    def to_markdown(self) -> str:
        """Markdown table (headers with units), then the best variant per scenario."""
        heads = [h for _, h in COLUMNS]
        lines = ["| " + " | ".join(heads) + " |", "|" + "|".join("---" for _ in heads) + "|"]
        for r in self.rows:
            name = r["variant"] + (" **(best)**" if self.best.get(r["scenario"]) == r["variant"] else "")
            cells = [name if k == "variant" else _md_value(r.get(k)) for k, _ in COLUMNS]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
        lines.append("Variants:")
        seen = set()
        for r in self.rows:
            ov = ", ".join(r.get("overrides") or ()) or "(none)"
            if (r["variant"], ov) in seen:
                continue
            differs = any(q["variant"] == r["variant"] and
                          (", ".join(q.get("overrides") or ()) or "(none)") != ov for q in self.rows)
            where = f" ({r['scenario']})" if differs else ""
            seen.add((r["variant"], ov))
            lines.append(f"- `{r['variant']}`{where}: {r.get('description', '')} -- `{ov}`")
        return "\n".join(lines) + "\n"

    def to_json(self) -> dict[str, Any]:
        from spacempc.sim.result import to_jsonable

        return to_jsonable({"rows": self.rows, "best": self.best})


def _csv_value(v) -> str:
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ""
    return str(v)


def _md_value(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _resolve_variants(variants) -> list[tuple[str, str, tuple[str, ...]]]:
    if variants is None:
        variants = list(VARIANTS)
    if isinstance(variants, str):
        variants = [v.strip() for v in variants.split(",") if v.strip()]
    out = []
    for v in variants:
        if isinstance(v, str):
            if v not in VARIANTS:
                raise ScenarioError(f"unknown variant {v!r}; known: {', '.join(VARIANTS)}",
                                       key="variants")
            desc, ov = VARIANTS[v]
            out.append((v, desc, _as_overrides(ov)))
        elif isinstance(v, Sequence) and len(v) == 2 and isinstance(v[0], str):
            out.append((v[0], v[0], _as_overrides(v[1])))
        else:
            raise ScenarioError(f"expected a variant name or (name, overrides), got {v!r}",
                                   key="variants")
    names = [v[0] for v in out]
    if "paper" not in names:
        desc, ov = VARIANTS["paper"]
        out.insert(0, ("paper", desc, _as_overrides(ov)))
    if len(set(names)) != len(names):
        raise ScenarioError(f"variant names repeat: {names}", key="variants")
    return out


def _as_overrides(ov):
    """Typed edits ``{dotted key: value}``, or a mapping ``scenario name -> edits`` (``"*"``: the
    rest); a sequence of ``"key=value"`` strings (the API's boundary) is parsed here, once."""
    if isinstance(ov, Mapping):
        if ov and all(isinstance(v, Mapping) for v in ov.values()):
            return {str(k): dict(v) for k, v in ov.items()}
        return dict(ov)
    if isinstance(ov, str):
        ov = [ov]
    return dict(config.parse_override(item) for item in ov)


def _edits_for(ov: Mapping, scenario_name: str) -> dict:
    """The typed edits of a variant on ``scenario_name``."""
    if ov and all(isinstance(v, Mapping) for v in ov.values()):
        return dict(ov.get(scenario_name, ov.get("*", {})))
    return dict(ov)


def _overrides_for(ov, scenario_name: str) -> tuple[str, ...]:
    """The ``--set`` list that reproduces a variant on ``scenario_name`` (for the reports)."""
    return tuple(override_string(k, v) for k, v in _edits_for(_as_overrides(ov), scenario_name).items())


def _resolve_scenarios(scenario) -> list[str]:
    if isinstance(scenario, str) and scenario == "all":
        return list(PAPER_SCENARIOS)
    if isinstance(scenario, (str, os.PathLike)):
        return [scenario]
    return list(scenario)


def _pct(v, ref) -> float | None:
    if v is None or ref is None or ref == 0:
        return None
    return 100.0 * (float(v) - float(ref)) / float(ref)


def best_variant(table: ComparisonTable, scenario: str) -> str:
    """The best remedy on ``scenario``: among completed variants whose final error and max gap
    error are no worse than the paper's and whose opposing thrusters are never on together, the
    one with the smallest ``firings / paper firings + impulse / paper impulse``; if none
    qualifies, the smallest score overall. ``"paper"`` when it is the only row."""
    rows = [r for r in table.rows if r["scenario"] == scenario]
    paper = next(r for r in rows if r["variant"] == "paper")

    def score(r):
        f = r["firings"] / paper["firings"] if paper["firings"] else r["firings"]
        i = r["impulse_Ns"] / paper["impulse_Ns"] if paper["impulse_Ns"] else r["impulse_Ns"]
        return f + i

    def ok(r):
        def no_worse(k):
            a, b = r.get(k), paper.get(k)
            return b is None or (a is not None and a <= b + 1e-12)
        return (r["completed"] and no_worse("final_error_m") and no_worse("max_gap_error_m")
                and not (r.get("time_both_on_s") or 0.0) > 0.0)

    others = [r for r in rows if r["variant"] != "paper"]
    if not others:
        return "paper"
    good = [r for r in others if ok(r)] or others
    return min(good, key=score)["variant"]


def compare(scenario: str | os.PathLike | Iterable = "cooperative", *, variants=None,
            overrides: Iterable[str] = (), duration_s: float | None = None,
            keep_results: bool = True) -> ComparisonTable:
    """Run the paper's setting and each variant on one or more scenarios.

    Parameters
    ----------
    scenario : str, path, or iterable of them, default "cooperative"
        Base scenario(s); ``"all"`` means both paper scenarios (:data:`PAPER_SCENARIOS`).
    variants : iterable of str or (name, overrides), or comma-separated str, optional
        Names from :data:`VARIANTS` (default: all of them) or custom ``(name, [overrides])``
        (or ``(name, {scenario name: [overrides], "*": [overrides]})``); ``paper`` is always
        included (first) as the reference.
    overrides : iterable of str
        ``section.key=value`` applied to the base before every variant's own overrides.
    duration_s : float, optional
        Simulated time (s) instead of the scenario's (e.g. short runs in tests).
    keep_results : bool, default True
        Keep every :class:`~spacempc.sim.result.Result` in ``table.results`` (needed for figures).

    Returns
    -------
    ComparisonTable

    Raises
    ------
    spacempc.scenario.ScenarioError
        For an unknown scenario/variant or a bad override (all are validated before any run).
    """
    base_over = list(overrides)
    if duration_s is not None:
        d = float(duration_s)
        if not (math.isfinite(d) and d > 0):
            raise ScenarioError(f"expected a duration > 0 s, got {duration_s!r}", key="duration_s")
        base_over.append(f"simulation.duration_s={d!r}")  # the --set boundary
    vs = _resolve_variants(variants)
    plan = []
    for name in _resolve_scenarios(scenario):
        base = config.load(name, base_over)
        for vname, desc, ov in vs:
            edits = _edits_for(ov, base.name)
            shown = tuple(override_string(k, v) for k, v in edits.items())
            plan.append((base.name, vname, desc, shown, base.with_values(edits)))
    table = ComparisonTable()
    for sname, vname, desc, ov, s in progress(plan, desc="compare", unit="run"):
        built = build(s)
        result = built.simulate()
        m = result.metrics(built.task)
        row = {k: getattr(m, k) for k in mx.names("compare")}
        row.update(scenario=sname, variant=vname, description=desc, overrides=list(ov))
        table.rows.append(row)
        if keep_results:
            table.results[(sname, vname)] = result
    for sname in table.scenarios:
        paper = table.row(sname, "paper")
        for r in table.rows:
            if r["scenario"] == sname:
                r["firings_change_pct"] = _pct(r["firings"], paper["firings"])
                r["impulse_change_pct"] = _pct(r["impulse_Ns"], paper["impulse_Ns"])
        table.best[sname] = best_variant(table, sname)
    return table


def compare_to_dir(scenario, out_dir, *, variants=None, overrides: Iterable[str] = (),
                   duration_s: float | None = None, figures: bool = True) -> ComparisonTable:
    """``spacempc compare``: run :func:`compare` and write, atomically, into ``out_dir``:
    ``comparison.md``, ``comparison.csv``, ``summary.json`` (rows and best variants) and, with
    ``figures``, per scenario ``<name>_actuator_paper_vs_best.png`` and
    ``<name>_firings_impulse.png``."""
    check_output_dir(out_dir)  # fail before minutes of simulation
    table = compare(scenario, variants=variants, overrides=overrides, duration_s=duration_s,
                    keep_results=figures)
    with atomic_dir(out_dir) as tmp:
        atomic_write(tmp / "comparison.md", table.to_markdown())
        atomic_write(tmp / "comparison.csv", table.to_csv())
        atomic_write(tmp / "summary.json", json.dumps(table.to_json(), indent=2) + "\n")
        if figures:
            from spacempc import plotting

            for sname in table.scenarios:
                best = table.best[sname]
                fig = plotting.plot_actuator_comparison(
                    table.results[(sname, "paper")], table.results[(sname, best)],
                    labels=("paper deadband", f"best remedy: {best}"))
                atomic_write(tmp / f"{sname}_actuator_paper_vs_best.png", lambda p, f=fig: f.savefig(p, dpi=150))
                rows = [r for r in table.rows if r["scenario"] == sname]
                fig = plotting.plot_firings_impulse(rows, title=f"{sname}: firings and impulse")
                atomic_write(tmp / f"{sname}_firings_impulse.png", lambda p, f=fig: f.savefig(p, dpi=150))
    return table
