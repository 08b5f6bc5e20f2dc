"""CVXPY for the same problems as ``osqp`` (convex QPs and symmetric PSD LCPs), any conic backend.

The QP ``min 1/2 x'Px + q'x, l <= Ax <= u`` is written once per *shape* as a parameterised
(DPP) CVXPY problem (for small problems; see ``parameters`` for large sparse ones)

    min 1/2 ||L x||^2 + q'x   s.t.   A_eq x == b_eq,  A_lo x >= l_lo,  A_hi x <= u_hi

with ``L'L = P`` (from an eigendecomposition, which also checks convexity) and the equality,
finite-lower and finite-upper rows as separate parameter blocks. Only the parameter values change
between problems of the same shape, so CVXPY's canonicalisation is done once and re-used (the
first solve of a shape carries the compile time, reported as ``setup_time``).

``backend`` names the CVXPY solver (``"CLARABEL"``, ``"OSQP"``, ``"SCS"``, ...); the common
tolerance ``eps`` is passed under the backend's own option names where known, and ``options``
adds or overrides backend options. An LCP, MLCP or box MCP goes through its QP view
(:func:`lcp_basal.problems.qp_view`), which exists for a symmetric PSD ``M`` only.
"""

from __future__ import annotations

import time
import warnings
from collections import OrderedDict
from types import MappingProxyType
from dataclasses import dataclass, field

import numpy as np

from ..errors import SettingError, SolverUnavailable
from ..problems import LCP, MLCP, QP, LinearMCP, qp_view
from .base import Solution, Solver, Status, option_pairs
from .osqp_ import quiet_stdout

__all__ = ["CVXPY"]

#: Parameterised problems by shape (least recently used dropped first).
#: Parameterised problems kept per session (least recently used dropped first).
_PROBLEMS_MAX = 16

#: Where to send people whose backend is missing.
_PIP = MappingProxyType({"CLARABEL": "clarabel", "OSQP": "osqp", "SCS": "scs", "ECOS": "ecos", "PIQP": "piqp",
        "PROXQP": "proxsuite", "HIGHS": "highspy", "CVXOPT": "cvxopt", "MOSEK": "mosek",
        "GUROBI": "gurobipy", "DAQP": "daqp", "QOCO": "qoco", "SCIP": "pyscipopt"})


