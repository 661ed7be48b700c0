"""Every solver variant runs both paper scenarios clean for every forward-difference step h
from 1e-9 to 1e-4 (issue 8). Multiple shooting with finite differences used to diverge at
h <= 2e-8: its unscaled per-stage steps along tiny preconditioned directions moved the base point
by less than its rounding unit. It now differences one function along GMRES's unit directions,
as single shooting does (``solver/core/multiple.py``)."""

import itertools

import pytest

from spacempc import scenario as sc

VARIANTS = [("single", "fd"), ("single", "exact"), ("multiple", "fd"), ("multiple", "exact")]
STEPS = [1e-9, 1e-8, 1e-7, 1e-6, 1e-5, 1e-4]


def _run(name, shooting, derivatives, h, duration_s=None):
    overrides = [f"solver.shooting={shooting}", f"solver.derivatives={derivatives}", f"solver.h={h}",
                 "actuator.kind=ideal"]
    if duration_s is not None:
        overrides.append(f"simulation.duration_s={duration_s}")
    return sc.run_scenario(sc.load(name, overrides)).metrics()


def _assert_clean(m, label):
    assert m["clean"], (f"{label}: {m['n_degraded']} degraded, {m['n_failed']} failed samples, "
                        f"max residual {m['max_residual']:.3g}")


@pytest.mark.parametrize("shooting,derivatives", VARIANTS)
def test_direct_scenario_clean_for_every_fd_step(shooting, derivatives):
    """The first 5 s of the direct scenario hold the bound activation where the earlier
    multiple/fd broke down (0.84 s at h = 1e-8)."""
    for h in STEPS:
        _assert_clean(_run("direct", shooting, derivatives, h, duration_s=5.0), f"{shooting}/{derivatives} h={h:g}")


@pytest.mark.slow
@pytest.mark.parametrize("name,shooting,derivatives,h",
                         [(n, s, d, h) for n, (s, d), h in itertools.product(("direct", "cooperative"), VARIANTS, STEPS)])
def test_paper_scenarios_clean_for_every_fd_step(name, shooting, derivatives, h):
    m = _run(name, shooting, derivatives, h)
    _assert_clean(m, f"{name} {shooting}/{derivatives} h={h:g}")
    assert m["final_error_m"] < 0.1
