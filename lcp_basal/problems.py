"""Problem classes that a formulation poses and a solver solves.

* :class:`MCP` -- a box-constrained mixed complementarity problem: find ``z`` with
  ``lb <= z <= ub`` and, componentwise, ``F_i(z) >= 0`` where ``z_i = lb_i``, ``F_i(z) <= 0`` where
  ``z_i = ub_i``, ``F_i(z) = 0`` in between. Free variables have ``lb = -inf, ub = +inf`` (their
  rows are equations); ``0 <= z_i ⊥ F_i(z) >= 0`` is ``lb = 0, ub = inf``.
* :class:`ThicknessStep` -- an MCP that also exposes its structure as a one-dimensional
  problem in the new flow thickness: once ``h^{n+1}`` is fixed, the momentum rows are a linear
  (tridiagonal) system. The exact mode-enumeration solver works on this view.
* Generic problems for researchers: :class:`ParametricMCP` (``F(z, p)`` traced once per
  structure), :class:`LinearMCP` (``F(z) = M z + q`` on a box, Siconos "Relay"), :class:`LCP`,
  :class:`MLCP` (Siconos convention: equality block first) and :class:`QP`
  (``min 1/2 x'Px + q'x, l <= Ax <= u``), with the exact conversions between them:

  ============================  ==========================================================
  ``LCP/MLCP/QP.as_mcp()``      the box-MCP view (one residual implementation for all)
  ``LCP.as_qp()``               symmetric PSD ``M`` only: ``min 1/2 z'Mz + q'z, z >= 0``
  ``QP.as_lcp()``               a QP whose only constraints are ``x >= 0``
  ``QP.as_mlcp()``              the KKT system (equalities, lower and upper rows split)
  ``MLCP.as_lcp("schur")``      Schur complement on an invertible equality block
  ``LinearMCP.as_lcp()``        shifts, sign flips and splits of the box (always exact)
  ============================  ==========================================================

  The reductions to an LCP return a :class:`ReducedLCP` that lifts its solution back.

Residuals are the core's, not the backend's: :meth:`MCP.residuals` recomputes them from the
problem data for whatever ``z`` a solver returns, so that every solver is judged on equal terms.
"""

from __future__ import annotations

import abc
import warnings
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .errors import UnsupportedProblem

__all__ = ["Residuals", "MCP", "ThicknessStep", "ParametricMCP", "LinearMCP", "LCP",
           "MLCP", "QP", "ReducedLCP", "View", "mcp_view", "lcp_view", "qp_view",
           "box_residuals"]


@dataclass(frozen=True)
class Residuals:
    """Complementarity residuals of a candidate solution, in the problem's (scaled) units.

    Attributes
    ----------
    natural : float
        ``||z - clip(z - F(z), lb, ub)||_inf``, the natural-map residual: zero iff ``z`` solves.
    feasibility : float
        Largest bound violation of ``z``.
    complementarity : float
        Largest ``|min(z - lb, F)|``-type product violation: ``max_i |(z_i - lb_i) F_i|`` over rows
        with a finite lower bound (and likewise for upper bounds).
    equations : float
        Largest ``|F_i|`` over free rows.
    """

    natural: float
    feasibility: float
    complementarity: float
    equations: float


class MCP:
    """A box-constrained mixed complementarity problem ``lb <= z <= ub ⊥ F(z)``.

    Parameters
    ----------
    F : callable
        ``F(z) -> ndarray`` of the same length as ``z``.
    lb, ub : array_like
        Bounds (``-inf``/``inf`` allowed).
    jac : callable, optional
        ``jac(z) -> ndarray or scipy.sparse matrix``, the Jacobian of ``F``.
    x0 : array_like, optional
        A starting point (e.g. the previous step's solution).
    """

    def __init__(self, F: Callable, lb, ub, jac: Callable | None = None, x0=None):
        self.F = F
        self.lb = np.asarray(lb, dtype=float)
        self.ub = np.asarray(ub, dtype=float)
        self.jac = jac
        self.x0 = None if x0 is None else np.asarray(x0, dtype=float)
        if self.lb.shape != self.ub.shape or np.any(self.lb > self.ub):
            raise ValueError("MCP bounds must have the same shape and satisfy lb <= ub")

    @property
    def n(self) -> int:
        """Number of variables."""
        return self.lb.size

    def restarts(self):
        """Alternative starting points for an iterative solver that failed from ``x0`` (an
        iterable of vectors, computed lazily; none by default). A problem that knows where its
        hard cases lie (a kink, an arrest) offers them here."""
        return ()

    def residuals(self, z) -> Residuals:
        """Residuals of ``z`` computed from the problem data (see :class:`Residuals`)."""
        z = np.asarray(z, dtype=float)
        return box_residuals(z, np.asarray(self.F(z), dtype=float), self.lb, self.ub)