_DEFAULT_EPS = MappingProxyType({"CLARABEL": 1e-12})
#: Options of the one retry after a failed solve (CLARABEL cycles on some rank-1 QPs with its
#: default equilibration; without it, and with shorter steps, it converges).
_FALLBACK = MappingProxyType({"CLARABEL": {"equilibrate_enable": False, "max_step_fraction": 0.9,
                          "tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10}})


#: CVXPY's status strings -> (the claim handed to the core's verdict, what it means). Only an
#: accurate "optimal" is a claim of a solution, and only an accurate certificate a claim of
#: none (which the core then checks from the data: a false one becomes REJECTED); anything
#: inaccurate is a failure, whatever it points to.
_STATUS = MappingProxyType({
    "optimal": (Status.SOLVED, ""),
    "infeasible": (Status.NO_SOLUTION, "the backend's infeasibility certificate, checked by "
                   "the core"),
    "unbounded": (Status.NO_SOLUTION, "the backend's certificate that the QP is unbounded "
                  "below, checked by the core"),
    "infeasible_or_unbounded": (Status.NO_SOLUTION, "the backend's certificate, checked by "
                                "the core"),
    "user_limit": (Status.MAX_ITERATIONS, "iteration or time limit reached"),
    "optimal_inaccurate": (Status.FAILED, "tolerances not reached: not claimed solved"),
    "infeasible_inaccurate": (Status.FAILED, "an inaccurate certificate is not a claim"),
    "unbounded_inaccurate": (Status.FAILED, "an inaccurate certificate is not a claim"),
})


def _tolerances(backend: str, eps: float, max_iter: int | None) -> dict:
    opts = {
        "OSQP": dict(eps_abs=eps, eps_rel=eps, polishing=True),
        "CLARABEL": dict(tol_gap_abs=eps, tol_gap_rel=eps, tol_feas=eps),
        "SCS": dict(eps_abs=eps, eps_rel=eps),
        "ECOS": dict(abstol=eps, reltol=eps, feastol=eps),
        "PIQP": dict(eps_abs=eps, eps_rel=eps),
    }.get(backend, {})
    if max_iter is not None:
        opts[{"SCS": "max_iters", "ECOS": "max_iters"}.get(backend, "max_iter")] = max_iter
    return opts


def _rows(qp: QP):
    """Equality, lower and upper row indices of a QP (its KKT layout's)."""
    lay = qp.kkt
    ne, nl = lay.n_eq, int(np.sum(lay.h < 0))
    r = lay.rows
    return r[:ne], r[ne:ne + nl], r[ne + nl:]


def _cvxpy():
    try:
        import cvxpy
    except ImportError as exc:  # pragma: no cover - cvxpy is a dependency
        raise SolverUnavailable("solver 'cvxpy' needs CVXPY: pip install cvxpy (or pip install "
                                "lcp_basal, which depends on it)") from exc
    return cvxpy


def _parameterised(store: dict, n: int, ne: int, nl: int, nh: int):
    """The DPP problem of a shape, its variable and parameters (kept in the session)."""
    problems = store.setdefault("cvxpy_problems", OrderedDict())
    key = (n, ne, nl, nh)
    if key in problems:
        problems.move_to_end(key)
        return problems[key], False
    cp = _cvxpy()
    x = cp.Variable(n, name="x")
    par = {"L": cp.Parameter((n, n), name="L"), "q": cp.Parameter(n, name="q")}
    cons = {}
    if ne:
        par["A_eq"], par["b_eq"] = cp.Parameter((ne, n)), cp.Parameter(ne)
        cons["eq"] = par["A_eq"] @ x == par["b_eq"]
    if nl:
        par["A_lo"], par["l_lo"] = cp.Parameter((nl, n)), cp.Parameter(nl)
        cons["lo"] = par["A_lo"] @ x >= par["l_lo"]
    if nh:
        par["A_hi"], par["u_hi"] = cp.Parameter((nh, n)), cp.Parameter(nh)
        cons["hi"] = par["A_hi"] @ x <= par["u_hi"]
    prob = cp.Problem(cp.Minimize(0.5 * cp.sum_squares(par["L"] @ x) + par["q"] @ x),
                      list(cons.values()))
    entry = {"problem": prob, "x": x, "par": par, "cons": cons}
    problems[key] = entry
    if len(problems) > _PROBLEMS_MAX:
        problems.popitem(last=False)
    return entry, True


def _with_constants(cp, qp: QP, eq, lo, hi, psd_rtol: float):
    """The problem with ``P`` and ``A`` as sparse constants (built for this call only)."""
    import scipy.sparse as sp
    from ..errors import UnsupportedProblem
    from ..problems import lambda_min_sym
    if qp.n <= 500 and lambda_min_sym(qp.P) < -psd_rtol:     # dense check: small P only
        raise UnsupportedProblem(
            f"solver 'cvxpy' needs a convex QP: P is indefinite; solvers for nonconvex "
            "complementarity problems: lemke, enumeration, casadi_newton")
    x = cp.Variable(qp.n, name="x")
    A = sp.csr_matrix(qp.A)
    P = sp.csc_matrix(qp.P)
    cons = {}
    if eq.size:
        cons["eq"] = A[eq] @ x == qp.l[eq]
    if lo.size:
        cons["lo"] = A[lo] @ x >= qp.l[lo]
    if hi.size:
        cons["hi"] = A[hi] @ x <= qp.u[hi]
    prob = cp.Problem(cp.Minimize(0.5 * cp.quad_form(x, cp.psd_wrap(P)) + qp.q @ x),
                      list(cons.values()))
    return {"problem": prob, "x": x, "cons": cons}


@dataclass(frozen=True)
class CVXPY(Solver):
    """CVXPY with a selectable backend on a QP (or the QP view of a PSD symmetric LCP).

    Parameters
    ----------
    backend : str
        CVXPY solver name, e.g. ``"CLARABEL"`` (interior point) or ``"OSQP"`` (ADMM).
    tol : float
        Natural-map residual (of the original problem) that a SOLVED result must meet.
    eps : float, optional
        Tolerance handed to the backend under its own option names (see ``_tolerances``);
        default ``1e-12`` for interior-point CLARABEL (its tolerances are relative, and a
        badly scaled LCP such as Siconos's ``lcp_mmc`` needs it) and ``1e-9`` otherwise.
    max_iter : int, optional
        Backend iteration limit.
    options : dict or tuple of (name, value)
        Extra backend options (override the mapped tolerances).
    psd_rtol : float
        Eigenvalues of ``P`` above ``-psd_rtol * max|eig|`` count as zero when factoring.
    parameters : {"auto", "always", "never"}
        ``"always"``: the DPP problem with dense parameters ``L, A`` built once per shape and
        re-solved with new values; ``"never"``: a problem with sparse constants built for each
        call; ``"auto"``: parameters when ``n (n + m) <= max_parameters``. Dense parameters
        make CVXPY's per-solve parameter mapping cost grow like ``n (n + m)`` (seconds at
        ``n = 400``), while a sparse rebuild costs tens of milliseconds there.
    max_parameters : int
        The ``"auto"`` threshold on ``n (n + m)``.
    polish : bool
        Refine an optimal answer by an active-set solve (:meth:`lcp_basal.problems.QP.polish`),
        kept only when it lowers the KKT residual; it makes interior-point answers exact.
    retry : bool
        After a failed backend solve (not optimal, not infeasible), solve once more with the
        backend's fallback options (CLARABEL: no equilibration, step fraction 0.9, eps 1e-10).
    """

    name = "cvxpy"
    accepts = (QP, LCP, MLCP, LinearMCP)
    #: ADMM / interior-point answers, even polished, reliably reach 1e-6 on the verdict's
    #: scaled residual (:mod:`lcp_basal.verdict`), not VERDICT_TOL
    tol: float = 1e-6
    backend: str = "CLARABEL"
    eps: float | None = None
    max_iter: int | None = None
    options: tuple = field(default=())
    psd_rtol: float = 1e-10
    parameters: str = "auto"
    max_parameters: int = 20_000
    polish: bool = True
    retry: bool = True

    def __post_init__(self):
        super().__post_init__()
        if not isinstance(self.backend, str) or not self.backend:
            raise SettingError(f"CVXPY.backend = {self.backend!r} must be a CVXPY solver name "
                             "such as 'CLARABEL' or 'OSQP'")
        object.__setattr__(self, "backend", self.backend.upper())
        opts = tuple((str(k), v) for k, v in option_pairs(self.options, "CVXPY.options"))
        object.__setattr__(self, "options", opts)
        if self.parameters not in ("auto", "always", "never"):
            raise SettingError(f"CVXPY.parameters = {self.parameters!r}; choose 'auto', 'always' "
                             "or 'never'")
        if self.eps is not None and not self.eps > 0:
            raise SettingError(f"CVXPY.eps = {self.eps!r} must be > 0")
        for k in ("tol", "psd_rtol"):
            if not getattr(self, k) > 0:
                raise SettingError(f"CVXPY.{k} = {getattr(self, k)!r} must be > 0")
        if self.max_iter is not None and not (isinstance(self.max_iter, int)
                                              and self.max_iter > 0):
            raise SettingError(f"CVXPY.max_iter = {self.max_iter!r} must be a positive integer")

    def _solve(self, problem, warm_start, session) -> Solution:
        cp = _cvxpy()
        if self.backend not in cp.installed_solvers():
            pkg = _PIP.get(self.backend, self.backend.lower())
            raise SolverUnavailable(
                f"CVXPY backend {self.backend!r} is not installed (installed: "
                f"{sorted(cp.installed_solvers())}); pip install {pkg}, or choose another "
                "backend")
        t0 = time.perf_counter()
        view = qp_view(problem)
        qp = view.problem
        eq, lo, hi = _rows(qp)
        mode = self.parameters
        if mode == "auto":
            mode = "always" if qp.n * (qp.n + qp.m) <= self.max_parameters else "never"
        if mode == "always":
            L = _factor(qp.P, self.psd_rtol)
            entry, fresh = _parameterised(session.store, qp.n, eq.size, lo.size, hi.size)
            A = qp.A.toarray() if hasattr(qp.A, "toarray") else np.asarray(qp.A)
            par = entry["par"]
            par["L"].value, par["q"].value = L, qp.q
            if eq.size:
                par["A_eq"].value, par["b_eq"].value = A[eq], qp.l[eq]
            if lo.size:
                par["A_lo"].value, par["l_lo"].value = A[lo], qp.l[lo]
            if hi.size:
                par["A_hi"].value, par["u_hi"].value = A[hi], qp.u[hi]
        else:
            entry, fresh = _with_constants(cp, qp, eq, lo, hi, self.psd_rtol), True
        x0 = warm_start.z if warm_start is not None else None
        if x0 is not None and np.size(x0) != qp.n:
            x0 = None
        if x0 is None:
            x0 = qp.x0
        eps = self.eps if self.eps is not None else _DEFAULT_EPS.get(self.backend, 1e-9)
        opts = {**_tolerances(self.backend, eps, self.max_iter), **dict(self.options)}
        prob = entry["problem"]
        t1 = time.perf_counter()
        backend_status, message = self._run(cp, prob, entry["x"], x0, opts)
        retried = False
        if self.retry and backend_status not in (cp.OPTIMAL, cp.INFEASIBLE, cp.UNBOUNDED):
            retried = True
            first = backend_status
            fallback = {**opts, **_FALLBACK.get(self.backend, {}), **dict(self.options)}
            backend_status, message = self._run(cp, prob, entry["x"], x0, fallback)
            message = message or f"retried after {first!r} with {_FALLBACK.get(self.backend)}"
        t2 = time.perf_counter()
        status, why = _STATUS.get(backend_status, (Status.FAILED, ""))
        xv = entry["x"].value
        x = np.full(qp.n, np.nan) if xv is None else np.asarray(xv, dtype=float).reshape(-1)
        y = np.zeros(qp.m)
        cons = entry["cons"]
        for k, rows, sign in (("eq", eq, 1.0), ("lo", lo, -1.0), ("hi", hi, 1.0)):
            if k in cons and cons[k].dual_value is not None:
                y[rows] += sign * np.asarray(cons[k].dual_value, dtype=float).reshape(-1)
        polished = False
        if self.polish and status is Status.SOLVED:
            xp, yp = qp.polish(x, y)
            polished = not np.array_equal(xp, x)
            x, y = xp, yp
        z, info = view.lift(x)
        info.update({"y": y} if isinstance(problem, QP) else {"qp_dual": y})
        info.update(polished=polished)
        stats = prob.solver_stats
        iters = int(getattr(stats, "num_iters", 0) or 0) if stats is not None else 0
        compile_time = float(getattr(prob, "compilation_time", 0.0) or 0.0)
        info.update(backend=self.backend, backend_status=backend_status, compiled=fresh,
                    compilation_time=compile_time, retried=retried)
        if status is Status.SOLVED:
            message = f"{self.backend} via CVXPY: optimal"
        elif not message:
            message = f"{self.backend} via CVXPY: {backend_status}" + (f" ({why})" if why else "")
        return Solution(z=z, status=status, message=message, iterations=iters,
                        setup_time=(t1 - t0) + compile_time,
                        solve_time=max(t2 - t1 - compile_time, 0.0), info=info)


    def _run(self, cp, prob, x, x0, opts):
        """One backend solve: ``(cvxpy status, message)``; ``x`` never keeps a stale value."""
        x.value = None if x0 is None or np.size(x0) != x.size else np.asarray(x0, dtype=float)
        try:
            with quiet_stdout(), warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)   # "solution may be inaccurate"
                # CVXPY's warm start re-uses CLARABEL's workspace through update(), which made
                # later solves fail; an interior-point method gains nothing from it anyway
                prob.solve(solver=self.backend, verbose=False,
                           warm_start=self.backend != "CLARABEL", **opts)
            if prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
                x.value = None
            return prob.status, ""
        except Exception as exc:  # noqa: BLE001 - SolverError, or a backend's own TypeError /
            # ValueError on options or data it cannot take: a failed solve, never a crash
            x.value = None
            return "solver_error", f"{self.backend} via CVXPY raised {type(exc).__name__}: {exc}"


def _factor(P, psd_rtol: float) -> np.ndarray:
    """``L`` with ``L'L = P`` (P symmetric PSD), from an eigendecomposition."""
    from ..errors import UnsupportedProblem
    Pd = P.toarray() if hasattr(P, "toarray") else np.asarray(P, dtype=float)
    lam, V = np.linalg.eigh(0.5 * (Pd + Pd.T))
    scale = max(float(np.max(np.abs(lam), initial=0.0)), 1e-300)
    if lam.size and lam[0] < -psd_rtol * scale:
        raise UnsupportedProblem(
            f"solver 'cvxpy' needs a convex QP: P has the eigenvalue {lam[0]:.3g} < 0; "
            "solvers for nonconvex complementarity problems: lemke, enumeration, casadi_newton")
    return np.sqrt(np.maximum(lam, 0.0))[:, None] * V.T
