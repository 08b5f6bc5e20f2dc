"""Linear problems: the box LCP :class:`LinearMCP`, :class:`LCP`, :class:`MLCP` (Siconos
convention) and the convex :class:`QP` (OSQP's form). Data are checked on construction
(:mod:`lcp_basal.problems.checks`); the exact conversions between the classes live in
:mod:`lcp_basal.problems.conversions` and :mod:`lcp_basal.problems.kkt`."""

from __future__ import annotations

from typing import Callable

import numpy as np

from ..errors import ProblemDataError, UnsupportedProblem
from . import checks
from .mcp import MCP
from ._linear_kernel import linear_residuals
from .residuals import Residuals, linear_scales

__all__ = ["LinearMCP", "LCP", "ReducedLCP", "MLCP", "QP"]


class LinearMCP(MCP):
    """A box-constrained linear MCP (Siconos "Relay", a box LCP): ``F(z) = M z + q``.

    ``lb <= z <= ub ⊥ M z + q``. Free components (both bounds infinite) are equations.

    Parameters
    ----------
    M : (n, n) array_like or scipy.sparse matrix
    q : (n,) array_like
    lb, ub : array_like or float
        Bounds (a scalar fills every component, a vector must have ``n`` entries;
        ``-inf``/``inf`` allowed).
    x0 : array_like, optional
        Starting point.
    """

    def __init__(self, M, q, lb, ub, x0=None):
        self.M = checks.matrix(M, "M")
        n = self.M.shape[0]
        if self.M.shape != (n, n):
            raise ProblemDataError(f"M must be square, got shape {self.M.shape}")
        self.q = checks.vector(q, "q", n)
        lb, ub = checks.bounds(lb, ub, n)
        super().__init__(self._F, lb, ub, jac=self._jac, x0=x0)

    @classmethod
    def _from_checked(cls, M, q, lb, ub, x0=None) -> "LinearMCP":
        """A LinearMCP from data its caller has already checked (``M`` square and finite, ``q``
        and ``x0`` finite vectors of its size, ``lb <= ub`` vectors): the MCP view of an
        :class:`LCP`. The same object as the constructor builds, without checking the data a
        second time (that was 60 of the 170 us of a 2 x 2 ``solve_lcp`` call)."""
        self = cls.__new__(cls)
        self.M, self.q = M, q
        self.lb, self.ub = lb, ub
        self.F, self.jac = self._F, self._jac
        self.x0, self.scale = x0, None
        return self

    def _F(self, z):
        return self.M @ np.asarray(z, dtype=float) + self.q

    def _jac(self, z):
        return self.M

    def verdict_scales(self, z, Fz):
        """Each row relative to the size of its terms: ``max(1, |q_i|, (|M||z|)_i)``."""
        s = linear_scales(self.M, self.q, z)
        return s, s

    def _residuals(self, z) -> Residuals:
        # A dense matrix judged with these scales: the same numbers in one compiled pass
        # (lcp_basal.problems._linear_kernel; ~1 us instead of ~50 us on a small problem). A
        # subclass with other scales or a round-off allowance keeps the general path.
        cls = type(self)
        if (type(self.M) is np.ndarray and cls.verdict_scales is LinearMCP.verdict_scales
                and cls.verdict_roundoff is MCP.verdict_roundoff):
            return linear_residuals(self.M, self.q, z, self.lb, self.ub)
        return super()._residuals(z)

    def as_mcp(self) -> "LinearMCP":
        """Itself (the MCP view of a linear MCP)."""
        return self

    def as_qp(self) -> "QP":
        """``min 1/2 z'Mz + q'z`` on the box ``lb <= z <= ub`` (symmetric PSD ``M`` only).

        Its KKT conditions are exactly the MCP: ``-(Mz + q)`` in the normal cone of the box.
        """
        checks.require_convex_quadratic(self.M, "LinearMCP")
        import scipy.sparse as sp
        return QP(self.M, self.q, sp.identity(self.n, format="csr"), self.lb, self.ub,
                  x0=self.x0)

    def as_lcp(self) -> "ReducedLCP":
        """An equivalent LCP (always exact; :func:`~lcp_basal.problems.conversions.lcp_from_box`),
        lifted back by ``ReducedLCP.lift``."""
        from .conversions import lcp_from_box
        return lcp_from_box(self)