def box_residuals(z, Fz, lb, ub) -> Residuals:
    """The :class:`Residuals` of ``lb <= z <= ub ⊥ F(z)`` for a point ``z`` and ``Fz = F(z)``."""
    if not (np.all(np.isfinite(z)) and np.all(np.isfinite(Fz))):
        inf = float("inf")
        return Residuals(inf, inf, inf, inf)
    nat = z - np.clip(z - Fz, lb, ub)
    feas = np.maximum(np.maximum(lb - z, z - ub), 0.0)
    lo, hi = np.isfinite(lb), np.isfinite(ub)
    free = ~lo & ~hi
    comp = 0.0
    if lo.any():
        comp = max(comp, float(np.max(np.abs((z[lo] - lb[lo]) * np.maximum(Fz[lo], 0)))))
    if hi.any():
        comp = max(comp, float(np.max(np.abs((ub[hi] - z[hi]) * np.minimum(Fz[hi], 0)))))
    return Residuals(
        natural=float(np.max(np.abs(nat))) if nat.size else 0.0,
        feasibility=float(np.max(feas)) if feas.size else 0.0,
        complementarity=comp,
        equations=float(np.max(np.abs(Fz[free]))) if free.any() else 0.0,
    )


class ThicknessStep(MCP, abc.ABC):
    """A time step whose only nonlinearity is the new thickness ``h^{n+1}``.

    For a fixed ``h^{n+1}`` the momentum rows are linear in the velocities, so the whole step
    reduces to finding ``h^{n+1}`` such that the basal shear rate satisfies the complementarity
    pairs (3.5)-(3.6) (plus the floor pair ``0 <= f ⊥ H - h >= 0`` when there is a floor).
    Subclasses provide the reduced maps below; the MCP view (``F``, bounds) stays available for
    general solvers.

    Attributes
    ----------
    h_n : float
        Thickness at the start of the step [m] (0 for a bed at rest).
    dt : float
        Step [s].
    H : float or None
        Floor depth [m].
    fragile : bool
        True when ``tan_phi_e = tan_phi_c`` (the condition is then ``gamma_b = 0``).
    """

    h_n: float
    dt: float
    H: float | None
    fragile: bool

    @abc.abstractmethod
    def solve_momentum(self, h_new: float) -> np.ndarray:
        """Velocities solving the momentum rows for a given new thickness ``h_new`` [m]."""

    @abc.abstractmethod
    def basal_shear_rate(self, v: np.ndarray, h_new: float) -> float:
        """Basal shear rate ``-du/dy`` at ``y = h_new`` of the velocities ``v`` [s^-1]."""

    @abc.abstractmethod
    def gamma_max(self, h_new: float) -> float:
        """Maximum basal shear rate (3.4) at thickness ``h_new`` [s^-1]."""

    @abc.abstractmethod
    def pack(self, v: np.ndarray, h_new: float) -> np.ndarray:
        """The MCP vector ``z`` of velocities ``v`` and thickness ``h_new`` (multipliers made
        consistent with the complementarity pairs)."""

    @abc.abstractmethod
    def unpack(self, z: np.ndarray) -> tuple[np.ndarray, float]:
        """Velocities and new thickness from an MCP vector ``z``."""


# --------------------------------------------------------------------------------------------
# Generic problems: parametric and linear MCPs, LCP, MLCP, QP, and the exact conversions.
# --------------------------------------------------------------------------------------------

#: Relative tolerance of the structural checks (symmetry, positive semidefiniteness).
STRUCTURE_RTOL = 1e-10
#: Condition number above which an equality block counts as singular for a Schur complement.
SCHUR_MAX_COND = 1e12


def _matrix(M, name: str, shape=None):
    """``M`` as a float ndarray or a scipy CSR matrix, with a shape check."""
    import scipy.sparse as sp
    if sp.issparse(M):
        M = sp.csr_matrix(M, dtype=float)
    else:
        M = np.atleast_2d(np.asarray(M, dtype=float))
        if M.ndim != 2:
            raise ValueError(f"{name} must be a 2-D matrix, got an array of shape {M.shape}")
    if shape is not None and M.shape != tuple(shape):
        raise ValueError(f"{name} has shape {M.shape}, expected {tuple(shape)}")
    return M


def _vector(v, name: str, n: int, fill: float | None = None) -> np.ndarray:
    if v is None:
        if fill is None:
            raise ValueError(f"{name} is required")
        return np.full(n, fill)
    v = np.asarray(v, dtype=float).reshape(-1)
    if v.size == 1 and n != 1:
        v = np.full(n, float(v[0]))
    if v.size != n:
        raise ValueError(f"{name} has {v.size} entries, expected {n}")
    return v


#: Problems with at most this many variables plus rows are assembled densely (KKT systems).
_SMALL = 64


def _dense(M) -> np.ndarray:
    return M.toarray() if hasattr(M, "toarray") else np.asarray(M)


def _issparse(M) -> bool:
    import scipy.sparse as sp
    return sp.issparse(M)


