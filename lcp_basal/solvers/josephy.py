r"""Josephy--Newton (sequential linear complementarity) for box MCPs: the method behind PATH.

The method
----------
For the box MCP ``lb <= x <= ub ⊥ F(x)`` (:class:`~lcp_basal.problems.MCP`; an LCP, MLCP or a
QP's KKT system through :func:`~lcp_basal.problems.mcp_view`) each iteration linearises ``F``
at the iterate ``x_k`` (inside the box) and solves the **linearised MCP**

.. math::  lb \le x \le ub \;\perp\; L_k(x) = F(x_k) + J_k (x - x_k),\qquad J_k = F'(x_k),

a :class:`~lcp_basal.problems.LinearMCP` with ``M = J_k`` and ``q = F(x_k) - J_k x_k``, for the
Newton point ``x̂_k`` (Josephy 1979, "Newton's method for generalized equations", MRC TSR 1965).
Near a strongly regular solution (Robinson 1980) the full steps ``x_{k+1} = x̂_k`` converge
quadratically when ``F'`` is Lipschitz; strong regularity does not need strict
complementarity, but it does need, on the degenerate indices, a positive Schur complement of
the Jacobian's basic block. The Jacobian is the problem's when it has one (the matrix of a
linear problem, ``mcp.jac``), otherwise CasADi's automatic differentiation of ``F`` traced once
per structure (:func:`lcp_basal.solvers.casadi_newton._traced`, kept in this solver's session,
evaluated through ``casadi.Function.buffer`` straight into numpy arrays).

The linearised MCP is solved by an **inner solver chosen by name** (``inner``: ``"lemke"``,
``"enumeration"``, ``"osqp"``, ``"cvxpy"`` or any registered plugin that takes a
:class:`~lcp_basal.problems.LinearMCP` or a :class:`~lcp_basal.problems.QP`), built by
:func:`lcp_basal.registry.solver` with ``inner_options`` and called through its public
``solve(problem, warm_start, session)``: the core judges every inner answer too, and the inner
session lives inside this solver's session (``session.store["josephy"]``). The inner solver is
handed the (reduced, see below) linearised problem **in the verdict's scales** at ``x_k``
(variables ``x_i/σ_i``, rows ``/s_i``, :meth:`~lcp_basal.problems.MCP.verdict_scales`): a
positive diagonal scaling, so the same problem, on which the inner solver's own tolerances --
relative to each row's terms, with an absolute floor of 1 -- measure what the outer verdict
measures. Unscaled, the moving grid's reduced rows differ by up to ``1e9`` (the floor row
``(H - h)/(dt U)`` against a shear-rate row ``ell (gmax - gb)/U``): at a steady state with
``chi = 100`` (Trento, 24th step) Newton points from Lemke's answers in those units left the
verdict's residual at ``1.6e-9 > tol`` step after step; scaled, one step reaches ``3e-16``.

The solution nearest ``x_k``
----------------------------
Josephy's iteration is defined with the solution of the linearised problem *nearest* ``x_k``
(Robinson's localisation); a linearisation that is not monotone can have several. So the inner
solver's answer is replaced by the Newton point of the active set of ``x_k`` (each component at
its bound or interior as in ``x_k``, one small dense solve) when that point also solves the
reduced linearised problem (the core's verdict at ``min(inner tol, 1e-3 tol)``: an exact solve
either solves it to round-off or violates a sign by far more) and is nearer ``x_k``. When the
inner solver fails, its answer sharpened on its own active set (each component on a bound
where it is nearer the bound than its row is to zero, the natural map's choice) is tried
first, then that point. Every inner answer is sharpened the same way when that lowers the
reduced problem's residual (an ADMM answer exact to ``1e-10`` on a degenerate pair -- the rate
and its row both zero at a steady state -- stalled the outer residual at ``1.6e-9``; OSQP
reported "solved inaccurate" on such a 2-variable QP at ``chi = 100``). This needs the reduced problem small
(``n_c <= 64``; the moving grid has 1 to 3). Measured:

* Kojima--Shindo's solution ``(√6/2, 0, 0, 1/2)`` (``x_3 = F_3 = 0``) is not strongly regular
  (the Schur complement is ``2 - 6 = -4``) and the linearisations near it have a solution near
  the other solution ``(1, 0, 3, 0)``: from MCPLIB's start ``(1.25, 0, 0, 0.5)`` the iteration
  now converges quadratically to ``(√6/2, 0, 0, 1/2)`` (residuals 0.19, 1.9e-3, 2e-7, 3e-15),
  from the seven other starts to ``(1, 0, 3, 0)``;
* on the moving grid near ``S' = 1`` (``S' - 1 = 1e-4``, 200 cells) the linearisation at the
  first Newton point has ``a_1 < 0`` and two solutions, and Lemke returns the far one (a bypass,
  then the floor): the iteration stalled there before this rule;
* on Siconos's diode-bridge and PD MLCPs (singular free block, so not condensed) Lemke
  ray-terminates on the split view; after a few projected-gradient steps the active set's
  Newton point solves the problem (5 to 20 iterations).

Condensation of the free rows
-----------------------------
Free components (``lb = -inf, ub = inf``: equations, the moving grid's velocities) are
eliminated first. With ``f`` the free and ``c`` the other components and ``δ = x - x_k``, the
free rows ``J_ff δ_f + J_fc δ_c = -F_f`` give ``δ_f = -J_ff^{-1}(F_f + J_fc δ_c)``, and the
linearised MCP is equivalent (exactly: ``(x_f, x_c)`` solves it iff ``x_c`` solves the reduced
problem and ``x_f`` is this lift) to the box LinearMCP in ``x_c`` alone

.. math::  lb_c \le x_c \le ub_c \;\perp\; S x_c + q_S,\qquad
           S = J_{cc} - J_{cf} J_{ff}^{-1} J_{fc},\quad
           q_S = F_c - J_{cf} J_{ff}^{-1} F_f - S x_{c,k}.

``J_ff`` is factorised once per iteration and solved for ``n_c + 1`` right-hand sides: by
:func:`scipy.linalg.solve_banded` when it is a sparse band matrix of small bandwidth (the moving
grid's is tridiagonal: ``O(N)``), by :func:`scipy.sparse.linalg.splu` when it is otherwise
sparse, by a dense LU with a condition estimate when it is dense. ``condense="auto"`` condenses
whenever ``J_ff`` is invertible (reciprocal condition number above ``1/SCHUR_MAX_COND`` after
row equilibration, or a finite banded/sparse solve); otherwise the whole linearised MCP goes to
the inner solver.

Symmetric positive semidefinite view (inner osqp, cvxpy)
---------------------------------------------------------
OSQP and CVXPY solve convex QPs, so the reduced problem must be the KKT system of one. Scaling
a row of an MCP by a positive number changes none of its sign conditions, so the problem is
unchanged by ``S -> R S``, ``q_S -> R q_S`` with ``R = diag(r) > 0``. The view of the reduced
problem (in the verdict's scales, a row and column scaling that keeps all that follows) is
built at every iteration as follows (``psd_view``: ``"auto"`` for ``osqp`` and ``cvxpy``):

1. **row scaling**: ``r_j = r_i S_ij / S_ji`` along a spanning forest of the graph of the
   off-diagonal non-zeros (it exists only when every pair ``S_ij, S_ji`` is zero together or
   of one sign); then ``R S`` must pass
   :func:`~lcp_basal.problems.checks.is_symmetric` (relative ``STRUCTURE_RTOL = 1e-10``) and
   :func:`~lcp_basal.problems.checks.is_monotone`. An asymmetry left above ``1e-10`` but below
   ``symmetry_tol`` (default ``1e-10`` as well, so by default never) is removed by
   ``(RS + (RS)')/2``, which perturbs the linearisation by at most ``symmetry_tol max|RS|``:
   the outer iteration still converges, linearly at that rate, and is judged on ``F`` itself;
2. **multiplier columns**: a component ``j`` with bounds ``[0, inf)`` whose row depends only
   on the other components (``S_jj = 0``) and whose column has one non-zero ``S_{i*j}``, of
   the sign opposite to ``S_{j i*}``, is the multiplier of the constraint ``S_j x + q_j >= 0``.
   It cannot be symmetrised by any positive scaling (``r_i* S_{i*j} = r_j S_{j i*}`` has no
   positive solution), so it is posed as a QP row ``A_j = S_{j,P}, l_j = -q_j`` and lifted from
   the QP dual ``y_j`` (OSQP's sign convention) as ``x_j = y_j S_{j i*} / (r_{i*} S_{i*j})``;
3. **split pairs**: two components whose columns of ``S`` are exact negatives (``e, d``: only
   ``e - d`` enters ``F``) make ``P`` singular along ``(1, 1)``; a QP answer with both above
   their lower bounds is moved along that direction, which leaves ``S x`` unchanged, until one
   of them is on its bound.

The lifted ``x_c`` is then judged by the core (:func:`lcp_basal.verdict.judge`) against the
reduced LinearMCP itself, at the inner solver's ``tol``: where the QP is only a relaxation
(step 2 adds ``y_j S_{j i}`` to the other rows ``i`` of its KKT system) and its answer is not
the MCP's, or where ``R S`` is not symmetric PSD, the iteration stops with
:attr:`~lcp_basal.solvers.base.Status.FAILED` and the reason -- never a wrong answer.

The moving grid (:class:`lcp_basal_formulations.moving_grid.MovingGridStep`)
----------------------------------------------------------------------------
Its variables are ``z = (v_0..v_{N-1}, e, d[, phi]) / U`` with ``h = h^n + dt U (z_e - z_d)``;
its momentum rows (free) are divided by their diagonal, so ``J_ff = D^{-1} A(h)`` is
tridiagonal; the rate rows are ``F_e = ell (gmax(h) - gb(v, h))/U [+ z_phi]``,
``F_d = ell gb(v, h)/U`` and, with a floor, ``F_phi = (H - h)/(dt U)``. Because ``h`` depends
on ``z_e - z_d`` only, the columns ``e`` and ``d`` of ``J`` are exact negatives, ``J_fc`` has
rank one and ``J_cf`` only touches ``v_{N-1}``. Write ``Γ' = dgb/dh`` for the total derivative
of the basal shear rate along the linearised momentum solution (``∂gb/∂h`` plus
``∂gb/∂v_{N-1}`` times the response of ``v_{N-1}`` from the free rows) and
``gmax' = dgmax/dh``; then

.. math::  S = \begin{pmatrix} a_1 & -a_1 & 1\\ a_2 & -a_2 & 0\\ -1 & 1 & 0\end{pmatrix},
           \qquad a_1 = \ell\,dt\,(g_{max}' - Γ'),\quad a_2 = \ell\,dt\,Γ'

(the last row and column only with a floor; a fragile bed without floor has one free rate
``s`` and ``S`` is the ``1 x 1`` matrix ``-ell dt Γ'``). So:

* ``S`` is **not** symmetric in the MCP's own variables for a brittle bed: ``S_12 = -S_21``
  needs ``a_1 = -a_2``, i.e. ``gmax' = 0``, which holds only on a fragile bed
  (``gmax ≡ 0``). The row scaling ``r_d / r_e = a_1 / (-a_2)`` makes the rate block
  ``a_1 [[1, -1], [-1, 1]]`` (DESIGN.md 3A/6), positive semidefinite iff ``a_1 >= 0``; it
  exists iff ``a_1`` and ``a_2`` have opposite signs, i.e. iff ``Γ' < 0``: thickening relieves
  the basal shear within the step (then ``a_1 > 0`` follows from ``gmax' > 0``). Measured at
  every iteration of the built-in scenes (64 cells, 4x their ``dt``; 225 two- and three-rate
  reductions): ``a_2`` from ``-12.2`` to ``-1.6e-3``, ``a_1`` from ``7.1e-3`` to ``13.3``; the
  403 one-rate reductions (fragile bed, no floor) from ``0.026`` to ``1.94``;
* the floor pair is a multiplier column (step 2): ``phi`` enters only the ``e`` row, so the QP
  ``min 1/2 a_1 (e - d)^2 + r q . x`` with the row ``e - d <= q_phi`` is the MCP only where
  ``d = 0`` on the floor (its KKT system adds ``-phi`` to the ``d`` row) -- every floor step of
  the built-in scenes; the lifted answer is checked, as above;
* ``e, d`` are a split pair (step 3): on a fragile bed the QP's cost along ``(1, 1)`` is
  ``ell gmax/U = 0``, a ray of QP minimisers of which only the end ``min(e, d) = 0`` solves the
  MCP.

Globalisation: a line search on a merit function
------------------------------------------------
Not PATH's path search (Ralph 1994; Dirkse & Ferris 1995) but the line-search variant of
Ferris, Kanzow & Munson (1999, "Feasible descent algorithms for mixed complementarity
problems", Math. Program. 86, 475-497): with the merit ``psi = 1/2 ||Phi(x)||^2`` of
Fischer--Burmeister (``merit="fb"``, Billups' box extension, as in De Luca, Facchinei & Kanzow
1996) or of the natural map (``merit="min"``, ``Phi = x - Π(x - F(x))``), the Josephy direction
``d = x̂_k - x_k`` is accepted when it is a descent direction, ``∇psi . d <= -rho ||d/σ||^p``
(``∇psi = H' Phi`` with ``H = diag(Da) + diag(Db) J`` an element of the generalized Jacobian of
``Phi``), and the step ``x_k + t d`` (inside the box for ``t`` in ``[0, 1]``, both ends are)
is the first ``t = 1, beta, beta^2, ...`` with the Armijo decrease
``psi(x_k + t d) <= psi_ref + sigma t ∇psi . d``. ``psi_ref`` is ``psi(x_k)``, or with
``watchdog = K > 0`` the merit of the last checkpoint: up to ``K`` full Newton steps may follow
it without sufficient decrease before the iteration returns to it and searches from there
(PATH's non-monotone watchdog, Dirkse & Ferris 1995; Chamberlain et al. 1982); near a solution
the full step is accepted, so the local rate is Josephy's. Measured: the 32 runs of
Kojima--Shindo and Josephy's NCP (8 MCPLIB starts, both merits) converge with and without it,
and the built-in scenes take the same iterations; near ``S' = 1`` (``S' - 1 = 1e-4``, the
second step of a brittle start) the first full Newton step raises the merit about 1e4-fold and
the next ones bring it down, and the monotone search (``watchdog = 0``) fails that step.

A Newton point that is not a descent direction but that the verdict accepts is taken (at
round-off level the slope is noise). Otherwise the **fallback**, when the Newton point is not a
descent direction, when the linearised MCP has no solution (an inner failure, and no active-set
point either), or when the line search fails, is a projected-gradient step
``x(t) = Π(x_k - t σ² ∇psi)`` (steepest descent in the variables ``x/σ``) with the Armijo rule
along the projection arc (Ferris, Kanzow & Munson 1999, step 3; Bertsekas 1976).

The merit is measured **in the verdict's scales**: ``Phi`` of the scaled pairs
``(x_i/σ_i, F_i/s_i)`` with the problem's ``verdict_scales`` ``(σ, s)`` at ``x_k``, frozen for
the iteration's line search (the watchdog compares a point with its checkpoint in the
checkpoint's scales). The verdict's scaling is a positive diagonal scaling of variables and
rows, so the Josephy point is the same and its descent property holds for the scaled merit.
In the problem's own scaling of ``F`` the merit can be blind to what the verdict measures: the
moving grid divides each momentum row by its diagonal (up to 1e14 near ``h = 0``) and its
shear-rate rows are small multiples of a length, so near ``S' = 1`` (``S' - 1 = 1e-4``, 200
cells) a point 100 times worse for the verdict had a merit 1e5 times *smaller* and the search
stalled there; and a first step from rest with ``dt = 1e-6 t_c`` has rates of ``1e6`` in the
MCP's units, where the unscaled descent test ``rho ||d||^p`` refused an exact Newton step.

Stopping rule and tolerances
----------------------------
Iterations stop when the core's verdict would accept the iterate: the problem's scaled
natural-map residual :meth:`~lcp_basal.problems.MCP.verdict_residuals` ``(x_k, F(x_k)).scaled
<= tol`` (the very number :func:`lcp_basal.verdict.judge` compares with ``tol``; default
``1e-9``). Its value at every iterate is ``Solution.info["history"]``: the local rate is read
from it (Josephy's NCP from ``(1, 1, 1, 1)``: 0.19, 1.9e-3, 2e-7, 2e-15, ratios
``r_{k+1}/r_k^2`` below 0.1; the moving grid: below 20, ``tests/test_josephy.py``).

The inner tolerance is separate: an inner answer is judged against the *linearised* problem at
the inner solver's own ``tol`` (``1e-6`` for osqp and cvxpy), and the outer iteration is judged
against ``F`` at ``tol``. An inexact Newton point with inner residual ``eta_k`` keeps the
local convergence superlinear as long as ``eta_k = o(||Phi(x_k)||)`` and quadratic for
``O(||Phi(x_k)||^2)``: Lemke and enumeration are exact up to round-off, and osqp is given
``eps_abs = eps_rel = 1e-10`` with polishing by default (:data:`INNER_DEFAULTS`; cvxpy's
CLARABEL already defaults to ``1e-12`` with polishing): polishing is an active-set solve of
the tiny reduced QP, exact up to round-off. Measured on the built-in scenes (64 cells, 4x
their ``dt``; the inner problems in the verdict's scales): the 628 inner residuals are at most
``1e-10`` (the one-rate steps of a fragile bed without floor have no active bound, so nothing to
polish: ADMM's own accuracy), against the outer ``tol = 1e-9``. ``1e-12`` is too tight for ADMM:
on ``relay1`` OSQP then runs to its iteration limit and reports "solved inaccurate" on an
answer whose polished residual is 2e-16, a failed inner solve. A looser inner solve can only
slow the outer iteration down, never make it accept a wrong answer.

Starting point, session, warm start
-----------------------------------
``warm_start.z`` when it has ``n`` finite entries (for a QP with ``warm_start.y`` as its dual),
else the problem's ``x0`` (the moving grid: its momentum solution at the predicted thickness),
else zeros; clipped to the box. After a failure from it, the problem's
:meth:`~lcp_basal.problems.MCP.restarts` are tried in turn (``use_restarts``). The inner
solver, its session and the CasADi trace live in ``session.store`` (nothing at module level,
so identical runs are bit-identical); the core discards them after a solve that is not SOLVED.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from ..errors import LcpBasalError, PluginError, SettingError, UnsupportedProblem
from ..problems import LCP, MCP, MLCP, QP, LinearMCP, mcp_view
from ..problems import checks
from .base import Solution, Solver, Status, WarmStart, option_pairs, starting_point
from .casadi_newton import Box as _Box  # index classes and the merit maps Phi

__all__ = ["Josephy", "INNER_DEFAULTS", "condense", "Condensed", "psd_view", "PSDView",
           "Pattern", "Triplets"]

#: Settings given to an inner solver unless ``inner_options`` overrides them: osqp converges to
#: 1e-10 and polishes (an exact active-set solve of the tiny reduced QP), so that the inner
#: answer does not limit the outer rate (module docstring, "Stopping rule and tolerances").
INNER_DEFAULTS = MappingProxyType({
    "osqp": MappingProxyType({"eps_abs": 1e-10, "eps_rel": 1e-10, "polish": True}),
})

#: Inner solvers that need a symmetric positive semidefinite view (``psd_view="auto"``).
_PSD_INNER = frozenset({"osqp", "cvxpy", "qpsolvers"})

#: Largest bandwidth ``l + u`` for which the free block is solved as a band matrix.
_BAND_MAX = 16

class _Refusal(LcpBasalError):
    """The linearised problem at an iterate has no view the inner solver can take."""


# ------------------------------------------------------------------------------------------
# merit functions (Fischer--Burmeister with Billups' box extension, natural map)
# ------------------------------------------------------------------------------------------
# ------------------------------------------------------------------------------------------
# condensation of the free rows
# ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Condensed:
    """The linearised MCP reduced to its non-free components (module docstring).

    Attributes
    ----------
    S : ndarray, shape (n_c, n_c)
        ``J_cc - J_cf J_ff^{-1} J_fc``.
    q : ndarray, shape (n_c,)
        ``F_c - J_cf J_ff^{-1} F_f - S x_{c,k}``.
    lb, ub : ndarray
        Bounds of the non-free components.
    method : str
        How ``J_ff`` was factorised.
    """

    S: np.ndarray
    q: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    method: str
    _z: np.ndarray
    _W: np.ndarray
    _w0: np.ndarray
    _f: np.ndarray
    _c: np.ndarray

    def lift(self, x_c) -> np.ndarray:
        """The full Newton point from its non-free part: ``x_f = x_{f,k} - J_ff^{-1}(F_f +
        J_fc (x_c - x_{c,k}))``."""
        x_c = np.asarray(x_c, dtype=float).reshape(-1)
        x = self._z.copy()
        d_c = x_c - self._z[self._c]
        x[self._f] = self._z[self._f] - (self._w0 + self._W @ d_c)
        x[self._c] = x_c
        return x


def _index(idx: np.ndarray, n: int):
    """A slice for a contiguous index range (fast sparse slicing), else the index array."""
    if idx.size and idx[-1] - idx[0] + 1 == idx.size:
        return slice(int(idx[0]), int(idx[-1]) + 1)
    return idx


class Pattern:
    """The fixed sparsity pattern of a Jacobian (CasADi's compressed-column order), with the
    block layouts of :func:`condense` computed once per partition (kept in a session).

    Attributes
    ----------
    n : int
        Size.
    rows, cols : ndarray of int
        Row and column of each stored entry.
    """

    def __init__(self, n: int, rows, cols):
        self.n = int(n)
        self.rows = np.asarray(rows, dtype=np.intp)
        self.cols = np.asarray(cols, dtype=np.intp)
        self._layouts: dict = {}

    def layout(self, f, c):
        """Index maps of the blocks ``ff`` (band storage when the bandwidth is small),
        ``fc``, ``cf``, ``cc`` for the partition ``(f, c)``."""
        key = (f.tobytes(), c.tobytes())
        out = self._layouts.get(key)
        if out is not None:
            return out
        loc = np.full(self.n, -1, dtype=np.intp)
        isf = np.zeros(self.n, dtype=bool)
        isf[f] = True
        loc[f] = np.arange(f.size)
        loc[c] = np.arange(c.size)
        rf, cf_ = isf[self.rows], isf[self.cols]
        li, lj = loc[self.rows], loc[self.cols]
        nf, nc = f.size, c.size
        ff = np.flatnonzero(rf & cf_)
        off = lj[ff] - li[ff]
        u = int(max(off.max(initial=0), 0))
        l = int(max(-off.min(initial=0), 0))
        band = l + u <= _BAND_MAX
        out = {
            "ff": ff, "ff_ij": (li[ff], lj[ff]), "band": (l, u) if band else None,
            "ff_ab": (u + li[ff] - lj[ff]) * nf + lj[ff] if band else None,
            "fc": np.flatnonzero(rf & ~cf_), "cf": np.flatnonzero(~rf & cf_),
            "cc": np.flatnonzero(~rf & ~cf_),
        }
        out["fc_at"] = li[out["fc"]] * nc + lj[out["fc"]]
        out["cf_at"] = li[out["cf"]] * nf + lj[out["cf"]]
        out["cc_at"] = li[out["cc"]] * nc + lj[out["cc"]]
        self._layouts[key] = out
        return out


class Triplets:
    """A sparse matrix as the values ``data`` of the entries of a fixed :class:`Pattern`
    (what CasADi writes straight into a numpy buffer: no conversion per iteration)."""

    __slots__ = ("data", "pattern")

    def __init__(self, data, pattern: Pattern):
        self.data = data
        self.pattern = pattern

    @property
    def shape(self):
        return (self.pattern.n, self.pattern.n)

    def __matmul__(self, x):
        P = self.pattern
        return np.bincount(P.rows, weights=self.data * np.asarray(x)[P.cols], minlength=P.n)

    def rmatvec(self, w):
        """``J' w``."""
        P = self.pattern
        return np.bincount(P.cols, weights=self.data * np.asarray(w)[P.rows], minlength=P.n)

    def tocsr(self):
        import scipy.sparse as sp
        P = self.pattern
        return sp.csr_matrix((self.data, (P.rows, P.cols)), shape=self.shape)

    def toarray(self):
        return self.tocsr().toarray()


def _blocks(J, f, c):
    """``(J_ff, J_fc, J_cf, J_cc)`` of a dense, scipy.sparse or :class:`Triplets` ``J``
    (``J_fc``, ``J_cc`` dense; for Triplets ``J_ff`` is ``("band", l, u, ab)`` when its
    bandwidth is small and ``J_cf`` dense)."""
    import scipy.sparse as sp
    if isinstance(J, Triplets):
        lay = J.pattern.layout(f, c)
        nf, nc, d = f.size, c.size, J.data
        Jfc = np.zeros(nf * nc)
        Jfc[lay["fc_at"]] = d[lay["fc"]]
        Jcf = np.zeros(nc * nf)
        Jcf[lay["cf_at"]] = d[lay["cf"]]
        Jcc = np.zeros(nc * nc)
        Jcc[lay["cc_at"]] = d[lay["cc"]]
        if lay["band"] is not None:
            l, u = lay["band"]
            ab = np.zeros((l + u + 1) * nf)
            ab[lay["ff_ab"]] = d[lay["ff"]]
            Jff = ("band", l, u, ab.reshape(l + u + 1, nf))
        else:
            i, j = lay["ff_ij"]
            Jff = sp.csc_matrix((d[lay["ff"]], (i, j)), shape=(nf, nf))
        return Jff, Jfc.reshape(nf, nc), Jcf.reshape(nc, nf), Jcc.reshape(nc, nc)
    fs, cs = _index(f, J.shape[0]), _index(c, J.shape[0])
    if sp.issparse(J):
        Jr = sp.csr_matrix(J)
        rows_f, rows_c = Jr[fs], Jr[cs]
        Jff = rows_f[:, fs].tocsc()
        Jfc = rows_f[:, cs].toarray()
        Jcf = rows_c[:, fs].tocsr()
        Jcc = rows_c[:, cs].toarray()
        return Jff, Jfc, Jcf, Jcc
    J = np.asarray(J, dtype=float)
    return J[fs][:, fs], J[fs][:, cs], J[cs][:, fs], J[cs][:, cs]


def _band_solver(l, u, ab):
    """``(solve, method)`` for a band matrix in LAPACK band storage ``ab`` (``gtsv`` -- the
    cost floor's own routine -- when it is tridiagonal)."""
    import scipy.linalg as sla
    n = ab.shape[1]
    if l == 1 and u == 1 and n > 1:
        dl, dd, du = ab[2, :-1].copy(), ab[1].copy(), ab[0, 1:].copy()
        gtsv = sla.lapack.dgtsv

        def solve(B):
            _, _, _, x, info = gtsv(dl, dd, du, B)
            if info != 0:
                raise np.linalg.LinAlgError(f"gtsv: the free block is singular (info = {info})")
            return x

        return solve, "tridiagonal LU (LAPACK gtsv)"

    def solve(B):
        return sla.solve_banded((l, u), ab, B, check_finite=False)

    return solve, f"banded LU (bandwidths {l}, {u})"


def _factor(Jff):
    """``(solve, method)`` for the free block, or ``(None, why)`` when it is singular."""
    import scipy.sparse as sp
    import scipy.linalg as sla
    if isinstance(Jff, tuple):
        return _band_solver(*Jff[1:])
    n = Jff.shape[0]
    if sp.issparse(Jff):
        coo = sp.coo_matrix(Jff)
        coo.sum_duplicates()
        off = coo.col - coo.row
        u = int(max(off.max(initial=0), 0))
        l = int(max(-off.min(initial=0), 0))
        if l + u <= _BAND_MAX:
            ab = np.zeros((l + u + 1, n))
            ab[u + coo.row - coo.col, coo.col] = coo.data
            return _band_solver(l, u, ab)
        from scipy.sparse.linalg import splu
        try:
            lu = splu(sp.csc_matrix(Jff))
        except RuntimeError as exc:     # "Factor is exactly singular"
            return None, f"sparse LU failed ({exc})"
        return lu.solve, "sparse LU (splu)"
    A = np.asarray(Jff, dtype=float)
    scale = np.abs(A).max(axis=1)
    if np.any(scale == 0.0):
        return None, "the free block has a zero row"
    A = A / scale[:, None]
    lu, piv, info = sla.lapack.dgetrf(A)
    if info != 0:
        return None, "the free block is singular (LU pivot zero)"
    rcond, _ = sla.lapack.dgecon(lu, float(np.abs(A).sum(axis=0).max()), norm="1")
    if not rcond > 1.0 / checks.SCHUR_MAX_COND:
        return None, (f"the free block is singular (reciprocal condition number {rcond:.3g} "
                      f"after row equilibration, limit {1.0 / checks.SCHUR_MAX_COND:.0e})")

    def solve(B):
        return sla.lu_solve((lu, piv), B / (scale[:, None] if B.ndim == 2 else scale),
                            check_finite=False)

    return solve, "dense LU (row-equilibrated)"


def condense(J, Fz, z, lb, ub):
    """Reduce the MCP linearised at ``z`` to its non-free components (module docstring).

    Parameters
    ----------
    J : (n, n) ndarray or scipy.sparse matrix
        ``F'(z)``.
    Fz, z : (n,) ndarray
        ``F(z)`` and the point of linearisation.
    lb, ub : (n,) ndarray
        Bounds (free components: both infinite).

    Returns
    -------
    Condensed or str
        The reduced problem, or why it does not exist (``J_ff`` singular).
    """
    box = _Box(lb, ub)
    f, c = box.f_idx, box.c_idx
    Jff, Jfc, Jcf, Jcc = _blocks(J, f, c)
    solve, method = _factor(Jff)
    if solve is None:
        return method
    B = np.empty((f.size, c.size + 1))
    B[:, :c.size] = Jfc
    B[:, c.size] = Fz[f]
    with np.errstate(all="ignore"):
        try:
            X = solve(B)
        except (np.linalg.LinAlgError, ValueError) as exc:
            return f"{method} failed ({exc})"
    X = np.asarray(X, dtype=float).reshape(f.size, c.size + 1)
    if not np.all(np.isfinite(X)):
        return f"{method} gave a non-finite solution: the free block is singular"
    W, w0 = X[:, :c.size], X[:, c.size]
    S = Jcc - np.asarray(Jcf @ W).reshape(c.size, c.size)
    q = Fz[c] - np.asarray(Jcf @ w0).reshape(-1) - S @ z[c]
    return Condensed(S, q, lb[c], ub[c], method, np.asarray(z, dtype=float), W, w0, f, c)


# ------------------------------------------------------------------------------------------
# the symmetric positive semidefinite view
# ------------------------------------------------------------------------------------------
def _row_scaling(S, rtol):
    """``(r, why)``: positive ``r`` with ``r_i S_ij = r_j S_ji`` on a spanning forest of the
    off-diagonal non-zeros, or ``(None, why)`` when no positive scaling can exist."""
    n = S.shape[0]
    top = float(np.max(np.abs(S), initial=0.0)) or 1.0
    nz = np.abs(S) > rtol * top
    np.fill_diagonal(nz, False)
    link = nz | nz.T
    r = np.full(n, np.nan)
    for root in range(n):
        if not np.isnan(r[root]):
            continue
        r[root] = 1.0
        stack = [root]
        while stack:
            i = stack.pop()
            for j in np.flatnonzero(link[i]):
                if not (nz[i, j] and nz[j, i]):
                    return None, (f"S[{i}, {j}] = {S[i, j]:.6g} but S[{j}, {i}] = "
                                  f"{S[j, i]:.6g}: one is zero, so no positive row scaling "
                                  "makes S symmetric")
                ratio = S[i, j] / S[j, i]
                if not ratio > 0.0:
                    return None, (f"S[{i}, {j}] = {S[i, j]:.6g} and S[{j}, {i}] = "
                                  f"{S[j, i]:.6g} have opposite signs, so no positive row "
                                  "scaling makes S symmetric")
                if np.isnan(r[j]):
                    r[j] = r[i] * ratio
                    stack.append(j)
    return r / np.max(r), ""


def _multipliers(S, lb, ub):
    """``{j: i*}`` for the multiplier columns of ``S`` (module docstring, step 2)."""
    n = S.shape[0]
    top = float(np.max(np.abs(S), initial=0.0)) or 1.0
    nz = np.abs(S) > checks.STRUCTURE_RTOL * top
    cand = [j for j in range(n) if lb[j] == 0.0 and np.isposinf(ub[j]) and not nz[j, j]]
    out = {}
    for j in cand:
        rows = [i for i in np.flatnonzero(nz[:, j]) if i != j]
        if len(rows) != 1 or rows[0] in cand:
            continue
        i = rows[0]
        if S[i, j] * S[j, i] < 0.0 and not any(nz[j, k] for k in cand):
            out[j] = i
    return out


def _split_pairs(S, lb, keep):
    """Pairs ``(i, k)`` of components of ``keep`` whose columns of ``S`` are negatives of
    each other (only ``x_i - x_k`` enters the map) and that have finite lower bounds."""
    pairs = []
    cols = [i for i in keep if np.isfinite(lb[i])]
    for a, i in enumerate(cols):
        ni = float(np.max(np.abs(S[:, i]), initial=0.0))
        if ni == 0.0:
            continue
        for k in cols[a + 1:]:
            if np.max(np.abs(S[:, i] + S[:, k])) <= 1e-14 * ni:
                pairs.append((i, k))
    return pairs


@dataclass(frozen=True)
class PSDView:
    """A convex QP whose answer lifts to a candidate solution of a box LinearMCP.

    Attributes
    ----------
    qp : QP
        ``min 1/2 x'Px + q'x`` over the primal components, with their bounds and the rows of
        the multiplier components.
    primal : ndarray of int
        Components of the LinearMCP that are the QP's variables.
    multipliers : dict
        ``{j: i*}``: components lifted from the QP dual.
    r : ndarray
        The positive row scaling of the primal rows.
    note : str
        What was done (row scaling, symmetrisation, multiplier rows).
    """

    qp: QP
    primal: np.ndarray
    multipliers: dict
    r: np.ndarray
    note: str
    _S: np.ndarray
    _lb: np.ndarray
    _pairs: tuple
    _mult_rows: tuple

    def lift(self, x, y) -> np.ndarray:
        """The LinearMCP's vector from the QP's primal ``x`` and dual ``y``."""
        S = self._S
        out = np.zeros(S.shape[0])
        out[self.primal] = x
        for (j, i), row in zip(self.multipliers.items(), self._mult_rows):
            k = int(np.flatnonzero(self.primal == i)[0])
            out[j] = max(0.0, float(y[row]) * S[j, i] / (self.r[k] * S[i, j]))
        for i, k in self._pairs:
            t = min(out[i] - self._lb[i], out[k] - self._lb[k])
            if t > 0.0:
                out[i] -= t
                out[k] -= t
        return out


def psd_view(S, q, lb, ub, symmetry_tol: float = checks.STRUCTURE_RTOL) -> PSDView:
    """The convex QP of the box LinearMCP ``lb <= x <= ub ⊥ S x + q`` (module docstring,
    "Symmetric positive semidefinite view").

    Raises
    ------
    UnsupportedProblem
        When no positive row scaling makes the (primal block of) ``S`` symmetric within
        ``symmetry_tol``, or when it is indefinite; the message says which entries.
    """
    S = np.asarray(S, dtype=float)
    n = S.shape[0]
    rtol = checks.STRUCTURE_RTOL
    mult = {}
    r, why = _row_scaling(S, rtol)
    if r is None or checks.asymmetry(r[:, None] * S) > max(rtol, symmetry_tol):
        found = _multipliers(S, lb, ub)
        if found:
            mult = found
    primal = np.array([i for i in range(n) if i not in mult], dtype=int)
    Spp = S[np.ix_(primal, primal)]
    notes = []
    if mult:
        r, why = _row_scaling(Spp, rtol)
        notes.append(f"multiplier rows {sorted(mult)}")
    if r is None:
        if checks.asymmetry(Spp) <= symmetry_tol:
            r = np.ones(primal.size)
        else:
            raise UnsupportedProblem(
                f"the reduced linearised problem has no symmetric positive semidefinite view: "
                f"{why} (S = {np.array2string(S, precision=4)})")
    A = r[:, None] * Spp
    asym = checks.asymmetry(A)
    if asym > rtol:
        if asym > symmetry_tol:
            raise UnsupportedProblem(
                f"the reduced linearised problem has no symmetric positive semidefinite view: "
                f"after the row scaling r = {np.array2string(r, precision=4)}, "
                f"max|RS - (RS)'|/max|RS| = {asym:.3g} > symmetry_tol = {symmetry_tol:.3g}")
        notes.append(f"symmetrised (asymmetry {asym:.2g})")
    P = 0.5 * (A + A.T)
    if not checks.is_monotone(P):
        lam = checks.lambda_min_sym(P)
        raise UnsupportedProblem(
            f"the reduced linearised problem is symmetric after row scaling but indefinite "
            f"(smallest eigenvalue {lam:.3g} relative to max|P|), so it is no convex QP "
            f"(P = {np.array2string(P, precision=4)})")
    if not np.all(r == 1.0):
        notes.insert(0, f"row scaling {np.array2string(r, precision=4)}")
    rows, lo, hi = [], [], []
    for k, i in enumerate(primal):
        if np.isfinite(lb[i]) or np.isfinite(ub[i]):
            e = np.zeros(primal.size)
            e[k] = 1.0
            rows.append(e), lo.append(lb[i]), hi.append(ub[i])
    mult_rows = []
    for j in mult:
        mult_rows.append(len(rows))
        rows.append(S[j, primal]), lo.append(-q[j]), hi.append(np.inf)
    A_rows = np.array(rows) if rows else None
    qp = QP(P, r * q[primal], A_rows, np.array(lo) if rows else None,
            np.array(hi) if rows else None)
    pairs = tuple(_split_pairs(S, lb, list(primal)))
    return PSDView(qp, primal, mult, r, "; ".join(notes) or "symmetric as posed",
                   S, np.asarray(lb, dtype=float), pairs, tuple(mult_rows))


def _active_set_point(S, q, lo, hi, at_lo, at_hi):
    """The point with the components of ``at_lo``/``at_hi`` on their bounds and the others
    solving their rows of ``S x + q = 0`` (one small dense solve), or ``None``."""
    x = np.where(at_lo, lo, np.where(at_hi, hi, 0.0))
    inner = ~(at_lo | at_hi)
    if inner.any():
        S = np.asarray(S, dtype=float)
        rhs = -(q[inner] + S[np.ix_(inner, ~inner)] @ x[~inner])
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                x[inner] = np.linalg.solve(S[np.ix_(inner, inner)], rhs)
        except np.linalg.LinAlgError:
            return None
    return x if np.all(np.isfinite(x)) else None


def _polished(lin, S, q, lo, hi, xc):
    """The inner answer ``xc`` sharpened on its own active set (each component on a bound where
    it is nearer the bound than its row is to zero, as the natural map decides), when that
    lowers the reduced problem's scaled residual; else ``None``. An ADMM answer that is exact
    to ``1e-10`` on a degenerate pair (both the rate and its row zero at a steady state) would
    otherwise limit the outer residual to about that."""
    import scipy.sparse as sp
    if sp.issparse(S) or xc.size > checks.SMALL:
        return None
    before = lin.residuals(xc).scaled
    if not before > 1e-14:
        return None
    w = np.asarray(S, dtype=float) @ xc + q
    at_lo = np.isfinite(lo) & (xc - lo <= w)
    at_hi = np.isfinite(hi) & (hi - xc <= -w) & ~at_lo
    x = _active_set_point(S, q, lo, hi, at_lo, at_hi)
    if x is None or not lin.residuals(x).scaled < before:
        return None
    return x


def _nearer_solution(lin, S, q, lo, hi, zc, xc, tol):
    """The Newton point of the active set of ``zc`` when it solves the reduced linearised
    problem ``lin`` (the core's verdict at ``tol``) and is nearer ``zc`` than the inner
    solver's answer ``xc`` (``None``: the inner solver failed); else ``None`` (module
    docstring, "the solution nearest x_k")."""
    import scipy.sparse as sp
    if sp.issparse(S) or zc.size > checks.SMALL:
        return None
    at_lo, at_hi = zc <= lo, zc >= hi
    if xc is not None and np.array_equal(at_lo, xc <= lo) and np.array_equal(at_hi, xc >= hi):
        return None              # the same active set: the same Newton point
    x = _active_set_point(S, q, lo, hi, at_lo, at_hi)
    if x is None or (xc is not None and not np.linalg.norm(x - zc) < np.linalg.norm(xc - zc)):
        return None
    from ..verdict import judge
    return x if judge(lin, Solution(x, Status.SOLVED), tol, "the active set").status.ok \
        else None


def _jacobian_buffer(FJ_fun, n: int, n_p: int):
    """CasADi's evaluation buffer of ``FJ_fun(z, p) -> (F, J)`` bound to numpy arrays
    (``Function.buffer``): ``(buffer, evaluate, z, p, J non-zeros, Pattern)``. The buffer
    holds views of the arrays, so they are kept together (in the session's store)."""
    spJ = FJ_fun.sparsity_out(1)
    colind, row = spJ.get_ccs()
    cols = np.repeat(np.arange(n), np.diff(np.asarray(colind)))
    pattern = Pattern(n, row, cols)
    zb, pb = np.zeros(n), np.zeros(max(n_p, 1))
    Fo, Jo = np.zeros(n), np.zeros(spJ.nnz())
    buf, ev = FJ_fun.buffer()
    buf.set_arg(0, memoryview(zb))
    buf.set_arg(1, memoryview(pb[:n_p]) if n_p else memoryview(pb[:0]))
    buf.set_res(0, memoryview(Fo))
    buf.set_res(1, memoryview(Jo))
    return buf, ev, zb, pb[:n_p], Jo, pattern, Fo


# ------------------------------------------------------------------------------------------
# the solver
# ------------------------------------------------------------------------------------------
def _rmatvec(J, w):
    """``J' w`` for a dense, scipy.sparse or :class:`Triplets` ``J``."""
    if isinstance(J, Triplets):
        return J.rmatvec(w)
    return np.asarray(J.T @ w).reshape(-1)


def _is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def _is_real(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(
        v, (bool, np.bool_)) and math.isfinite(float(v))


@dataclass(frozen=True)
class Josephy(Solver):
    """Josephy--Newton: a linearised MCP per iteration, solved by an inner solver, globalised
    by a line search on a merit function (see the module docstring).

    Parameters
    ----------
    tol : float
        The verdict tolerance: stop (solved) when the problem's scaled natural-map residual,
        the verdict's number, is at most ``tol`` (default ``1e-9``).
    inner : str
        Registered name of the solver of the linearised MCPs: ``"lemke"`` (default: exact,
        takes any matrix Lemke handles), ``"enumeration"`` (exact, small problems),
        ``"osqp"``, ``"cvxpy"`` (through the symmetric PSD view; refused where it does not
        exist), or a plugin that takes a LinearMCP or a QP.
    inner_options : dict or tuple of (name, value)
        Settings of the inner solver (its dataclass fields); they override
        :data:`INNER_DEFAULTS` (osqp: ``eps_abs = eps_rel = 1e-10``, ``polish = True``).
    merit : {"fb", "min"}
        Merit function of the line search: Fischer--Burmeister (Billups' box extension) or the
        natural map.
    max_iter : int
        Maximum Josephy iterations (per start).
    sigma : float
        Armijo constant, in (0, 1).
    beta : float
        Backtracking factor, in (0, 1).
    max_backtracks : int
        Backtracking steps before a direction is given up.
    rho, p : float
        Descent test of the Josephy direction: ``∇psi . d <= -rho ||d||^p`` (``rho > 0``,
        ``p > 1``).
    watchdog : int
        Full Newton steps allowed after the last checkpoint without sufficient decrease of the
        merit (0: a monotone line search on every step).
    condense : {"auto", "always", "never"}
        Eliminate the free rows before the inner solve: ``"auto"`` when the free block is
        invertible, ``"always"`` (a singular free block is then a failure), ``"never"``.
    psd_view : {"auto", "always", "never"}
        Hand the inner solver the symmetric PSD view of the reduced problem (a QP):
        ``"auto"`` for osqp and cvxpy.
    symmetry_tol : float
        Largest asymmetry ``max|RS - (RS)'|/max|RS|`` removed by symmetrising for a PSD inner
        solver (default ``1e-10``, the structural tolerance: no symmetrisation of a genuinely
        nonsymmetric linearisation).
    jacobian : {"auto", "casadi", "given"}
        Source of ``F'``: ``"auto"`` takes a linear problem's matrix, then ``mcp.jac``, then
        CasADi AD.
    use_restarts : bool
        After a failure from the start, try the problem's :meth:`~lcp_basal.problems.MCP.restarts`.
    """

    name = "josephy"
    accepts = (MCP, LCP, MLCP, QP)
    inner: str = "lemke"
    inner_options: tuple = ()
    merit: str = "fb"
    max_iter: int = 50
    sigma: float = 1e-4
    beta: float = 0.5
    max_backtracks: int = 30
    rho: float = 1e-12
    p: float = 2.1
    watchdog: int = 5
    condense: str = "auto"
    psd_view: str = "auto"
    symmetry_tol: float = checks.STRUCTURE_RTOL
    jacobian: str = "auto"
    use_restarts: bool = True

    def __post_init__(self):
        super().__post_init__()
        from .. import registry
        choices = {"merit": ("fb", "min"), "condense": ("auto", "always", "never"),
                   "psd_view": ("auto", "always", "never"),
                   "jacobian": ("auto", "casadi", "given")}
        for k, allowed in choices.items():
            if getattr(self, k) not in allowed:
                raise SettingError(f"Josephy.{k} = {getattr(self, k)!r}; choose one of "
                                   f"{list(allowed)}")
        for k, least in (("max_iter", 1), ("max_backtracks", 1), ("watchdog", 0)):
            v = getattr(self, k)
            if not (_is_int(v) and v >= least):
                raise SettingError(f"Josephy.{k} = {v!r} must be an integer >= {least}")
        for k in ("sigma", "beta"):
            v = getattr(self, k)
            if not (_is_real(v) and 0.0 < v < 1.0):
                raise SettingError(f"Josephy.{k} = {v!r} must be a number in (0, 1)")
        if not (_is_real(self.rho) and self.rho > 0 and _is_real(self.p) and self.p > 1):
            raise SettingError(f"Josephy needs rho > 0 and p > 1 (the descent test "
                               f"grad psi . d <= -rho ||d||^p), got rho = {self.rho!r}, "
                               f"p = {self.p!r}")
        if not (_is_real(self.symmetry_tol) and 0.0 <= self.symmetry_tol < 1.0):
            raise SettingError(f"Josephy.symmetry_tol = {self.symmetry_tol!r} must be a number "
                               "in [0, 1) (relative asymmetry that may be symmetrised away)")
        if not isinstance(self.use_restarts, (bool, np.bool_)):
            raise SettingError(f"Josephy.use_restarts = {self.use_restarts!r} must be True or "
                               "False")
        opts = option_pairs(self.inner_options, "Josephy.inner_options",
                            "of the inner solver's settings")
        if not all(isinstance(k, str) for k, _ in opts):
            raise SettingError(f"Josephy.inner_options = {self.inner_options!r}: every name "
                               "must be a string (a field of the inner solver)")
        object.__setattr__(self, "inner_options", opts)
        if not isinstance(self.inner, str) or not self.inner:
            raise SettingError(f"Josephy.inner = {self.inner!r} must be the registered name of "
                               "a solver (lemke, enumeration, osqp, cvxpy, ...)")
        if self.inner == self.name:
            raise SettingError("Josephy.inner = 'josephy': the linearised problems need a "
                               "solver of linear problems (lemke, enumeration, osqp, cvxpy)")
        names = registry.available(registry.SOLVER_GROUP)
        if self.inner not in names:
            raise SettingError(f"Josephy.inner = {self.inner!r} is not a registered solver; "
                               f"registered ones are {list(names)}")
        try:
            inner = self.inner_solver()
        except SettingError as exc:
            raise SettingError(f"Josephy.inner_options for {self.inner!r}: {exc}") from None
        except PluginError as exc:
            raise SettingError(f"Josephy.inner = {self.inner!r}: {exc}") from None
        except TypeError as exc:
            raise SettingError(f"Josephy.inner_options = {dict(opts)!r} are not settings of "
                               f"solver {self.inner!r} ({exc})") from None
        if not any(issubclass(c, (LinearMCP, QP)) or issubclass(LinearMCP, c)
                   for c in inner.accepts):
            raise SettingError(f"Josephy.inner = {self.inner!r} accepts "
                               f"{[c.__name__ for c in inner.accepts]}, neither a LinearMCP nor "
                               "a QP, so it cannot solve the linearised problems")

    # ---------------------------------------------------------------------------------------
    def inner_settings(self) -> dict:
        """The inner solver's settings: :data:`INNER_DEFAULTS` overridden by ``inner_options``."""
        return {**dict(INNER_DEFAULTS.get(self.inner, {})), **dict(self.inner_options)}

    def inner_solver(self) -> Solver:
        """The inner solver (a new instance from the registry)."""
        from .. import registry
        return registry.solver(self.inner, **self.inner_settings())

    def _needs_psd(self, inner) -> bool:
        if self.psd_view != "auto":
            return self.psd_view == "always"
        takes_linear = any(issubclass(LinearMCP, c) for c in inner.accepts)
        return self.inner in _PSD_INNER or not takes_linear

    def _inner(self, session):
        """The inner solver and its session, kept in this session's store."""
        entry = session.store.get("josephy")
        if entry is None:
            inner = self.inner_solver()
            entry = {"solver": inner, "session": inner.prepare(),
                     "psd": self._needs_psd(inner)}
            session.store["josephy"] = entry
        return entry

    def _maps(self, mcp: MCP, store: dict):
        """``(J, source)``: a callable for ``F'`` and its name."""
        src = self.jacobian
        if isinstance(mcp, LinearMCP):
            return mcp.jac, "matrix"
        if src == "auto":
            src = "given" if mcp.jac is not None else "casadi"
        if src == "given":
            if mcp.jac is None:
                raise UnsupportedProblem("Josephy(jacobian='given') needs an MCP with a jac=")
            return mcp.jac, "given"
        from .casadi_newton import _check_trace, _traced
        F_fun, FJ_fun, p, entry = _traced(mcp, store)
        if not entry["checked"]:
            def F_traced(z):
                return np.asarray(F_fun(z, p)).reshape(-1)
            _check_trace(mcp, F_traced, mcp.start())
            entry["checked"] = True
        fast = entry.get("josephy_buffer")
        if fast is None:
            fast = entry["josephy_buffer"] = _jacobian_buffer(FJ_fun, mcp.n, p.size)
        _, ev, zb, pb, Jo, pattern, _ = fast

        def J(z, fast=fast):
            # CasADi writes F and the Jacobian's non-zeros straight into numpy buffers; the
            # closure keeps the buffer object (``fast[0]``) alive with the arrays it points to
            zb[:] = z
            pb[:] = p
            ev()
            return Triplets(Jo.copy(), pattern)

        return J, "casadi AD"

    def _start(self, problem, mcp, warm_start):
        """The starting point (:func:`lcp_basal.solvers.base.starting_point`)."""
        return starting_point(problem, mcp, warm_start)

    # ---------------------------------------------------------------------------------------
    def _newton_point(self, J, Fz, z, box, entry, counts, sc):
        """The Josephy point ``x̂`` (or ``None`` when the linearised MCP was not solved) and a
        note; raises :class:`_Refusal` when the inner solver cannot take the problem.

        The inner solver gets the (reduced) linearised problem in the verdict's scales ``sc``
        at ``z`` (variables ``x/σ``, rows ``/s``: an equivalent problem), so that its own
        tolerance, relative to each row's terms, measures what the verdict measures."""
        import scipy.sparse as sp
        inner, inner_session, psd = entry["solver"], entry["session"], entry["psd"]
        lb, ub = box.lb, box.ub
        red = None
        if self.condense != "never" and box.f_idx.size:
            red = condense(J, Fz, z, lb, ub)
            if isinstance(red, str):
                if self.condense == "always":
                    raise _Refusal(f"condense='always' but {red}")
                red = None
        if red is not None:
            counts["condensed"] += 1
            counts["factorisation"] = red.method
            if red.S.shape[0] == 0:
                return red.lift(np.zeros(0)), "equations only"
            S, q, lo, hi, zc = red.S, red.q, red.lb, red.ub, z[box.c_idx]
            sv, sm = sc[0][box.c_idx], sc[1][box.c_idx]
        else:
            if isinstance(J, Triplets):
                J = J.tocsr()
            S = J.toarray() if sp.issparse(J) and (psd or J.shape[0] <= checks.SMALL) else J
            q = Fz - J @ z
            lo, hi, zc = lb, ub, z
            sv, sm = sc
        # the verdict's scales: x = sv x~, rows divided by sm
        if sp.issparse(S):
            S = (sp.diags(1.0 / sm) @ S @ sp.diags(sv)).tocsr()
        else:
            S = np.asarray(S, dtype=float) * (sv[None, :] / sm[:, None])
        q, lo, hi, zc = q / sm, lo / sv, hi / sv, zc / sv
        lin = LinearMCP(S, q, lo, hi, x0=zc)
        from ..verdict import judge
        if psd:
            try:
                view = psd_view(checks.dense(S), q, lo, hi, self.symmetry_tol)
            except UnsupportedProblem as exc:
                raise _Refusal(str(exc)) from None
            sol = self._inner_solve(inner, view.qp, zc[view.primal], inner_session, counts)
            y = sol.info.get("y")
            xc = None if y is None or not np.all(np.isfinite(sol.z)) else \
                view.lift(sol.z, np.where(np.isfinite(y), y, 0.0))
            if sol.status.ok:
                check = judge(lin, Solution(xc, Status.SOLVED), inner.tol, "the QP view")
                if not check.status.ok:
                    raise _Refusal(f"the QP view of the linearised problem ({view.note}) is not "
                                   f"equivalent at this iterate: {check.message}")
        else:
            sol = self._inner_solve(inner, lin, zc, inner_session, counts)
            xc = sol.z if np.all(np.isfinite(sol.z)) else None
        # an active-set point (a small exact solve) must solve the reduced problem far more
        # accurately than the outer tolerance, whatever the inner solver's own (1e-6 for osqp)
        exact = min(inner.tol, 1e-3 * self.tol)
        if not sol.status.ok:
            # a failed inner solve: its answer sharpened on its own active set, else the active
            # set of x_k, when the core's verdict accepts it on the reduced problem
            cand = None if xc is None else _polished(lin, S, q, lo, hi,
                                                     np.clip(np.asarray(xc, float), lo, hi))
            if cand is not None and judge(lin, Solution(cand, Status.SOLVED), exact,
                                          "the active set").status.ok:
                counts["polished"] += 1
            else:
                cand = _nearer_solution(lin, S, q, lo, hi, zc, None, exact)
                if cand is None:
                    return None, f"inner {inner.name}: {sol.status.value} ({sol.message})"
                counts["nearer"] += 1
            xc = cand
        else:
            xc = np.clip(np.asarray(xc, dtype=float).reshape(-1), lo, hi)
            sharp = _polished(lin, S, q, lo, hi, xc)
            if sharp is not None:
                counts["polished"] += 1
                xc = sharp
        near = _nearer_solution(lin, S, q, lo, hi, zc, xc, exact)
        if near is not None:
            counts["nearer"] += 1
            xc = near
        xc = xc * sv
        return (red.lift(xc) if red is not None else xc), ""

    @staticmethod
    def _inner_solve(inner, problem, z0, inner_session, counts):
        counts["inner_solves"] += 1
        try:
            sol = inner.solve(problem, WarmStart(np.asarray(z0, dtype=float)), inner_session)
        except UnsupportedProblem as exc:
            raise _Refusal(f"inner {inner.name} refused the linearised problem: {exc}") \
                from None
        counts["inner_iterations"] += int(sol.iterations)
        return sol

    def _solve(self, problem, warm_start, session) -> Solution:
        t0 = time.perf_counter()
        view = mcp_view(problem)
        mcp = view.problem
        Jac, jac_source = self._maps(mcp, session.store)
        entry = self._inner(session)
        box = _Box(mcp.lb, mcp.ub)
        z = self._start(problem, mcp, warm_start)
        t1 = time.perf_counter()
        counts = {"newton": 0, "gradient": 0, "full_steps": 0, "evaluations": 0,
                  "inner_solves": 0, "inner_iterations": 0, "condensed": 0,
                  "nearer": 0, "polished": 0, "factorisation": None, "fallbacks": []}
        history: list = []

        def scales(x, Fx):
            """The verdict's variable and map scales at ``x`` (ones when it has none)."""
            sv, sm = mcp.verdict_scales(x, Fx)
            sv = np.ones(x.size) if sv is None else np.broadcast_to(sv, x.shape).astype(float)
            sm = np.ones(x.size) if sm is None else np.broadcast_to(sm, x.shape).astype(float)
            return sv, sm

        def merit(x, Fx, sc):
            """``(Phi, Da, Db, psi)`` of the problem in the scales ``sc``: ``Phi(x/sv, F/sm)``
            with ``Da, Db`` already divided by ``sv``, ``sm`` (the chain rule)."""
            if not np.all(np.isfinite(Fx)):
                return None, None, None, math.inf
            sv, sm = sc
            with np.errstate(all="ignore"):
                Phi, Da, Db = box.phi(self.merit, x / sv, Fx / sm, box.lb / sv, box.ub / sv)
            psi = 0.5 * float(Phi @ Phi)
            return Phi, Da / sv, Db / sm, psi if math.isfinite(psi) else math.inf

        def F(x):
            with np.errstate(all="ignore"):
                Fx = np.asarray(mcp.F(x), dtype=float).reshape(-1)
            counts["evaluations"] += 1
            return Fx

        def run(z):
            """Josephy iterations from ``z``: ``(z, psi, status, message, iterations,
            refused)``.

            The merit of an iteration is ``psi`` in the verdict's scales at its iterate, frozen
            for its line search; the watchdog's test compares a point with its checkpoint in
            the checkpoint's scales."""
            Fz = F(z)
            status, message, it, refused = Status.MAX_ITERATIONS, "", 0, False
            check = None      # the watchdog's checkpoint: (z, Fz, scales, psi, slope, res)
            relaxed = 0       # full steps since the checkpoint
            watch = self.watchdog
            psi = math.inf
            for it in range(self.max_iter + 1):
                if not np.all(np.isfinite(Fz)):
                    if check is not None and relaxed:
                        z, Fz = check[0], check[1]
                        relaxed, watch = 0, 0
                        continue
                    status, message = Status.FAILED, "F is not finite at the iterate"
                    break
                res = mcp.verdict_residuals(z, Fz).scaled
                history.append(res)
                if res <= self.tol:
                    status, message = Status.SOLVED, f"scaled residual {res:.3g} <= tol"
                    break
                if relaxed and check is not None:
                    if merit(z, Fz, check[2])[-1] <= check[3] + self.sigma * check[4]:
                        relaxed = 0
                    elif relaxed >= watch:
                        z, Fz, res = check[0], check[1], check[5]
                        relaxed, watch = 0, 0
                sc = scales(z, Fz)
                Phi, Da, Db, psi = merit(z, Fz, sc)
                if it == self.max_iter:
                    message = f"{it} iterations, scaled residual {res:.3g} > tol"
                    break
                J = Jac(z)
                g = Da * Phi + _rmatvec(J, Db * Phi)
                try:
                    xhat, why = self._newton_point(J, Fz, z, box, entry, counts, sc)
                except _Refusal as exc:
                    status, refused = Status.FAILED, True
                    message = f"josephy[{self.inner}] at iteration {it}: {exc}"
                    break

                def trial(x, sc=sc):
                    Fx = F(x)
                    return Fx, merit(x, Fx, sc)[-1]

                accepted = False
                if xhat is not None:
                    d = xhat - z
                    slope = float(g @ d)
                    # the descent test in the verdict's variables (d / sv), as the merit is
                    if not slope <= -self.rho * float(np.linalg.norm(d / sc[0])) ** self.p:
                        why = f"not a descent direction (grad psi . d = {slope:.3g})"
                        # at round-off level the slope is noise: take a Newton point that the
                        # verdict accepts all the same
                        Fx = F(xhat)
                        if np.all(np.isfinite(Fx)) and \
                                mcp.verdict_residuals(xhat, Fx).scaled <= self.tol:
                            z, Fz, relaxed = xhat, Fx, 0
                            counts["newton"] += 1
                            accepted = True
                    elif watch:
                        if relaxed == 0:
                            check = (z, Fz, sc, psi, slope, res)
                        z = xhat
                        Fz = F(z)
                        relaxed += 1
                        counts["newton"] += 1
                        counts["full_steps"] += 1
                        accepted = True
                    else:
                        step = self._armijo(z, d, psi, slope, trial)
                        if step is not None:
                            z, Fz = step
                            counts["newton"] += 1
                            accepted = True
                        else:
                            why = "the line search along the Josephy direction failed"
                if not accepted:
                    if relaxed and check is not None:
                        z, Fz = check[0], check[1]   # stuck during a watch: to the checkpoint
                        relaxed, watch = 0, 0
                        continue
                    counts["fallbacks"].append((it, why))
                    step = self._projected_gradient(z, g, sc[0], psi, box, trial)
                    if step is None:
                        status = Status.FAILED
                        message = (f"iteration {it}: {why}, and the projected-gradient "
                                   f"fallback found no decrease (scaled residual {res:.3g}): "
                                   "a stationary point of the merit function")
                        break
                    z, Fz = step
                    counts["gradient"] += 1
            if status is not Status.SOLVED and relaxed and check is not None \
                    and check[5] < history[-1]:
                z, Fz, psi = check[0], check[1], check[3]    # report the better point
            return z, psi, status, message, it, refused

        z, psi, status, message, it, refused = run(z)
        restarts = 0
        if status is not Status.SOLVED and self.use_restarts and mcp is problem \
                and not refused:
            for z_alt in problem.restarts():
                restarts += 1
                z2, psi2, status2, message2, it2, _ = run(
                    np.clip(np.asarray(z_alt, dtype=float).reshape(-1), mcp.lb, mcp.ub))
                it += it2
                if status2 is Status.SOLVED:
                    z, psi, status = z2, psi2, status2
                    message = (f"{message2} (from the problem's alternative start {restarts}, "
                               f"after: {message})")
                    break
        zz, info = view.lift(z)
        if isinstance(problem, QP) and status is Status.SOLVED:
            zz, info["y"] = problem.polish(zz, info["y"])
        info.update(history=tuple(history), merit=self.merit, jacobian=jac_source,
                    merit_value=psi, restarts=restarts, inner=self.inner,
                    **{k: (tuple(v) if isinstance(v, list) else v) for k, v in counts.items()})
        return Solution(z=zz, status=status, message=message, iterations=it,
                        setup_time=t1 - t0, solve_time=time.perf_counter() - t1, info=info)

    def _armijo(self, z, d, psi, slope, trial):
        """The first ``z + t d``, ``t = 1, beta, ...``, with Armijo's decrease: ``(z, F)``."""
        t = 1.0
        for _ in range(self.max_backtracks):
            zt = z + t * d
            Ft, psi_t = trial(zt)
            if psi_t <= psi + self.sigma * t * slope:
                return zt, Ft
            t *= self.beta
        return None

    def _projected_gradient(self, z, g, sv, psi, box, trial):
        """Armijo along the projection arc ``Π(z - t sv^2 g)`` (Bertsekas 1976): the steepest
        descent of ``psi`` in the verdict's variables ``z / sv``; ``(z, F)``."""
        step = sv * sv * g
        if not np.all(np.isfinite(step)) or not np.any(step != 0.0):
            return None
        t = 1.0
        for _ in range(self.max_backtracks):
            zt = np.clip(z - t * step, box.lb, box.ub)
            Ft, psi_t = trial(zt)
            if psi_t <= psi + self.sigma * float(g @ (zt - z)) and np.any(zt != z):
                return zt, Ft
            t *= self.beta
        return None