class LCP:
    """The linear complementarity problem ``0 <= z ⊥ M z + q >= 0``.

    Parameters
    ----------
    M : (n, n) array_like or scipy.sparse matrix
    q : (n,) array_like
    x0 : array_like, optional
        Starting point for iterative solvers.
    """

    def __init__(self, M, q, x0=None):
        self.M = checks.matrix(M, "M")
        n = self.M.shape[0]
        if self.M.shape != (n, n):
            raise ProblemDataError(f"LCP matrix M must be square, got shape {self.M.shape}")
        self.q = checks.vector(q, "q", n)
        self.x0 = None if x0 is None else checks.vector(x0, "x0", n)
        self._mcp = None

    @property
    def n(self) -> int:
        """Number of variables."""
        return self.q.size

    def w(self, z) -> np.ndarray:
        """``M z + q``."""
        return self.M @ np.asarray(z, dtype=float) + self.q

    def as_mcp(self) -> LinearMCP:
        """The MCP view ``0 <= z ⊥ Mz + q`` (bounds ``[0, inf)``)."""
        if self._mcp is None:
            n = self.n
            self._mcp = LinearMCP._from_checked(self.M, self.q, np.zeros(n), np.full(n, np.inf),
                                                x0=self.x0)
        return self._mcp

    def residuals(self, z) -> Residuals:
        """Residuals of ``z`` from the problem data: those of the MCP view (a dense ``M``
        straight from the data, without building the view's bound vectors)."""
        if type(self.M) is np.ndarray:
            z = np.asarray(z, dtype=float).reshape(-1)
            if z.size == self.n:
                return linear_residuals(self.M, self.q, z)
        return self.as_mcp().residuals(z)

    def as_qp(self) -> "QP":
        """``min 1/2 z'Mz + q'z s.t. z >= 0`` -- exact for a symmetric PSD ``M`` only.

        Its KKT conditions ``Mz + q = lambda >= 0 ⊥ z >= 0`` are the LCP with ``w = lambda``.
        """
        checks.require_convex_quadratic(self.M, "LCP")
        import scipy.sparse as sp
        return QP(self.M, self.q, sp.identity(self.n, format="csr"), np.zeros(self.n),
                  np.full(self.n, np.inf), x0=self.x0)

    def as_mlcp(self) -> "MLCP":
        """The MLCP with no equality block."""
        return MLCP(self.M, self.q, n_free=0, x0=self.x0)


class ReducedLCP(LCP):
    """An LCP obtained by an exact reduction of another problem (``parent``).

    ``lift(y)`` maps a solution of this LCP to a solution of the parent (in its variables);
    ``method`` names the reduction (``"schur"``, ``"box"``).
    """

    def __init__(self, M, q, parent, lift: Callable, method: str, x0=None):
        super().__init__(M, q, x0=x0)
        self.parent = parent
        self.lift = lift
        self.method = method


