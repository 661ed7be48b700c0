"""Scenario files: loading, overrides, validation messages, round trip, building."""

from __future__ import annotations

import math
import pickle

import pytest
import tomli_w
from hypothesis import given, settings
from hypothesis import strategies as st

from spacempc import scenario as sc
from spacempc.scenario import ScenarioError

BUILTINS = ("direct", "cooperative")


def _data(name: str) -> dict:
    """The resolved dict of a built-in scenario (a fresh copy)."""
    return sc.load(name).to_dict()


# ----------------------------------------------------------------------------------------------
# Built-ins and the paper's values (SPEC 6-7)
# ----------------------------------------------------------------------------------------------


def test_list_builtin():
    assert set(BUILTINS) <= set(sc.list_builtin())


def test_direct_holds_the_papers_values():
    s = sc.load("direct")
    assert s.model.kind == "rigid" and s.model.mass_kg == 90.0
    assert s.task.x0 == (0.0, 0.0) and s.task.x_target == (25.0, 0.0)
    assert s.cost.Q == (900.0, 5e3) and s.cost.R == (1.0, 1.0) and s.cost.r_dummy == (0.0, 0.0)
    assert s.cost.g1 == 1.0 and s.cost.S_f == (0.0, 0.0) and s.cost.w_gap is None
    assert s.bounds.u_min_N == (0.0, -50.0) and s.bounds.u_max_N == (50.0, 0.0)
    assert (s.solver.N, s.solver.kmax, s.solver.h) == (50, 5, 1e-6)
    assert s.zeta == pytest.approx(100.0)
    assert (s.horizon.T_f_s, s.horizon.alpha_per_s) == (3.0, 1.0)
    assert (s.actuator.kind, s.actuator.u_max_N, s.actuator.deadband_N) == ("onoff", 50.0, 5.0)
    assert (s.simulation.dt_s, s.simulation.duration_s) == (0.01, 30.0)
    assert s.passive_position_index == 0


def test_cooperative_holds_the_papers_values():
    s = sc.load("cooperative")
    m = s.model
    assert m.kind == "chain" and m.masses_kg == (90.0, 400.0, 90.0)
    assert m.stiffness_N_per_m == (10.0, 10.0) and m.damping_Ns_per_m == (1000.0, 1000.0)
    assert m.rest_length_m == 1.5
    assert s.task.x0 == (1.5, 0.0, 0.0, 0.0, -1.5, 0.0)
    assert s.task.x_target == (26.5, 0.0, 25.0, 0.0, 23.5, 0.0)
    assert s.task.gap_m == 1.5
    assert s.cost.Q == (4e3, 1e5) * 3 and s.cost.g1 == 10.0 and s.cost.w_gap == 200.0
    assert s.simulation.duration_s == 80.0
    assert s.passive_position_index == 2  # x3


# ----------------------------------------------------------------------------------------------
# Round trip and resolution
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", BUILTINS)
@pytest.mark.parametrize("comments", [True, False])
def test_round_trip_toml(name, comments, tmp_path):
    s = sc.load(name)
    text = s.to_toml(comments=comments)
    assert sc.loads(text) == s
    path = tmp_path / "resolved.toml"
    path.write_text(text)
    again = sc.load(path)
    assert again == s
    assert again.to_toml(comments=comments) == text  # idempotent


@pytest.mark.parametrize("name", BUILTINS)
def test_round_trip_dict(name):
    s = sc.load(name, ["solver.N=80", "solver.zeta=42.5", "cost.S_f=" + str([1.0] * sc.load(name).kind.nx)])
    assert sc.from_dict(s.to_dict()) == s
    assert sc.loads(tomli_w.dumps(s.to_dict())) == s  # any TOML writer will do


