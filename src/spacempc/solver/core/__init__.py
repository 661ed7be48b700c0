"""The solver's numerical core, compiled once per problem.

These modules are not imported from here: :func:`spacempc.codegen.compile_ocp` copies them
into the generated package of a problem, next to its ``problem.py`` kernels, so that the
relative ``from .problem import ...`` binds every hot loop to that problem's kernels and numba
can cache the machine code on disk. Layered like the method:

* :mod:`shooting` -- the optimality function ``F(U, x, t)`` (forward/backward sweeps);
* :mod:`gmres` -- matrix-free GMRES(kmax) with Givens rotations on the continuation operator;
* :mod:`linear` -- the exact sensitivity sweeps;
* :mod:`cgmres` -- one continuation update ``U(t) -> U(t + dt)`` (single shooting);
* :mod:`multiple` -- multiple shooting: states and costates as unknowns, condensed out.
"""
