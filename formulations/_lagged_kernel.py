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

Two more passes serve the rest of the step on the same route:

* :func:`profile`: the state ``read`` makes of the answer, in one loop: the profile ``u = v0 +
  sigma v1`` (and ``u_N = 0``), the depths ``y = eta h``, the extremes ``min u``, ``max |u|``
  that the reversed-flow test needs, the largest shear rate over the cells and the discharge
  (the numpy reference is ``MovingGrid._make_state``; the discharge is summed in order instead
  of numpy's pairwise sum, a round-off difference);
* :func:`kkt`: the closed-form KKT residuals of the two-variable QP
  (:meth:`~lcp_basal_formulations.moving_grid_linear.MovingGridLinearStep.residuals`: the
  core's definition, the same float operations in the same order), which cost 1.5 gtsv floors
  a step interpreted.

Compiled by numba on first use (:class:`lcp_basal._compiled.Kernel`, on-disk cache); without
numba :func:`condense` and :func:`profile` return None and the step keeps its numpy path (faster
than an interpreted loop), and :func:`kkt` runs its body in Python.
"""

from __future__ import annotations

import math
import time
from types import SimpleNamespace

import numpy as np

from lcp_basal import _compiled

from . import _moving_grid_kernel as mk

__all__ = ["condense", "profile", "kkt", "KERNEL"]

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


def _profile(v0, v1, sigma, h, eta, u, y):
    """The read's profile at ``h > 0`` (module docstring): fills ``u`` (``N + 1``) and ``y``;
    returns ``(min v, max |v|, max shear rate over the cells, discharge)``."""
    N = v0.size
    vmin = math.inf
    vabs = 0.0
    for i in range(N):
        v = v0[i] + sigma * v1[i]   # as numpy's v0 + sigma * v1: a product, then a sum
        u[i] = v
        y[i] = eta[i] * h
        if v < vmin:
            vmin = v
        a = abs(v)
        if a > vabs:
            vabs = a
    u[N] = 0.0
    y[N] = eta[N] * h
    dy = h / N
    smax = -math.inf
    q = 0.0
    for i in range(N):
        s = -(u[i + 1] - u[i]) / dy
        if s > smax:
            smax = s
        q += 0.5 * (u[i + 1] + u[i])
    return vmin, vabs, smax, h * (q / N)


def _pair(nat, sc, comp, zi, Fi, si):
    """One complementarity pair ``0 <= lam_i ⊥ F_i >= 0`` of :func:`_kkt` (its row scale
    ``si``): the running ``(natural, scaled, complementarity)`` maxima."""
    w = zi - Fi
    nat = max(nat, abs(zi - (w if w > 0.0 else 0.0)))
    zt = zi / si
    w = zt - Fi / si
    sc = max(sc, abs(zt - (w if w > 0.0 else 0.0)))
    comp = max(comp, abs(zi * (Fi if Fi > 0.0 else 0.0)))
    return nat, sc, comp


def _kkt(p, qe, qd, lo, up, floor, xe, xd, y0, y1, y2):
    """The KKT residuals ``(natural, complementarity, equations, scaled, finite)`` of the
    lagged QP at ``x = (xe, xd)``, ``y = (y0, y1, y2)`` (finite numbers; ``floor``: the row
    ``x_e - x_d <= up`` exists). ``finite`` is False when ``F`` overflowed (the caller then
    reports inf). The operations of ``MovingGridLinearStep.residuals`` (its docstring)."""
    # KKT pair multipliers (OSQP's dual, lower rows h = -1, the upper row h = +1, >= 0)
    l0, l1, l2 = max(-y0, 0.0), max(-y1, 0.0), max(-y2, 0.0)
    l3 = max(y2, 0.0) if floor else 0.0
    k0, k1, k2 = -l0, -l1, -l2 + l3  # the dual rebuilt from them
    ax = xe - xd
    # F: P x + q + A'y (the free rows), then the rows' slacks
    F0 = p * xe + -p * xd + qe + (k0 + k2)
    F1 = -p * xe + p * xd + qd + (k1 - k2)
    F4 = ax - lo
    if not math.isfinite(F0 + F1 + F4):
        return math.inf, math.inf, math.inf, math.inf, False
    a2 = l2 + l3
    axa = abs(xe) + abs(xd)
    pa = abs(p) * axa
    # each row against max(1, |q_K|, its terms), as KKTLayout.residuals
    s0 = max(1.0, abs(qe), pa + (l0 + a2))
    s1 = max(1.0, abs(qd), pa + (l1 + a2))
    t0, t1 = xe / s0, xd / s1
    nat = max(abs(xe - (xe - F0)), abs(xd - (xd - F1)))
    sc = max(abs(t0 - (t0 - F0 / s0)), abs(t1 - (t1 - F1 / s1)))
    comp = 0.0
    nat, sc, comp = _pair(nat, sc, comp, l0, xe, max(1.0, abs(xe)))
    nat, sc, comp = _pair(nat, sc, comp, l1, xd, max(1.0, abs(xd)))
    nat, sc, comp = _pair(nat, sc, comp, l2, F4, max(1.0, abs(lo), axa))
    if floor:
        nat, sc, comp = _pair(nat, sc, comp, l3, up - ax, max(1.0, abs(up), axa))
    if not math.isfinite(sc):
        sc = math.inf
    return nat, comp, max(abs(F0), abs(F1)), sc, True


def _warm(ns):
    N = 4
    P = np.zeros(mk.NP)
    P[mk.I_N], P[_I_DETA], P[_I_HN], P[_I_DT], P[_I_GP], P[_I_VISC] = N, 0.25, 0.1, 0.01, 9.8, 1.0
    K = np.ones((4, N))
    x, cp = np.empty((2, N)), np.empty(N)
    ns.condense(P, K, np.ones(N), x, cp)
    K.flags.writeable = False  # moving_grid's grid constants are read-only
    ns.condense(P, K, np.ones(N), x, cp)
    eta = np.linspace(0.0, 1.0, N + 1)
    eta.flags.writeable = False  # moving_grid's nodes are read-only
    ns.profile(x[0], x[1], 0.5, 0.1, eta, np.empty(N + 1), np.empty(N + 1))
    for floor in (False, True):
        ns.kkt(1.0, 0.5, 0.5, -1.0, math.inf if not floor else 2.0, floor, 0.1, 0.0, 0.0,
               -0.1, 0.0)


def _build(numba):
    from numba.extending import register_jitable
    t0 = time.perf_counter()
    register_jitable(**_compiled.JIT)(_pair)
    opts = dict(_compiled.JIT, cache=True)
    ns = SimpleNamespace(condense=numba.njit(**opts)(_condense),
                         profile=numba.njit(**opts)(_profile),
                         kkt=numba.njit(**opts)(_kkt))
    _warm(ns)
    stats = [getattr(ns, k).stats for k in ("condense", "profile", "kkt")]
    hits = sum(sum(st.cache_hits.values()) for st in stats)
    return ns, dict(numba=numba.__version__, seconds=time.perf_counter() - t0, cache=True,
                    cache_hit=bool(hits), cache_path=stats[0].cache_path)


#: The compiled passes of the lagged step (a namespace ``condense, profile, kkt``; a code
#: cache: nothing of a problem or a run)
KERNEL = _compiled.Kernel("the lagged step's kernels", None, build=_build,
                          owner="moving_grid_linear",
                          fallback="the numpy reference of moving_grid_linear runs instead")


def _compiled_ns():
    """The compiled namespace, or None without numba (or when it cannot compile)."""
    ns, kind = KERNEL.get("auto")
    return ns if kind == "numba" else None


def condense(P, K, vn):
    """``(v0, v1)`` of the lagged step on the compiled route, or None without numba (the
    caller keeps its numpy path)."""
    ns = _compiled_ns()
    if ns is None:
        return None
    N = vn.size
    x = np.empty((2, N))
    ns.condense(P, K, vn, x, np.empty(N))
    return x[0], x[1]


def profile(v0, v1, sigma, h, eta):
    """``(u, y, min v, max |v|, max shear rate, discharge)`` of the read at ``h > 0`` [m]
    (``u``, ``y`` of ``N + 1`` nodes [m/s, m]; rates [1/s], discharge [m^2/s]; module
    docstring), or None without numba (the caller keeps its numpy path)."""
    ns = _compiled_ns()
    if ns is None:
        return None
    N = v0.size
    u = np.empty(N + 1)
    y = np.empty(N + 1)
    vmin, vabs, smax, q = ns.profile(v0, v1, sigma, h, eta, u, y)
    return u, y, vmin, vabs, smax, q


def kkt(p, qe, qd, lo, up, xe, xd, y0, y1, y2):
    """:func:`_kkt` (compiled where numba is, else the Python body) for finite numbers; ``up``
    is inf without a floor row."""
    ns = _compiled_ns()
    fn = _kkt if ns is None else ns.kkt
    return fn(p, qe, qd, lo, up, up != math.inf, xe, xd, y0, y1, y2)
