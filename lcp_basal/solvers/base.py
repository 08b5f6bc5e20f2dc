"""The solver seam: a Solver is a frozen settings object that solves posed problems.

The plugin contract
-------------------
A solver plugin subclasses :class:`Solver` as a frozen dataclass whose fields are its settings
(a mistyped option fails at construction, an out-of-range one raises
:class:`~lcp_basal.errors.SettingError`), sets ``name`` and ``accepts`` (the problem classes it
takes) and implements ``_solve(problem, warm_start, session)``:

* ``problem`` is an instance of a class in ``accepts``;
* ``warm_start`` is ``None`` or a :class:`WarmStart` (``z``: a previous answer in the problem's
  variables, ``y``: a QP dual in OSQP's convention, ``hints``: a formulation's dict, e.g.
  ``{"rel_change": ...}`` from the moving grid); a solver may ignore any of it, and must check
  sizes before using ``z`` or ``y``;
* ``session`` is the :class:`Session` of the run (from :meth:`Solver.prepare`): every piece of
  state a solver keeps between solves (a backend workspace, generated code, a factorisation)
  lives in ``session.store`` and nowhere else -- never in a module global -- so that two
  identical runs give bit-identical answers in any order;
* it returns a :class:`Solution` whose ``z`` is in the problem's variables, whose ``status`` is
  the backend's claim mapped to :class:`Status`, and, for a QP, whose ``info["y"]`` is the dual.

It does **not** judge its answer: :meth:`Solver.solve` hands it to the core's verdict
(:func:`lcp_basal.verdict.judge`), which computes the residuals from the problem data and
decides the status against ``tol``; a claim that fails becomes :attr:`Status.REJECTED`. After any
solve that is not SOLVED the session's workspace is discarded (a backend left in a bad state by
NaNs or a failure cannot poison later solves). A solver imports its backend lazily (``import
lcp_basal`` imports none) and silences any printing backend once per session.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar, Mapping

import numpy as np

from ..errors import SettingError, UnsupportedProblem
from ..solution import Solution, Status
from ..verdict import VERDICT_TOL, judge

__all__ = ["Status", "Solution", "Solver", "Session", "WarmStart", "starting_point",
           "option_pairs"]


@dataclass(frozen=True)
class WarmStart:
    """A typed warm start (see the plugin contract in the module docstring).

    Attributes
    ----------
    z : ndarray or None
        A previous answer in the problem's variables.
    y : ndarray or None
        A QP dual (OSQP's sign convention).
    hints : mapping
        A formulation's hints (e.g. ``rel_change``, the last relative change of ``h``).
    """

    z: np.ndarray | None = None
    y: np.ndarray | None = None
    hints: Mapping[str, Any] = field(default_factory=dict)

    @classmethod
    def coerce(cls, obj) -> "WarmStart | None":
        """A WarmStart from ``None``, a WarmStart, a :class:`Solution`, a vector, or a dict
        (``z``/``x``/``x0`` and ``y`` taken out, the rest kept as hints)."""
        if obj is None or isinstance(obj, WarmStart):
            return obj
        if isinstance(obj, (bool, np.bool_)):
            raise SettingError(
                f"warm_start = {obj!r} is a starting point (a vector, a dict with 'z'/'y', or a "
                "previous Solution), not a switch; a backend's own warm-start switch is one of "
                "its settings (e.g. osqp's warm_starting)")
        if isinstance(obj, Solution):
            y = obj.info.get("y", obj.info.get("qp_dual"))
            return cls(np.asarray(obj.z, dtype=float), None if y is None else np.asarray(y))
        if isinstance(obj, Mapping):
            d = dict(obj)
            z = next((d.pop(k) for k in ("z", "x", "x0") if k in d and d[k] is not None), None)
            for k in ("z", "x", "x0"):
                d.pop(k, None)
            y = d.pop("y", None)
            return cls(None if z is None else _finite_vector(z, "warm_start z"),
                       None if y is None else _finite_vector(y, "warm_start y"), d)
        return cls(_finite_vector(obj, "warm_start"))


def _finite_vector(v, name):
    try:
        a = np.asarray(v, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise SettingError(f"{name} must be a vector of numbers, got {type(v).__name__}") \
            from None
    if not np.all(np.isfinite(a)):
        raise SettingError(f"{name} has NaN or infinite entries; a starting point must be "
                           "finite")
    return a


class Session:
    """The per-run state of one solver, owned by the caller (``simulate`` makes one per run).

    Attributes
    ----------
    solver : Solver
        The settings this session serves.
    store : dict
        Whatever the backend keeps between solves (workspaces, generated functions), keyed as
        the backend likes. Emptied by :meth:`discard`.
    solves, discards : int
        Counters.
    """

    def __init__(self, solver: "Solver"):
        self.solver = solver
        self.store: dict = {}
        self.solves = 0
        self.discards = 0

    def discard(self) -> None:
        """Forget every workspace (after a failed or non-finite solve)."""
        self.store.clear()
        self.discards += 1


@dataclass(frozen=True)
class Solver:
    """Base class of solvers. Subclasses are frozen dataclasses whose fields are settings.

    Subclasses set ``name`` and ``accepts`` and implement ``_solve(problem, warm_start,
    session)`` (see the module docstring).

    Parameters
    ----------
    tol : float
        The verdict tolerance: the scaled natural-map residual (:mod:`lcp_basal.verdict`) a
        SOLVED answer must meet. Default :data:`~lcp_basal.verdict.VERDICT_TOL`.
    """

    name: ClassVar[str] = "solver"
    accepts: ClassVar[tuple[type, ...]] = ()
    tol: float = VERDICT_TOL

    def __post_init__(self):
        if not (isinstance(self.tol, (int, float)) and not isinstance(self.tol, bool)
                and 0.0 < self.tol < 1.0):
            raise SettingError(f"{type(self).__name__}.tol = {self.tol!r} must be a number in "
                               f"(0, 1) (the verdict's scaled residual; default "
                               f"{VERDICT_TOL:g})")

    def supports(self, problem) -> bool:
        """True if ``problem`` is of a class this solver accepts."""
        return isinstance(problem, self.accepts)

    def prepare(self) -> Session:
        """A new :class:`Session` for a run of solves (subclasses may return their own)."""
        return Session(self)

    def solve(self, problem, warm_start=None, session: Session | None = None) -> Solution:
        """Solve ``problem`` and return the core's verdict on the answer.

        Parameters
        ----------
        problem : object
            An instance of a class in ``accepts``.
        warm_start : WarmStart, Solution, dict, vector or None
            A starting point (see :class:`WarmStart`).
        session : Session, optional
            The run's session (from :meth:`prepare`); without one the solve uses a fresh
            session and keeps nothing.
        """
        if not self.supports(problem):
            raise UnsupportedProblem(
                f"solver {self.name!r} accepts {[c.__name__ for c in self.accepts]}, not "
                f"{type(problem).__name__}; choose a solver that accepts it "
                "(lcp-basal list shows the working pairs)")
        if getattr(problem, "n", 1) == 0:
            from ..errors import ProblemDataError
            raise ProblemDataError(f"this {type(problem).__name__} has no variables (n = 0); "
                                   "there is nothing to solve")
        warm = WarmStart.coerce(warm_start)
        if session is None:
            session = self.prepare()
        sol = self._solve(problem, warm, session)
        session.solves += 1
        sol = judge(problem, sol, self.tol, self.name)
        if not sol.status.ok:
            session.discard()
        return sol

    def _solve(self, problem, warm_start: WarmStart | None, session: Session) -> Solution:
        raise NotImplementedError  # pragma: no cover - abstract


def starting_point(problem, mcp, warm_start: WarmStart | None) -> np.ndarray:
    """The starting point of an iterative solver on ``mcp``, the MCP view of ``problem``: the
    warm start's ``z`` (for a QP: its ``(x, y)`` as a KKT vector), else the problem's own
    ``x0``/``y0``, else ``mcp.x0``, else zero; a point of the wrong size or not finite is
    skipped; the result is projected on the box."""
    from ..problems import QP
    z0 = None if warm_start is None else warm_start.z
    if z0 is not None and isinstance(problem, QP) and np.size(z0) == problem.n:
        y = warm_start.y
        y = y if y is not None and np.size(y) == problem.m else np.zeros(problem.m)
        z0 = problem.kkt_vector(z0, y)
    if z0 is None and isinstance(problem, QP) and problem.x0 is not None:
        y0 = problem.y0 if problem.y0 is not None else np.zeros(problem.m)
        z0 = problem.kkt_vector(problem.x0, y0)
    if z0 is None or np.size(z0) != mcp.n or not np.all(np.isfinite(z0)):
        z0 = mcp.x0
    if z0 is None or np.size(z0) != mcp.n or not np.all(np.isfinite(z0)):
        z0 = np.zeros(mcp.n)
    return np.clip(np.asarray(z0, dtype=float).reshape(-1), mcp.lb, mcp.ub)


def option_pairs(value, label: str, what: str = "") -> tuple:
    """A plugin's pass-through options as sorted-by-name ``(name, value)`` pairs (hashable, so
    the settings dataclass stays frozen and comparable): a dict, or an iterable of pairs.

    ``label`` names the setting in the error (``"CVXPY.options"``), ``what`` says what the
    pairs are (appended to the message). Anything else is refused with
    :class:`~lcp_basal.errors.SettingError`.
    """
    opts = value
    if isinstance(opts, dict):
        opts = tuple(sorted(opts.items()))
    try:
        return tuple((k, v) for k, v in opts)
    except (TypeError, ValueError):
        raise SettingError(f"{label} = {value!r} must be a dict or (name, value) pairs"
                           + (f" {what}" if what else "")) from None
