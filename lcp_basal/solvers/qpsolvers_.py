"""qpsolvers (>= 4): convex QPs and symmetric PSD LCPs through any installed qpsolvers backend.

`qpsolvers <https://github.com/qpsolvers/qpsolvers>`_ gives one call, ``solve_problem``, to
many QP solvers (ProxQP, PIQP, DAQP, Clarabel, HiGHS, OSQP, quadprog, ...) on the problem

    min 1/2 x'Px + q'x   s.t.   G x <= h,   A x = b,   lb <= x <= ub,

and returns the primal ``x`` with the duals ``y`` (equalities), ``z >= 0`` (inequalities) and
``z_box`` (bounds: ``< 0`` at a lower, ``> 0`` at an upper bound), all on the stationarity
condition ``P x + q + G'z + A'y + z_box = 0``. ``backend`` names the qpsolvers solver.

Conversion (exact)
------------------
The problem's QP (:class:`~lcp_basal.problems.QP`, OSQP's ``l <= A x <= u``; an LCP, MLCP or box
MCP through :func:`~lcp_basal.problems.qp_view`, symmetric PSD ``M`` only) is split by its KKT
layout (:mod:`lcp_basal.problems.kkt`): rows with ``l = u`` become equalities ``A x = b``, rows
with a finite ``u`` inequalities ``A_i x <= u_i``, rows with a finite ``l`` inequalities
``-A_i x <= -l_i`` (a two-sided row gives both); rows with both bounds infinite are dropped.
With ``bounds=True`` a row with one non-zero ``a`` (in column ``j``) that is not an equality
becomes the bound ``l_i/a <= x_j <= u_i/a`` (swapped for ``a < 0``; the first such row of a
column only): PIQP, DAQP and HiGHS take bounds natively, ProxQP and Clarabel get them back as
rows from qpsolvers (``bounds=False`` keeps every row a row). The dual in OSQP's
convention (what the core's verdict reads, ``info["y"]``) is then exactly

    y_eq = y,   y_row = z_upper - z_lower,   y_bound_row = z_box_j / a.

Matrices stay sparse (``scipy.sparse.csc_matrix``, the type qpsolvers' sparse backends take)
unless the backend is dense-only (DAQP, quadprog, ...: qpsolvers would densify anyway) or takes
both and the problem is small (``n + m <= dense_max``, where a dense factorisation is cheaper
than a sparse one's setup). A dense-only backend refuses a problem with more than
``max_dense_entries`` matrix entries (:class:`~lcp_basal.errors.UnsupportedProblem`, naming the
sparse backends) rather than allocate it.

Answers, polish, warm starts
----------------------------
The backend's claim (qpsolvers' ``found``, refined by the backend's own status where qpsolvers
passes it on: an accurate infeasibility certificate is a NO_SOLUTION claim, which the core
checks; an iteration limit is MAX_ITERATIONS; anything else not found is FAILED) goes to the
core's verdict with the primal and the dual, never judged here. With ``polish=True`` a found
answer is refined by the core's active-set polish (:meth:`lcp_basal.problems.QP.polish`, kept
only when it lowers the KKT residual), which makes interior-point and augmented-Lagrangian
answers exact on their active set, as OSQP's polishing does -- where the active set can be
read off the answer: on degenerate steps (a layer sliding at its yield stress, many pairs with
slack and multiplier both ~1e-7) it cannot, and the backend's own accuracy is what the verdict
sees (hence PIQP's tight default ``eps``).

qpsolvers keeps no workspace between calls, so the session (:class:`~lcp_basal.solvers.base.
Session`) keeps only the imported module and, per problem structure, the previous answer: it
is the starting point (``initvals``) of the next solve of that structure for the backends that
use one (ProxQP, OSQP, SCS, QPALM, ...), unless the ``warm_start`` argument of ``solve`` gives
one. The core discards it after any solve that is not SOLVED.

Availability and printing
-------------------------
``import lcp_basal`` imports nothing of this; importing qpsolvers imports every backend it finds,
so it is imported by :meth:`QPSolvers.prepare` (once per session), never at construction.
Construction only looks the backend's package up (``importlib.util.find_spec``, no import) and
raises :class:`~lcp_basal.errors.SolverUnavailable` with the install line when it, or qpsolvers,
is missing; ``prepare`` checks ``qpsolvers.available_solvers`` (a package that is present but
fails to import). Backends run with ``verbose=False`` inside a file-descriptor-level redirect of
stdout (:func:`~lcp_basal.solvers.osqp_.quiet_stdout`) and with qpsolvers' warnings (sparse
conversion, ignored warm starts, "terminated with status ...") suppressed: the status is
reported in ``Solution.message`` instead.
"""

