r"""The core's residuals of a dense linear box MCP in one pass, compiled when numba is there.

:func:`linear_residuals` computes, for ``lb <= z <= ub ⊥ F(z) = M z + q`` with a dense ``M``,
exactly the :class:`~lcp_basal.problems.residuals.Residuals` that
:func:`~lcp_basal.problems.residuals.box_residuals` computes with the linear problems' verdict
scales :func:`~lcp_basal.problems.residuals.linear_scales` (``sigma_i = s_i = max(1, |q_i|,
(|M| |z|)_i)``, no round-off allowance) -- the definitions are those of
:mod:`lcp_basal.problems.residuals`; this is the same arithmetic in one loop over the rows, so
that the verdict on a small problem costs a microsecond instead of the ~50 us of thirty numpy
calls (measured on a 2 x 2 LCP; at n = 300 the two cost the same, the matrix-vector product).

``F_i`` is summed in a fixed order (``j = 0..n-1``, skipping ``z_j = 0``: a solution of a
complementarity problem has many, and a zero term can change ``F_i`` only in the sign of a zero,
which every residual reads through ``abs``) where numpy's ``M @ z`` calls BLAS, so the two
paths agree to the round-off of that sum (``tests/test_residual_kernel.py``). ``z`` or ``F`` not
finite gives every residual ``inf``, as ``box_residuals`` does.
"""

from __future__ import annotations

import math

import numpy as np

from .. import _compiled
from .residuals import Residuals, box_residuals, linear_scales

__all__ = ["linear_residuals", "KERNEL"]


def _kernel(M, q, z, lb, ub):
    """``(natural, feasibility, complementarity, equations, scaled)`` (see the module
    docstring); ``M`` (n, n) of any layout, the vectors contiguous. Empty ``lb`` and ``ub`` mean
    an LCP (``0 <= z``, no upper bound), so that an LCP is judged without building its bound
    vectors."""
    n = q.shape[0]
    inf = math.inf
    lcp = lb.shape[0] == 0
    for j in range(n):
        if not math.isfinite(z[j]):
            return inf, inf, inf, inf, inf
    nat = 0.0
    feas = 0.0
    comp = 0.0
    eqs = 0.0
    scaled = 0.0
    for i in range(n):
        F = 0.0
        size = 0.0
        for j in range(n):
            zj = z[j]
            if zj != 0.0:   # (a zero term changes F only in the sign of a zero, read by abs)
                m = M[i, j]
                F += m * zj
                size += abs(m) * abs(zj)
        F += q[i]
        if not math.isfinite(F):
            return inf, inf, inf, inf, inf
        zi = z[i]
        lo = 0.0 if lcp else lb[i]
        hi = inf if lcp else ub[i]
        s = max(1.0, abs(q[i]), size)
        r = abs(zi - min(max(zi - F, lo), hi))
        if r > nat:
            nat = r
        r = max(lo - zi, zi - hi, 0.0)
        if r > feas:
            feas = r
        lo_finite, hi_finite = math.isfinite(lo), math.isfinite(hi)
        if lo_finite:
            r = abs((zi - lo) * max(F, 0.0))
            if r > comp:
                comp = r
        if hi_finite:
            r = abs((hi - zi) * min(F, 0.0))
            if r > comp:
                comp = r
        if not lo_finite and not hi_finite:
            r = abs(F)
            if r > eqs:
                eqs = r
        zt = zi / s
        r = abs(zt - min(max(zt - F / s, lo / s), hi / s))
        if r > scaled:
            scaled = r
    return nat, feas, comp, eqs, (scaled if math.isfinite(scaled) else inf)


def _warmup(fn):
    fn(np.eye(2), np.array([-1.0, 1.0]), np.array([1.0, 0.0]), np.zeros(2), np.full(2, np.inf))
    fn(np.eye(2), np.array([-1.0, 1.0]), np.array([1.0, 0.0]), _NONE, _NONE)


#: The empty bound vector that stands for an LCP's bounds ``[0, inf)`` (it has no entries to
#: change; not flagged read-only, which numba would type as another array type).
_NONE = np.zeros(0)

#: The compiled residual (a code cache: it holds no problem; see :mod:`lcp_basal._compiled`).
KERNEL = _compiled.Kernel(
    "the linear residual kernel", _kernel,
    "UniTuple(float64, 5)(float64[:, :], float64[::1], float64[::1], float64[::1], "
    "float64[::1])", _warmup, options=_compiled.JIT_NO_ALLOC, owner="the verdict")


def linear_residuals(M, q, z, lb=None, ub=None, kernel: str = "auto"):
    """The verdict's :class:`~lcp_basal.problems.residuals.Residuals` of ``z`` for the dense
    linear box MCP ``lb <= z <= ub ⊥ M z + q`` (see the module docstring).

    Parameters
    ----------
    M : (n, n) ndarray of float
    q, z : (n,) ndarray of float
    lb, ub : (n,) ndarray of float, or None
        The bounds; both None: an LCP (``lb = 0``, ``ub = inf``).
    kernel : {"auto", "numba", "python"}
        ``"numba"``: the compiled loop; ``"python"``: numpy's whole-array form of the same
        definition (:func:`~lcp_basal.problems.residuals.box_residuals`; the loop itself is
        never interpreted, it would cost n^2 Python steps); ``"auto"``: compiled when numba
        imports.
    """
    fn, name = KERNEL.get(kernel)
    if name == "python":
        if lb is None:
            lb, ub = np.zeros(q.size), np.full(q.size, np.inf)
        # without numba the loop would be slow (n^2 interpreted steps): numpy's whole-array
        # form of the same definition
        with np.errstate(over="ignore", invalid="ignore"):   # an overflow is judged inf
            Fz = M @ z + q
            sc = linear_scales(M, q, z)
        return box_residuals(z, Fz, lb, ub, sc, sc)
    c = np.ascontiguousarray
    lb, ub = (_NONE, _NONE) if lb is None else (c(lb, dtype=float), c(ub, dtype=float))
    return Residuals(*fn(M, c(q, dtype=float), c(z, dtype=float), lb, ub))
