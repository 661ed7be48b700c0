"""The comparison study and `spacempc compare` in a tiny configuration (short runs)."""

import csv
import io
import json

import pytest

from spacempc import cli
from spacempc import scenario as sc
from spacempc.studies.compare import COLUMNS, VARIANTS, best_variant, compare

FEW = ["paper", "pwpf", "signed_pwpf"]


@pytest.fixture(scope="module")
def table():
    return compare("direct", variants=FEW, duration_s=2.0)


def test_table_rows_and_columns(table):
    assert [r["variant"] for r in table.rows] == FEW
    for r in table.rows:
        for key, _ in COLUMNS:
            assert key in r
        assert r["scenario"] == "direct" and r["completed"] is True
        assert r["propellant_kg"] == pytest.approx(r["impulse_Ns"] / (220.0 * 9.80665))
    paper = table.row("direct", "paper")
    assert paper["firings_change_pct"] == 0.0 and paper["impulse_change_pct"] == 0.0
    r = table.row("direct", "pwpf")
    assert r["firings_change_pct"] == pytest.approx(100 * (r["firings"] - paper["firings"]) / paper["firings"])
    assert table.row("direct", "signed_pwpf")["time_both_on_s"] == 0.0
    assert table.best["direct"] == best_variant(table, "direct")
    assert set(table.results) == {("direct", v) for v in FEW}


def test_markdown_and_csv(table):
    md = table.to_markdown()
    assert md.splitlines()[0].startswith("| scenario | variant | final error (m)")
    assert "impulse (N s)" in md and "propellant (kg)" in md and "(best)" in md
    rows = list(csv.DictReader(io.StringIO(table.to_csv())))
    assert [r["variant"] for r in rows] == FEW
    assert float(rows[0]["impulse_Ns"]) == pytest.approx(table.rows[0]["impulse_Ns"])


def test_paper_always_first_and_bad_variant():
    with pytest.raises(sc.ScenarioError, match="unknown variant"):
        compare("direct", variants=["nope"], duration_s=0.05)
    t = compare("direct", variants="pwm", duration_s=0.05, keep_results=False)
    assert [r["variant"] for r in t.rows] == ["paper", "pwm"] and not t.results
    assert "paper" in VARIANTS


def test_cli_compare_writes_table_and_figures(tmp_path, capsys):
    out = tmp_path / "cmp"
    rc = cli.main(["compare", "all", "--out", str(out), "--duration", "0.3",
                   "--variants", "paper,signed_pwpf"])
    assert rc == 0
    assert "| cooperative | signed_pwpf" in capsys.readouterr().out
    names = {p.name for p in out.iterdir()}
    assert {"comparison.md", "comparison.csv", "summary.json", "direct_firings_impulse.png",
            "cooperative_actuator_paper_vs_best.png"} <= names
    summary = json.loads((out / "summary.json").read_text())
    assert {r["scenario"] for r in summary["rows"]} == {"direct", "cooperative"}
    assert "max_gap_error_m" in summary["rows"][-1]


def test_cli_compare_user_error(tmp_path, capsys):
    rc = cli.main(["compare", "direct", "--out", str(tmp_path / "x"), "--variants", "bogus"])
    assert rc == 2 and "unknown variant" in capsys.readouterr().err