class MLCP:
    """A mixed LCP in the Siconos convention.

    ``z = (u, v)``, ``w = M z + q = (w1, w2)`` with ``w1 = 0`` (``n_free`` equations, ``u``
    free) and ``0 <= v ⊥ w2 >= 0`` (``n_comp`` pairs). With the blocks
    ``M = [[A, C], [D, B]]``, ``q = [a; b]``: ``A u + C v + a = 0``,
    ``0 <= v ⊥ D u + B v + b >= 0``.

    Parameters
    ----------
    M : (n, n) array_like or scipy.sparse matrix, ``n = n_free + n_comp``
    q : (n,) array_like
    n_free : int
        Size of the equality block (Siconos's ``n``); ``n_comp`` (Siconos's ``m``) follows.
    x0 : array_like, optional
    """

    def __init__(self, M, q, n_free: int, x0=None):
        self.M = checks.matrix(M, "M")
        n = self.M.shape[0]
        if self.M.shape != (n, n):
            raise ProblemDataError(f"MLCP matrix M must be square, got shape {self.M.shape}")
        if not (isinstance(n_free, (int, np.integer)) and not isinstance(n_free, (bool, np.bool_))
                and 0 <= n_free <= n):
            raise ProblemDataError(
                f"n_free = {n_free!r} must be an integer in [0, {n}]: the number of equality "
                f"rows (free variables) that come first in z, with n = {n} the size of M")
        self.n_free = int(n_free)
        self.q = checks.vector(q, "q", n)
        self.x0 = None if x0 is None else checks.vector(x0, "x0", n)
        self._mcp = None
        self._schur = None

    @classmethod
    def from_blocks(cls, A, B, C, D, a, b, x0=None) -> "MLCP":
        """From Siconos's blocks: ``A u + C v + a = 0``, ``0 <= v ⊥ D u + B v + b >= 0``."""
        import scipy.sparse as sp
        A, B = checks.matrix(A, "A"), checks.matrix(B, "B")
        nf, nc = A.shape[0], B.shape[0]
        C, D = checks.matrix(C, "C", (nf, nc)), checks.matrix(D, "D", (nc, nf))
        if any(checks.issparse(X) for X in (A, B, C, D)):
            M = sp.bmat([[A, C], [D, B]], format="csr")
        else:
            M = np.block([[A, C], [D, B]])
        return cls(M, np.concatenate([checks.vector(a, "a", nf), checks.vector(b, "b", nc)]), nf, x0=x0)

    @property
    def n(self) -> int:
        """Total number of variables ``n_free + n_comp``."""
        return self.q.size

    @property
    def n_comp(self) -> int:
        """Number of complementarity pairs (Siconos's ``m``)."""
        return self.n - self.n_free

    def blocks(self):
        """``(A, B, C, D, a, b)`` (dense)."""
        Md, k = checks.dense(self.M), self.n_free
        return Md[:k, :k], Md[k:, k:], Md[:k, k:], Md[k:, :k], self.q[:k], self.q[k:]

    def as_mcp(self) -> LinearMCP:
        """The MCP view: ``u`` free (equations), ``v`` in ``[0, inf)``."""
        if self._mcp is None:
            lb = np.concatenate([np.full(self.n_free, -np.inf), np.zeros(self.n_comp)])
            self._mcp = LinearMCP(self.M, self.q, lb, np.inf, x0=self.x0)
        return self._mcp

    def residuals(self, z) -> Residuals:
        """Residuals of ``z = (u, v)`` from the problem data, through the MCP view."""
        return self.as_mcp().residuals(z)

    def equality_block_condition(self) -> float:
        """Condition number of the equality block ``A`` after row/column equilibration.

        Diagonal scalings do not change which ``A`` is invertible nor the Schur complement, but
        circuit models mix units (entries from 1e-12 to 1e4 in the Buck converter files), so
        the raw condition number would call a well-posed block singular. ``inf`` if singular.
        """
        if self.n_free == 0:
            return 1.0
        A = self.blocks()[0].copy()
        for _ in range(20):     # Ruiz equilibration in the max norm
            r, c = np.sqrt(np.abs(A).max(axis=1)), np.sqrt(np.abs(A).max(axis=0))
            if np.any(r == 0) or np.any(c == 0):
                return float("inf")
            A = A / r[:, None] / c[None, :]
        with np.errstate(all="ignore"):
            c = np.linalg.cond(A)
        return float(c) if np.isfinite(c) else float("inf")

    def as_lcp(self, method: str = "schur") -> ReducedLCP:
        """An equivalent LCP (exact; :func:`~lcp_basal.problems.conversions.lcp_from_mlcp`),
        lifted back by ``ReducedLCP.lift``: ``"schur"`` eliminates the free block (invertible),
        ``"split"`` writes ``u = u+ - u-``."""
        from .conversions import lcp_from_mlcp
        return lcp_from_mlcp(self, method)

    def as_qp(self) -> "QP":
        """``min 1/2 z'Mz + q'z s.t. v >= 0`` (``u`` free) -- exact for symmetric PSD ``M``."""
        checks.require_convex_quadratic(self.M, "MLCP")
        import scipy.sparse as sp
        k = self.n_free
        A = sp.hstack([sp.csr_matrix((self.n_comp, k)), sp.identity(self.n_comp)], format="csr")
        return QP(self.M, self.q, A, np.zeros(self.n_comp), np.full(self.n_comp, np.inf),
                  x0=self.x0)


