"""What a solve returns: :class:`Status` and :class:`Solution` (re-exported by
:mod:`lcp_basal.solvers.base`, where plugins find them).

They live in a module of their own, importing nothing of the package but the residuals, so that
the core's verdict (:mod:`lcp_basal.verdict`, imported by the solver base) can build them
without an import inside its hot path (a function-level import costs ~1.4 us, a seventh of a
small problem's whole ``solve_lcp``).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

from .problems.residuals import Residuals

__all__ = ["Status", "Solution"]


class Status(enum.Enum):
    """Outcome of one solve; the value is the human message."""

    SOLVED = "solved"
    MAX_ITERATIONS = "maximum number of iterations reached"
    NO_SOLUTION = "the problem has no solution (certified by the solver, checked by the core)"
    FAILED = "the solver failed"
    REJECTED = "rejected by the core's verdict (the solver's claim fails the check from the data)"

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
        After :meth:`Solver.solve`: the core's verdict (the backend's claim, if different, is in
        ``info["claimed"]``).
    message : str
        Details (e.g. the mode found, the backend's own status string, why it was rejected).
    iterations : int
        Iterations (function evaluations for the enumeration solver).
    setup_time, solve_time : float
        Wall times [s] of preparing and solving.
    residuals : Residuals or None
        Filled in by the core (:func:`lcp_basal.verdict.judge`), not by the backend.
    info : dict
        Solver-specific extras (e.g. the mode of a thickness step, a QP's dual ``y``).
    tol : float or None
        The verdict tolerance the answer was judged against (set by the core); formulations
        decide mode labels with the same number.
    """

    z: np.ndarray
    status: Status
    message: str = ""
    iterations: int = 0
    setup_time: float = 0.0
    solve_time: float = 0.0
    residuals: Residuals | None = None
    info: dict = field(default_factory=dict)
    tol: float | None = None
