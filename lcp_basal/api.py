"""A generic complementarity API for researchers: pose a problem from arrays, pick a solver.

>>> import numpy as np
>>> from lcp_basal.api import solve_lcp
>>> sol = solve_lcp(np.array([[2.0, 1.0], [1.0, 2.0]]), np.array([-5.0, -6.0]))
>>> sol.status.ok, np.round(sol.z, 12).tolist()
(True, [1.333333333333, 2.333333333333])

Every function returns the solver's :class:`~lcp_basal.solvers.base.Solution` with the core's
residuals (natural map, feasibility, complementarity, computed from the problem data), and takes
the solver as a registered name (``lcp-basal list``), a class or an instance; further keyword
arguments are the solver's settings (its dataclass fields; a mistyped name raises
:class:`~lcp_basal.errors.PluginError`, a value of the wrong type or range
:class:`~lcp_basal.errors.SettingError`). ``throw=True`` turns a failed solve into a
:class:`~lcp_basal.errors.ConvergenceError` carrying the Solution in ``diagnostics``.

Inputs are checked before any solver runs (the problem constructors, then
:func:`check_problem`): NaN or inf in the data, wrong shapes, ``lb > ub``, a vector that would
have to be broadcast (only a scalar fills a vector, where documented), ``n_free`` out of range,
non-numeric input, a nonconvex QP, and a nonlinear ``F``/``jac`` of the wrong length or shape
or not finite at the starting point all raise :class:`~lcp_basal.errors.ProblemDataError`
naming the value, what is valid and the fix. Every error raised on purpose derives from
:class:`~lcp_basal.errors.LcpBasalError`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from . import _thin_lane, registry
from .errors import ConvergenceError, PluginError, ProblemDataError, SettingError
from .problems import LCP, MCP, MLCP, QP, LinearMCP
from .problems import checks

__all__ = ["solve", "solve_lcp", "solve_mlcp", "solve_mcp", "solve_qp", "check_problem"]


def _solver(spec, settings: dict):
    try:
        return registry.solver(spec, **settings)
    except TypeError as exc:
        name = spec if isinstance(spec, str) else getattr(spec, "name", repr(spec))
        cls = registry.load(registry.SOLVER_GROUP, spec)
        cls = cls if isinstance(cls, type) else type(cls)
        fields = sorted(f.name for f in dataclasses.fields(cls)) \
            if dataclasses.is_dataclass(cls) else []
        unknown = sorted(set(settings) - set(fields)) if fields else []
        if unknown or not fields:
            raise PluginError(f"bad setting for solver {name!r}: {exc}; the settings are the "
                              f"fields of its dataclass: {fields}") from None
        raise SettingError(f"a setting of solver {name!r} has the wrong type ({exc}); the "
                           f"given settings are {settings}, see the {cls.__name__} docstring "
                           "for each one's type and range") from None


def check_problem(problem) -> None:
    """The checks the generic API runs on a posed problem before any solver sees it.

    The constructors of :mod:`lcp_basal.problems` already refuse NaN/inf, wrong shapes,
    ``lb > ub`` and vectors that would have to be broadcast. This adds what needs more than the
    data: a :class:`~lcp_basal.problems.QP` must be convex (``P`` positive semidefinite,
    :func:`~lcp_basal.problems.checks.require_psd`), and a nonlinear
    :class:`~lcp_basal.problems.MCP` has ``F`` (and ``jac``) evaluated once at its starting
    point (:meth:`~lcp_basal.problems.MCP.check`); an empty problem (``n = 0``) is refused.
    Raises :class:`~lcp_basal.errors.ProblemDataError`.
    """
    if getattr(problem, "n", None) == 0:
        raise ProblemDataError(f"this {type(problem).__name__} has no variables (n = 0): there "
                               "is nothing to solve; pass data with at least one row")
    if isinstance(problem, QP):
        checks.require_psd(problem.P, "P")
    elif isinstance(problem, MCP) and not isinstance(problem, LinearMCP):
        problem.check()


def solve(problem, solver="lemke", *, warm_start=None, throw: bool = False, **settings):
    """Solve a posed problem (LCP, MLCP, MCP, LinearMCP, QP, ...) with ``solver``.

    The problem is checked first (:func:`check_problem`), so malformed data raise
    :class:`~lcp_basal.errors.ProblemDataError` before any solver runs.

    Parameters
    ----------
    problem : object
        An instance of a class in :mod:`lcp_basal.problems` (or a plugin's problem class).
    solver : str, class or Solver instance
        A registered solver name (``lemke``, ``enumeration``, ``casadi_newton``, ``osqp``,
        ``cvxpy``, ...) or a solver class/instance.
    warm_start : optional
        Passed to the solver (a starting vector, a dict, or a previous Solution); not a
        switch (a bool raises :class:`~lcp_basal.errors.SettingError`).
    throw : bool
        Raise :class:`~lcp_basal.errors.ConvergenceError` unless the status is SOLVED.
    **settings
        The solver's settings.

    Returns
    -------
    Solution
        With the core's verdict in ``status`` and the core's ``residuals``.
    """
    s = _solver(solver, settings)
    check_problem(problem)
    sol = s.solve(problem, warm_start)
    if throw and not sol.status.ok:
        raise _unsolved(s.name, type(problem).__name__, sol)
    return sol


def _unsolved(solver_name: str, problem_name: str, sol) -> ConvergenceError:
    res = sol.residuals
    return ConvergenceError(
        f"solver {solver_name!r} did not solve the {problem_name}: {sol.status.value} "
        f"({sol.message}); natural-map residual {res.natural:.3g}",
        diagnostics={"solution": sol, "status": sol.status.value, "message": sol.message})


def solve_lcp(M, q, solver="lemke", *, x0=None, warm_start=None, throw: bool = False,
              **settings):
    """Solve ``0 <= z ⊥ M z + q >= 0``.

    ``M`` (n x n, finite) may be dense or scipy.sparse; ``q`` must have ``n`` finite entries (a
    scalar fills every entry; a vector of another length is refused, never broadcast).
    Solvers: ``lemke`` (default, any matrix that Lemke handles), ``enumeration`` (n <= 12),
    ``casadi_newton``, and ``osqp``/``cvxpy`` for a symmetric positive semidefinite ``M``.

    ``solve_lcp(M, q)`` with float64 ndarrays, ``lemke`` by name and no settings, ``x0`` or
    warm start takes a thin lane (:mod:`lcp_basal._thin_lane`): the checks, the pivots and
    the core's residual in one compiled call, then the core's verdict. Its results are those
    of the general path bit for bit (only the timings differ); a problem it does not take,
    bad data included, goes the general way.
    """
    if (isinstance(solver, str) and solver == "lemke" and not settings and x0 is None
            and warm_start is None and type(M) is np.ndarray and type(q) is np.ndarray):
        sol = _thin_lane.solve(M, q, solver)
        if sol is not None:
            if throw and not sol.status.ok:
                raise _unsolved(solver, "LCP", sol)
            return sol
    return solve(LCP(M, q, x0=x0), solver, warm_start=warm_start, throw=throw, **settings)


def solve_mlcp(M, q, n_free: int, solver="lemke", *, x0=None, warm_start=None,
               throw: bool = False, **settings):
    """Solve the Siconos MLCP: ``z = (u, v)``, ``(Mz + q)[:n_free] = 0`` with ``u`` free and
    ``0 <= v ⊥ (Mz + q)[n_free:] >= 0``.

    ``n_free`` is an integer in ``[0, n]``; ``M`` and ``q`` are checked as in
    :func:`solve_lcp`.
    """
    return solve(MLCP(M, q, n_free, x0=x0), solver, warm_start=warm_start, throw=throw,
                 **settings)


def solve_mcp(F, lb, ub, x0=None, solver="casadi_newton", jac=None, *, warm_start=None,
              throw: bool = False, **settings):
    """Solve the box MCP ``lb <= z <= ub ⊥ F(z)``.

    Parameters
    ----------
    F : callable
        ``F(z) -> vector`` of the length of ``z``. Without ``jac``, ``casadi_newton``
        differentiates it with CasADi, so it must also accept CasADi symbols (arithmetic,
        numpy ufuncs and casadi functions).
    lb, ub : array_like or float
        Bounds (``-inf``/``inf`` allowed, no NaN, ``lb <= ub``). A scalar fills every
        component; a vector must have ``n`` entries (never broadcast).
    x0 : array_like, optional
        Starting point. The size ``n`` is the length of ``x0`` or of a vector bound (they must
        agree), or 1 when both bounds are scalars and ``x0`` is not given.
    jac : callable, optional
        ``jac(z)``, the ``(n, n)`` Jacobian of ``F`` (dense or scipy.sparse).

    Notes
    -----
    Before any solver runs, ``F`` and ``jac`` are evaluated **once** at the starting point
    (``x0`` clipped to the bounds, or 0 projected on the box): a value of the wrong length or
    shape, a NaN or inf, or an exception there raises
    :class:`~lcp_basal.errors.ProblemDataError` naming what was returned and what is needed.
    """
    return solve(MCP(F, lb, ub, jac=jac, x0=x0), solver, warm_start=warm_start, throw=throw,
                 **settings)


def solve_qp(P, q, A=None, l=None, u=None, solver="osqp", *, x0=None, y0=None,
             warm_start=None, throw: bool = False, **settings):
    """Solve ``min 1/2 x'Px + q'x  s.t.  l <= A x <= u`` (OSQP's form, dense or sparse).

    ``P`` must be symmetric positive semidefinite (checked before solving:
    :func:`~lcp_basal.problems.checks.require_psd`); ``l``/``u`` may be scalars (filling
    every row) or vectors of ``m`` entries. The Solution's ``z`` is ``x``; ``info['y']`` is
    the dual in OSQP's sign convention, and the residuals are those of the KKT system
    (:meth:`lcp_basal.problems.QP.residuals`).
    """
    return solve(QP(P, q, A, l, u, x0=x0, y0=y0), solver, warm_start=warm_start, throw=throw,
                 **settings)