def test_minimal_file_gets_defaults(tmp_path):
    path = tmp_path / "mini.toml"
    path.write_text(
        "[model]\nkind = 'rigid'\nmass_kg = 90\n"
        "[task]\nx0 = [0, 0]\nx_target = [25, 0]\n"
        "[cost]\nQ = [900, 5000]\ng1 = 1\n"
        "[simulation]\nduration_s = 30\n"
    )
    s = sc.load(path)
    assert s.name == "mini"  # from the file name
    assert s.model.mass_kg == 90.0 and isinstance(s.model.mass_kg, float)
    assert s.cost.S_f == (0.0, 0.0) and s.cost.R == (1.0, 1.0)
    assert s.solver.zeta == "1/dt" and s.zeta == 100.0
    resolved = s.to_dict()
    for section in ("solver", "horizon", "actuator", "plant", "simulation", "bounds"):
        assert resolved[section], section
    # the mini scenario is the paper's direct one apart from identity and the metrics band
    direct = sc.load("direct")
    assert (s.model, s.task, s.cost, s.bounds, s.solver, s.horizon, s.actuator, s.simulation) == (
        direct.model, direct.task, direct.cost, direct.bounds, direct.solver, direct.horizon,
        direct.actuator, direct.simulation)


def test_scenario_is_frozen():
    s = sc.load("direct")
    with pytest.raises(AttributeError):
        s.solver.N = 3  # type: ignore[misc]


# ----------------------------------------------------------------------------------------------
# Overrides
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "item, path, value",
    [
        ("solver.N=100", ("solver", "N"), 100),
        ("solver.h=1e-7", ("solver", "h"), 1e-7),
        ("solver.zeta=50", ("solver", "zeta"), 50.0),
        ("solver.zeta=1/dt", ("solver", "zeta"), "1/dt"),
        ('actuator.kind="ideal"', ("actuator", "kind"), "ideal"),
        ("actuator.kind=ideal", ("actuator", "kind"), "ideal"),  # bare word -> string
        ("cost.Q=[1, 2]", ("cost", "Q"), (1.0, 2.0)),
        ("model.mass_kg=100", ("model", "mass_kg"), 100.0),
        (" horizon.alpha_per_s = 0 ", ("horizon", "alpha_per_s"), 0.0),
        ('scenario.description="a # b"', ("scenario", "description"), "a # b"),
        ("plant.substeps=4", ("plant", "substeps"), 4),
    ],
)
def test_overrides(item, path, value):
    s = sc.load("direct", [item])
    assert getattr(getattr(s, path[0]), path[1]) == value


def test_later_override_wins_and_input_is_not_mutated():
    data = _data("direct")
    before = repr(data)
    out = sc.apply_overrides(data, ["solver.N=10", "solver.N=20"])
    assert out["solver"]["N"] == 20
    assert repr(data) == before


def test_zeta_follows_dt_unless_set():
    assert sc.load("direct", ["simulation.dt_s=0.02"]).zeta == pytest.approx(50.0)
    assert sc.load("direct", ["simulation.dt_s=0.02", "solver.zeta=10"]).zeta == 10.0


def test_with_overrides_and_replace():
    s = sc.load("direct")
    assert s.with_overrides(["solver.N=7"]).solver.N == 7
    assert s.replace(solver={"kmax": 9}).solver.kmax == 9
    assert s.solver.N == 50  # unchanged


def test_model_kind_switch_by_override_names_the_leftover_key():
    # switching kind keeps the rigid-only keys, which are then rejected by name
    with pytest.raises(ScenarioError, match=r"model\.mass_kg.*not a key of model\.kind = 'chain'"):
        sc.load("direct", ["model.kind=chain"])


# ----------------------------------------------------------------------------------------------
# Bad input: TOML content (table-driven)
# ----------------------------------------------------------------------------------------------


def _set(section, key, value):
    def f(d):
        d.setdefault(section, {})[key] = value

    return f


def _delete(section, key=None):
    def f(d):
        if key is None:
            del d[section]
        else:
            del d[section][key]

    return f


