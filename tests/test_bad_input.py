"""Bad input everywhere it enters: the new [faults]/[supervisor] sections, campaign specs, the
public classes' arguments, the CLI; and a whole-document fuzz of the scenario loader."""

from __future__ import annotations

import math

import numpy as np
import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from spacempc.studies import campaign as cp
from spacempc import cli
from spacempc.sim import faults as fl
from spacempc import scenario as sc
from spacempc.scenario import ScenarioError
from spacempc.solver.supervisor import Supervisor

# ----------------------------------------------------------------------------------------------
# TOML files: (id, base, section, key, value, culprit)
# ----------------------------------------------------------------------------------------------

BAD_TOML = [
    ("faults-unknown-key", "direct", "faults", "stuk", "off", "did you mean 'stuck'"),
    ("faults-stuck-mode", "direct", "faults", "stuck", "jammed", "faults.stuck"),
    ("faults-stuck-index-range", "direct", "faults", "stuck_index", 2, "faults.stuck_index"),
    ("faults-stuck-index-negative", "direct", "faults", "stuck_index", -1, "faults.stuck_index"),
    ("faults-stuck-from-negative", "direct", "faults", "stuck_from_s", -1.0, "faults.stuck_from_s"),
    ("faults-thrust-scale-negative", "direct", "faults", "thrust_scale", [-0.1, 1.0], "faults.thrust_scale"),
    ("faults-thrust-scale-length", "direct", "faults", "thrust_scale", [1.0], "faults.thrust_scale"),
    ("faults-mass-scale-zero", "direct", "faults", "mass_scale", [0.0], "faults.mass_scale"),
    ("faults-mass-scale-nan", "direct", "faults", "mass_scale", [math.nan], "faults.mass_scale"),
    ("faults-stiffness-on-rigid", "direct", "faults", "stiffness_scale", [1.0], "faults.stiffness_scale"),
    ("faults-damping-negative", "cooperative", "faults", "damping_scale", [-1.0, 1.0], "faults.damping_scale"),
    ("faults-noise-negative", "direct", "faults", "noise_std", [-0.01, 0.0], "faults.noise_std"),
    ("faults-noise-inf", "direct", "faults", "noise_std", [math.inf, 0.0], "faults.noise_std"),
    ("faults-noise-seed-float", "direct", "faults", "noise_seed", 1.5, "faults.noise_seed"),
    ("faults-delay-negative", "direct", "faults", "measurement_delay_samples", -2, "faults.measurement_delay_samples"),
    ("faults-delay-string", "direct", "faults", "actuation_delay_samples", "two", "faults.actuation_delay_samples"),
    ("supervisor-policy", "direct", "supervisor", "policy", "panic", "supervisor.policy"),
    ("supervisor-enabled-int", "direct", "supervisor", "enabled", 1, "supervisor.enabled"),
    ("supervisor-residual-zero", "direct", "supervisor", "residual_limit", 0.0, "supervisor.residual_limit"),
    ("supervisor-value-nan", "direct", "supervisor", "value_limit", math.nan, "supervisor.value_limit"),
    ("supervisor-hold-negative", "direct", "supervisor", "hold_max_samples", -1, "supervisor.hold_max_samples"),
    ("supervisor-unknown", "direct", "supervisor", "limit", 3.0, "supervisor.limit"),
    ("R-zero-indefinite", "direct", "cost", "R", [0.0, 1.0], "cost.R"),
    ("Q-negative-indefinite", "cooperative", "cost", "Q", [-1.0, 1, 1, 1, 1, 1], "cost.Q"),
    ("S_f-negative", "direct", "cost", "S_f", [0.0, -1.0], "cost.S_f"),
    ("k-negative", "cooperative", "model", "stiffness_N_per_m", [10.0, -10.0], "model.stiffness_N_per_m"),
    ("c-nan", "cooperative", "model", "damping_Ns_per_m", [math.nan, 1.0], "model.damping_Ns_per_m"),
    ("dt-negative", "direct", "simulation", "dt_s", -0.01, "simulation.dt_s"),
]


