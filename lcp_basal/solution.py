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

__all__ = ["Status", "Solution", "new_solution", "new_residuals"]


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


# -------------------------------------------------------------------------------------------
# A frozen dataclass's __init__ sets each field through object.__setattr__ (1.3 us for the nine
# fields of a Solution, 0.8 us for a Residuals: a tenth of a small problem's solve_lcp). The two
# builders below fill the instance's __dict__ at once instead: the same object (equal, same
# repr, picklable), for callers that pass every field (there is no __post_init__ to skip).
_new = object.__new__
_set = object.__setattr__


def new_solution(z, status, message, iterations, setup_time, solve_time, residuals, info,
                 tol) -> Solution:
    """``Solution(z, status, ..., tol)`` with every field given, built without the dataclass
    ``__init__`` (see above)."""
    sol = _new(Solution)
    _set(sol, "__dict__", {"z": z, "status": status, "message": message,
                           "iterations": iterations, "setup_time": setup_time,
                           "solve_time": solve_time, "residuals": residuals, "info": info,
                           "tol": tol})
    return sol


def new_residuals(natural, feasibility, complementarity, equations, scaled) -> Residuals:
    """``Residuals(natural, ..., scaled)``, built without the dataclass ``__init__``."""
    res = _new(Residuals)
    _set(res, "__dict__", {"natural": natural, "feasibility": feasibility,
                           "complementarity": complementarity, "equations": equations,
                           "scaled": scaled})
    return res
