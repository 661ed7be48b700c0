"""Each concept declared once: every configuration key is covered by `spacempc show`, the TOML
round trip and the docs; metric names come from Metrics; no module tests a model's name or size."""

from __future__ import annotations

import inspect
import re
from pathlib import Path

import pytest

from spacempc import cli, config
from spacempc import scenario as sc
from spacempc.config.render import reference_markdown
from spacempc.models import SPECS
from spacempc.sim import actuators
from spacempc.sim import metrics as mx

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "spacempc"


def _scenario_of(kind: str) -> sc.Scenario:
    for name in sc.list_builtin():
        s = sc.load(name)
        if s.model.kind == kind:
            return s
    pytest.skip(f"no built-in scenario of model {kind!r}")


@pytest.mark.parametrize("kind", list(SPECS))
def test_show_and_round_trip_cover_every_key(kind, capsys):
    s = _scenario_of(kind)
    assert cli.main(["show", s.name]) == 0
    shown = capsys.readouterr().out
    sections = {}
    for block in shown.split("\n["):
        head, _, body = block.partition("\n")
        name = head.strip("[").split("]")[0]
        sections[name] = {ln.split("=")[0].strip() for ln in body.splitlines() if "=" in ln and not ln.startswith("#")}
    for section in sc.SECTIONS:
        want = {k.name for k in sc.section_keys(section, kind)}
        assert sections.get(section) == want, section
        assert set(s.to_dict()[section]) == want
    assert sc.loads(shown) == s
    # keys owned by other models are not shown, and not accepted
    for k in config.all_keys():
        if k.models and k.dotted not in SPECS[kind].owned_keys:
            assert k.name not in sections[k.section]


def test_every_key_declared_with_a_description():
    keys = config.all_keys()
    assert len({k.dotted for k in keys}) == len(keys)
    for k in keys:
        assert k.doc, k.dotted
        assert k.expected()
        if k.type in ("float", "vec", "number_or_word"):
            assert k.unit, f"{k.dotted}: a number needs its unit ('-' for none)"


def test_docs_are_rendered_from_the_declaration():
    text = (ROOT / "docs" / "configuration.md").read_text(encoding="utf-8")
    assert text == reference_markdown(), "regenerate docs/configuration.md (see its first line)"
    for k in config.all_keys():
        assert f"`{k.dotted}`" in text


def test_actuator_defaults_match_the_declaration():
    section = sc.SECTIONS["actuator"]
    pairs = {actuators.OnOffDeadband: {"u_max": "u_max_N", "deadband": "deadband_N"},
             actuators.Schmitt: {"on_N": "deadband_N", "off_N": "off_N"},
             actuators.PWPF: {"gain": "pwpf_gain", "tau_s": "pwpf_tau_s", "on": "pwpf_on", "off": "pwpf_off"},
             actuators.PWM: {"substeps": "pwm_slots"}}
    for cls, names in pairs.items():
        sig = inspect.signature(cls.__init__).parameters
        for arg, key in names.items():
            assert sig[arg].default == section.model_fields[key].default, f"{cls.__name__}.{arg}"


def test_metric_names_are_declared_once():
    names = mx.names()
    assert len(set(names)) == len(names)
    for report in ("summary", "campaign", "percentile", "histogram", "compare"):
        assert set(mx.names(report)) <= set(names)
    for path in (SRC / "cli.py", SRC / "studies" / "campaign.py", SRC / "studies" / "compare.py"):
        text = path.read_text(encoding="utf-8")
        assert not re.search(r'\(\s*"(completed|final_error_m)",\s*"', text), f"{path.name} lists metric names"


def test_no_module_tests_a_model_name_or_size():
    pattern = re.compile(r"""(==|!=)\s*["'](rigid|chain)["']|\bnx\s*==\s*[1-9]|== 6\b""")
    for path in SRC.rglob("*.py"):
        if "models" in path.parts or "core" in path.parts:
            continue
        for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            assert not pattern.search(line), f"{path.relative_to(SRC)}:{i}: {line.strip()}"


def test_typed_edits():
    s = sc.load("direct")
    t = s.updated(solver={"N": 100})
    assert t.solver.N == 100 and s.solver.N == 50
    assert s.with_values({"actuator.kind": "ideal"}).actuator.kind == "ideal"
    with pytest.raises(config.ScenarioError, match=r"solver\.N: expected an integer >= 1"):
        s.updated(solver={"N": 0})
    with pytest.raises(config.ScenarioError, match="did you mean 'kmax'"):
        s.updated(solver={"kmx": 3})