@pytest.mark.parametrize("case", BAD_TOML, ids=[c[0] for c in BAD_TOML])
def test_bad_toml(case, tmp_path):
    _, base, section, key, value, culprit = case
    data = sc.load(base).to_dict()
    data.setdefault(section, {})[key] = value
    path = tmp_path / "s.toml"
    path.write_text(tomli_w.dumps(data))
    with pytest.raises(ScenarioError) as info:
        sc.load(path)
    msg = str(info.value)
    assert culprit in msg and str(path) in msg and "\n" not in msg
    assert "expected" in msg or "unknown" in msg or "not a key" in msg


# ----------------------------------------------------------------------------------------------
# --set and the CLI
# ----------------------------------------------------------------------------------------------

BAD_SET = [
    ("faults.stuk=off", "did you mean 'stuck'"),
    ("faults.stuck_index=9", "faults.stuck_index"),
    ("faults.noise_std=[0.01]", "faults.noise_std"),
    ("faults.thrust_scale=nan", "faults.thrust_scale"),
    ("supervisor.enabled=yes", "supervisor.enabled"),
    ("supervisor.policy=hodl", "did you mean 'hold'"),
    ("supervisor.residual_limit=-inf", "supervisor.residual_limit"),
    ("faults.mass_scale=[__import__('os')]", "faults.mass_scale"),  # never evaluated
]


@pytest.mark.parametrize("item, culprit", BAD_SET, ids=[c[0] for c in BAD_SET])
def test_bad_set(item, culprit):
    with pytest.raises(ScenarioError) as info:
        sc.load("direct", [item])
    assert culprit in str(info.value) and str(info.value).startswith("--set")


def test_values_are_never_evaluated(tmp_path, capsys):
    marker = tmp_path / "pwned"
    item = f"scenario.description=__import__('pathlib').Path('{marker}').touch()"
    try:
        sc.load("direct", [item])
    except ScenarioError:
        pass
    path = tmp_path / "s.toml"
    data = sc.load("direct").to_dict()
    data["scenario"]["description"] = f"__import__('pathlib').Path('{marker}').touch()"
    data["solver"]["zeta"] = "eval('1/0')"
    path.write_text(tomli_w.dumps(data))
    with pytest.raises(ScenarioError, match="solver.zeta"):
        sc.load(path)
    assert not marker.exists()


CLI_ERRORS = [
    ("campaign-missing-spec", ["campaign", "{tmp}/nope.toml", "--out", "{tmp}/c"], "no such campaign spec file"),
    ("campaign-runs-zero", ["campaign", "direct", "--runs", "0", "--out", "{tmp}/c"], "--runs"),
    ("campaign-runs-word", ["campaign", "direct", "--runs", "many", "--out", "{tmp}/c"], "--runs"),
    ("campaign-workers-zero", ["campaign", "direct", "--workers", "0", "--out", "{tmp}/c"], "--workers"),
    ("campaign-no-out", ["campaign", "direct"], "--out"),
    ("campaign-out-file", ["campaign", "direct", "--out", "{tmp}/afile"], "not a directory"),
    ("campaign-out-foreign", ["campaign", "direct", "--out", "{tmp}/foreign"], "not a spacempc campaign"),
    ("campaign-malformed", ["campaign", "{tmp}/malformed.toml", "--out", "{tmp}/c"], "invalid TOML"),
    ("run-faults-bad", ["run", "direct", "--set", "faults.stuck_index=7", "--out", "{tmp}/r"], "faults.stuck_index"),
    ("show-supervisor-bad", ["show", "direct", "--set", "supervisor.value_limit=0"], "supervisor.value_limit"),
]


@pytest.mark.parametrize("case", CLI_ERRORS, ids=[c[0] for c in CLI_ERRORS])
def test_cli_errors(case, tmp_path, capsys):
    _, argv, culprit = case
    (tmp_path / "afile").write_text("x")
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / "keep.txt").write_text("keep")
    (tmp_path / "malformed.toml").write_text("[campaign\nscenario = 'direct'\n")
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    rc = cli.main(argv)
    _, err = capsys.readouterr()
    assert rc == 2 and err.startswith("spacempc: error: ") and err.count("\n") == 1, err
    assert culprit in err and "Traceback" not in err
    assert not (tmp_path / "c").exists() and not (tmp_path / "r").exists()
    assert (tmp_path / "foreign" / "keep.txt").read_text() == "keep"