# (id, base scenario, mutation of its dict, text the message must contain)
BAD_CONTENT = [
    ("mass-negative", "direct", _set("model", "mass_kg", -5.0), "model.mass_kg"),
    ("mass-zero", "direct", _set("model", "mass_kg", 0), "model.mass_kg"),
    ("mass-string", "direct", _set("model", "mass_kg", "heavy"), "model.mass_kg"),
    ("mass-bool", "direct", _set("model", "mass_kg", True), "model.mass_kg"),
    ("kind-typo", "direct", _set("model", "kind", "rigidd"), "did you mean 'rigid'"),
    ("unknown-key", "direct", _set("solver", "NN", 3), "solver.NN"),
    ("unknown-key-suggest", "direct", _set("solver", "kmx", 3), "did you mean 'kmax'"),
    ("unknown-section", "direct", _set("solvr", "N", 3), "did you mean 'solver'"),
    ("N-zero", "direct", _set("solver", "N", 0), "solver.N"),
    ("N-float", "direct", _set("solver", "N", 50.5), "solver.N"),
    ("N-integral-float", "direct", _set("solver", "N", 50.0), "solver.N"),
    ("N-string", "direct", _set("solver", "N", "50"), "solver.N"),
    ("kmax-zero", "direct", _set("solver", "kmax", 0), "solver.kmax"),
    ("h-too-big", "direct", _set("solver", "h", 2.0), "solver.h"),
    ("zeta-negative", "direct", _set("solver", "zeta", -1.0), "solver.zeta"),
    ("zeta-bad-string", "direct", _set("solver", "zeta", "2/dt"), "solver.zeta"),
    ("shooting", "direct", _set("solver", "shooting", "double"), "solver.shooting"),
    ("dt-zero", "direct", _set("simulation", "dt_s", 0.0), "simulation.dt_s"),
    ("duration-below-dt", "direct", _set("simulation", "duration_s", 0.001), "simulation.duration_s"),
    ("duration-bool", "direct", _set("simulation", "duration_s", True), "simulation.duration_s"),
    ("horizon-negative", "direct", _set("horizon", "T_f_s", -1.0), "horizon.T_f_s"),
    ("horizon-nan", "direct", _set("horizon", "T_f_s", math.nan), "horizon.T_f_s"),
    ("alpha-inf", "direct", _set("horizon", "alpha_per_s", math.inf), "horizon.alpha_per_s"),
    ("alpha-negative", "direct", _set("horizon", "alpha_per_s", -1.0), "horizon.alpha_per_s"),
    ("Q-inf", "direct", _set("cost", "Q", [1.0, math.inf]), "cost.Q"),
    ("Q-length", "direct", _set("cost", "Q", [1.0, 2.0, 3.0]), "cost.Q"),
    ("Q-scalar", "direct", _set("cost", "Q", 5.0), "cost.Q"),
    ("Q-strings", "direct", _set("cost", "Q", ["a", "b"]), "cost.Q"),
    ("R-negative", "direct", _set("cost", "R", [-1.0, 1.0]), "cost.R"),
    ("g1-negative", "direct", _set("cost", "g1", -1.0), "cost.g1"),
    ("S_f-length", "direct", _set("cost", "S_f", [0.0]), "cost.S_f"),
    ("w_gap-on-rigid", "direct", _set("cost", "w_gap", 1.0), "cost.w_gap"),
    ("bounds-crossed", "direct", _set("bounds", "u_min_N", [60.0, -50.0]), "bounds.u_min_N"),
    ("bounds-equal", "direct", _set("bounds", "u_max_N", [0.0, 0.0]), "bounds.u_min_N"),
    ("bounds-length", "direct", _set("bounds", "u_max_N", [50.0]), "bounds.u_max_N"),
    ("deadband-negative", "direct", _set("actuator", "deadband_N", -1.0), "actuator.deadband_N"),
    ("deadband-above-umax", "direct", _set("actuator", "deadband_N", 60.0), "actuator.deadband_N"),
    ("actuator-kind", "direct", _set("actuator", "kind", "bangbang"), "actuator.kind"),
    ("x0-length", "direct", _set("task", "x0", [0.0]), "task.x0"),
    ("x_target-missing", "direct", _delete("task", "x_target"), "task.x_target"),
    ("model-missing", "direct", _delete("model"), "model"),
    ("kind-missing", "direct", _delete("model", "kind"), "model.kind"),
    ("model-not-table", "direct", lambda d: d.__setitem__("model", 3), "model"),
    ("passive-out-of-range", "direct", _set("model", "passive_index", 5), "model.passive_index"),
    ("substeps-zero", "direct", _set("plant", "substeps", 0), "plant.substeps"),
    ("band-one", "direct", _set("task", "settle_band", 1.0), "task.settle_band"),
    ("chain-mass_kg", "cooperative", _set("model", "mass_kg", 90.0), "model.mass_kg"),
    ("chain-stiffness-negative", "cooperative", _set("model", "stiffness_N_per_m", [-1.0, 10.0]),
     "model.stiffness_N_per_m"),
    ("chain-damping-length", "cooperative", _set("model", "damping_Ns_per_m", [1000.0]),
     "model.damping_Ns_per_m"),
    ("chain-mass-zero", "cooperative", _set("model", "masses_kg", [90.0, 0.0, 90.0]),
     "model.masses_kg"),
    ("chain-rest-negative", "cooperative", _set("model", "rest_length_m", -1.5), "model.rest_length_m"),
    ("chain-Q-rigid-length", "cooperative", _set("cost", "Q", [900.0, 5e3]), "cost.Q"),
    ("chain-gap-missing", "cooperative", _delete("task", "gap_m"), "task.gap_m"),
    ("chain-w_gap-negative", "cooperative", _set("cost", "w_gap", -200.0), "cost.w_gap"),
]


