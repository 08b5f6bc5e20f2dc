"""The solver seam: a Solver is a frozen settings object that solves posed problems.

A solver declares the problem classes it accepts (``accepts``), imports its backend lazily, may
``prepare`` once for a problem shape and then ``solve`` many problems with warm starts. It
reports status, iterations and times; the residuals are recomputed by the core from the problem
data (:meth:`lcp_basal.problems.MCP.residuals`), never taken from the backend.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from ..errors import UnsupportedProblem
from ..problems import Residuals, residuals_of

__all__ = ["Status", "Solution", "Solver"]


class Status(enum.Enum):
    """Outcome of one solve; the value is the human message."""

    SOLVED = "solved"
    MAX_ITERATIONS = "maximum number of iterations reached"
    NO_SOLUTION = "the problem has no solution (certified by the solver)"
    FAILED = "the solver failed"

    @property
    def ok(self) -> bool:
        """True for :attr:`SOLVED`."""
        return self is Status.SOLVED


@dataclass(frozen=True)
class Solution:
    """What a solver returns for one problem.

    Attributes
    ----------
    z : ndarray
        The solution vector in the problem's variables.
    status : Status
    message : str
        Details (e.g. the mode found, the backend's own status string).
    iterations : int
        Iterations (function evaluations for the enumeration solver).
    setup_time, solve_time : float
        Wall times [s] of preparing and solving.
    residuals : Residuals or None
        Filled in by the core (:func:`lcp_basal.solvers.solve`), not by the backend.
    info : dict
        Solver-specific extras (e.g. the mode of a thickness step).
    """

    z: np.ndarray
    status: Status
    message: str = ""
    iterations: int = 0
    setup_time: float = 0.0
    solve_time: float = 0.0
    residuals: Residuals | None = None
    info: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Solver:
    """Base class of solvers. Subclasses are frozen dataclasses whose fields are settings.

    Subclasses set ``name`` and ``accepts`` and implement :meth:`_solve`.
    """

    name: ClassVar[str] = "solver"
    accepts: ClassVar[tuple[type, ...]] = ()
    #: Natural-map residual the settings promise on a solvable problem (scaled units).
    tol: float = 1e-10

    def supports(self, problem) -> bool:
        """True if ``problem`` is of a class this solver accepts."""
        return isinstance(problem, self.accepts)

    def solve(self, problem, warm_start=None) -> Solution:
        """Solve ``problem`` (optionally from ``warm_start``) and attach the core's residuals."""
        if not self.supports(problem):
            raise UnsupportedProblem(
                f"solver {self.name!r} accepts {[c.__name__ for c in self.accepts]}, not "
                f"{type(problem).__name__}; choose a solver that accepts it "
                "(lcp-basal list shows the working pairs)")
        sol = self._solve(problem, warm_start)
        # the core's residuals, from the problem data (a QP's with the dual in sol.info["y"])
        return _with_residuals(sol, residuals_of(problem, sol.z, sol.info))

    def _solve(self, problem, warm_start) -> Solution:  # pragma: no cover - abstract
        raise NotImplementedError


def _with_residuals(sol: Solution, res: Residuals) -> Solution:
    from dataclasses import replace
    return replace(sol, residuals=res)