# ----------------------------------------------------------------------------------------------
# Campaign specs
# ----------------------------------------------------------------------------------------------

_SPEC = """
[campaign]
scenario = "direct"
seed = 1
[[dispersion]]
key = "faults.mass_scale"
dist = "uniform"
low = 0.9
high = 1.1
"""

BAD_SPEC = [
    ("missing-campaign", lambda t: t.replace("[campaign]", "[campain]"), "did you mean 'campaign'"),
    ("no-scenario", lambda t: t.replace('scenario = "direct"', ""), "campaign.scenario"),
    ("unknown-scenario", lambda t: t.replace('"direct"', '"directt"'), "did you mean 'direct'"),
    ("seed-negative", lambda t: t.replace("seed = 1", "seed = -1"), "campaign.seed"),
    ("seed-float", lambda t: t.replace("seed = 1", "seed = 1.5"), "campaign.seed"),
    ("runs-zero", lambda t: t + "", None),  # placeholder replaced below
    ("unknown-campaign-key", lambda t: t.replace("seed = 1", "seed = 1\nsed = 2"), "campaign.sed"),
    ("set-not-list", lambda t: t.replace("seed = 1", 'seed = 1\nset = "solver.N=3"'), "campaign.set"),
    ("set-bad-override", lambda t: t.replace("seed = 1", 'seed = 1\nset = ["solver.N=0"]'), "solver.N"),
    ("dispersion-unknown-section", lambda t: t.replace('"faults.mass_scale"', '"fault.mass_scale"'),
     "did you mean 'faults'"),
    ("dispersion-unknown-key", lambda t: t.replace('"faults.mass_scale"', '"faults.mass"'), "faults.mass"),
    ("dispersion-index-range", lambda t: t.replace('"faults.mass_scale"', '"faults.mass_scale[3]"'),
     "out of range"),
    ("dispersion-index-scalar", lambda t: t.replace('"faults.mass_scale"', '"model.mass_kg[0]"'),
     "not a vector"),
    ("dist-unknown", lambda t: t.replace('"uniform"', '"uniformm"'), "did you mean 'uniform'"),
    ("uniform-crossed", lambda t: t.replace("high = 1.1", "high = 0.5"), "low < high"),
    ("uniform-missing-high", lambda t: t.replace("high = 1.1", ""), "dispersion[0].high"),
    ("uniform-nan", lambda t: t.replace("low = 0.9", "low = nan"), "dispersion[0].low"),
    ("uniform-extra-key", lambda t: t.replace("low = 0.9", "low = 0.9\nstd = 1"), "dispersion[0].std"),
    ("normal-negative-std", lambda t: t.replace('"uniform"', '"normal"').replace("low = 0.9\nhigh = 1.1",
                                                                                  "mean = 1\nstd = -1"),
     "dispersion[0].std"),
    ("choice-empty", lambda t: t.replace('"uniform"', '"choice"').replace("low = 0.9\nhigh = 1.1", "values = []"),
     "dispersion[0].values"),
    ("draw-wrong-type", lambda t: t.replace('"uniform"', '"choice"').replace("low = 0.9\nhigh = 1.1",
                                                                              'values = ["heavy"]'),
     "faults.mass_scale"),
    ("criteria-unknown", lambda t: t + "\n[criteria]\nfinal_error_max = 1\n", "did you mean 'final_error_m_max'"),
    ("criteria-negative", lambda t: t + "\n[criteria]\nfinal_error_m_max = -1\n", "criteria.final_error_m_max"),
    ("criteria-bool", lambda t: t + "\n[criteria]\nrequire_clean = 1\n", "criteria.require_clean"),
    ("twice", lambda t: t + '\n[[dispersion]]\nkey = "faults.mass_scale"\ndist = "choice"\nvalues = [[1.0]]\n',
     "dispersed twice"),
]
BAD_SPEC[5] = ("runs-zero", lambda t: t.replace("seed = 1", "seed = 1\nruns = 0"), "campaign.runs")