from __future__ import annotations

import hashlib
import importlib.util
import time
import warnings
from collections import OrderedDict
from dataclasses import astuple, dataclass, field
from types import MappingProxyType

import numpy as np

from ..errors import SettingError, SolverUnavailable, UnsupportedProblem
from ..problems import LCP, MLCP, QP, LinearMCP, qp_view
from .base import Session, Solution, Solver, Status, option_pairs
from .osqp_ import quiet_stdout

__all__ = ["QPSolvers", "BACKENDS", "EXTRAS"]

#: qpsolvers 4.x solver names -> the package that provides each (looked up, not imported, at
#: construction).
BACKENDS = MappingProxyType({
    "clarabel": "clarabel", "copt": "coptpy", "cvxopt": "cvxopt", "daqp": "daqp",
    "ecos": "ecos", "gurobi": "gurobipy", "highs": "highspy", "hpipm": "hpipm_python",
    "jaxopt_osqp": "jaxopt", "kvxopt": "kvxopt", "mosek": "mosek", "nppro": "nppro",
    "osqp": "osqp", "pdhcg": "pdhcg", "piqp": "piqp", "proxqp": "proxsuite",
    "pyqpmad": "pyqpmad", "qpalm": "qpalm", "qpax": "qpax", "qpoases": "qpoases",
    "qpswift": "qpSWIFT", "qtqp": "qtqp", "quadprog": "quadprog", "scs": "scs",
    "sip": "sip_qp_python",
})

#: Package names people also call the backends by.
_ALIASES = MappingProxyType({"proxsuite": "proxqp", "highspy": "highs", "gurobipy": "gurobi"})

#: Backends with an extra of this project (``pip install "lcp_basal[qpsolvers-NAME]"``);
#: the others install through qpsolvers' own extras.
EXTRAS = frozenset({"proxqp", "piqp", "daqp", "clarabel", "highs"})

#: The common tolerance ``eps`` under each backend's own option names.
_EPS_NAMES = MappingProxyType({
    "proxqp": ("eps_abs", "eps_rel"),
    "piqp": ("eps_abs", "eps_rel", "eps_duality_gap_abs", "eps_duality_gap_rel"),
    "osqp": ("eps_abs", "eps_rel"),
    "scs": ("eps_abs", "eps_rel"),
    "qpalm": ("eps_abs", "eps_rel"),
    "clarabel": ("tol_gap_abs", "tol_gap_rel", "tol_feas"),
    "daqp": ("primal_tol",),
    "highs": ("primal_feasibility_tolerance", "dual_feasibility_tolerance"),
})

#: The iteration limit under each backend's own option name.
_MAX_ITER_NAME = MappingProxyType({
    "proxqp": "max_iter", "piqp": "max_iter", "osqp": "max_iter", "clarabel": "max_iter",
    "qpalm": "max_iter", "scs": "max_iters", "daqp": "iter_limit",
    "highs": "qp_iteration_limit",
})

#: Default ``eps`` per backend (see :class:`QPSolvers`); 1e-9 for the others. An interior point
#: stops on a complementarity gap, so each pair's natural-map residual is about the square root
#: of its share of the gap. Measured on fixed_grid steps (the verdict's scaled residual after
#: polishing): PIQP at 1e-9 left 1.7e-5 (32 cells, columbia-fragile-start); at 1e-12, 1.7e-6
#: (200 cells, parez-stop at 2.37 s); at 1e-13 at most 2e-8 over 3 s of every built-in scene
#: at 200 cells; at 1e-14 it reaches its iteration limit on three of them. Clarabel at 1e-12:
#: at most 1.3e-7 at 32 cells, but 2.2e-6 (columbia-decelerating) and "AlmostSolved"
#: (columbia-fragile-start) at 200 cells.
_DEFAULT_EPS = MappingProxyType({"piqp": 1e-13, "clarabel": 1e-12})