def asymmetry(M) -> float:
    """``max|M - M'| / max(1, max|M|)`` (0 for a symmetric matrix).

    Sparse matrices stay sparse (linear in their non-zeros: a time step's QP is checked at the
    cost of its size, not of its square).
    """
    if _issparse(M):
        if M.nnz == 0:
            return 0.0
        diff = abs(M - M.T)
        top = float(diff.max()) if diff.nnz else 0.0
        return top / max(1.0, float(abs(M).max()))
    D = np.asarray(M)
    if D.size == 0:
        return 0.0
    return float(np.max(np.abs(D - D.T)) / max(1.0, float(np.max(np.abs(D)))))


def lambda_min_sym(M) -> float:
    """Smallest eigenvalue of ``(M + M')/2`` relative to ``max(1, max|M|)``."""
    D = _dense(M)
    if D.size == 0:
        return 0.0
    lam = float(np.linalg.eigvalsh(0.5 * (D + D.T))[0])
    return lam / max(1.0, float(np.max(np.abs(D))))


def is_symmetric(M, rtol: float = STRUCTURE_RTOL) -> bool:
    """True if ``M`` is symmetric up to ``rtol`` (relative to its largest entry)."""
    return asymmetry(M) <= rtol


def is_monotone(M, rtol: float = STRUCTURE_RTOL) -> bool:
    """True if ``M + M'`` is positive semidefinite (``z'Mz >= 0`` for all ``z``) up to ``rtol``."""
    return lambda_min_sym(M) >= -rtol


class ParametricMCP(MCP):
    """A box MCP whose map depends on parameters: ``F(z, p)``.

    Time steps of one formulation share the *structure* of ``F`` and differ only in the values
    ``p`` (old state, step, inclination ...). Solvers that build code from ``F`` (CasADi in
    ``casadi_newton``) trace ``F(z, p)`` once per ``(structure, n, len(p))`` and re-use it.

    Parameters
    ----------
    F : callable
        ``F(z, p) -> vector``; must accept CasADi symbols for ``casadi_newton`` to trace it
        (arithmetic, ``casadi`` functions and most numpy ufuncs do).
    lb, ub : array_like
        Bounds.
    p : array_like
        Parameter values of this instance.
    structure : hashable, optional
        Key naming the structure of ``F`` (default: ``F`` itself, so re-using the same function
        object re-uses the generated code).
    jac : callable, optional
        ``jac(z, p)``, the Jacobian of ``F`` in ``z``.
    x0 : array_like, optional
        Starting point.
    """

    def __init__(self, F: Callable, lb, ub, p, structure=None, jac: Callable | None = None,
                 x0=None):
        self.F_p = F
        self.jac_p = jac
        self.p = np.atleast_1d(np.asarray(p, dtype=float)).reshape(-1)
        self.structure = F if structure is None else structure
        lb, ub = np.broadcast_arrays(np.asarray(lb, dtype=float), np.asarray(ub, dtype=float))
        super().__init__(lambda z: F(z, self.p), lb.copy(), ub.copy(),
                         jac=None if jac is None else (lambda z: jac(z, self.p)), x0=x0)


