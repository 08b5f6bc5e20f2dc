r"""The core's verdict: the one place where an answer is judged.

Every solve goes through :meth:`lcp_basal.solvers.base.Solver.solve`, which lifts the backend's
answer to the problem's variables and hands it to :func:`judge`. A backend only calls its
library and maps its status; what that status *means* is decided here, the same way for every
solver, every problem class and every time step.

The tolerance
-------------
An answer ``z`` is **solved** when its scaled natural-map residual (defined once, in
:mod:`lcp_basal.problems.residuals`)

.. math:: \rho(z) = \max_i \bigl|\tilde z_i - \Pi_{[\tilde l_i,\tilde u_i]}
          (\tilde z_i - \tilde F_i(z))\bigr| \le \mathrm{tol}

holds, where the tilde quantities are the problem's variables and map divided by its own
physical scales (generic linear problems: each row by the size of its terms; a time step: by
the physics of the step, e.g. the moving grid's momentum residual as a velocity error relative
to the step's driving force times ``dt``). ``tol`` is the solver's ``tol`` setting, by default
:data:`VERDICT_TOL` for every built-in solver; a solver's own stopping rules aim at it, the
verdict checks it.

Outcomes
--------
* a claimed ``solved`` with ``rho <= tol`` stays :attr:`~Status.SOLVED`;
* a claimed ``solved`` with ``rho > tol``, or a non-finite or mis-sized ``z``, becomes
  :attr:`~Status.REJECTED` (recorded per step, counted in the benchmark);
* a claimed infeasibility certificate (:attr:`~Status.NO_SOLUTION`) is checked from the data
  (:func:`certify_no_solution`): a linear problem whose feasible set is empty, or a convex QP
  with an unbounded direction, keeps it; a monotone linear problem with a non-empty feasible
  set (which is then solvable) is :attr:`~Status.REJECTED`; anything that cannot be checked
  is a plain :attr:`~Status.FAILED`;
* any other status stays a failure.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from .problems.residuals import Residuals, residuals_of
from .solution import Solution, Status, new_solution

__all__ = ["VERDICT_TOL", "judge", "judge_solved", "accepts", "certify_no_solution"]

#: The default verdict tolerance on the scaled natural-map residual.
VERDICT_TOL = 1e-9


def judge(problem, sol, tol: float, solver_name: str = "solver"):
    """The :class:`~lcp_basal.solvers.base.Solution` ``sol`` with the core's residuals, status
    and ``tol`` (see the module docstring)."""
    claimed = sol.status
    inf = float("inf")
    try:
        res = residuals_of(problem, sol.z, sol.info)
    except Exception as exc:  # noqa: BLE001 - a mis-sized or unevaluable answer is rejected
        res = Residuals(inf, inf, inf, inf, inf)
        bad = f"{type(exc).__name__}: {exc}"
    else:
        bad = None
    status, message = claimed, sol.message
    if claimed is Status.SOLVED:
        status, message = judge_solved(res, tol, solver_name, sol.message, bad)
    elif claimed is Status.NO_SOLUTION:
        verdict, why = certify_no_solution(problem)
        if verdict is True:
            message = f"{sol.message}; checked from the data: {why}"
        elif verdict is False:
            status = Status.REJECTED
            message = (f"{solver_name} claimed the problem has no solution, but {why} "
                       f"({sol.message})")
        else:
            status = Status.FAILED
            message = (f"{solver_name} claimed the problem has no solution; the claim cannot "
                       f"be checked from the data ({why}), so it counts as a failure "
                       f"({sol.message})")
    info = dict(sol.info)
    if claimed is not status:
        info["claimed"] = claimed.name.lower()
    if type(sol) is Solution:       # (dataclasses.replace costs 3 us, most of this function)
        return new_solution(sol.z, status, message, sol.iterations, sol.setup_time,
                            sol.solve_time, res, info, float(tol))
    return replace(sol, status=status, message=message, residuals=res, tol=float(tol),
                   info=info)


def judge_solved(res: Residuals, tol: float, solver_name: str, message: str,
                 bad: str | None = None):
    """``(status, message)``: the verdict on a claimed-solved answer whose residuals are
    ``res`` (``bad``: why they could not be computed), the rule :func:`judge` applies, also
    used as is by the thin lane of :func:`lcp_basal.solve_lcp` (which computes ``res`` with the
    same compiled residual in the same call as the pivots)."""
    if res.scaled <= tol and bad is None:     # (the common case first: finite and small)
        return _SOLVED, message
    if bad is not None or not math.isfinite(res.scaled):
        return Status.REJECTED, (f"{solver_name} claimed solved, but its answer is "
                                 + (f"unusable ({bad})" if bad else "not finite"))
    if not res.scaled <= tol:
        return Status.REJECTED, (f"{solver_name} claimed solved, but the core's scaled "
                                 f"residual {res.scaled:.3g} exceeds tol = {tol:.3g} "
                                 f"({message})")
    return _SOLVED, message


_SOLVED = Status.SOLVED         # (an Enum member lookup costs 70 ns)


def accepts(scaled, tol: float) -> np.ndarray:
    """The verdict on claimed-solved answers from their scaled residuals, many at once (the
    batched columns of :func:`lcp_basal.simulate_batch`): True where ``scaled <= tol``, never
    for NaN or inf -- the rule :func:`judge` applies to one answer."""
    return np.asarray(scaled, dtype=float) <= tol


def certify_no_solution(problem):
    """Check a claim that ``problem`` has no solution, from its data.

    Returns
    -------
    (verdict, why) : (bool or None, str)
        ``True``: confirmed (empty feasible set, or an unbounded convex QP); ``False``:
        refuted (a monotone problem with a feasible point has a solution); ``None``: the
        claim cannot be checked for this problem class or matrix.
    """
    from .problems import LCP, MLCP, QP, LinearMCP
    from .problems.checks import is_monotone
    if isinstance(problem, QP):
        return _certify_qp(problem)
    if isinstance(problem, (LCP, MLCP)):
        problem = problem.as_mcp()
    if not isinstance(problem, LinearMCP):
        return None, f"no certificate check exists for a {type(problem).__name__}"
    x = _linear_feasible_point(problem)
    if x is False:
        return None, "the feasibility LP cannot resolve data of these magnitudes"
    if x is None:
        return True, "no point satisfies the bounds and the sign conditions (an LP)"
    if is_monotone(problem.M):
        return False, ("the problem is monotone and has a feasible point (an LP finds one), "
                       "so it has a solution")
    return None, "the matrix is not monotone, so a feasible point does not imply a solution"


def _linear_feasible_point(mcp):
    """A point with ``lb <= z <= ub``, ``F_i = 0`` on free rows, ``F_i >= 0`` where only ``lb``
    is finite, ``F_i <= 0`` where only ``ub`` is; ``None`` if there is none; ``False`` if the
    LP cannot decide (data outside what it resolves)."""
    import scipy.sparse as sp
    M = sp.csr_matrix(mcp.M)
    lo, hi = np.isfinite(mcp.lb), np.isfinite(mcp.ub)
    free, lo_only, hi_only = ~lo & ~hi, lo & ~hi, ~lo & hi
    A_ub = sp.vstack([-M[lo_only], M[hi_only]], format="csr")
    b_ub = np.concatenate([mcp.q[lo_only], -mcp.q[hi_only]])
    status, x = _feasibility_lp(A_ub, b_ub, M[free], -mcp.q[free], mcp.lb, mcp.ub)
    if status is None:
        return False
    return x if status == 0 else None


#: Largest magnitude the feasibility LPs accept after equilibration (HiGHS reads 1e20 as
#: infinite and drops coefficients below 1e-9: data beyond these make its answer meaningless).
_LP_RANGE = 1e9


def _feasibility_lp(A_ub, b_ub, A_eq, b_eq, lb, ub):
    """``(status, x)`` of the feasibility problem ``A_ub x <= b_ub, A_eq x = b_eq,
    lb <= x <= ub`` by HiGHS after a Ruiz equilibration of ``[A | b]`` (rows, variables and the
    right-hand side): status 0 feasible, 2 infeasible, ``None`` undecided or out of range."""
    from scipy.optimize import linprog
    import scipy.sparse as sp
    n = lb.size
    A = sp.vstack([sp.csr_matrix(A_ub, shape=(A_ub.shape[0], n)),
                   sp.csr_matrix(A_eq, shape=(A_eq.shape[0], n))], format="csr")
    b = np.concatenate([b_ub, b_eq]).astype(float)
    m_ub = A_ub.shape[0]
    if A.shape[0] == 0:  # bounds only, and lb <= ub holds for every problem class
        return 0, np.clip(np.zeros(n), lb, ub)
    # bounds are not equilibrated (box LCPs have 0 and 1-like bounds); they are range-checked
    fin_lo, fin_hi = np.isfinite(lb), np.isfinite(ub)
    aug = sp.hstack([A, sp.csr_matrix(b.reshape(-1, 1))], format="csr")
    r = np.ones(A.shape[0])
    c = np.ones(n + 1)
    for _ in range(20):
        B = sp.diags(r) @ aug @ sp.diags(c)
        rmax = np.asarray(abs(B).max(axis=1).todense()).reshape(-1) if B.shape[0] else r
        cmax = np.asarray(abs(B).max(axis=0).todense()).reshape(-1)
        r = r / np.sqrt(np.where(rmax > 0, rmax, 1.0))
        c = c / np.sqrt(np.where(cmax > 0, cmax, 1.0))
    B = (sp.diags(r) @ aug @ sp.diags(c)).tocsr()
    At, bt = B[:, :n], np.asarray(B[:, n].todense()).reshape(-1)
    # x = c_x y / c_t with the homogenising variable's scale c_t = c[n]
    scale_x = c[:n] / c[n]
    lo_y = np.where(fin_lo, lb / scale_x, -np.inf)
    hi_y = np.where(fin_hi, ub / scale_x, np.inf)
    vals = np.concatenate([np.abs(At.data), np.abs(bt[bt != 0]),
                           np.abs(lo_y[np.isfinite(lo_y) & (lo_y != 0)]),
                           np.abs(hi_y[np.isfinite(hi_y) & (hi_y != 0)])])
    if vals.size and (vals.max() > _LP_RANGE or vals.min() < 1.0 / _LP_RANGE):
        return None, None
    kw = {}
    if At.shape[0] > m_ub:
        kw = dict(A_eq=At[m_ub:], b_eq=bt[m_ub:])
    res = linprog(np.zeros(n), A_ub=At[:m_ub] if m_ub else None, b_ub=bt[:m_ub] if m_ub else None,
                  bounds=list(zip(np.where(np.isfinite(lo_y), lo_y, None),
                                  np.where(np.isfinite(hi_y), hi_y, None))),
                  method="highs", **kw)
    if res.status == 0:
        return 0, res.x * scale_x
    if res.status == 2:
        return 2, None
    return None, None


def _certify_qp(qp):
    import scipy.sparse as sp
    A = sp.csr_matrix(qp.A)
    lo, hi = np.isfinite(qp.l), np.isfinite(qp.u)
    n = qp.n
    free = np.full(n, np.inf)
    # primal feasibility: l <= A x <= u
    A_ub = sp.vstack([-A[lo], A[hi]], format="csr")
    b_ub = np.concatenate([-qp.l[lo], qp.u[hi]])
    status, _ = _feasibility_lp(A_ub, b_ub, sp.csr_matrix((0, n)), np.zeros(0), -free, free)
    if status == 2:
        return True, "the constraints l <= A x <= u admit no point (an LP)"
    if status is None:
        return None, "the feasibility LP did not decide (or cannot resolve these magnitudes)"
    # feasible: no minimiser iff a direction d with P d = 0, q'd < 0 in the recession cone
    both = lo & hi
    rows_ge = lo & ~hi       # A_i d >= 0
    rows_le = hi & ~lo       # A_i d <= 0
    P = sp.csr_matrix(qp.P)
    A_eq = sp.vstack([P, A[both], sp.csr_matrix(qp.q.reshape(1, -1))], format="csr")
    b_eq = np.concatenate([np.zeros(n + int(both.sum())), [-1.0]])
    A_ub2 = sp.vstack([-A[rows_ge], A[rows_le]], format="csr")
    ray, _ = _feasibility_lp(A_ub2, np.zeros(A_ub2.shape[0]), A_eq, b_eq, -free, free)
    if ray == 0:
        return True, "the QP is feasible and unbounded below along a direction d (P d = 0, " \
                     "q'd < 0, in the recession cone; an LP finds it)"
    if ray == 2:
        from .problems.checks import is_monotone
        if not is_monotone(qp.P):
            return None, "P is not positive semidefinite, so the QP is not convex"
        return False, ("the QP is feasible and bounded below (no descent ray exists), so it "
                       "has a minimiser")
    return None, "the ray LP did not decide (or cannot resolve these magnitudes)"