@pytest.mark.parametrize("case", BAD_SPEC, ids=[c[0] for c in BAD_SPEC])
def test_bad_campaign_spec(case, tmp_path):
    _, mutate, culprit = case
    path = tmp_path / "spec.toml"
    path.write_text(mutate(_SPEC))
    with pytest.raises(ScenarioError) as info:
        cp.load_spec(path)
    msg = str(info.value)
    assert culprit in msg and "\n" not in msg and str(path) in msg, msg


def test_campaign_scenario_path_relative_to_the_spec(tmp_path):
    (tmp_path / "mine.toml").write_text(sc.load("direct", ["solver.N=9"]).to_toml())
    (tmp_path / "spec.toml").write_text(_SPEC.replace('"direct"', '"mine.toml"'))
    assert cp.load_spec(tmp_path / "spec.toml").base["solver"]["N"] == 9


# ----------------------------------------------------------------------------------------------
# Python API arguments of the public classes
# ----------------------------------------------------------------------------------------------


class _Ctrl:
    nx, nu, dt = 2, 2, 0.01

    def init(self, t, x):
        pass

    def update(self, t, x):
        return np.zeros(2)


API = [
    (lambda p: fl.StuckThruster(-1), ValueError, "StuckThruster.index"),
    (lambda p: fl.StuckThruster(0.5), TypeError, "StuckThruster.index"),
    (lambda p: fl.StuckThruster(0, "jammed"), ValueError, "StuckThruster.mode"),
    (lambda p: fl.StuckThruster(0, "on"), ValueError, "StuckThruster.on_force_N"),
    (lambda p: fl.StuckThruster(0, "off", t_from_s=math.nan), ValueError, "StuckThruster.t_from_s"),
    (lambda p: fl.FaultyPlant(p, [fl.StuckThruster(5)]), ValueError, "StuckThruster.index"),
    (lambda p: fl.ThrustError([1.0, -0.1]), ValueError, "ThrustError.scale"),
    (lambda p: fl.ThrustError("big"), TypeError, "ThrustError.scale"),
    (lambda p: fl.FaultyPlant(p, [fl.ThrustError([1.0])]), ValueError, "ThrustError.scale"),
    (lambda p: fl.ActuationDelay(-1), ValueError, "ActuationDelay.samples"),
    (lambda p: fl.MeasurementDelay(True), TypeError, "MeasurementDelay.samples"),
    (lambda p: fl.MeasurementNoise([0.1, math.inf]), ValueError, "MeasurementNoise.std"),
    (lambda p: fl.MeasurementNoise([0.1, 0.0], seed=-3), ValueError, "MeasurementNoise.seed"),
    (lambda p: fl.FaultyPlant(p, [fl.MeasurementNoise([0.1])]), ValueError, "MeasurementNoise.std"),
    (lambda p: fl.ParameterMismatch(scale={"m": 0.0}), ValueError, "ParameterMismatch.scale"),
    (lambda p: fl.ParameterMismatch(values=[1.0]), TypeError, "ParameterMismatch.values"),
    (lambda p: fl.FaultyPlant(p, ["stuck"]), TypeError, "faults[0]"),
    (lambda p: fl.FaultyPlant(p, substeps=0), ValueError, "substeps"),
    (lambda p: Supervisor(object()), TypeError, "Supervisor.controller"),
    (lambda p: Supervisor(_Ctrl(), policy="panic"), ValueError, "Supervisor.policy"),
    (lambda p: Supervisor(_Ctrl(), residual_limit=-1.0), ValueError, "Supervisor.residual_limit"),
    (lambda p: Supervisor(_Ctrl(), residual_limit="1e6"), TypeError, "Supervisor.residual_limit"),
    (lambda p: Supervisor(_Ctrl(), value_limit=math.inf), ValueError, "Supervisor.value_limit"),
    (lambda p: Supervisor(_Ctrl(), residual_warn=1e7), ValueError, "Supervisor.residual_warn"),
    (lambda p: Supervisor(_Ctrl(), hold_max_samples=-1), ValueError, "Supervisor.hold_max_samples"),
    (lambda p: Supervisor(_Ctrl(), check_costates="yes"), TypeError, "Supervisor.check_costates"),
    (lambda p: cp.run_campaign(cp.loads_spec(_SPEC), "/tmp/unused-spacempc", runs=0), ScenarioError, "--runs"),
    (lambda p: cp.run_campaign(cp.loads_spec(_SPEC), "/tmp/unused-spacempc", workers=0), ScenarioError,
     "--workers"),
    (lambda p: cp.loads_spec(b"[campaign]"), ScenarioError, "TOML text"),
]