class LinearMCP(MCP):
    """A box-constrained linear MCP (Siconos "Relay", a box LCP): ``F(z) = M z + q``.

    ``lb <= z <= ub ⊥ M z + q``. Free components (both bounds infinite) are equations.

    Parameters
    ----------
    M : (n, n) array_like or scipy.sparse matrix
    q : (n,) array_like
    lb, ub : array_like or float
        Bounds (scalars are broadcast; ``-inf``/``inf`` allowed).
    x0 : array_like, optional
        Starting point.
    """

    def __init__(self, M, q, lb, ub, x0=None):
        self.M = _matrix(M, "M")
        n = self.M.shape[0]
        if self.M.shape != (n, n):
            raise ValueError(f"M must be square, got shape {self.M.shape}")
        self.q = _vector(q, "q", n)
        super().__init__(self._F, _vector(lb, "lb", n), _vector(ub, "ub", n), jac=self._jac,
                         x0=x0)

    def _F(self, z):
        return self.M @ np.asarray(z, dtype=float) + self.q

    def _jac(self, z):
        return self.M

    def as_mcp(self) -> "LinearMCP":
        """Itself (the MCP view of a linear MCP)."""
        return self

    def as_qp(self) -> "QP":
        """``min 1/2 z'Mz + q'z`` on the box ``lb <= z <= ub`` (symmetric PSD ``M`` only).

        Its KKT conditions are exactly the MCP: ``-(Mz + q)`` in the normal cone of the box.
        """
        _require_convex_quadratic(self.M, "LinearMCP")
        import scipy.sparse as sp
        return QP(self.M, self.q, sp.identity(self.n, format="csr"), self.lb, self.ub,
                  x0=self.x0)

    def as_lcp(self) -> "ReducedLCP":
        """An equivalent LCP (always exact), lifted back by ``ReducedLCP.lift``.

        Per component: ``lb`` finite only -> ``z = lb + s``; ``ub`` finite only -> ``z = ub - s``
        (the complement flips sign); both finite -> ``z = lb + s`` and an extra ``r >= 0`` with
        ``0 <= s ⊥ w + r >= 0``, ``0 <= r ⊥ ub - lb - s >= 0``; free -> ``z = s+ - s-``;
        ``lb = ub`` -> fixed and removed.
        """
        import scipy.sparse as sp
        n = self.n
        lo, hi = np.isfinite(self.lb), np.isfinite(self.ub)
        fixed = lo & hi & (self.lb == self.ub)
        z0 = np.where(lo, self.lb, np.where(hi, self.ub, 0.0))
        cols, signs, boxed = [], [], []     # primary LCP variables: component index and sign
        for i in range(n):
            if fixed[i]:
                continue
            if lo[i]:
                cols.append(i), signs.append(1.0)
                if hi[i]:
                    boxed.append(len(cols) - 1)
            elif hi[i]:
                cols.append(i), signs.append(-1.0)
            else:
                cols.append(i), signs.append(1.0)
                cols.append(i), signs.append(-1.0)
        p, nb = len(cols), len(boxed)
        if n <= _SMALL or not _issparse(self.M):
            # dense (scipy.sparse's assembly would cost more than a small problem's solve)
            T = np.zeros((n, p))
            T[cols, np.arange(p)] = signs
            Mred = np.zeros((p + nb, p + nb))
            Mred[:p, :p] = T.T @ _dense(self.M) @ T
            Mred[boxed, p + np.arange(nb)] = 1.0
            Mred[p + np.arange(nb), boxed] = -1.0
        else:
            T = sp.csr_matrix((signs, (cols, np.arange(p))), shape=(n, p))
            Cr = sp.csr_matrix((np.ones(nb), (boxed, np.arange(nb))), shape=(p, nb))
            TMT = T.T @ sp.csr_matrix(self.M) @ T
            Mred = sp.bmat([[TMT, Cr], [-Cr.T, None]], format="csr") if nb else TMT.tocsr()
        bidx = np.asarray(cols, dtype=int)[boxed] if nb else np.zeros(0, dtype=int)
        qred = np.concatenate([T.T @ (self.M @ z0 + self.q), (self.ub - self.lb)[bidx]])

        def lift(y):
            return z0 + T @ np.asarray(y, dtype=float)[:p]

        return ReducedLCP(Mred, qred, parent=self, lift=lift, method="box")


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
        self.M = _matrix(M, "M")
        n = self.M.shape[0]
        if self.M.shape != (n, n):
            raise ValueError(f"LCP matrix M must be square, got shape {self.M.shape}")
        self.q = _vector(q, "q", n)
        self.x0 = None if x0 is None else _vector(x0, "x0", n)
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
            self._mcp = LinearMCP(self.M, self.q, 0.0, np.inf, x0=self.x0)
        return self._mcp

    def residuals(self, z) -> Residuals:
        """Residuals of ``z`` from the problem data, through the MCP view."""
        return self.as_mcp().residuals(z)

    def as_qp(self) -> "QP":
        """``min 1/2 z'Mz + q'z s.t. z >= 0`` -- exact for a symmetric PSD ``M`` only.

        Its KKT conditions ``Mz + q = lambda >= 0 ⊥ z >= 0`` are the LCP with ``w = lambda``.
        """
        _require_convex_quadratic(self.M, "LCP")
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
        self.M = _matrix(M, "M")
        n = self.M.shape[0]
        if self.M.shape != (n, n):
            raise ValueError(f"MLCP matrix M must be square, got shape {self.M.shape}")
        if not (isinstance(n_free, (int, np.integer)) and 0 <= n_free <= n):
            raise ValueError(f"n_free = {n_free!r} must be an integer in [0, {n}]")
        self.n_free = int(n_free)
        self.q = _vector(q, "q", n)
        self.x0 = None if x0 is None else _vector(x0, "x0", n)
        self._mcp = None
        self._schur = None

    @classmethod
    def from_blocks(cls, A, B, C, D, a, b, x0=None) -> "MLCP":
        """From Siconos's blocks: ``A u + C v + a = 0``, ``0 <= v ⊥ D u + B v + b >= 0``."""
        import scipy.sparse as sp
        A, B = _matrix(A, "A"), _matrix(B, "B")
        nf, nc = A.shape[0], B.shape[0]
        C, D = _matrix(C, "C", (nf, nc)), _matrix(D, "D", (nc, nf))
        if any(_issparse(X) for X in (A, B, C, D)):
            M = sp.bmat([[A, C], [D, B]], format="csr")
        else:
            M = np.block([[A, C], [D, B]])
        return cls(M, np.concatenate([_vector(a, "a", nf), _vector(b, "b", nc)]), nf, x0=x0)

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
        Md, k = _dense(self.M), self.n_free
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
        """An equivalent LCP (exact), lifted back by ``ReducedLCP.lift``.

        ``method="schur"``: eliminate ``u = -A^{-1}(C v + a)``, leaving
        ``LCP(B - D A^{-1} C, b - D A^{-1} a)`` in ``v``; needs an invertible ``A``
        (condition number below ``SCHUR_MAX_COND``). ``method="split"``: ``u = u+ - u-`` (the
        box reduction of the MCP view, valid for any ``A``, size ``2 n_free + n_comp``).
        """
        if method == "split":
            red = self.as_mcp().as_lcp()
            return ReducedLCP(red.M, red.q, parent=self, lift=red.lift, method="split")
        if method != "schur":
            raise ValueError(f"method = {method!r}; choose 'schur' or 'split'")
        if self._schur is not None:
            return self._schur
        A, B, C, D, a, b = self.blocks()
        k = self.n_free
        if k == 0:
            red = ReducedLCP(self.M, self.q, parent=self, lift=lambda v: np.asarray(v, float),
                             method="schur")
        else:
            cond = self.equality_block_condition()
            if not cond < SCHUR_MAX_COND:
                raise UnsupportedProblem(
                    f"the equality block A ({k}x{k}) of this MLCP is singular (condition number "
                    f"{cond:.3g} >= {SCHUR_MAX_COND:.0e}), so there is no Schur-complement LCP; "
                    "use as_lcp(method='split'), or a solver that takes the MLCP directly "
                    "(casadi_newton, enumeration)")
            import scipy.linalg as sla
            lu = sla.lu_factor(A)
            AiC, Aia = sla.lu_solve(lu, C), sla.lu_solve(lu, a)

            def lift(v):
                v = np.asarray(v, dtype=float)
                return np.concatenate([-(AiC @ v + Aia), v])

            red = ReducedLCP(B - D @ AiC, b - D @ Aia, parent=self, lift=lift, method="schur")
        self._schur = red
        return red

    def as_qp(self) -> "QP":
        """``min 1/2 z'Mz + q'z s.t. v >= 0`` (``u`` free) -- exact for symmetric PSD ``M``."""
        _require_convex_quadratic(self.M, "MLCP")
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
    l, u : (m,) array_like, optional
        Row bounds (``-inf``/``inf`` allowed; ``l = u`` is an equality).
    x0, y0 : array_like, optional
        Primal and dual starting points.

    Notes
    -----
    The dual ``y`` follows OSQP: ``P x + q + A'y = 0``, ``y_i >= 0`` where ``A_i x = u_i``,
    ``y_i <= 0`` where ``A_i x = l_i``, ``y_i = 0`` in between. The KKT system is the MLCP of
    :meth:`as_mlcp`; :meth:`residuals` are that MLCP's.
    """

    def __init__(self, P, q, A=None, l=None, u=None, x0=None, y0=None):
        import scipy.sparse as sp
        self.P = _matrix(P, "P")
        n = self.P.shape[0]
        if self.P.shape != (n, n):
            raise ValueError(f"P must be square, got shape {self.P.shape}")
        if not is_symmetric(self.P):
            raise ValueError(f"P must be symmetric (max|P - P'| relative = {asymmetry(self.P):.3g}); "
                             "pass (P + P')/2, which has the same objective")
        self.q = _vector(q, "q", n)
        self.A = sp.csr_matrix((0, n)) if A is None else _matrix(A, "A")
        if self.A.shape[1] != n:
            raise ValueError(f"A has {self.A.shape[1]} columns, expected n = {n}")
        m = self.A.shape[0]
        self.l = _vector(l, "l", m, fill=-np.inf)
        self.u = _vector(u, "u", m, fill=np.inf)
        if np.any(self.l > self.u):
            i = int(np.argmax(self.l > self.u))
            raise ValueError(f"row {i}: l = {self.l[i]} > u = {self.u[i]}; need l <= u")
        self.x0 = None if x0 is None else _vector(x0, "x0", n)
        self.y0 = None if y0 is None else _vector(y0, "y0", m)
        self._kkt = None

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

    def _rows(self):
        """Row index sets: equalities, finite lower (l < u), finite upper (l < u)."""
        lo, hi = np.isfinite(self.l), np.isfinite(self.u)
        eq = lo & hi & (self.l == self.u)
        return np.flatnonzero(eq), np.flatnonzero(lo & ~eq), np.flatnonzero(hi & ~eq)

    def as_mlcp(self) -> MLCP:
        """The KKT system as an MLCP in ``z = (x, mu, lam_lo, lam_hi)``.

        ``P x + q + E'mu - A_lo'lam_lo + A_hi'lam_hi = 0``, ``E x - f = 0`` (free ``x, mu``);
        ``0 <= lam_lo ⊥ A_lo x - l_lo >= 0``, ``0 <= lam_hi ⊥ u_hi - A_hi x >= 0``. Rows with
        both bounds infinite are dropped. Exact: for a convex QP, ``x`` is optimal iff it is the
        ``x`` part of a solution.
        """
        if self._kkt is None and (self.n + self.m <= _SMALL or not (_issparse(self.P)
                                                                    or _issparse(self.A))):
            # small or dense: assembled densely (scipy.sparse's block assembly costs about a
            # millisecond whatever the size, which would dominate a small problem's solve)
            eq, lo, hi = self._rows()
            P, A = _dense(self.P), _dense(self.A)
            E, Alo, Ahi = A[eq], A[lo], A[hi]
            ne, nl, nh = eq.size, lo.size, hi.size
            nk = self.n + ne + nl + nh
            K = np.zeros((nk, nk))
            n, j, k = self.n, self.n + ne, self.n + ne + nl
            K[:n, :n] = P
            K[:n, n:j], K[:n, j:k], K[:n, k:] = E.T, -Alo.T, Ahi.T
            K[n:j, :n], K[j:k, :n], K[k:, :n] = E, Alo, -Ahi
            qk = np.concatenate([self.q, -self.l[eq], -self.l[lo], self.u[hi]])
            self._kkt = MLCP(K, qk, n_free=self.n + ne)
        if self._kkt is None:
            import scipy.sparse as sp
            eq, lo, hi = self._rows()
            A = sp.csr_matrix(self.A)
            E, Alo, Ahi = A[eq], A[lo], A[hi]
            ne, nl, nh = eq.size, lo.size, hi.size
            K = sp.bmat([[sp.csr_matrix(self.P), E.T, -Alo.T, Ahi.T],
                         [E, sp.csr_matrix((ne, ne)), None, None],
                         [Alo, None, sp.csr_matrix((nl, nl)), None],
                         [-Ahi, None, None, sp.csr_matrix((nh, nh))]], format="csr")
            qk = np.concatenate([self.q, -self.l[eq], -self.l[lo], self.u[hi]])
            self._kkt = MLCP(K, qk, n_free=self.n + ne)
        return self._kkt

    def as_mcp(self) -> LinearMCP:
        """The MCP view of the KKT system (:meth:`as_mlcp`)."""
        return self.as_mlcp().as_mcp()

    def kkt_vector(self, x, y) -> np.ndarray:
        """The KKT-MLCP vector of a primal-dual pair ``(x, y)`` (OSQP's sign convention)."""
        eq, lo, hi = self._rows()
        y = _vector(y, "y", self.m)
        return np.concatenate([_vector(x, "x", self.n), y[eq], np.maximum(-y[lo], 0.0),
                               np.maximum(y[hi], 0.0)])

    def split_kkt(self, z) -> tuple[np.ndarray, np.ndarray]:
        """``(x, y)`` from a KKT-MLCP vector (inverse of :meth:`kkt_vector`)."""
        eq, lo, hi = self._rows()
        z = np.asarray(z, dtype=float)
        n, ne, nl = self.n, eq.size, lo.size
        y = np.zeros(self.m)
        y[eq] = z[n:n + ne]
        y[lo] -= z[n + ne:n + ne + nl]
        y[hi] += z[n + ne + nl:]
        return z[:n].copy(), y

    def residuals(self, x, y=None) -> Residuals:
        """KKT residuals of ``(x, y)`` from the problem data (through the MLCP/MCP view).

        Without ``y`` the multipliers are the core's own estimate: the least-squares
        multipliers of ``P x + q + A'y = 0`` with the signs allowed by the active rows of
        ``x`` (:func:`scipy.optimize.lsq_linear`); prefer passing the solver's dual.
        """
        if y is None:
            y = self.estimate_dual(x)
        z = self.kkt_vector(x, y)
        if self.n + self.m <= _SMALL:  # a small dense KKT matrix is cheaper than the products
            return self.as_mlcp().residuals(z)
        # the KKT-MLCP's residuals (see as_mlcp), by products with P and A instead of
        # assembling the sparse KKT matrix (which costs more than the products, every step)
        eq, lo, hi = self._rows()
        x = z[:self.n]
        ne, nl = eq.size, lo.size
        mu, lam_lo, lam_hi = z[self.n:self.n + ne], z[self.n + ne:self.n + ne + nl], \
            z[self.n + ne + nl:]
        yk = np.zeros(self.m)
        yk[eq] = mu
        yk[lo] -= lam_lo
        yk[hi] += lam_hi
        Ax = self.A @ x
        Fz = np.concatenate([self.P @ x + self.q + self.A.T @ yk, Ax[eq] - self.l[eq],
                             Ax[lo] - self.l[lo], self.u[hi] - Ax[hi]])
        nfree = self.n + ne
        lb = np.concatenate([np.full(nfree, -np.inf), np.zeros(nl + hi.size)])
        return box_residuals(z, Fz, lb, np.full(z.size, np.inf))

    def estimate_dual(self, x, active_rtol: float = 1e-7) -> np.ndarray:
        """Sign-admissible least-squares multipliers for ``x`` (see :meth:`residuals`)."""
        from scipy.optimize import lsq_linear
        x = _vector(x, "x", self.n)
        y = np.zeros(self.m)
        if self.m == 0:
            return y
        Ax = self.A @ x
        scale = 1.0 + np.abs(Ax)
        at_lo = np.isfinite(self.l) & (Ax - self.l <= active_rtol * scale)
        at_hi = np.isfinite(self.u) & (self.u - Ax <= active_rtol * scale)
        act = np.flatnonzero(at_lo | at_hi)
        if act.size == 0 or not np.all(np.isfinite(x)):
            return y
        lo_b = np.where(at_lo[act], -np.inf, 0.0)
        hi_b = np.where(at_hi[act], np.inf, 0.0)
        AT = _dense(self.A[act]).T
        g = -(self.P @ x + self.q)
        res = lsq_linear(AT, g, bounds=(lo_b, hi_b), method="bvls")
        y[act] = res.x
        return y

    #: Iterative-refinement steps of :meth:`polish`, and its regularisations relative to
    #: ``max|K|`` (a small one for ill-conditioned active sets, a larger one for singular ones).
    POLISH_REFINE = 5
    POLISH_DELTAS = (1e-14, 1e-10)

    def polish(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """An active-set refinement of an approximate primal-dual pair ``(x, y)``.

        A row counts as active at a bound when its slack is smaller than its multiplier (the
        larger member of each complementary pair decides, as in OSQP's polishing); with that
        guess the equality-constrained KKT system
        ``[[P, A_act'], [A_act, 0]] [x; y_act] = [-q; b_act]`` is solved by a sparse LU of its
        regularisation ``K + delta diag(I, -I)`` (``delta / max|K|`` in ``POLISH_DELTAS``)
        followed by ``POLISH_REFINE`` steps of iterative refinement on ``K`` itself, as OSQP
        polishes; a singular ``P`` or redundant active rows do no harm. The candidate with the
        smallest KKT residual (:meth:`residuals`) is returned, ``(x, y)`` itself if none beats
        it.
        Interior-point answers (``x_i ~ 1e-10`` instead of 0) become exact.
        """
        import scipy.sparse as sp
        from scipy.sparse.linalg import splu
        x = _vector(x, "x", self.n)
        y = _vector(y, "y", self.m)
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            return x, y
        Ax = self.A @ x
        eq = np.isfinite(self.l) & (self.l == self.u)
        at_lo = eq | (np.isfinite(self.l) & (y < 0) & (Ax - self.l <= -y))
        at_hi = ~at_lo & np.isfinite(self.u) & (y > 0) & (self.u - Ax <= y)
        act = np.flatnonzero(at_lo | at_hi)
        b = np.where(at_lo, self.l, self.u)[act]
        k = act.size
        rhs = np.concatenate([-self.q, b])
        small = self.n + k <= _SMALL
        if small:  # dense LU: scipy.sparse's overhead would dominate a small system
            import scipy.linalg as sla
            A = _dense(self.A)[act]
            K = np.block([[_dense(self.P), A.T], [A, np.zeros((k, k))]])
            scale = max(1.0, float(np.abs(K).max())) if K.size else 1.0
        else:
            A = sp.csr_matrix(self.A)[act]
            K = sp.bmat([[sp.csr_matrix(self.P), A.T], [A, sp.csr_matrix((k, k))]],
                        format="csc")
            scale = max(1.0, float(abs(K).max())) if K.nnz else 1.0
        best, best_res = (x, y), self.residuals(x, y).natural
        for delta_rel in self.POLISH_DELTAS:
            delta = delta_rel * scale
            dreg = np.concatenate([np.full(self.n, delta), np.full(k, -delta)])
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                try:
                    if small:
                        fac = sla.lu_factor(K + np.diag(dreg), check_finite=False)
                        if not np.all(np.isfinite(fac[0])) or np.any(np.diag(fac[0]) == 0.0):
                            continue
                        solve = (lambda r, fac=fac: sla.lu_solve(fac, r, check_finite=False))
                    else:
                        solve = splu((K + sp.diags(dreg)).tocsc()).solve
                except (RuntimeError, ValueError, np.linalg.LinAlgError):
                    continue  # exactly singular even when regularised
                sol = solve(rhs)
                for _ in range(self.POLISH_REFINE):  # refine on the unregularised system
                    sol = sol + solve(rhs - K @ sol)
            xp, yp = sol[:self.n], np.zeros(self.m)
            yp[act] = sol[self.n:]
            if not (np.all(np.isfinite(xp)) and np.all(np.isfinite(yp))):
                continue
            res = self.residuals(xp, yp).natural
            if res <= best_res:
                best, best_res = (xp, yp), res
        return best

    def as_lcp(self) -> LCP:
        """The LCP ``(P, q)`` -- only for a QP whose constraints are exactly ``x >= 0``."""
        A = _dense(self.A)
        if not (A.shape == (self.n, self.n) and np.array_equal(A, np.eye(self.n))
                and np.all(self.l == 0.0) and np.all(np.isposinf(self.u))):
            raise UnsupportedProblem(
                "QP.as_lcp() needs the constraints to be exactly x >= 0 (A = I, l = 0, u = inf); "
                "for other QPs use qp.as_mlcp() (the KKT system) and its as_lcp()")
        return LCP(self.P, self.q, x0=self.x0)


def _require_convex_quadratic(M, what: str) -> None:
    """Raise :class:`UnsupportedProblem` unless ``M`` is symmetric positive semidefinite."""
    asym = asymmetry(M)
    if asym > STRUCTURE_RTOL:
        raise UnsupportedProblem(
            f"this {what} has no QP view: M is not symmetric (max|M - M'|/max|M| = {asym:.3g}); "
            "only a symmetric positive semidefinite M makes it the KKT system of a convex QP. "
            "Solvers that take it directly: lemke, enumeration (small n), casadi_newton")
    lam = lambda_min_sym(M)
    if lam < -STRUCTURE_RTOL:
        raise UnsupportedProblem(
            f"this {what} has no QP view: M is symmetric but indefinite (smallest eigenvalue "
            f"{lam:.3g} relative to max|M|), so the QP would be nonconvex. Solvers that take it "
            "directly: lemke, enumeration (small n), casadi_newton")


# --------------------------------------------------------------------------------------------
# Views: what a solver that works on one class sees of another, and how to lift back.
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class View:
    """A problem seen as another class.

    Attributes
    ----------
    problem : object
        The view (an MCP, LCP or QP).
    lift : callable
        ``lift(z_view) -> (z, info)``: the solution in the original problem's variables, plus
        extras for the Solution's ``info`` (the dual ``y`` of a QP).
    """

    problem: object
    lift: Callable


def _identity(z):
    return np.asarray(z, dtype=float), {}


def _qp_lift(qp: QP, inner: Callable = _identity) -> Callable:
    def lift(zv):
        zk, info = inner(zv)
        x, y = qp.split_kkt(zk)
        return x, {**info, "y": y}
    return lift


def mcp_view(problem) -> View:
    """The box-MCP view of an MCP, LCP, MLCP or QP (QP: its KKT system)."""
    if isinstance(problem, QP):
        return View(problem.as_mcp(), _qp_lift(problem))
    if isinstance(problem, (LCP, MLCP)):
        return View(problem.as_mcp(), _identity)
    if isinstance(problem, MCP):
        return View(problem, _identity)
    raise UnsupportedProblem(f"{type(problem).__name__} has no MCP view")


def lcp_view(problem, mlcp: str = "auto") -> View:
    """An LCP equivalent to an LCP, MLCP, LinearMCP or QP, with the lift back.

    ``mlcp`` picks the MLCP reduction: ``"schur"`` (invertible equality block), ``"split"``
    (free variables as differences), or ``"auto"`` (Schur when the block is well conditioned).
    """
    if isinstance(problem, LCP):
        return View(problem, _identity)
    if isinstance(problem, QP):
        inner = lcp_view(problem.as_mlcp(), mlcp)
        return View(inner.problem, _qp_lift(problem, inner.lift))
    if isinstance(problem, MLCP):
        if mlcp not in ("auto", "schur", "split"):
            raise ValueError(f"mlcp = {mlcp!r}; choose 'auto', 'schur' or 'split'")
        method = mlcp
        if mlcp == "auto":
            method = "schur" if problem.equality_block_condition() < SCHUR_MAX_COND else "split"
        red = problem.as_lcp(method)
        return View(red, lambda v: (red.lift(v), {"reduction": red.method}))
    if isinstance(problem, LinearMCP):
        red = problem.as_lcp()
        return View(red, lambda v: (red.lift(v), {"reduction": red.method}))
    raise UnsupportedProblem(f"{type(problem).__name__} has no LCP view")


def qp_view(problem) -> View:
    """A convex QP equivalent to a QP, or to an LCP/MLCP/LinearMCP with symmetric PSD ``M``.

    Raises :class:`UnsupportedProblem` (naming the solvers that can) otherwise.
    """
    if isinstance(problem, QP):
        return View(problem, lambda x: (np.asarray(x, dtype=float), {}))
    if isinstance(problem, (LCP, MLCP, LinearMCP)):
        return View(problem.as_qp(), _identity)
    raise UnsupportedProblem(f"{type(problem).__name__} has no QP view")


def residuals_of(problem, z, info: dict | None = None) -> Residuals:
    """The core's residuals of a solution ``z`` (and, for a QP, its dual ``info['y']``)."""
    if isinstance(problem, QP) and info and info.get("y") is not None:
        return problem.residuals(z, info["y"])
    return problem.residuals(z)
