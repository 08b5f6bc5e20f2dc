"""Lemke's complementary pivoting method with a lexicographic (degenerate-safe) ratio test.

Lemke solves ``0 <= z ⊥ w = M z + q >= 0`` by pivoting on the augmented system

    w - M z - d z0 = q,        w, z, z0 >= 0,   w_i z_i = 0,

with a covering vector ``d > 0``. It starts from ``w = q + d z0`` with the smallest ``z0`` that
makes ``w >= 0`` and then follows the almost-complementary path: the complement of the variable
that just left the basis enters. It stops with a solution when ``z0`` leaves, or on a *secondary
ray* when the entering column has no positive entry.

Degeneracy (ties in the ratio test) is resolved lexicographically: the leaving row minimises the
row ``[b_i, (B^-1)_i] / col_i`` in lexicographic order, which keeps every row of
``[b, B^-1]`` lexicographically positive, so no basis repeats and the method terminates.

Ray termination is never reported as a solution. It *proves* infeasibility when ``M`` is
copositive-plus, which includes every positive semidefinite ``M`` (``z'Mz >= 0``); this
solver reports :attr:`Status.NO_SOLUTION` only in that case and :attr:`Status.FAILED` otherwise.
A P-matrix ``M`` never ray-terminates.

MLCPs, box MCPs and QPs are solved through an exact LCP view
(:func:`lcp_basal.problems.lcp_view`): the Schur complement of an invertible equality block, or
the split ``u = u+ - u-`` of free variables otherwise (``mlcp="auto"``).

At the end the basic solution is *polished*: with ``alpha`` the basic ``z``, the system
``M[alpha, alpha] z_alpha = -q_alpha`` is solved directly (plus one refinement step) and kept
when it lowers the natural-map residual. The tableau is refactorised from the basis every
``refactor_every`` pivots to bound round-off drift. A QP's answer is further polished on its
own active set (:meth:`lcp_basal.problems.QP.polish`), which matters for a QP with a singular
``P`` whose KKT system reaches Lemke through the (larger, worse conditioned) split view. The
polish is skipped when the basic solution is already at round-off (its scaled natural-map
residual below 16 ulps), where a direct solve cannot improve it.

Compiled pivoting
-----------------
The pivots run in :func:`lcp_basal.solvers._lemke_kernel.lemke_kernel`, one function body that
numba compiles when it is importable (``kernel="auto"``, the default; the compiled code is
cached on disk by numba, :func:`lcp_basal.solvers._lemke_kernel.compile_stats` says how long
the first solve of a process spent obtaining it) and that plain Python runs otherwise
(``kernel="python"``). Both paths make the same pivots with the same tolerances.

The pivot limit
---------------
Lemke's method never repeats an almost-complementary basis (lexicographic rule), and there are
``n 2^(n-1)`` of them, so it ends within ``n 2^(n-1) + 1`` pivots in exact arithmetic. The
default limit (``max_iter=None``) is that bound, capped at 10^6 (quantecon's default): it never
stops a run that could still end for n <= 16 (Murty's example needs 2^n pivots). A run that
reaches the limit ends with :attr:`Status.MAX_ITERATIONS` and a message giving the number of
pivots made.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..problems import LCP, MLCP, QP, LinearMCP, is_monotone, lcp_view
from ..errors import SettingError, SolverUnavailable
from . import _lemke_kernel as _kernel
from .base import Solution, Solver, Status

__all__ = ["Lemke", "default_pivot_limit", "MAX_PIVOTS_CAP"]

#: The cap of the default pivot limit (quantecon's default ``max_iter``).
MAX_PIVOTS_CAP = _kernel.MAX_PIVOTS_CAP

#: ``min(n 2^(n-1) + 1, 10^6)``: the default pivot limit on an LCP of size ``n``.
default_pivot_limit = _kernel.default_limit

_ALL_ONES = np.empty(0)     # an empty covering vector: the kernel's d = (1, ..., 1)

#: The messages of a solution (z0 left the basis, polished or not) and of ``q >= 0``.
SOLVED_MESSAGE = "z0 left the basis"
TRIVIAL_MESSAGE = "q >= 0: z = 0 solves"


@dataclass(frozen=True)
class Lemke(Solver):
    """Lemke's method (lexicographic) for LCPs, and MLCPs / box MCPs / QPs through an LCP view.

    Parameters
    ----------
    tol : float
        The verdict tolerance (:mod:`lcp_basal.verdict`): the scaled natural-map residual a
        SOLVED answer must meet.
    max_iter : int, optional
        Maximum number of pivots. Default ``None``: ``min(n 2^(n-1) + 1, 10^6)`` for an LCP
        (view) of size ``n`` (:func:`default_pivot_limit`; Lemke is exponential in the worst
        case: 2^n pivots on Murty's example).
    pivot_tol : float
        Entries of the entering column below ``pivot_tol * max|col|`` count as zero.
    tie_tol : float
        Ratios within ``tie_tol`` (relative) of the minimum are ties in the lexicographic test.
    covering : tuple of float, optional
        The covering vector ``d > 0`` (default all ones).
    refactor_every : int, optional
        Recompute the tableau from the basis after this many pivots (default ``max(50, n)``,
        which keeps the ``O(n^3)`` refactorisation at the ``O(n^2)`` cost of the pivots).
    mlcp : {"auto", "schur", "split"}
        Reduction of an MLCP (and of a QP's KKT system) to an LCP.
    kernel : {"auto", "numba", "python"}
        Where the pivots run: compiled by numba (``"numba"``; refused with an install hint
        when numba is missing), in plain Python (``"python"``), or compiled when numba is
        importable and in Python otherwise (``"auto"``). Same pivots and answers either way.
    """

    name = "lemke"
    accepts = (LCP, MLCP, LinearMCP, QP)
    max_iter: int | None = None
    pivot_tol: float = 1e-10
    tie_tol: float = 1e-9
    covering: tuple | None = None
    refactor_every: int | None = None
    mlcp: str = "auto"
    kernel: str = "auto"

    def __post_init__(self):
        super().__post_init__()
        if self.max_iter is not None and not (_integer(self.max_iter) and self.max_iter > 0):
            raise SettingError(f"Lemke.max_iter = {self.max_iter!r} must be a positive integer "
                               "(or None: min(n 2^(n-1) + 1, 10^6))")
        for k in ("pivot_tol", "tie_tol"):
            v = getattr(self, k)
            if not (_real(v) and 0 < v < 1):
                raise SettingError(f"Lemke.{k} = {v!r} must be a number in (0, 1)")
        if self.refactor_every is not None and not (_integer(self.refactor_every)
                                                    and self.refactor_every > 0):
            raise SettingError(f"Lemke.refactor_every = {self.refactor_every!r} must be a "
                               "positive integer (or None: max(50, n))")
        if self.mlcp not in ("auto", "schur", "split"):
            raise SettingError(f"Lemke.mlcp = {self.mlcp!r}; choose 'auto', 'schur' or 'split'")
        if self.kernel not in ("auto", "numba", "python"):
            raise SettingError(f"Lemke.kernel = {self.kernel!r}; choose 'auto' (numba when it "
                               "is installed), 'numba' or 'python'")
        if self.covering is not None:
            try:
                cov = tuple(float(c) for c in np.asarray(self.covering, dtype=float).reshape(-1))
            except (TypeError, ValueError):
                cov = ()
            if not cov or isinstance(self.covering, (str, bytes)) \
                    or not all(0 < c < np.inf for c in cov):
                raise SettingError(f"Lemke.covering = {self.covering!r} must be a vector of "
                                   "positive finite numbers, one per LCP row (or None: all "
                                   "ones)")
            object.__setattr__(self, "covering", cov)

    def pivot_limit(self, n: int) -> int:
        """The pivot limit on an LCP of size ``n``: ``max_iter``, or
        :func:`default_pivot_limit` when it is None."""
        return _kernel.default_limit(n) if self.max_iter is None else int(self.max_iter)

    def _solve(self, problem, warm_start, session) -> Solution:
        t0 = time.perf_counter()
        if type(problem) is LCP:            # the view of an LCP is itself
            lcp, lift = problem, None
        else:
            view = lcp_view(problem, self.mlcp)
            lcp, lift = view.problem, view.lift
        t1 = time.perf_counter()
        y, status, message, pivots, kernel = self._run(lcp)
        if lift is None:
            z, info = y, {}
        else:
            z, info = lift(y)
            if isinstance(problem, QP) and status is Status.SOLVED:
                z, info["y"] = problem.polish(z, info["y"])     # round-off of a large KKT view
        info["pivots"] = pivots
        info["lcp_size"] = lcp.n
        info["kernel"] = kernel
        return Solution(z=z, status=status, message=message, iterations=pivots,
                        setup_time=t1 - t0, solve_time=time.perf_counter() - t1, info=info)

    # ---------------------------------------------------------------------------------------
    def _lemke(self, lcp: LCP):
        """``(z, status, message, pivots)`` of Lemke's method on ``lcp`` (no verdict)."""
        return self._run(lcp)[:4]

    def _run(self, lcp: LCP):
        M = lcp.M
        if type(M) is not np.ndarray:
            M = M.toarray() if hasattr(M, "toarray") else M
        M = np.asarray(M, dtype=float)          # any layout (the kernel reads it by element)
        q = np.ascontiguousarray(lcp.q, dtype=float)
        n = q.size
        if n == 0:
            return np.zeros(0), Status.SOLVED, TRIVIAL_MESSAGE, 0, "none"
        if self.covering is None:
            d = _ALL_ONES                   # the kernel's default: all ones
        else:
            d = np.asarray(self.covering, dtype=float)
            if d.size != n:
                raise SettingError(f"Lemke.covering has {d.size} entries, but the LCP Lemke "
                                   f"solves has n = {n} rows (an MLCP, box MCP or QP is solved "
                                   "through an LCP view of its own size, lcp_size); pass a "
                                   f"covering of length {n} or None")
        try:
            fn, kernel = _kernel.get(self.kernel)
        except ImportError as exc:
            raise SolverUnavailable(f"Lemke(kernel='numba') cannot run: {exc}; pip install "
                                    "numba (or pass kernel='auto', which runs the pivots in "
                                    "Python without it)") from exc
        z = np.empty(n)
        basis = np.empty(n, dtype=np.int64)
        code, pivots = fn(M, q, d, self.pivot_tol, self.tie_tol, self.refactor_every or 0,
                          self.max_iter or 0, z, basis)
        pivots = int(pivots)
        return (*self._outcome(M, q, code, pivots, z, basis, kernel), pivots, kernel)

    def _outcome(self, M, q, code, pivots, z, basis, kernel):
        """``(z, status, message)``: the claim of the ``kernel``'s exit ``code`` after
        ``pivots`` pivots (``z``, ``basis``: its outputs; the polish runs here when the code
        asks for it). Shared with the thin lane of :func:`lcp_basal.solve_lcp`, which runs the
        same compiled kernel, so that both make the same claims with the same messages."""
        if code == _kernel.SOLVED:
            return z, Status.SOLVED, SOLVED_MESSAGE
        if code == _kernel.POLISH:
            return _kernel.polish(M, q, z, basis, kernel), Status.SOLVED, SOLVED_MESSAGE
        if code == _kernel.TRIVIAL:
            return z, Status.SOLVED, TRIVIAL_MESSAGE
        n = q.size
        if code == _kernel.MAX_ITER:
            limit = self.pivot_limit(n)
            how = (f"max_iter = {limit}" if self.max_iter is not None else
                   f"the default limit min(n 2^(n-1) + 1, 10^6) = {limit} for n = {n}")
            return (z, Status.MAX_ITERATIONS,
                    f"{pivots} pivots made without reaching a solution ({how}); pass a larger "
                    "max_iter")
        if code == _kernel.RAY:
            if is_monotone(M):
                return (z, Status.NO_SOLUTION,
                        "secondary ray: M is positive semidefinite (copositive-plus), so "
                        "the LCP has no solution")
            return (z, Status.FAILED,
                    "secondary ray (Lemke cannot continue); M is not positive "
                    "semidefinite, so this does not prove that no solution exists -- try "
                    "enumeration (small n) or casadi_newton")
        return (z, Status.FAILED,
                f"the basis after {pivots} pivots is numerically singular (round-off "
                "in the tableau); try refactor_every=None or casadi_newton")


def _integer(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def _real(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) \
        and not isinstance(v, (bool, np.bool_))