@pytest.mark.parametrize("case", BAD_CONTENT, ids=[c[0] for c in BAD_CONTENT])
def test_bad_content_in_a_file(case, tmp_path):
    _, base, mutate, culprit = case
    data = _data(base)
    mutate(data)
    path = tmp_path / f"{base}.toml"
    path.write_text(tomli_w.dumps(data))
    with pytest.raises(ScenarioError) as info:
        sc.load(path)
    msg = str(info.value)
    assert culprit in msg
    assert str(path) in msg  # names the file
    assert "\n" not in msg


@pytest.mark.parametrize("case", BAD_CONTENT, ids=[c[0] for c in BAD_CONTENT])
def test_bad_content_in_a_dict(case):
    _, base, mutate, culprit = case
    data = _data(base)
    mutate(data)
    with pytest.raises(ScenarioError) as info:
        sc.from_dict(data)
    assert culprit in str(info.value)
    assert isinstance(info.value, ValueError)


def test_error_names_expected_and_given():
    data = _data("direct")
    data["model"]["mass_kg"] = -5
    with pytest.raises(ScenarioError) as info:
        sc.from_dict(data, source="x.toml")
    err = info.value
    assert err.key == "model.mass_kg" and err.source == "x.toml"
    assert str(err) == "x.toml: model.mass_kg: expected a number > 0 (kg), got -5"


def test_vector_length_message_names_the_model():
    with pytest.raises(ScenarioError, match=r"cost\.Q: expected 6 values \(model 'chain' has 6 states\)"):
        sc.load("cooperative", ["cost.Q=[1, 2]"])


def test_error_pickles():
    err = ScenarioError("bad", key="solver.N", source="--set")
    again = pickle.loads(pickle.dumps(err))
    assert str(again) == str(err) and again.key == "solver.N"


# ----------------------------------------------------------------------------------------------
# Bad input: files and TOML syntax
# ----------------------------------------------------------------------------------------------