#: Backends whose qpsolvers wrapper uses ``initvals`` (the others ignore it, some with a warning).
_TAKES_INITVALS = frozenset({"proxqp", "osqp", "scs", "qpalm", "hpipm", "pdhcg", "pyqpmad",
                             "sip", "mosek", "cvxopt"})

#: Per-session structure entries kept (least recently used dropped first).
_STRUCTURES_MAX = 16


def _install_hint(backend: str) -> str:
    if backend in EXTRAS:
        return f'pip install "lcp_basal[qpsolvers-{backend}]"'
    return f'pip install "qpsolvers[{backend}]"'


def _unavailable() -> SolverUnavailable:
    return SolverUnavailable(
        "solver 'qpsolvers' needs the qpsolvers package and a backend: "
        'pip install "lcp_basal[qpsolvers]" (qpsolvers with its default backend PIQP), or one '
        'extra per backend, e.g. pip install "lcp_basal[qpsolvers-proxqp]"')


def _qpsolvers():
    """The qpsolvers module, or :class:`SolverUnavailable` with the install line."""
    try:
        import qpsolvers
    except ImportError as exc:
        raise _unavailable() from exc
    return qpsolvers


def _pattern_key(*mats) -> str:
    h = hashlib.blake2b(digest_size=16)
    for M in mats:
        h.update(np.asarray(M.shape, dtype=np.int64).tobytes())
        h.update(np.asarray(M.indptr, dtype=np.int64).tobytes())
        h.update(np.asarray(M.indices, dtype=np.int64).tobytes())
    return h.hexdigest()


@dataclass(frozen=True)
class _Form:
    """One QP in qpsolvers' form, with the map of its duals back to OSQP's ``y``."""

    P: object
    q: np.ndarray
    G: object
    h: np.ndarray | None
    A: object
    b: np.ndarray | None
    lb: np.ndarray | None
    ub: np.ndarray | None
    eq: np.ndarray          # rows of the QP that are equalities (in A's order)
    g_rows: np.ndarray      # rows of the QP behind each row of G
    g_sign: np.ndarray      # +1 for an upper (A_i x <= u_i), -1 for a lower row (-A_i x <= -l_i)
    box_rows: np.ndarray    # rows of the QP that became bounds
    box_cols: np.ndarray    # their columns
    box_coef: np.ndarray    # their coefficients a
    key: str                # the structure (sizes, patterns, which bounds are finite)

    def dual(self, m: int, sol) -> np.ndarray:
        """OSQP's ``y`` from qpsolvers' ``y, z, z_box`` (zeros where a dual is missing)."""
        y = np.zeros(m)
        if self.eq.size and sol.y is not None and np.size(sol.y) == self.eq.size:
            y[self.eq] = np.asarray(sol.y, dtype=float).reshape(-1)
        if self.g_rows.size and sol.z is not None and np.size(sol.z) == self.g_rows.size:
            np.add.at(y, self.g_rows, self.g_sign * np.asarray(sol.z, dtype=float).reshape(-1))
        if self.box_rows.size and sol.z_box is not None:
            zb = np.asarray(sol.z_box, dtype=float).reshape(-1)
            if zb.size == self.q.size:
                y[self.box_rows] = zb[self.box_cols] / self.box_coef
        return y


