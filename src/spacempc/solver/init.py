"""Zero-horizon initialisation: solve ``H_u(x, u, phi_x(x)) = 0`` by Newton's method (SPEC §5).

At ``T = 0`` the prediction collapses to the current state and the costate to ``phi_x(x)``,
so one stage ``z = (u, v, mu)`` solves the whole problem; the solver copies it to all N stages.
"""

from __future__ import annotations

import numpy as np

__all__ = ["default_guess", "zero_horizon_newton", "InitialisationError"]


class InitialisationError(RuntimeError):
    """The zero-horizon Newton iteration did not converge."""


def default_guess(problem, t: float, x: np.ndarray, p: np.ndarray) -> np.ndarray:
    """A starting stage ``z``: inputs at their box centres (0 if unbounded), each dummy at
    half the box width with the sign that makes its multiplier positive, each inequality's
    slack at ``sqrt(max(-g, 0.01))`` (``g`` at the guess), multipliers 0.01."""
    ocp = problem.ocp
    z = np.zeros(ocp.nuc)
    for i, b in enumerate(ocp.bounds):
        z[ocp.input_names.index(b.u.name)] = b.centre
    nu, nv = ocp.nu, ocp.nv
    lmd = np.zeros(ocp.nx)
    problem.phix(t, x, p, lmd)
    hu = np.zeros(ocp.nuc)
    problem.hu(t, x, z, lmd, p, hu)  # with v = 0, mu = 0: hu[v] = dL/dv at v = 0
    for i, b in enumerate(ocp.bounds):
        sign = -1.0 if hu[nu + i] > 0 else 1.0
        z[nu + i] = sign * 0.5 * b.half_width
    if ocp.ng:
        # inequality slacks: g + v^2 = 0 at the guess where g < 0, else a small v
        g = np.zeros(max(ocp.ng, 1))
        problem.g_ineq(t, x, z, p, g)
        nb = len(ocp.bounds)
        for k in range(ocp.ng):
            z[nu + nb + k] = float(np.sqrt(max(-g[k], 1e-2)))
    z[nu + nv:] = 0.01
    return z


def zero_horizon_newton(problem, t, x, p, z0=None, tol=1e-10, maxiter=50) -> tuple[np.ndarray, float, int]:
    """Newton's method with backtracking on ``||H_u||`` for the zero-horizon problem.

    Returns ``(z, ||H_u||, iterations)``; raises :class:`InitialisationError` if it fails.
    """
    x = np.asarray(x, dtype=float)
    z = default_guess(problem, t, x, p) if z0 is None else np.array(z0, dtype=float)
    nuc = problem.nuc
    if z.shape != (nuc,):
        raise ValueError(f"initial guess: expected shape ({nuc},) = (u, v, mu), got {z.shape}")
    lmd = np.zeros(problem.nx)
    problem.phix(t, x, p, lmd)
    hu = np.zeros(nuc)
    J = np.zeros((nuc, nuc))

    def res(zz):
        problem.hu(t, x, zz, lmd, p, hu)
        return hu.copy()

    r = res(z)
    nr = float(np.linalg.norm(r))
    for it in range(1, maxiter + 1):
        if nr <= tol:
            return z, nr, it - 1
        problem.huu(t, x, z, lmd, p, J)
        try:
            step = np.linalg.solve(J, -r)
        except np.linalg.LinAlgError:
            step = np.linalg.lstsq(J, -r, rcond=None)[0]
        a = 1.0
        while a > 1e-8:
            zn = z + a * step
            rn = res(zn)
            nrn = float(np.linalg.norm(rn))
            if np.isfinite(nrn) and nrn < (1 - 1e-4 * a) * nr:
                break
            a *= 0.5
        z, r, nr = zn, rn, nrn
    if nr <= tol or (np.isfinite(nr) and nr <= 1e3 * tol):
        return z, nr, maxiter
    raise InitialisationError(
        f"zero-horizon Newton did not converge: ||H_u|| = {nr:.3e} after {maxiter} iterations (tol {tol:g})"
    )
