"""Definitions shared by the benchmark and its report (see :mod:`spacempc.studies.bench`)."""

#: ``F_max_final`` is the largest ``||F||`` over this last fraction of the run.
FINAL_WINDOW = 0.2
#: Largest ``F_max_final`` accepted (a tracking run ends with ``||F||`` ~ 1e-3; transients while
#: the growing horizon builds up and while an input leaves its bound reach 10-5e3 but recover).
BLOWUP_FINAL = 1.0
#: The final-window check applies to runs of at least this duration (s): shorter runs end
#: inside the start-up transient.
BLOWUP_FINAL_MIN_DURATION_S = 10.0
#: Largest ``||F||`` accepted at any sample, transients included (converged runs: < 5e3).
BLOWUP_ANYWHERE = 1e6