def _convert(qp: QP, dense: bool, bounds: bool) -> _Form:
    """``qp`` in qpsolvers' form (module docstring, "Conversion")."""
    import scipy.sparse as sp
    n, m = qp.n, qp.m
    A = sp.csr_matrix(qp.A, dtype=float, copy=True)
    A.eliminate_zeros()
    A.sort_indices()
    P = sp.csc_matrix(qp.P, dtype=float)
    lo, hi = np.isfinite(qp.l), np.isfinite(qp.u)
    is_eq = lo & hi & (qp.l == qp.u)
    box_rows = np.zeros(0, dtype=int)
    box_cols = np.zeros(0, dtype=int)
    box_coef = np.zeros(0)
    if bounds and m:
        single = (np.diff(A.indptr) == 1) & (lo | hi) & ~is_eq
        cand = np.flatnonzero(single)
        cols = A.indices[A.indptr[cand]]
        _, first = np.unique(cols, return_index=True)   # the first bound row of each column
        box_rows = cand[np.sort(first)]
        box_cols = A.indices[A.indptr[box_rows]]
        box_coef = A.data[A.indptr[box_rows]]
    general = np.ones(m, dtype=bool)
    general[box_rows] = False
    eq = np.flatnonzero(is_eq)
    up = np.flatnonzero(hi & ~is_eq & general)
    low = np.flatnonzero(lo & ~is_eq & general)
    g_rows = np.concatenate([up, low])
    g_sign = np.concatenate([np.ones(up.size), -np.ones(low.size)])
    G = h = Aeq = b = lb = ub = None
    if g_rows.size:
        G = sp.diags(g_sign) @ A[g_rows]
        h = np.concatenate([qp.u[up], -qp.l[low]])
    if eq.size:
        Aeq, b = A[eq], qp.l[eq].copy()
    if box_rows.size:
        with np.errstate(divide="ignore", invalid="ignore"):
            b_lo = qp.l[box_rows] / box_coef
            b_hi = qp.u[box_rows] / box_coef
        neg = box_coef < 0
        b_lo[neg], b_hi[neg] = b_hi[neg].copy(), b_lo[neg].copy()
        lbv, ubv = np.full(n, -np.inf), np.full(n, np.inf)
        lbv[box_cols], ubv[box_cols] = b_lo, b_hi
        lb = lbv if np.any(np.isfinite(lbv)) else None
        ub = ubv if np.any(np.isfinite(ubv)) else None
    key = _pattern_key(P, A) + f":{eq.size}:{up.size}:{low.size}:{box_rows.size}:" + \
        hashlib.blake2b(np.concatenate([lo, hi, [dense, bounds]]).astype(np.uint8).tobytes(),
                        digest_size=8).hexdigest()

    def out(M):
        if M is None:
            return None
        return M.toarray() if dense else sp.csc_matrix(M)

    return _Form(P=out(P), q=np.asarray(qp.q, dtype=float), G=out(G), h=h, A=out(Aeq), b=b,
                 lb=lb, ub=ub, eq=eq, g_rows=g_rows, g_sign=g_sign, box_rows=box_rows,
                 box_cols=box_cols, box_coef=box_coef, key=key)


def _claim(sol) -> tuple[Status, str]:
    """The backend's claim from qpsolvers' ``found`` and the backend's own status."""
    extras = getattr(sol, "extras", None) or {}
    raw = extras.get("status")
    if raw is None and "info" in extras:
        raw = getattr(extras["info"], "status", None)
    text = "" if raw is None else str(raw)
    if sol.found:
        return Status.SOLVED, text
    low = text.lower().replace("_", "")
    if "almost" in low or "inaccurate" in low or "closest" in low:
        return Status.FAILED, text     # an inaccurate certificate is not a claim
    if "infeasible" in low:
        return Status.NO_SOLUTION, text
    if "maxiter" in low or "iterations" in low:
        return Status.MAX_ITERATIONS, text
    return Status.FAILED, text


def _iterations(sol) -> int:
    extras = getattr(sol, "extras", None) or {}
    info = extras.get("info")
    for obj, name in ((info, "iter"), (info, "iterations"), (extras, "iterations")):
        v = obj.get(name) if isinstance(obj, dict) else getattr(obj, name, None)
        if isinstance(v, (int, np.integer)) and not isinstance(v, bool):
            return int(v)
    return 0