class QP:
    """A convex quadratic program ``min 1/2 x'Px + q'x  s.t.  l <= A x <= u`` (OSQP's form).

    Parameters
    ----------
    P : (n, n) array_like or scipy.sparse matrix
        Symmetric positive semidefinite.
    q : (n,) array_like
    A : (m, n) array_like or scipy.sparse matrix, optional
    l, u : (m,) array_like or float, optional
        Row bounds (``-inf``/``inf`` allowed; ``l = u`` is an equality; a scalar fills every
        row, a vector must have ``m`` entries; default ``-inf`` and ``inf``).
    x0, y0 : array_like, optional
        Primal and dual starting points.

    Notes
    -----
    The dual ``y`` follows OSQP: ``P x + q + A'y = 0``, ``y_i >= 0`` where ``A_i x = u_i``,
    ``y_i <= 0`` where ``A_i x = l_i``, ``y_i = 0`` in between. The KKT system is the MLCP of
    :meth:`as_mlcp`; :meth:`residuals` are that MLCP's.
    """

    #: The core judges a QP's answer with its dual (``residuals(z, y)``, the KKT residuals).
    residuals_need_dual = True

    def __init__(self, P, q, A=None, l=None, u=None, x0=None, y0=None):
        import scipy.sparse as sp
        self.P = checks.matrix(P, "P")
        n = self.P.shape[0]
        if self.P.shape != (n, n):
            raise ProblemDataError(f"P must be square, got shape {self.P.shape}")
        if not checks.is_symmetric(self.P):
            raise ProblemDataError(f"P must be symmetric (max|P - P'| relative = {checks.asymmetry(self.P):.3g}); "
                             "pass (P + P')/2, which has the same objective")
        self.q = checks.vector(q, "q", n)
        if A is None and (l is not None or u is not None):
            raise ProblemDataError("l and u bound the rows of A, but A is None; pass the "
                                   "constraint matrix A (m x n) with them, or drop l and u")
        self.A = sp.csr_matrix((0, n)) if A is None else checks.matrix(A, "A")
        if self.A.shape[1] != n:
            raise ProblemDataError(f"A has {self.A.shape[1]} columns, expected n = {n}")
        m = self.A.shape[0]
        self.l, self.u = checks.bounds(-np.inf if l is None else l, np.inf if u is None else u,
                                       m, names=("l", "u"), what="row")
        if np.any(self.l > self.u):
            i = int(np.argmax(self.l > self.u))
            raise ProblemDataError(f"row {i}: l = {self.l[i]} > u = {self.u[i]}; need l <= u")
        self.x0 = None if x0 is None else checks.vector(x0, "x0", n)
        self.y0 = None if y0 is None else checks.vector(y0, "y0", m)
        self._kkt = None
        self._layout = None

    @property
    def n(self) -> int:
        """Number of variables."""
        return self.q.size

    @property
    def m(self) -> int:
        """Number of constraint rows."""
        return self.l.size

    def objective(self, x) -> float:
        """``1/2 x'Px + q'x``."""
        x = np.asarray(x, dtype=float)
        return float(0.5 * x @ (self.P @ x) + self.q @ x)

    @property
    def kkt(self):
        """The :class:`~lcp_basal.problems.kkt.KKTLayout` of this QP (built once)."""
        if self._layout is None:
            from .kkt import KKTLayout
            self._layout = KKTLayout.of(self)
        return self._layout

    def as_mlcp(self) -> MLCP:
        """The KKT system as an MLCP in ``z = (x, mu, lam_lo, lam_hi)``
        (:class:`~lcp_basal.problems.kkt.KKTLayout`). Exact: for a convex QP, ``x`` is optimal
        iff it is the ``x`` part of a solution."""
        if self._kkt is None:
            K, qk = self.kkt.matrix(self)
            self._kkt = MLCP(K, qk, n_free=self.kkt.n_free)
        return self._kkt

    def as_mcp(self) -> LinearMCP:
        """The MCP view of the KKT system (:meth:`as_mlcp`)."""
        return self.as_mlcp().as_mcp()

    def kkt_vector(self, x, y) -> np.ndarray:
        """The KKT-MLCP vector of a primal-dual pair ``(x, y)`` (OSQP's sign convention)."""
        return self.kkt.vector(checks.vector(x, "x", self.n, finite=False),
                               checks.vector(y, "y", self.m, finite=False))

    def split_kkt(self, z) -> tuple[np.ndarray, np.ndarray]:
        """``(x, y)`` from a KKT-MLCP vector (inverse of :meth:`kkt_vector`)."""
        return self.kkt.split(np.asarray(z, dtype=float))

    def residuals(self, x, y=None) -> Residuals:
        """KKT residuals of ``(x, y)`` from the problem data (the KKT-MLCP's, by products with
        ``P`` and ``A``: :meth:`~lcp_basal.problems.kkt.KKTLayout.residuals`).

        Without ``y`` the multipliers are the core's own estimate (:meth:`estimate_dual`);
        prefer passing the solver's dual.
        """
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.size != self.n:
            raise ProblemDataError(f"a solution of this QP has {self.n} entries, got {x.size}")
        if y is None:
            y = self.estimate_dual(x)
        y = np.asarray(y, dtype=float).reshape(-1)
        if y.size != self.m:
            raise ProblemDataError(f"a dual of this QP has {self.m} entries, got {y.size}")
        return self.kkt.residuals(self, x, y)

    def estimate_dual(self, x, active_rtol: float = 1e-7) -> np.ndarray:
        """Sign-admissible least-squares multipliers for ``x``
        (:func:`~lcp_basal.problems.polish.estimate_dual`)."""
        from .polish import estimate_dual
        return estimate_dual(self, x, active_rtol)

    def polish(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """An active-set refinement of ``(x, y)`` (:func:`~lcp_basal.problems.polish.polish`)."""
        from .polish import polish
        return polish(self, x, y)

    def as_lcp(self) -> LCP:
        """The LCP ``(P, q)`` -- only for a QP whose constraints are exactly ``x >= 0``."""
        A = checks.dense(self.A)
        if not (A.shape == (self.n, self.n) and np.array_equal(A, np.eye(self.n))
                and np.all(self.l == 0.0) and np.all(np.isposinf(self.u))):
            raise UnsupportedProblem(
                "QP.as_lcp() needs the constraints to be exactly x >= 0 (A = I, l = 0, u = inf); "
                "for other QPs use qp.as_mlcp() (the KKT system) and its as_lcp()")
        return LCP(self.P, self.q, x0=self.x0)