def test_malformed_toml_reports_the_line(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("[model]\nkind = 'rigid'\nmass_kg = = 3\n")
    with pytest.raises(ScenarioError, match=r"bad\.toml: invalid TOML: .*line 3"):
        sc.load(path)


def test_duplicate_key_is_malformed(tmp_path):
    path = tmp_path / "dup.toml"
    path.write_text("[model]\nkind = 'rigid'\nkind = 'chain'\n")
    with pytest.raises(ScenarioError, match="invalid TOML"):
        sc.load(path)


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda p: p / "missing.toml", "no such scenario file"),
        (lambda p: p, "is a directory"),
        (lambda p: (p / "bin.toml").write_bytes(b"\xff\xfe[model]") and p / "bin.toml", "not UTF-8"),
    ],
    ids=["missing", "directory", "not-utf8"],
)
def test_bad_files(make, match, tmp_path):
    path = make(tmp_path)
    with pytest.raises(ScenarioError, match=match):
        sc.load(path)


def test_unknown_builtin_suggests():
    with pytest.raises(ScenarioError, match=r"unknown built-in scenario 'directt' \(did you mean 'direct'\?\)"):
        sc.load("directt")


# ----------------------------------------------------------------------------------------------
# Bad input: --set (table-driven)
# ----------------------------------------------------------------------------------------------

BAD_SET = [
    ("no-equals", "solver.N", "KEY=VALUE"),
    ("empty-key", "=5", "dotted key"),
    ("not-dotted", "N=5", "'N'"),
    ("bad-key-chars", "solver.N!=5", "solver.N!"),
    ("empty-value", "solver.N=", "solver.N"),
    ("unclosed-list", "solver.N=[1,", "solver.N"),
    ("unclosed-string", 'actuator.kind="ideal', "actuator.kind"),
    ("two-values", "solver.N=1 2", "solver.N"),
    ("through-a-value", "solver.N.x=1", "solver.N.x"),
    ("bare-word-for-int", "solver.N=abc", "solver.N"),
    ("zero-N", "solver.N=0", "solver.N"),
    ("nan", "solver.h=nan", "solver.h"),
    ("negative-inf", "horizon.T_f_s=-inf", "horizon.T_f_s"),
    ("unknown-key", "solver.kmaxx=5", "did you mean 'kmax'"),
    ("unknown-section", "actuatr.kind=ideal", "did you mean 'actuator'"),
    ("wrong-kind-value", "actuator.kind=idael", "did you mean 'ideal'"),
    ("date", "simulation.duration_s=1979-05-27", "simulation.duration_s"),
    ("table", "solver={N=5}", "'solver'"),
    ("huge-int", "model.mass_kg=" + "9" * 400, "model.mass_kg"),
]


@pytest.mark.parametrize("case", BAD_SET, ids=[c[0] for c in BAD_SET])
def test_bad_set(case):
    _, item, culprit = case
    with pytest.raises(ScenarioError) as info:
        sc.load("direct", [item])
    msg = str(info.value)
    assert culprit in msg
    assert msg.startswith("--set"), msg
    assert "\n" not in msg


def test_bad_set_value_attributed_to_set_not_file():
    with pytest.raises(ScenarioError) as info:
        sc.load("direct", ["solver.N=0"])
    assert info.value.source == "--set" and info.value.key == "solver.N"


# ----------------------------------------------------------------------------------------------
# Bad input: the API
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "call, culprit",
    [
        (lambda: sc.from_dict(42), "mapping"),
        (lambda: sc.loads(b"[model]"), "TOML text"),
        (lambda: sc.load("direct").replace(solvr={"N": 3}), "did you mean 'solver'"),
        (lambda: sc.load("direct").replace(solver=3), "solver"),
        (lambda: sc.apply_overrides({}, [3]), "KEY=VALUE"),
        (lambda: sc.parse_override("a.b=c=d"), "a.b"),
        (lambda: sc.loads("[model]\nkind='rigid'\n", source="inline"), "model.mass_kg"),
    ],
    ids=["from_dict-int", "loads-bytes", "replace-section", "replace-not-mapping",
         "override-not-str", "override-two-equals", "loads-missing-key"],
)
def test_bad_api_calls(call, culprit):
    with pytest.raises(ScenarioError) as info:
        call()
    assert culprit in str(info.value)


