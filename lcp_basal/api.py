"""A generic complementarity API for researchers: pose a problem from arrays, pick a solver.

>>> import numpy as np
>>> from lcp_basal.api import solve_lcp
>>> sol = solve_lcp(np.array([[2.0, 1.0], [1.0, 2.0]]), np.array([-5.0, -6.0]))
>>> sol.status.ok, np.round(sol.z, 12).tolist()
(True, [1.333333333333, 2.333333333333])

Every function returns the solver's :class:`~lcp_basal.solvers.base.Solution` with the core's
residuals (natural map, feasibility, complementarity, computed from the problem data), and takes
the solver as a registered name (``lcp-basal list``), a class or an instance; further keyword
arguments are the solver's settings (its dataclass fields; a mistyped one raises
:class:`~lcp_basal.errors.PluginError`). ``throw=True`` turns a failed solve into a
:class:`~lcp_basal.errors.ConvergenceError` carrying the Solution in ``diagnostics``.
"""

from __future__ import annotations

from . import registry
from .errors import ConvergenceError, PluginError
from .problems import LCP, MCP, MLCP, QP

__all__ = ["solve", "solve_lcp", "solve_mlcp", "solve_mcp", "solve_qp"]


def _solver(spec, settings: dict):
    try:
        return registry.solver(spec, **settings)
    except TypeError as exc:
        name = spec if isinstance(spec, str) else getattr(spec, "name", repr(spec))
        raise PluginError(f"bad setting for solver {name!r}: {exc}; the settings are the fields "
                          "of its dataclass") from None


def solve(problem, solver="lemke", *, warm_start=None, throw: bool = False, **settings):
    """Solve a posed problem (LCP, MLCP, MCP, LinearMCP, QP, ...) with ``solver``.

    Parameters
    ----------
    problem : object
        An instance of a class in :mod:`lcp_basal.problems` (or a plugin's problem class).
    solver : str, class or Solver instance
        A registered solver name (``lemke``, ``enumeration``, ``casadi_newton``, ``osqp``,
        ``cvxpy``, ...) or a solver class/instance.
    warm_start : optional
        Passed to the solver (a starting vector, a dict, or a previous Solution).
    throw : bool
        Raise :class:`~lcp_basal.errors.ConvergenceError` unless the status is SOLVED.
    **settings
        The solver's settings.
    """
    s = _solver(solver, settings)
    sol = s.solve(problem, warm_start)
    if throw and not sol.status.ok:
        res = sol.residuals
        raise ConvergenceError(
            f"solver {s.name!r} did not solve the {type(problem).__name__}: {sol.status.value} "
            f"({sol.message}); natural-map residual {res.natural:.3g}",
            diagnostics={"solution": sol, "status": sol.status.value, "message": sol.message})
    return sol


def solve_lcp(M, q, solver="lemke", *, x0=None, warm_start=None, throw: bool = False,
              **settings):
    """Solve ``0 <= z ⊥ M z + q >= 0``.

    ``M`` may be dense or scipy.sparse. Solvers: ``lemke`` (default, any matrix that Lemke
    handles), ``enumeration`` (n <= 12), ``casadi_newton``, and ``osqp``/``cvxpy`` for a
    symmetric positive semidefinite ``M``.
    """
    return solve(LCP(M, q, x0=x0), solver, warm_start=warm_start, throw=throw, **settings)


def solve_mlcp(M, q, n_free: int, solver="lemke", *, x0=None, warm_start=None,
               throw: bool = False, **settings):
    """Solve the Siconos MLCP: ``z = (u, v)``, ``(Mz + q)[:n_free] = 0`` with ``u`` free and
    ``0 <= v ⊥ (Mz + q)[n_free:] >= 0``."""
    return solve(MLCP(M, q, n_free, x0=x0), solver, warm_start=warm_start, throw=throw,
                 **settings)


def solve_mcp(F, lb, ub, x0=None, solver="casadi_newton", jac=None, *, warm_start=None,
              throw: bool = False, **settings):
    """Solve the box MCP ``lb <= z <= ub ⊥ F(z)``.

    Parameters
    ----------
    F : callable
        ``F(z) -> vector``. Without ``jac``, ``casadi_newton`` differentiates it with CasADi,
        so it must also accept CasADi symbols (arithmetic, numpy ufuncs and casadi functions).
    lb, ub : array_like or float
        Bounds, broadcast to each other (``-inf``/``inf`` allowed).
    x0 : array_like, optional
        Starting point (sets the size when the bounds are scalars).
    jac : callable, optional
        ``jac(z)``, the Jacobian of ``F`` (dense or scipy.sparse).
    """
    import numpy as np
    lb_a, ub_a = np.asarray(lb, dtype=float), np.asarray(ub, dtype=float)
    if x0 is not None:
        shape = np.shape(np.asarray(x0, dtype=float).reshape(-1))
        lb_a, ub_a = np.broadcast_to(lb_a, shape), np.broadcast_to(ub_a, shape)
    lb_a, ub_a = (a.copy() for a in np.broadcast_arrays(np.atleast_1d(lb_a), np.atleast_1d(ub_a)))
    return solve(MCP(F, lb_a, ub_a, jac=jac, x0=x0), solver, warm_start=warm_start, throw=throw,
                 **settings)


def solve_qp(P, q, A=None, l=None, u=None, solver="osqp", *, x0=None, y0=None,
             warm_start=None, throw: bool = False, **settings):
    """Solve ``min 1/2 x'Px + q'x  s.t.  l <= A x <= u`` (OSQP's form, dense or sparse).

    The Solution's ``z`` is ``x``; ``info['y']`` is the dual in OSQP's sign convention, and the
    residuals are those of the KKT system (:meth:`lcp_basal.problems.QP.residuals`).
    """
    return solve(QP(P, q, A, l, u, x0=x0, y0=y0), solver, warm_start=warm_start, throw=throw,
                 **settings)
