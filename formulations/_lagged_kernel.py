r"""The lagged moving-grid step's condensation in one compiled pass (issue 15).

:class:`~lcp_basal_formulations.moving_grid_linear.MovingGridLinearStep` eliminates the
velocities of the lagged step: ``A v = b0 + sigma b1`` with ``A = A(h^n; a = 0)``, solved for
the two right-hand sides at once. The readable reference is its numpy path (``_system`` of
:mod:`lcp_basal_formulations.moving_grid`, ``b1`` assembled with array operations, LAPACK
``gtsv`` with two right-hand sides); :func:`condense` computes the same numbers in one loop over
the rows, on moving_grid's compiled step data (the parameter vector ``P`` and grid constants
``K`` of :meth:`MovingGridStep.bind
<lcp_basal_formulations.moving_grid.MovingGridStep.bind>`, laid out as in
:mod:`lcp_basal_formulations._moving_grid_kernel`): the bands at ``h^n`` with ``A = 0``, ``b0 =
v^n + dt s(eta_s)``, ``b1_0 = dt (v^n_1 - v^n_0)/(4 h^n)``, ``b1_i = dt eta_i (v^n_{i+1} -
v^n_{i-1})/(2 deta h^n)`` (``v^n_N = 0``), a Thomas elimination (no pivoting: the matrix at
``a = 0`` is a diagonally dominant M-matrix) with both right-hand sides. They differ from the
reference by round-off; ``tests/test_osqp_lean.py`` checks both at the states of real runs.

Compiled by numba on first use (:class:`lcp_basal._compiled.Kernel`, on-disk cache); without
numba the same body runs in Python -- but then the step keeps the numpy path, which is faster
than an interpreted loop.
"""

from __future__ import annotations

import numpy as np

from lcp_basal import _compiled

from . import _moving_grid_kernel as mk

__all__ = ["condense", "KERNEL"]

_I_DETA, _I_HN, _I_DT, _I_G = mk.I_DETA, mk.I_HN, mk.I_DT, mk.I_G
_I_GP, _I_WALL, _I_VISC = mk.I_GP, mk.I_WALL, mk.I_VISC


def _condense(P, K, vn, x, cp):
    """``x[0] = v0``, ``x[1] = v1`` (see the module docstring); ``cp`` is scratch of size N."""
    N = vn.size
    de, hn, dt = P[_I_DETA], P[_I_HN], P[_I_DT]
    c = P[_I_VISC] / hn ** 1.5
    k = dt * c / (de * de)
    dts = dt * P[_I_G]
    wall2 = dt * 2.0 * P[_I_WALL] * P[_I_GP] * hn
    pw, pe, E, es = K[0], K[1], K[2], K[3]
    s1 = dt / hn
    # the surface half cell (A = 0: no grid-stretch terms)
    diag = 1.0 + k * 2.0 * pw[0]
    upper = -k * 2.0 * pw[0]
    r0 = (dts - wall2 * es[0]) + vn[0]
    v1 = vn[1] if N > 1 else 0.0
    r1 = dt * (v1 - vn[0]) / (4.0 * hn)
    cc = upper / diag
    d0 = r0 / diag
    d1 = r1 / diag
    cp[0] = cc
    x[0, 0] = d0
    x[1, 0] = d1
    for i in range(1, N):
        lower = -k * pe[i]
        up = -k * pw[i]
        m = (1.0 + k * (pe[i] + pw[i])) - lower * cc
        cc = up / m
        nxt = vn[i + 1] if i + 1 < N else 0.0
        r0 = (dts - wall2 * es[i]) + vn[i]
        r1 = s1 * E[i] * (nxt - vn[i - 1])
        d0 = (r0 - lower * d0) / m
        d1 = (r1 - lower * d1) / m
        cp[i] = cc
        x[0, i] = d0
        x[1, i] = d1
    for i in range(N - 2, -1, -1):
        x[0, i] -= cp[i] * x[0, i + 1]
        x[1, i] -= cp[i] * x[1, i + 1]


def _warm(fn):
    N = 4
    P = np.zeros(mk.NP)
    P[mk.I_N], P[_I_DETA], P[_I_HN], P[_I_DT], P[_I_GP], P[_I_VISC] = N, 0.25, 0.1, 0.01, 9.8, 1.0
    K = np.ones((4, N))
    x, cp = np.empty((2, N)), np.empty(N)
    fn(P, K, np.ones(N), x, cp)
    K.flags.writeable = False  # moving_grid's grid constants are read-only
    fn(P, K, np.ones(N), x, cp)


#: The compiled condensation (a code cache: nothing of a problem or a run)
KERNEL = _compiled.Kernel("the lagged step's condensation", _condense, None, _warm,
                          owner="moving_grid_linear")


def condense(P, K, vn):
    """``(v0, v1)`` of the lagged step on the compiled route, or None without numba (the
    caller keeps its numpy path)."""
    fn, kind = KERNEL.get("auto")
    if kind != "numba":
        return None
    N = vn.size
    x = np.empty((2, N))
    fn(P, K, vn, x, np.empty(N))
    return x[0], x[1]