@pytest.mark.parametrize("i", range(len(API)))
def test_bad_api_arguments(i, rigid_problem):
    call, exc, culprit = API[i]
    with pytest.raises(exc) as info:
        call(rigid_problem)
    assert culprit in str(info.value)


def test_unwritable_campaign_folder(tmp_path):
    import os

    if os.geteuid() == 0:
        pytest.skip("root can write anywhere")
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        with pytest.raises(sc.OutputError, match="not writable"):
            cp.run_campaign(cp.loads_spec(_SPEC), locked / "c", runs=1, workers=1, progress=False)
    finally:
        locked.chmod(0o700)


def test_campaign_folder_under_proc_is_a_clean_error():
    if not os.path.isdir("/proc/self"):
        pytest.skip("needs Linux /proc")
    with pytest.raises(sc.OutputError):
        cp.run_campaign(cp.loads_spec(_SPEC), "/proc/spacempc-campaign-test", runs=1, workers=1, progress=False)


import os  # noqa: E402  (used above)

# ----------------------------------------------------------------------------------------------
# Fuzz: whole documents, not only --set
# ----------------------------------------------------------------------------------------------

_KEYS = {s: list(dict.fromkeys(k.name for k in sc.section_keys(s))) for s in sc.SECTIONS}
_scalars = st.one_of(
    st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=12), st.sampled_from(["rigid", "chain", "onoff", "ideal", "1/dt", "off", "hold", "none"]),
)
_values = st.one_of(_scalars, st.lists(st.one_of(st.floats(-1e3, 1e3), st.integers(-5, 5)), max_size=7),
                    st.lists(_scalars, max_size=3), st.dictionaries(st.text(max_size=5), _scalars, max_size=2))


@st.composite
def _documents(draw):
    base = sc.load(draw(st.sampled_from(["direct", "cooperative"]))).to_dict()
    for _ in range(draw(st.integers(0, 4))):
        action = draw(st.sampled_from(["set", "delete", "delete-section", "new-key", "new-section"]))
        section = draw(st.sampled_from(sorted(_KEYS)))
        if action == "set":
            base.setdefault(section, {})[draw(st.sampled_from(_KEYS[section]))] = draw(_values)
        elif action == "delete" and base.get(section):
            base[section].pop(draw(st.sampled_from(sorted(base[section]))), None)
        elif action == "delete-section":
            base.pop(section, None)
        elif action == "new-key":
            base.setdefault(section, {})[draw(st.text(min_size=1, max_size=8))] = draw(_values)
        else:
            base[draw(st.text(min_size=1, max_size=8))] = {"a": draw(_scalars)}
    return base


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_documents())
def test_fuzz_whole_documents(doc):
    try:
        text = tomli_w.dumps(doc)
    except Exception:  # not representable as TOML (e.g. a surrogate in a key): nothing to test
        return
    try:
        s = sc.loads(text, source="fuzz.toml")
    except ScenarioError as e:
        assert "\n" not in str(e) and str(e).startswith("fuzz.toml")
        return
    assert isinstance(s, sc.Scenario)
    assert sc.loads(s.to_toml()) == s


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(["direct", "cooperative"]), st.data())
def test_fuzz_corrupted_text(name, data):
    text = sc.load(name).to_toml(comments=False)
    lines = text.splitlines()
    for _ in range(data.draw(st.integers(1, 3))):
        i = data.draw(st.integers(0, len(lines) - 1))
        op = data.draw(st.sampled_from(["drop", "garble", "dup", "cut"]))
        if op == "drop":
            lines.pop(i)
        elif op == "garble":
            lines[i] = data.draw(st.text(max_size=30))
        elif op == "dup":
            lines.insert(i, lines[i])
        else:
            lines[i] = lines[i][: data.draw(st.integers(0, len(lines[i])))]
        if not lines:
            lines = [""]
    try:
        s = sc.loads("\n".join(lines), source="fuzz.toml")
    except ScenarioError as e:
        assert "\n" not in str(e)
        return
    assert sc.loads(s.to_toml()) == s
