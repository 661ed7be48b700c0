"""Studies built from many closed loops: the anti-chatter/fuel comparison (:mod:`.compare`),
Monte Carlo campaigns over dispersions and faults, locally or on Dask (:mod:`.campaign`), and
the solver benchmark against IPOPT (:mod:`.bench`). Each is one library call behind one CLI
command; the shipped campaign specs are in ``campaigns/``."""