@dataclass(frozen=True)
class QPSolvers(Solver):
    """Any qpsolvers backend on a QP, or on the QP view of a symmetric PSD LCP / MLCP / box MCP.

    Parameters
    ----------
    backend : str
        The qpsolvers solver name (:data:`BACKENDS`; ``"proxsuite"`` and ``"highspy"`` are read
        as ``"proxqp"`` and ``"highs"``). Default ``"piqp"`` (the backend of this project's
        ``qpsolvers`` extra): a sparse proximal interior point that solves every step of the
        built-in scenes at default settings (fixed_grid, 200 cells: ~1 ms per step's QP of
        ~400 variables and ~600 rows, before the polish), where ProxQP's sparse backend takes
        ~300 ms and DAQP (dense) ~240 ms on the same QP, and Clarabel fails two scenes.
    tol : float
        The verdict tolerance (the core's scaled natural-map residual): ``1e-6``, as for osqp
        and cvxpy. Measured at default settings on every built-in scene, the largest residual
        of PIQP is 2.0e-8 on fixed_grid (200 cells, 3 s) and 5e-14 on moving_grid_linear (the
        whole run); at 32 cells Clarabel reaches 1.3e-7 and ProxQP, DAQP, HiGHS 1e-9 or less.
        ``1e-9`` would reject some of PIQP's fixed_grid steps and Clarabel's.
    eps : float, optional
        The backend's own stopping tolerance under its option names (:data:`_EPS_NAMES`:
        ProxQP/OSQP ``eps_abs, eps_rel``; PIQP those and its duality-gap tolerances; Clarabel
        ``tol_gap_abs, tol_gap_rel, tol_feas``; DAQP ``primal_tol``; HiGHS the feasibility
        tolerances). Default ``1e-13`` for PIQP and ``1e-12`` for Clarabel (interior points:
        measured in :data:`_DEFAULT_EPS`), ``1e-9`` for the others (ProxQP's own default,
        1e-3 through qpsolvers, is far too loose for the verdict).
    max_iter : int, optional
        The backend's iteration limit under its option name; ``None``: the backend's default.
    options : dict or tuple of (name, value)
        Further backend options, passed through to ``qpsolvers.solve_problem`` (they override
        the mapped ``eps`` and ``max_iter``), e.g. ``{"eps_abs": 1e-8}`` or
        ``{"backend": "dense"}`` for ProxQP/PIQP.
    polish : bool
        Refine a found answer by the core's active-set polish (kept only when it lowers the
        KKT residual).
    retry : bool
        After a backend solve that ends at its iteration limit or fails (not an infeasibility
        certificate), solve once more with ``eps`` 100 times looser (measured: PIQP at
        ``eps = 1e-14`` reaches its iteration limit on three built-in scenes at 200 cells, on
        answers the verdict would take; a backend status decides the retry, never a residual).
    bounds : bool
        Pass single-variable rows as bounds ``lb <= x <= ub`` (module docstring).
    warm_starting : bool
        Start each solve from the previous answer of the same structure in the session (for
        the backends that take ``initvals``).
    dense_max : int
        Problems with ``n + m <= dense_max`` go to a backend that takes both as dense arrays.
    max_dense_entries : int
        Largest ``n (n + m)`` a dense-only backend is given.
    """

    name = "qpsolvers"
    accepts = (QP, LCP, MLCP, LinearMCP)
    #: as osqp and cvxpy: augmented-Lagrangian / interior-point answers, polished, reliably
    #: reach 1e-6 on the verdict's scaled residual (:mod:`lcp_basal.verdict`)
    tol: float = 1e-6
    backend: str = "piqp"
    eps: float | None = None
    max_iter: int | None = None
    options: tuple = field(default=())
    polish: bool = True
    retry: bool = True
    bounds: bool = True
    warm_starting: bool = True
    dense_max: int = 64
    max_dense_entries: int = 4_000_000

    def __post_init__(self):
        super().__post_init__()
        b = self.backend
        if not isinstance(b, str) or not b.strip():
            raise SettingError(f"QPSolvers.backend = {b!r} must be a qpsolvers solver name, one "
                               f"of {sorted(BACKENDS)} (e.g. backend='piqp')")
        b = b.strip().lower()
        b = _ALIASES.get(b, b)
        if b not in BACKENDS:
            raise SettingError(f"QPSolvers.backend = {self.backend!r} is not a qpsolvers solver; "
                               f"choose one of {sorted(BACKENDS)} (e.g. backend='piqp')")
        object.__setattr__(self, "backend", b)
        opts = option_pairs(self.options, "QPSolvers.options",
                            "of backend options, e.g. {'eps_abs': 1e-8}")
        if not all(isinstance(k, str) and k.isidentifier() for k, _ in opts):
            raise SettingError(f"QPSolvers.options = {self.options!r}: every name must be a "
                               "backend option name (a string such as 'eps_abs')")
        if any(k in ("initvals", "verbose", "solver", "problem") for k, _ in opts):
            raise SettingError(f"QPSolvers.options = {self.options!r}: 'initvals', 'verbose', "
                               "'solver' and 'problem' are set by the plugin (use warm_starting, "
                               "backend)")
        object.__setattr__(self, "options", opts)
        if self.eps is not None and not (_real(self.eps) and 0.0 < self.eps < 1.0):
            raise SettingError(f"QPSolvers.eps = {self.eps!r} must be a number in (0, 1) or "
                               "None (the default: 1e-13 for piqp, 1e-12 for clarabel, 1e-9 "
                               "for the others)")
        if self.max_iter is not None and not (_int(self.max_iter) and self.max_iter >= 1):
            raise SettingError(f"QPSolvers.max_iter = {self.max_iter!r} must be an integer >= 1 "
                               "or None (the backend's default)")
        for k in ("polish", "retry", "bounds", "warm_starting"):
            if not isinstance(getattr(self, k), (bool, np.bool_)):
                raise SettingError(f"QPSolvers.{k} = {getattr(self, k)!r} must be True or False")
        for k, least in (("dense_max", 0), ("max_dense_entries", 1)):
            v = getattr(self, k)
            if not (_int(v) and v >= least):
                raise SettingError(f"QPSolvers.{k} = {v!r} must be an integer >= {least}")
        if importlib.util.find_spec("qpsolvers") is None:
            raise _unavailable()
        if importlib.util.find_spec(BACKENDS[b]) is None:
            raise SolverUnavailable(
                f"qpsolvers backend {b!r} is not installed (its package {BACKENDS[b]!r} is "
                f"missing): {_install_hint(b)}, or choose another backend")

    def prepare(self) -> Session:
        """A session with qpsolvers imported and the backend checked."""
        qps = _qpsolvers()
        if self.backend not in qps.available_solvers:
            raise SolverUnavailable(
                f"qpsolvers backend {self.backend!r} is not available (qpsolvers finds "
                f"{sorted(qps.available_solvers)}; its package may be missing or fail to "
                f"import): {_install_hint(self.backend)}, or choose another backend")
        session = Session(self)
        session.store["qpsolvers"] = qps
        return session

    def backend_options(self, loosen: float = 1.0) -> dict:
        """The keyword arguments given to ``qpsolvers.solve_problem`` (besides ``initvals``),
        with ``eps`` multiplied by ``loosen`` (the retry)."""
        eps = self.eps if self.eps is not None else _DEFAULT_EPS.get(self.backend, 1e-9)
        eps = min(eps * loosen, 1e-3)
        opts = {k: eps for k in _EPS_NAMES.get(self.backend, ())}
        if self.max_iter is not None and self.backend in _MAX_ITER_NAME:
            opts[_MAX_ITER_NAME[self.backend]] = self.max_iter
        opts.update(dict(self.options))
        return opts

    def _solve(self, problem, warm_start, session) -> Solution:
        t0 = time.perf_counter()
        qps = session.store.get("qpsolvers")
        if qps is None:   # a session emptied by a failed solve
            qps = self.prepare().store["qpsolvers"]
            session.store["qpsolvers"] = qps
        view = qp_view(problem)
        qp = view.problem
        sparse_ok = self.backend in qps.sparse_solvers
        dense_ok = self.backend in qps.dense_solvers
        dense = not sparse_ok or (dense_ok and qp.n + qp.m <= self.dense_max)
        if dense and not sparse_ok and qp.n * (qp.n + qp.m) > self.max_dense_entries:
            raise UnsupportedProblem(
                f"qpsolvers backend {self.backend!r} takes dense matrices only, and this QP "
                f"(n = {qp.n}, m = {qp.m}) would need {qp.n * (qp.n + qp.m):,} entries "
                f"(> max_dense_entries = {self.max_dense_entries:,}); choose a sparse backend "
                f"({sorted(qps.sparse_solvers)}) or raise max_dense_entries")
        form = _convert(qp, dense, self.bounds)
        structures = session.store.setdefault("qpsolvers_structures", OrderedDict())
        key = (astuple(self), form.key)
        entry = structures.get(key)
        if entry is None:
            entry = structures[key] = {}
            if len(structures) > _STRUCTURES_MAX:
                structures.popitem(last=False)
        else:
            structures.move_to_end(key)
        x0 = None
        if self.backend in _TAKES_INITVALS:
            for cand in (None if warm_start is None else warm_start.z, qp.x0,
                         entry.get("x") if self.warm_starting else None):
                if cand is not None and np.size(cand) == qp.n and np.all(np.isfinite(cand)):
                    x0 = np.asarray(cand, dtype=float).reshape(-1)
                    break
        prob = qps.Problem(form.P, form.q, form.G, form.h, form.A, form.b, form.lb, form.ub)
        t1 = time.perf_counter()
        opts = self.backend_options()
        sol, status, raw, iters = self._call(qps, prob, x0, opts)
        retried = False
        if self.retry and status in (Status.MAX_ITERATIONS, Status.FAILED):
            # once more with eps 100 times looser: a backend status, never a residual, decides
            retried = True
            first = raw
            sol, status, raw, iters2 = self._call(qps, prob, x0, self.backend_options(100.0))
            iters += iters2
            raw = f"{raw} (retried with eps x 100 after {first})"
        t2 = time.perf_counter()
        x = None if sol is None or sol.x is None else np.asarray(sol.x, dtype=float).reshape(-1)
        if x is None or x.size != qp.n:
            x = np.full(qp.n, np.nan)
            if status is Status.SOLVED:
                status, raw = Status.FAILED, raw or "no primal solution returned"
        y = form.dual(qp.m, sol) if sol is not None else np.full(qp.m, np.nan)
        polished = False
        if status is Status.SOLVED:
            if self.polish and np.all(np.isfinite(x)) and np.all(np.isfinite(y)):
                xp, yp = qp.polish(x, y)
                polished = not np.array_equal(xp, x)
                x, y = xp, yp
            entry["x"] = x.copy()
        else:
            x = np.where(np.isfinite(x), x, np.nan)
        z, info = view.lift(x)
        info.update({"y": y} if isinstance(problem, QP) else {"qp_dual": y})
        info.update(backend=self.backend, backend_status=raw, polished=polished,
                    retried=retried, dense=dense, warm=x0 is not None,
                    backend_build_time=float(getattr(sol, "build_time", 0.0) or 0.0),
                    backend_solve_time=float(getattr(sol, "solve_time", 0.0) or 0.0))
        what = f"qpsolvers/{self.backend}"
        if status is Status.SOLVED:
            message = f"{what}: found" + (" (polished)" if polished else "")
        else:
            message = f"{what}: not found ({raw})" if raw else f"{what}: not found"
        t3 = time.perf_counter()
        return Solution(z=z, status=status, message=message, iterations=iters,
                        setup_time=t1 - t0, solve_time=(t2 - t1) + (t3 - t2), info=info)

    def _call(self, qps, prob, x0, opts):
        """One backend solve: ``(qpsolvers Solution or None, claim, backend status, iters)``."""
        try:
            with quiet_stdout(), warnings.catch_warnings():
                warnings.simplefilter("ignore")
                sol = qps.solve_problem(prob, solver=self.backend, initvals=x0, verbose=False,
                                        **opts)
        except Exception as exc:  # noqa: BLE001 - a backend's ValueError / ProblemError /
            # panic on data it cannot take (non-convex P, NaN): a failed solve, not a crash
            return None, Status.FAILED, f"raised {type(exc).__name__}: {exc}", 0
        status, raw = _claim(sol)
        return sol, status, raw, _iterations(sol)


def _real(v) -> bool:
    return isinstance(v, (int, float, np.floating, np.integer)) and not isinstance(
        v, (bool, np.bool_)) and np.isfinite(v)


def _int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))