def test_apply_overrides_accepts_one_string():
    assert sc.apply_overrides({}, "solver.N=3") == {"solver": {"N": 3}}


def test_build_rejects_non_scenario():
    with pytest.raises(TypeError, match="Scenario"):
        sc.build("direct")


# ----------------------------------------------------------------------------------------------
# Fuzz: the --set parser gives a valid scenario or one clean ScenarioError
# ----------------------------------------------------------------------------------------------

_KEYS = list(dict.fromkeys(k.dotted for k in sc.all_keys()))
_values = st.one_of(
    st.text(max_size=30),
    st.integers().map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.lists(st.floats(-1e3, 1e3), max_size=7).map(str),
    st.sampled_from(["ideal", "onoff", "1/dt", "true", "nan", "[", '"x"', "{a=1}", "1e-6", "chain"]),
)
_items = st.one_of(
    st.text(max_size=40),
    st.tuples(st.sampled_from(_KEYS + ["solver.NN", "x.y", "solver.N.x"]), _values).map(
        lambda kv: f"{kv[0]}={kv[1]}"
    ),
)


@settings(max_examples=300, deadline=None)
@given(st.lists(_items, max_size=3), st.sampled_from(BUILTINS))
def test_fuzz_set(items, name):
    try:
        s = sc.load(name, items)
    except ScenarioError as e:
        assert "\n" not in str(e)
        return
    assert isinstance(s, sc.Scenario)
    assert sc.loads(s.to_toml()) == s


# ----------------------------------------------------------------------------------------------
# Building (needs the solver stack)
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", BUILTINS)
def test_build(name):
    s = sc.load(name)
    b = sc.build(s)
    nx = s.kind.nx
    assert b.ocp.nx == nx and b.controller.nx == nx and b.controller.nu == 2
    assert b.controller.dt == s.simulation.dt_s
    assert b.x0.shape == (nx,) and b.x_target.shape == (nx,)
    assert b.task.passive_index == s.passive_position_index
    assert b.task.target_m == 25.0
    assert len(b.task.gaps) == (2 if name == "cooperative" else 0)


def test_build_settings_and_horizon():
    s = sc.load("direct", ["solver.N=20", "solver.kmax=3", "horizon.alpha_per_s=0"])
    st_ = sc.build_settings(s)
    assert (st_.N, st_.kmax, st_.dt, st_.zeta_value) == (20, 3, 0.01, 100.0)
    h = sc.build_horizon(s)
    assert h.fixed and h(0.0) == 3.0


def test_ideal_actuator():
    from spacempc.sim import actuators

    assert isinstance(sc.build_actuator(sc.load("direct", ["actuator.kind=ideal"])), actuators.Ideal)
    assert isinstance(sc.build_actuator(sc.load("direct")), actuators.OnOffDeadband)


def test_unimplemented_shooting_is_a_scenario_error():
    s = sc.load("direct", ["solver.shooting=multiple"])
    try:
        sc.build(s)
    except ScenarioError as e:
        assert str(e).startswith("--set: solver.shooting: ")
    # (once multiple shooting exists, building simply succeeds)


def test_run_scenario_short():
    r = sc.run_scenario("direct", ["simulation.duration_s=0.2"])
    assert r.x.shape == (20, 2)
    m = r.metrics(sc.build_task(sc.load("direct")))
    assert m["completed"] is True


def test_bare_file_name_in_cwd(tmp_path, monkeypatch):
    (tmp_path / "myscenario").write_text(sc.load("direct", ["solver.N=9"]).to_toml())
    monkeypatch.chdir(tmp_path)
    assert sc.load("myscenario").solver.N == 9
    assert sc.load("direct").solver.N == 50  # a built-in name still means the built-in
