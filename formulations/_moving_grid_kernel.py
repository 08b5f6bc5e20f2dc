r"""Compiled kernels of the exact moving-grid route (``moving_grid`` + ``enumeration``).

The readable reference of every function here is the numpy evaluation of
:class:`formulations.moving_grid._Equations` (``_system``, ``basal_shear_rate``, ``_F``) and of
the core's residuals (:meth:`lcp_basal.problems.MCP.residuals` with the step's
``verdict_scales`` and ``verdict_roundoff``, :func:`lcp_basal.problems.residuals.box_residuals`).
These loops compute the same numbers in one pass each, without temporaries, on buffers the run
owns (:class:`Workspace`); ``tests/test_moving_grid_kernel.py`` checks them against the
reference at random states of every structure. They differ from it by round-off only: the
tridiagonal solve is a Thomas elimination without pivoting (LAPACK's ``gtsv`` pivots; the
momentum matrix is an M-matrix unless the grid-stretch term dominates the diffusion, and the
core's verdict judges every answer from the problem data either way), and sums run in a fixed
order.

What a step costs
-----------------
One evaluation of the reduced map ``g(h)`` (the basal shear rate of the momentum solution at
thickness ``h``) needs only ``v_{N-1}``, which the *forward* sweep of the elimination gives:
:func:`forward` stores the sweep's multipliers in the workspace and returns ``v_{N-1}``; the
accepted ``h`` then costs one back-substitution (:func:`back`). The secant search on ``h``
(:func:`secant`, the same rules as :meth:`lcp_basal.solvers.enumeration.Enumeration._secant`)
runs inside one compiled call, and so does the core's residual check (:func:`residuals`).

The step's numbers travel in one float vector ``P`` (indices below), the per-``N`` grid
constants in ``K`` (rows ``p_{i+1/2}``, ``p_{i-1/2}``, ``eta_i/(2 deta)``, ``eta_s``; the
surface half cell as in :func:`formulations.moving_grid._grid`).

Batched columns
---------------
:func:`batch_step` takes one step of ``K`` independent columns for
:func:`lcp_basal.simulate_batch`: the same decisions as the single route, with the sweeps, the
back-substitution and the residual rows run across the columns of a block in SIMD lanes
(:func:`forward_many`, :func:`thickness_many`, :func:`back_many`, :func:`residuals_many`).
Every lane performs the single route's operations in its order (no fused multiply-adds, no
reassociation: numba compiles without fast-math), so a batch reproduces ``K`` separate runs to
the bit (``tests/test_batch.py``).

Chunks of steps
---------------
:func:`chunk` takes consecutive fixed steps of one run in one call for the time loop
(:class:`lcp_basal.stepping.FixedSteps`, through :meth:`MovingGrid.fixed_chunks`): each step
is the single route's -- the pose (:func:`_pose`, shared with the batch), :func:`thickness`,
the core's residual check :func:`residuals`, the read -- in the same order, so the numbers are
the per-step route's to the bit (``tests/test_chunks.py``); the verdict on each step stays the
time loop's (the core's ``accepts`` on the residuals recorded here).

Compilation
-----------
:func:`get` returns the compiled functions (a namespace), building them on the first call of a
process with ``cache=True`` (numba's on-disk cache: later processes load them), or ``None`` for
the Python path (``kernel="python"``, or numba absent with ``kernel="auto"``), where the numpy
reference runs instead. :func:`compile_stats` says how long obtaining them took and whether the
cache served them. Nothing here keeps state of a problem or a run. (numba invalidates its cache
by this file's time stamp, and a process that imported an older version of the file and
compiled after it was edited could leave a stale entry: a hash of the source is kept beside the
cache, and a cache made from another source is dropped before it is loaded,
:func:`lcp_basal._compiled.drop_stale_caches`.)
"""

from __future__ import annotations

import math
import time
from types import MappingProxyType, SimpleNamespace

import numpy as np

from lcp_basal import _compiled

__all__ = ["get", "compile_stats", "numba_available", "Workspace", "PARAMS", "NP",
           "BATCH_CONSTANTS", "B_SOLVED", "B_PYTHON"]

#: The layout of the parameter vector ``P`` of a step.
PARAMS = ("N", "deta", "h_n", "dt", "G", "g_perp", "wall", "viscous", "gmax_coef", "H",
          "ell", "h_arrest", "U", "h_scale", "from_rest", "free_rate", "has_floor", "lb_rate",
          "ub_rate")
NP = len(PARAMS)
(I_N, I_DETA, I_HN, I_DT, I_G, I_GP, I_WALL, I_VISC, I_GMC, I_H, I_ELL, I_HARR, I_U, I_HSC,
 I_REST, I_FREE, I_FLOOR, I_LB, I_UB) = range(NP)

#: Round-off allowance of a momentum row in ulps of its terms (the core's value,
#: :data:`lcp_basal.problems.residuals.ROUNDOFF_ULPS`; a test checks they agree).
ROUNDOFF_ULPS = 8.0
_EPS = float(np.finfo(float).eps)


class Workspace:
    """The buffers of a run's steps of ``N`` cells (held by the solver's session, never by a
    module): the forward sweep's multipliers ``c'`` and ``d'``, and the residuals' output.

    Parameters
    ----------
    N : int
        Cells across the layer.
    """

    def __init__(self, N: int):
        self.N = int(N)
        self.sweep = np.empty((3, self.N))
        self.out = np.empty(5)


# ---------------------------------------------------------------------------------------------
# the kernels (plain Python bodies, compiled by numba; the Python path uses the numpy reference)
def _coefficients(P, h):
    c = P[I_VISC] / (h * math.sqrt(h))  # h^(3/2) without pow (a few times per sweep)
    a = 0.0 if P[I_REST] != 0.0 else (h - P[I_HN]) / (P[I_DT] * h)
    return c, a


def _scalars(P, h):
    """``k = dt c/deta^2``, ``A = dt a``, ``dt G`` and the wall term's ``2 dt (mu_w/W) g h``."""
    c, a = _coefficients(P, h)
    dt, de = P[I_DT], P[I_DETA]
    return dt * c / (de * de), dt * a, dt * P[I_G], dt * 2.0 * P[I_WALL] * P[I_GP] * h


def forward(P, K, vn, S, h):
    """The forward sweep of the momentum rows at ``h`` (multipliers into ``S``); returns
    ``v_{N-1}`` (the basal node's neighbour, which is all ``g(h)`` needs).

    Rows as :func:`formulations.moving_grid._grid`'s bands: ``lower = -k p_{i-1/2} + A E_i``,
    ``diag = 1 + k (p_{i-1/2} + p_{i+1/2})``, ``upper = -k p_{i+1/2} - A E_i`` (the surface
    half cell: ``diag = 1 + 2 k p_{1/2} + A/4``, ``upper = -2 k p_{1/2} - A/4``), ``rhs =
    v^n_i + dt s(eta_s)``. Every scalar is read into a local first (the compiler cannot
    hoist loads from ``P`` over the stores into ``S``); ``p_{i-1/2}`` is carried from the
    previous row's ``p_{i+1/2}`` (the same number). The recurrence runs on the pivots'
    reciprocals (one division a row, both multipliers formed by products): the sweep is bound
    by the latency of that chain (with two divisions a row it was 6.4 ns a row, but the lanes
    of :func:`forward_many`, which must round alike, cost 5x more; with the multipliers formed
    from one reciprocal of ``diag - lower c``, 8.3 ns)."""
    N = vn.size
    k, A, dts, wall2 = _scalars(P, h)
    old = 0.0 if P[I_REST] != 0.0 else 1.0
    pw, E, es = K[0], K[2], K[3]
    cp, dp = S[0], S[1]
    pw0 = pw[0]
    diag = 1.0 + k * 2.0 * pw0 + 0.25 * A
    upper = -k * 2.0 * pw0 - 0.25 * A
    rhs = (dts - wall2 * es[0]) + old * vn[0]
    r = 1.0 / diag
    c = upper * r
    d = rhs * r
    cp[0] = c
    dp[0] = d
    pei = pw0
    up = upper
    for i in range(1, N):
        pwi = pw[i]
        AE = A * E[i]
        lower = -k * pei + AE
        upper = -k * pwi - AE
        # the recurrence on the pivot's reciprocal r_i = 1/m_i, m_i = diag_i - lower_i
        # upper_{i-1} r_{i-1}: one division a row on the chain and nothing after it (the
        # lanes of forward_many, which must round alike, are bound by division throughput)
        r = 1.0 / ((1.0 + k * (pei + pwi)) - (lower * up) * r)
        c = upper * r
        d = (((dts - wall2 * es[i]) + old * vn[i]) - lower * d) * r
        cp[i] = c
        dp[i] = d
        pei = pwi
        up = upper
    return d


def back(S, x, scale):
    """Back-substitution of the last sweep into ``x`` (``x_i = v_i / scale``)."""
    cp, dp = S[0], S[1]
    N = cp.size
    v = dp[N - 1]
    x[N - 1] = v / scale
    for i in range(N - 2, -1, -1):
        v = dp[i] - cp[i] * v
        x[i] = v / scale


def shear(P, K, vn, vl, h):
    """Basal shear rate ``gamma_b`` [1/s] from ``v_{N-1} = vl`` at ``h`` (as
    ``_Equations.basal_shear_rate``)."""
    if h <= 0.0:
        return 0.0
    N = vn.size
    de = P[I_DETA]
    c, a = _coefficients(P, h)
    vln = 0.0 if P[I_REST] != 0.0 else vn[N - 1]
    w = 1.0 - 0.25 * de
    src = P[I_G] - 2.0 * P[I_WALL] * P[I_GP] * h * w
    bracket = src - a * w * vl / de - (vl - vln) / (4.0 * P[I_DT])
    Fb = -K[0, N - 1] * vl / de - 0.5 * de / c * bracket
    return -Fb / h


def gamma_max(P, h):
    return P[I_GMC] * math.sqrt(P[I_GP] * max(h, 0.0))


def reduced(P, K, vn, S, h, entrain):
    """The mode's reduced residual at ``h``: ``g(h) - gamma_max(h)`` (entrain) or ``g(h)``."""
    gb = shear(P, K, vn, forward(P, K, vn, S, h), h)
    if entrain:
        return gb - gamma_max(P, h)
    return gb


def bypass(P, K, vn, S, x):
    """At ``h = h_n``: the sweep, the velocities ``x = v`` (back-substituted, unscaled) and
    ``g(h_n)``."""
    h = P[I_HN]
    vl = forward(P, K, vn, S, h)
    back(S, x, 1.0)
    return shear(P, K, vn, vl, h)


def secant(P, K, vn, S, entrain, hn, r_hn, guess, lo, hi, rtol, max_secant, roundoff):
    """The compiled :meth:`Enumeration._secant` on the mode's reduced residual.

    Returns ``(code, h, evaluations)``: code 1 -- accepted ``h``, and ``S`` holds its sweep;
    2 -- accepted ``h`` (the best point of a stagnated search; ``S`` does not hold it); 0 --
    no answer (the bracketing search decides).
    """
    evals = 0
    if not (lo < guess < hi) or not math.isfinite(guess) or not (r_hn != 0.0
                                                                 and math.isfinite(r_hn)):
        return 0, 0.0, evals
    x0, f0 = hn, r_hn
    x1 = guess
    f1 = reduced(P, K, vn, S, x1, entrain)
    evals += 1
    far = x1 if f1 * r_hn < 0.0 else math.nan
    best_f, best_x = abs(f1), x1
    for _ in range(max_secant):
        if f1 == 0.0:
            return 1, x1, evals
        if f1 == f0 or not math.isfinite(f1):
            return 0, 0.0, evals
        x2 = x1 - f1 * (x1 - x0) / (f1 - f0)
        if not (lo < x2 < hi):
            return 0, 0.0, evals
        slope = (f1 - f0) / (x1 - x0)
        if abs(x2 - x1) <= 4.0 * rtol * abs(x2):
            if slope >= 0.0 or math.isnan(far) or abs(far - hn) < abs(x1 - hn):
                return 0, 0.0, evals
            return 1, x1, evals
        x0, f0, x1 = x1, f1, x2
        f1 = reduced(P, K, vn, S, x1, entrain)
        evals += 1
        if f1 * r_hn < 0.0 and (math.isnan(far) or abs(x1 - hn) < abs(far - hn)):
            far = x1
        if abs(x1 - x0) <= roundoff * abs(x1) and abs(f1) > 0.5 * best_f:
            # round-off stagnation (enumeration._stagnated)
            if math.isnan(far):
                return 0, 0.0, evals
            xb = best_x
            if abs(far - hn) < abs(xb - hn):
                if abs(far - xb) > 4.0 * roundoff * abs(xb):
                    return 0, 0.0, evals
                xb = far
            return (1 if xb == x1 else 2), xb, evals
        if abs(f1) < best_f:
            best_f, best_x = abs(f1), x1
    return 0, 0.0, evals


def residuals(P, K, vn, z, out):
    """The core's residuals of ``z`` (the five numbers of
    :class:`lcp_basal.problems.residuals.Residuals`, into ``out``): ``F(z)`` of the step's MCP
    view, its bounds, the verdict's physical scales and the momentum rows' round-off allowance,
    as the numpy reference computes them (module docstring).

    A momentum row is free (sigma = 1, map scale ``1/diag``), so its scaled residual is
    ``max(|F_i| - a_i, 0) diag_i`` with ``F_i = (A v - b)_i / (diag_i U)`` and the allowance
    ``a_i = ROUNDOFF_ULPS eps (|A||v| + |b|)_i / (diag_i U)``."""
    N = vn.size
    n = z.size
    U, dt = P[I_U], P[I_DT]
    inf = math.inf
    for i in range(n):
        if not math.isfinite(z[i]):
            for j in range(5):
                out[j] = inf
            return
    free_rate = P[I_FREE] != 0.0
    rate = z[N] if free_rate else z[N] - z[N + 1]
    h = max(P[I_HN] + dt * U * rate, P[I_HARR])
    k, A, dts, wall2 = _scalars(P, h)
    old = 0.0 if P[I_REST] != 0.0 else 1.0
    pw, pe, E, es = K[0], K[1], K[2], K[3]
    tiny = ROUNDOFF_ULPS * _EPS
    # per row r_i = |(A v - b)_i| and its terms T_i = (|A||v| + |b|)_i: F_i = r_i/(diag_i U),
    # the allowance tiny T_i/(diag_i U), so the scaled residual is max(r_i - tiny T_i, 0)/U;
    # the interior rows in one branch-free loop (vectorised), a sum to catch NaN
    # the surface row
    pw0 = pw[0]
    diag = 1.0 + k * 2.0 * pw0 + 0.25 * A
    upper = -k * 2.0 * pw0 - 0.25 * A
    rhs = (dts - wall2 * es[0]) + old * vn[0]
    t0 = diag * (U * z[0])
    t2 = upper * (U * z[1]) if N > 1 else 0.0
    r = abs((t0 + t2) - rhs)
    req = r / diag
    rsc = r - tiny * (abs(t0) + abs(rhs) + abs(t2))
    total = r
    for i in range(1, N - 1):
        pei = pe[i]
        pwi = pw[i]
        AE = A * E[i]
        lower = -k * pei + AE
        diag = 1.0 + k * (pei + pwi)
        upper = -k * pwi - AE
        rhs = (dts - wall2 * es[i]) + old * vn[i]
        t0 = diag * (U * z[i])
        t1 = lower * (U * z[i - 1])
        t2 = upper * (U * z[i + 1])
        r = abs(((t0 + t1) + t2) - rhs)
        total += r
        req = max(req, r / diag)
        rsc = max(rsc, r - tiny * (((abs(t0) + abs(rhs)) + abs(t1)) + abs(t2)))
    if N > 1:  # the basal neighbour (v_N = 0)
        i = N - 1
        pei = pe[i]
        pwi = pw[i]
        AE = A * E[i]
        lower = -k * pei + AE
        diag = 1.0 + k * (pei + pwi)
        rhs = (dts - wall2 * es[i]) + old * vn[i]
        t0 = diag * (U * z[i])
        t1 = lower * (U * z[i - 1])
        r = abs((t0 + t1) - rhs)
        total += r
        req = max(req, r / diag)
        rsc = max(rsc, r - tiny * ((abs(t0) + abs(rhs)) + abs(t1)))
    _residual_tail(P, K, vn, z[0], z[N - 1], z[N:], h, req, rsc, total, out)


def _residual_tail(P, K, vn, z0, zl, zr, h, req, rsc, total, out):
    """The end of :func:`residuals`: the momentum rows' maxima (``req``: max ``r_i/diag_i``,
    ``rsc``: max ``r_i - tiny T_i``, ``total``: sum of ``r_i``, NaN if any is) and the pair
    rows (``zr = z[N:]``; ``z0, zl = z[0], z[N-1]``), into ``out``."""
    N = vn.size
    n = N + zr.size
    U, dt = P[I_U], P[I_DT]
    inf = math.inf
    free_rate = P[I_FREE] != 0.0
    has_floor = P[I_FLOOR] != 0.0
    eq = req / U
    scaled = max(rsc, 0.0) / U
    if not total < inf:
        eq = inf
    nat = eq
    feas = 0.0
    comp = 0.0
    bad = not eq < inf
    # the pair rows
    gb = shear(P, K, vn, U * zl, h)
    ell = P[I_ELL]
    gm = gamma_max(P, h)
    gam = gm if gm > 0.0 else max(abs(U * z0) / h, U / h)
    ell_h = max(P[I_HN], h, P[I_HSC])
    rate_scale = ell_h / (dt * U)
    pair_scale = ell * gam / U
    for j in range(n - N):
        zi = zr[j]
        if free_rate:
            F = -ell * gb / U
            lb, ub = P[I_LB], inf
            sv, sm = rate_scale, pair_scale
        elif j == 0:
            F = ell * (gm - gb) / U
            if has_floor:
                F = F + zr[2]
            lb, ub = 0.0, inf
            sv, sm = rate_scale, pair_scale
        elif j == 1:
            F = ell * gb / U
            lb, ub = 0.0, P[I_UB]
            sv, sm = rate_scale, pair_scale
        else:
            F = (P[I_H] - h) / dt / U
            lb, ub = 0.0, inf
            sv, sm = pair_scale, rate_scale
        if not math.isfinite(F):
            bad = True
        nat = max(nat, abs(zi - min(max(zi - F, lb), ub)))
        feas = max(feas, max(max(lb - zi, zi - ub), 0.0))
        comp = max(comp, abs((zi - lb) * max(F, 0.0)))
        if ub < inf:
            comp = max(comp, abs((ub - zi) * min(F, 0.0)))
        zt = zi / sv
        sc = abs(zt - min(max(zt - F / sm, lb / sv), ub / sv))
        if not sc <= inf:  # NaN
            sc = inf
        scaled = max(scaled, sc)
    if bad:
        for j in range(5):
            out[j] = inf
        return
    out[0] = nat
    out[1] = feas
    out[2] = comp
    out[3] = eq
    out[4] = scaled if scaled < inf else inf


def pack(P, K, vn, S, h, z):
    """``z`` of the momentum solution at ``h`` (``S`` holds its forward sweep): one
    back-substitution and the rates (as :meth:`MovingGridStep.pack`)."""
    N = vn.size
    U, dt, hn = P[I_U], P[I_DT], P[I_HN]
    back(S, z, U)
    if P[I_FREE] != 0.0:
        z[N] = (h - hn) / dt / U
        return
    z[N] = max(h - hn, 0.0) / dt / U
    z[N + 1] = max(hn - h, 0.0) / dt / U
    if P[I_FLOOR] != 0.0:
        phi = 0.0
        if h >= P[I_H]:
            gb = shear(P, K, vn, S[1, N - 1], h)
            phi = max(-P[I_ELL] * (gamma_max(P, h) - gb), 0.0)
        z[N + 2] = phi / U


#: Modes of :func:`thickness` (0: undecided, the Python search decides).
UNDECIDED, BYPASS, FLOOR, ENTRAIN, DETRAIN = 0, 1, 2, 3, 4


def thickness(P, K, vn, S, guess, rtol, max_secant, roundoff, mode_tol, z):
    """The bypass test and the secant search of
    :meth:`lcp_basal.solvers.enumeration.Enumeration._solve_python` in one call, for a step
    with ``h_n > 0`` and a predicted thickness ``guess`` (NaN: none).

    Returns ``(mode, h, evaluations)`` and fills ``z`` (the answer, as ``pack``) when the mode
    is decided; ``mode = UNDECIDED`` leaves the step to the Python search (the bracketing)."""
    hn = P[I_HN]
    has_floor = P[I_FLOOR] != 0.0
    H = P[I_H] if has_floor else math.inf
    gb = bypass(P, K, vn, S, S[2])
    evals = 1
    gm = gamma_max(P, hn)
    slack = mode_tol * max(gm, abs(S[2, 0]) / hn)
    entrain = False
    if hn >= H:
        if gb >= -slack:
            pack(P, K, vn, S, hn, z)
            return FLOOR, hn, evals
    elif gb > gm + slack:
        entrain = True
    elif not gb < -slack:
        pack(P, K, vn, S, hn, z)
        return BYPASS, hn, evals
    if entrain:
        code, h, n = secant(P, K, vn, S, True, hn, gb - gm, guess, hn, H, rtol, max_secant,
                            roundoff)
    else:
        code, h, n = secant(P, K, vn, S, False, hn, gb, guess, P[I_HARR], hn, rtol,
                            max_secant, roundoff)
    evals += n
    if code == 0:
        return UNDECIDED, 0.0, evals
    mode = ENTRAIN if entrain else DETRAIN
    if entrain and has_floor and H - h <= 1e-12 * H:  # lands on the floor to round-off
        h, code, mode = H, 2, FLOOR
    if h < P[I_HARR]:  # an arrest ends on the thinning bound h_arrest
        h, code = P[I_HARR], 2
    if code == 2:  # the workspace does not hold the sweep at h
        forward(P, K, vn, S, h)
        evals += 1
    pack(P, K, vn, S, h, z)
    return mode, h, evals


def profile(P, K, vn, z, h, eta, u, y):
    """The profile of a step's answer ``z`` at ``h > 0`` (as ``MovingGrid.read``'s
    ``unpack`` and ``_make_state``, in one pass): ``u = (U z_0..U z_{N-1}, 0)``, ``y = eta
    h``; returns ``(gamma_b, max shear rate over the cells, discharge)``."""
    N = vn.size
    U = P[I_U]
    for i in range(N):
        u[i] = U * z[i]
        y[i] = eta[i] * h
    u[N] = 0.0
    y[N] = eta[N] * h
    gb = shear(P, K, vn, u[N - 1], h)
    dy = h / N
    smax = -math.inf
    q = 0.0
    for i in range(N):
        s = -(u[i + 1] - u[i]) / dy
        if s > smax:
            smax = s
        q += 0.5 * (u[i + 1] + u[i])
    return gb, smax, h * (q / N)


def absmax(v):
    """``max |v_i|`` (0 for an empty ``v``; NaN if any entry is NaN, as numpy's max)."""
    m = 0.0
    for x in v:
        a = abs(x)
        if not a <= m:
            if a != a:
                return a
            m = a
    return m


def forward_many(P, idx, Kg, vnT, xe, cpT, dpT, store, vl):
    """:func:`forward` for the columns ``idx`` at once (column ``j`` of the ``(N, Ka)`` arrays
    is the step ``P[idx[j]]`` at ``h = xe[j]``), the columns innermost so that the compiler
    runs them in SIMD lanes: the same operations as :func:`forward` in every lane, hence the
    same numbers to the bit. ``v_{N-1}`` of column ``j`` goes to ``vl[j]``; the multipliers
    are stored in ``cpT, dpT`` only with ``store`` (a search needs ``v_{N-1}`` alone, and not
    storing keeps the sweep in the cache: only ``v^n`` streams from memory)."""
    N, Ka = vnT.shape[0], idx.size
    k = np.empty(Ka)
    A = np.empty(Ka)
    dts = np.empty(Ka)
    wall2 = np.empty(Ka)
    old = np.empty(Ka)
    c = np.empty(Ka)
    d = np.empty(Ka)
    r = np.empty(Ka)
    up = np.empty(Ka)
    for j in range(Ka):
        Pk = P[idx[j]]
        k[j], A[j], dts[j], wall2[j] = _scalars(Pk, xe[j])
        old[j] = 0.0 if Pk[I_REST] != 0.0 else 1.0
    pw, pe, E, es = Kg[0], Kg[1], Kg[2], Kg[3]
    pw0, es0 = pw[0], es[0]
    for j in range(Ka):
        diag = 1.0 + k[j] * 2.0 * pw0 + 0.25 * A[j]
        upper = -k[j] * 2.0 * pw0 - 0.25 * A[j]
        rhs = (dts[j] - wall2[j] * es0) + old[j] * vnT[0, j]
        r[j] = 1.0 / diag
        c[j] = upper * r[j]
        d[j] = rhs * r[j]
        up[j] = upper
    if store:
        for j in range(Ka):
            cpT[0, j] = c[j]
            dpT[0, j] = d[j]
    for i in range(1, N):
        pei, pwi, Ei, esi = pe[i], pw[i], E[i], es[i]
        vrow = vnT[i]
        for j in range(Ka):
            AE = A[j] * Ei
            lower = -k[j] * pei + AE
            upper = -k[j] * pwi - AE
            rj = 1.0 / ((1.0 + k[j] * (pei + pwi)) - (lower * up[j]) * r[j])
            c[j] = upper * rj
            d[j] = (((dts[j] - wall2[j] * esi) + old[j] * vrow[j]) - lower * d[j]) * rj
            r[j] = rj
            up[j] = upper
        if store:
            cnow, dnow = cpT[i], dpT[i]
            for j in range(Ka):
                cnow[j] = c[j]
                dnow[j] = d[j]
    for j in range(Ka):
        vl[j] = d[j]


def back_many(cpT, dpT, scale, XT):
    """:func:`back` in every column of the sweeps at once: ``XT[i, j] = v_i / scale[j]``
    (the same operations per lane)."""
    N, Ka = cpT.shape
    v = np.empty(Ka)
    for j in range(Ka):
        v[j] = dpT[N - 1, j]
        XT[N - 1, j] = v[j] / scale[j]
    for i in range(N - 2, -1, -1):
        cr, dr, xr = cpT[i], dpT[i], XT[i]
        for j in range(Ka):
            v[j] = dr[j] - cr[j] * v[j]
            xr[j] = v[j] / scale[j]


def v0_many(cpT, dpT, v0):
    """``v_0`` of every column's sweep (the back-substitution of :func:`back`, in lanes,
    without storing the other velocities)."""
    N, Ka = cpT.shape
    for j in range(Ka):
        v0[j] = dpT[N - 1, j]
    for i in range(N - 2, -1, -1):
        cr, dr = cpT[i], dpT[i]
        for j in range(Ka):
            v0[j] = dr[j] - cr[j] * v0[j]
    for j in range(Ka):
        v0[j] = v0[j] / 1.0


def profile_many(P, idx, Kg, vnT, ZT, hs, eta, u, y, cols, gbs, smax, q):
    """:func:`profile` of the answers ``ZT[:, j]`` at ``hs[j]`` of the columns ``idx`` whose
    ``cols[j]`` is true, into the rows ``idx[j]`` of ``u, y`` (the state) and ``gbs, smax, q``
    (the same operations as :func:`profile`; a column's row is written contiguously)."""
    N, Ka = vnT.shape[0], idx.size
    for j in range(Ka):
        if not cols[j]:
            continue
        k = idx[j]
        U, h = P[k, I_U], hs[j]
        uk, yk = u[k], y[k]
        for i in range(N):
            uk[i] = U * ZT[i, j]
            yk[i] = eta[i] * h
        uk[N] = 0.0
        yk[N] = eta[N] * h
        gb = shear(P[k], Kg, vnT[:, j], uk[N - 1], h)
        dy = h / N
        sm = -math.inf
        acc = 0.0
        for i in range(N):
            s_ = -(uk[i + 1] - uk[i]) / dy
            if s_ > sm:
                sm = s_
            acc += 0.5 * (uk[i + 1] + uk[i])
        gbs[k] = gb
        smax[k] = max(sm, gb)
        q[k] = h * (acc / N)


def residuals_many(P, idx, Kg, vnT, ZT, Zt, nz, out):
    """:func:`residuals` of the answers of the columns ``idx`` (velocities ``ZT[:, j]``, rates
    ``Zt[j, :nz[j] - N]``), into ``out[:, j]``: the momentum rows with the columns innermost
    (SIMD lanes, each with the operations of :func:`residuals` in its order), then each
    column's pair rows."""
    N, Ka = vnT.shape[0], idx.size
    inf = math.inf
    tiny = ROUNDOFF_ULPS * _EPS
    Uc = np.empty(Ka)
    hc = np.empty(Ka)
    k = np.empty(Ka)
    A = np.empty(Ka)
    dts = np.empty(Ka)
    wall2 = np.empty(Ka)
    old = np.empty(Ka)
    req = np.empty(Ka)
    rsc = np.empty(Ka)
    tot = np.empty(Ka)
    ok = np.ones(Ka, dtype=np.bool_)
    for j in range(Ka):
        for m in range(nz[j] - N):
            if not math.isfinite(Zt[j, m]):
                ok[j] = False
    for i in range(N):
        for j in range(Ka):
            if not math.isfinite(ZT[i, j]):
                ok[j] = False
    for j in range(Ka):
        Pk = P[idx[j]]
        zt = Zt[j]
        U, dt = Pk[I_U], Pk[I_DT]
        rate = zt[0] if Pk[I_FREE] != 0.0 else zt[0] - zt[1]
        h = max(Pk[I_HN] + dt * U * rate, Pk[I_HARR]) if ok[j] else Pk[I_HN]
        Uc[j], hc[j] = U, h
        k[j], A[j], dts[j], wall2[j] = _scalars(Pk, h)
        old[j] = 0.0 if Pk[I_REST] != 0.0 else 1.0
    pw, pe, E, es = Kg[0], Kg[1], Kg[2], Kg[3]
    pw0 = pw[0]
    for j in range(Ka):
        U = Uc[j]
        diag = 1.0 + k[j] * 2.0 * pw0 + 0.25 * A[j]
        upper = -k[j] * 2.0 * pw0 - 0.25 * A[j]
        rhs = (dts[j] - wall2[j] * es[0]) + old[j] * vnT[0, j]
        t0 = diag * (U * ZT[0, j])
        t2 = upper * (U * ZT[1, j]) if N > 1 else 0.0
        r = abs((t0 + t2) - rhs)
        req[j] = r / diag
        rsc[j] = r - tiny * (abs(t0) + abs(rhs) + abs(t2))
        tot[j] = r
    for i in range(1, N - 1):
        pei, pwi, Ei, esi = pe[i], pw[i], E[i], es[i]
        zm, z0, zp, vrow = ZT[i - 1], ZT[i], ZT[i + 1], vnT[i]
        for j in range(Ka):
            U = Uc[j]
            AE = A[j] * Ei
            lower = -k[j] * pei + AE
            diag = 1.0 + k[j] * (pei + pwi)
            upper = -k[j] * pwi - AE
            rhs = (dts[j] - wall2[j] * esi) + old[j] * vrow[j]
            t0 = diag * (U * z0[j])
            t1 = lower * (U * zm[j])
            t2 = upper * (U * zp[j])
            r = abs(((t0 + t1) + t2) - rhs)
            tot[j] += r
            req[j] = max(req[j], r / diag)
            rsc[j] = max(rsc[j], r - tiny * (((abs(t0) + abs(rhs)) + abs(t1)) + abs(t2)))
    if N > 1:
        i = N - 1
        pei, pwi, Ei, esi = pe[i], pw[i], E[i], es[i]
        for j in range(Ka):
            U = Uc[j]
            AE = A[j] * Ei
            lower = -k[j] * pei + AE
            diag = 1.0 + k[j] * (pei + pwi)
            rhs = (dts[j] - wall2[j] * esi) + old[j] * vnT[i, j]
            t0 = diag * (U * ZT[i, j])
            t1 = lower * (U * ZT[i - 1, j])
            r = abs((t0 + t1) - rhs)
            tot[j] += r
            req[j] = max(req[j], r / diag)
            rsc[j] = max(rsc[j], r - tiny * ((abs(t0) + abs(rhs)) + abs(t1)))
    o = np.empty(5)
    for j in range(Ka):
        if not ok[j]:
            for m in range(5):
                out[m, j] = inf
            continue
        _residual_tail(P[idx[j]], Kg, vnT[:, j], ZT[0, j], ZT[N - 1, j], Zt[j, :nz[j] - N],
                       hc[j], req[j], rsc[j], tot[j], o)
        for m in range(5):
            out[m, j] = o[m]


# the states of a column's search in thickness_many
_S_BYPASS, _S_FIRST, _S_NEXT, _S_FINAL, _S_DONE = 0, 1, 2, 3, 4


def thickness_many(P, idx, Kg, vnT, guess, rtol, max_secant, roundoff, mode_tol, cpT, dpT,
                   mode, hz, evals):
    """:func:`thickness` for the columns ``idx`` in lock step: every round one
    :func:`forward_many` at each column's next thickness, then each column's own decisions
    (the bypass test, the secant steps and their rules, exactly as :func:`thickness` and
    :func:`secant` make them, resumed round by round). The first round (at ``h_n``) stores its
    sweeps, the search's rounds do not; a column that has finished keeps its last thickness,
    and one stored sweep of the whole block at the end gives every answer its sweep (the same
    numbers as the evaluation that found it). Results per column ``j``: ``mode[j]``,
    ``hz[j]``, ``evals[j]``; the sweeps of the answers stay in ``cpT, dpT``."""
    Ka = idx.size
    xe = np.empty(Ka)
    st = np.empty(Ka, dtype=np.int64)
    ent = np.zeros(Ka, dtype=np.bool_)
    x0 = np.empty(Ka)
    f0 = np.empty(Ka)
    x1 = np.empty(Ka)
    f1 = np.empty(Ka)
    far = np.empty(Ka)
    bf = np.empty(Ka)
    bx = np.empty(Ka)
    it = np.zeros(Ka, dtype=np.int64)
    lo = np.empty(Ka)
    hi = np.empty(Ka)
    rhn = np.empty(Ka)
    vl = np.empty(Ka)
    swept = np.zeros(Ka, dtype=np.bool_)  # cpT, dpT hold the column's answer
    V0 = np.empty(Ka)
    for j in range(Ka):
        xe[j] = P[idx[j], I_HN]
        st[j] = _S_BYPASS
        evals[j] = 0
        mode[j] = UNDECIDED
    active = Ka
    rounds = 0
    while active > 0:
        # the first round (at h_n) is stored: a bypass is answered from it, and the bypass
        # test needs v_0
        forward_many(P, idx, Kg, vnT, xe, cpT, dpT, rounds == 0, vl)
        if rounds == 0:
            v0_many(cpT, dpT, V0)   # v_0 of the bypass test
        rounds += 1
        active = 0
        for j in range(Ka):
            if st[j] == _S_DONE:
                continue
            Pk = P[idx[j]]
            vn = vnT[:, j]
            h = xe[j]
            gb = shear(Pk, Kg, vn, vl[j], h)
            evals[j] += 1
            code = -1  # -1: go on; 0: undecided; 1: answer swept; 2: answer to sweep
            if st[j] == _S_FINAL:  # the re-sweep of an answer (counted, as in thickness)
                st[j] = _S_DONE
                continue
            if st[j] == _S_BYPASS:
                hn = h
                has_floor = Pk[I_FLOOR] != 0.0
                H = Pk[I_H] if has_floor else math.inf
                gm = gamma_max(Pk, hn)
                slack = mode_tol * max(gm, abs(V0[j]) / hn)
                if hn >= H:
                    if gb >= -slack:
                        mode[j], hz[j], st[j] = FLOOR, hn, _S_DONE
                        swept[j] = True
                        continue
                elif gb > gm + slack:
                    ent[j] = True
                elif not gb < -slack:
                    mode[j], hz[j], st[j] = BYPASS, hn, _S_DONE
                    swept[j] = True
                    continue
                if ent[j]:
                    lo[j], hi[j], rhn[j] = hn, H, gb - gm
                else:
                    lo[j], hi[j], rhn[j] = Pk[I_HARR], hn, gb
                g = guess[j]
                r_hn = rhn[j]
                if not (lo[j] < g < hi[j]) or not math.isfinite(g) or \
                        not (r_hn != 0.0 and math.isfinite(r_hn)):
                    mode[j], st[j] = UNDECIDED, _S_DONE
                    continue
                x0[j], f0[j], x1[j] = hn, r_hn, g
                xe[j] = g
                st[j] = _S_FIRST
                active += 1
                continue
            # a secant evaluation at x1
            r = gb - gamma_max(Pk, h) if ent[j] else gb
            hn = Pk[I_HN]
            r_hn = rhn[j]
            if st[j] == _S_FIRST:
                f1[j] = r
                far[j] = x1[j] if r * r_hn < 0.0 else math.nan
                bf[j], bx[j] = abs(r), x1[j]
            else:
                f1[j] = r
                if r * r_hn < 0.0 and (math.isnan(far[j]) or abs(x1[j] - hn) < abs(far[j] - hn)):
                    far[j] = x1[j]
                if abs(x1[j] - x0[j]) <= roundoff * abs(x1[j]) and abs(r) > 0.5 * bf[j]:
                    if math.isnan(far[j]):
                        code = 0
                    else:
                        xb = bx[j]
                        if abs(far[j] - hn) < abs(xb - hn):
                            if abs(far[j] - xb) > 4.0 * roundoff * abs(xb):
                                code = 0
                            else:
                                xb = far[j]
                        if code != 0:
                            code = 1 if xb == x1[j] else 2
                            hz[j] = xb
                if code == -1 and abs(r) < bf[j]:
                    bf[j], bx[j] = abs(r), x1[j]
            if code == -1 and it[j] >= max_secant:  # secant's loop has run out
                code = 0
            if code == -1:
                # the top of the secant loop
                it[j] += 1
                xa, fa, xb1, fb = x0[j], f0[j], x1[j], f1[j]
                if fb == 0.0:
                    code, hz[j] = 1, xb1
                elif fb == fa or not math.isfinite(fb):
                    code = 0
                else:
                    x2 = xb1 - fb * (xb1 - xa) / (fb - fa)
                    if not (lo[j] < x2 < hi[j]):
                        code = 0
                    else:
                        slope = (fb - fa) / (xb1 - xa)
                        if abs(x2 - xb1) <= 4.0 * rtol * abs(x2):
                            if slope >= 0.0 or math.isnan(far[j]) or \
                                    abs(far[j] - hn) < abs(xb1 - hn):
                                code = 0
                            else:
                                code, hz[j] = 1, xb1
                        else:
                            x0[j], f0[j], x1[j] = xb1, fb, x2
                            xe[j] = x2
                            st[j] = _S_NEXT
                            active += 1
                            continue
            if code == 0:
                mode[j], st[j] = UNDECIDED, _S_DONE
                continue
            # an answer: thickness's post-processing
            m = ENTRAIN if ent[j] else DETRAIN
            hh = hz[j]
            has_floor = Pk[I_FLOOR] != 0.0
            H = Pk[I_H] if has_floor else math.inf
            if ent[j] and has_floor and H - hh <= 1e-12 * H:
                hh, code, m = H, 2, FLOOR
            if hh < Pk[I_HARR]:
                hh, code = Pk[I_HARR], 2
            mode[j], hz[j] = m, hh
            if code == 2:
                xe[j] = hh
                st[j] = _S_FINAL
                active += 1
            else:
                st[j] = _S_DONE
    # the answers found in the search: their sweeps once more, stored (the same numbers as
    # the evaluation that found them; not an evaluation). The whole block is swept, each
    # column at its last thickness: a column already stored gets the same numbers again, and
    # gathering the others would cost more than the sweep (strided copies)
    if np.any(~swept & (mode != UNDECIDED)):
        forward_many(P, idx, Kg, vnT, xe, cpT, dpT, True, vl)


#: Columns per block of :func:`batch_step`: the sweeps of a block (``v^n``, ``c'``, ``d'``:
#: ``3 N B`` floats, 300 kB at N = 200) stay in the cache; larger blocks stream them from
#: memory (K = 1000 in one block: 4.2 floors per column-step against 1.2).
BATCH_BLOCK = 64
#: ... and at most this many cells times columns per block (25 columns at N = 2000; 8 there
#: cost 2.6 floors per column-step, 25: 1.5-2.2, 51: 2.0-2.7)
BATCH_CELLS = 51_200

#: Outcomes of a column's step in :func:`batch_step`.
B_SOLVED, B_PYTHON = 0, 1
#: The per-column constants of :func:`batch_step` (columns of ``C``).
BATCH_CONSTANTS = ("tan_phi_c", "tan_phi_e", "chi", "D", "wall", "H", "h_scale")


def batch_step(C, tt, gp, dt, h, e, d, u, todo, Kg, eta, P, rtol, max_secant, roundoff,
               mode_tol, tol, code, mode, evals, res, comp, gbs, smax, q, u_new, y_new, t_new,
               rec_row, rec_int, rec_mode, rec_stat, rel, has_hint):
    """One step of ``K`` independent columns (:func:`lcp_basal.batch.simulate_batch`): for
    each column ``k`` with ``todo[k]``, exactly what one run's step does on the compiled
    route -- ``MovingGrid.pose`` (the guess, the arrest thickness, the step's numbers),
    ``enumeration``'s bypass test and secant search (:func:`thickness`), the core's residual
    check (:func:`residuals`; the verdict itself is applied by the caller), ``read``
    (``settle``, the mode label, the profile) -- with the same operations in the same order,
    so the answers are the same to the bit. The columns are taken in blocks, each transposed
    into lanes (``vnT[:, j]``), so that the sweeps, the back-substitution and the residual rows
    run across the columns in SIMD lanes (:func:`forward_many`, :func:`thickness_many`,
    :func:`back_many`, :func:`residuals_many`); the states stay one row per column (``u[k]``,
    read and written contiguously: a column-major state, strided, defeated the prefetcher,
    3x slower at N = 2000, K = 100).

    ``code[k]``: :data:`B_SOLVED` (an answer, its residuals in ``res``, ``comp``: the caller
    applies the core's verdict, :func:`lcp_basal.verdict.accepts`) or :data:`B_PYTHON` (the
    Python search must decide, or a start from rest: the caller takes that step the ordinary
    way). The new state goes to ``h, e, d`` (in place), ``u_new``, ``y_new`` (the columns
    answered), ``mode`` (the codes of :func:`thickness`, 5 = rest), ``gbs``, ``smax``, ``q``.
    """
    K, N = u.shape[0], u.shape[1] - 1
    # the columns with a layer (a start from rest takes the ordinary path), and their old
    # velocities gathered row by row (memory order), with max |v| per column (absmax)
    Ka = 0
    for k in range(K):
        if todo[k]:
            if h[k] > 0.0:
                Ka += 1
            else:
                code[k] = B_PYTHON
    idx = np.empty(Ka, dtype=np.int64)
    j = 0
    for k in range(K):
        if todo[k] and h[k] > 0.0:
            idx[j] = k
            j += 1
    # blocks of columns small enough for the sweeps to stay in the cache
    B = max(8, min(BATCH_BLOCK, BATCH_CELLS // N))
    for b0 in range(0, Ka, B):
        _batch_block(C, tt, gp, dt, h, e, d, u, Kg, eta, P, rtol, max_secant, roundoff,
                     mode_tol, tol, code, mode, evals, res, comp, gbs, smax, q, u_new, y_new,
                     idx[b0:b0 + B], t_new, rec_row, rec_int, rec_mode, rec_stat, rel,
                     has_hint)


def _batch_block(C, tt, gp, dt, h, e, d, u, Kg, eta, P, rtol, max_secant, roundoff, mode_tol,
                 tol, code, mode, evals, res, comp, gbs, smax, q, u_new, y_new, idx, t_new,
                 rec_row, rec_int, rec_mode, rec_stat, rel, has_hint):
    """:func:`batch_step` for the columns ``idx`` (one block)."""
    K, N = u.shape[0], u.shape[1] - 1
    Ka = idx.size
    # the block's old velocities, transposed (lanes), and max |v| per column (absmax)
    vnT = np.empty((N, Ka))
    vmax = np.zeros(Ka)
    vnan = np.zeros(Ka, dtype=np.bool_)
    for j in range(Ka):
        uk = u[idx[j]]
        m = 0.0
        for i in range(N):
            x = uk[i]
            vnT[i, j] = x
            a = abs(x)
            if a != a:
                vnan[j] = True
            elif a > m:
                m = a
        vmax[j] = m
    guesses = np.empty(K)
    for j in range(Ka):
        k = idx[j]
        # MovingGrid.pose, MovingGridStep.__init__ and bind (absmax: NaN if any velocity is)
        h_guess = _pose(P[k], N, dt, h[k], e[k], d[k], tt[k], gp[k], C[k],
                        math.nan if vnan[j] else vmax[j])
        guesses[k] = h_guess
        code[k] = B_SOLVED
    cpT = np.empty((N, Ka))
    dpT = np.empty((N, Ka))
    ms = np.empty(Ka, dtype=np.int64)
    hzs = np.empty(Ka)
    evs = np.empty(Ka, dtype=np.int64)
    gs = np.empty(Ka)
    Us = np.empty(Ka)
    for j in range(Ka):
        gs[j] = guesses[idx[j]]
        Us[j] = P[idx[j], I_U]
    thickness_many(P, idx, Kg, vnT, gs, rtol, max_secant, roundoff, mode_tol, cpT, dpT, ms, hzs,
                   evs)
    # the answers: z = (v/U, rates) -- the velocities of every column in one back-substitution
    ZT = np.empty((N, Ka))
    back_many(cpT, dpT, Us, ZT)
    Z = np.zeros((Ka, 3))
    nz = np.full(Ka, N + 2)
    for j in range(Ka):
        k = idx[j]
        Pk = P[k]
        m, hz = ms[j], hzs[j]
        evals[k] = evs[j]
        if m == UNDECIDED:
            code[k] = B_PYTHON
            continue
        free_rate = Pk[I_FREE] != 0.0
        has_floor = Pk[I_FLOOR] != 0.0
        nz[j] = N + (1 if free_rate else (2 if not has_floor else 3))
        _pack_rates(Pk, Kg, vnT[:, j], dpT[N - 1, j], hz, Z[j])
    # the core's residual check of every answer (the verdict on them is the caller's)
    R = np.empty((5, Ka))
    residuals_many(P, idx, Kg, vnT, ZT, Z, nz, R)
    hs = np.zeros(Ka)
    cols = np.zeros(Ka, dtype=np.bool_)
    for j in range(Ka):
        k = idx[j]
        m = ms[j]
        if m == UNDECIDED:
            continue
        Pk = P[k]
        hn = h[k]
        H, h_scale = C[k, 5], C[k, 6]
        has_floor = not math.isnan(H)
        free_rate = Pk[I_FREE] != 0.0
        U = Pk[I_U]
        h_arrest = Pk[I_HARR]
        res[k] = R[4, j]
        comp[k] = R[2, j]
        code[k] = B_SOLVED
        # MovingGrid._read_compiled: settle (exact), the label, the profile
        zN = Z[j]
        hnew = hn + dt * U * zN[0] if free_rate else hn + dt * U * (zN[0] - zN[1])
        ell_h = max(hn, hnew, h_scale)
        if has_floor and abs(hnew - H) <= max(tol, 1e-12) * ell_h:
            hnew = H
        if abs(hnew - hn) <= 1e-12 * ell_h:
            hnew = hn
        if hnew <= h_arrest * (1.0 + 1e-6):
            hnew = 0.0
        if m == ENTRAIN or m == DETRAIN:
            if hnew <= 0.0:
                m = 5
            else:
                sc = max(tol, 1e-12) * max(hn, hnew, h_scale)
                dh = hnew - hn
                if has_floor and hnew >= H - sc:
                    m = FLOOR
                elif dh > sc:
                    m = ENTRAIN
                elif dh < -sc:
                    m = DETRAIN
                else:
                    m = BYPASS
        if hnew == 0.0:
            mode[k] = 5
            e[k] = 0.0
            d[k] = hn / dt
            h[k] = 0.0
            for i in range(N + 1):
                u_new[k, i] = 0.0
                y_new[k, i] = eta[i] * 0.0
            gbs[k] = 0.0
            smax[k] = 0.0
            q[k] = 0.0
            continue
        mode[k] = m
        e[k] = max(hnew - hn, 0.0) / dt
        d[k] = max(hn - hnew, 0.0) / dt
        h[k] = hnew
        hs[j] = hnew
        cols[j] = True
    profile_many(P, idx, Kg, vnT, ZT, hs, eta, u_new, y_new, cols, gbs, smax, q)
    # the answered columns' records (the time loop's row: t, h, u(0), q, gamma_b, max shear
    # rate, e, d, residual, complementarity, setup time; the caller adds the solve time and
    # drops the rows of answers the core's verdict rejects) and MovingGrid.warm_start's hint
    for j in range(Ka):
        k = idx[j]
        if ms[j] == UNDECIDED:
            continue
        hn = P[k, I_HN]
        row = rec_row[k]
        row[0] = t_new
        row[1] = h[k]
        row[2] = u_new[k, 0]
        row[3] = q[k]
        row[4] = gbs[k]
        row[5] = smax[k]
        row[6] = e[k]
        row[7] = d[k]
        row[8] = res[k]
        row[9] = comp[k]
        row[10] = 0.0
        rec_int[k, 0] = evals[k]
        rec_int[k, 1] = 1
        rec_mode[k] = mode[k]
        rec_stat[k] = 2
        hint = h[k] > 0.0 and hn > 0.0
        has_hint[k] = hint
        rel[k] = abs(h[k] - hn) / hn if hint else 0.0


def rest_record(row, st, t_new):
    """The record ``row`` of a step at rest to ``t_new`` (``Formulation.advance``: the column
    stays at rest, the state ``st`` keeps its profile numbers and its rates become 0): the
    chunk kernels' common bookkeeping of such a step (this one's, the lagged and the one-call
    Newton chunks')."""
    row[0], row[1], row[2], row[3] = t_new, st[0], st[3], st[4]
    row[4], row[5], row[6], row[7] = st[5], st[6], 0.0, 0.0
    row[8], row[9], row[10], row[11] = 0.0, 0.0, 0.0, 0.0
    st[1], st[2] = 0.0, 0.0


def _pose(Pk, N, dt, hn, e, d, tt, g, Ck, vmax):
    """``MovingGrid.pose`` of a step from a layer ``hn > 0`` (its ``_thickness_guess``, the
    arrest thickness) and ``MovingGridStep.__init__`` / ``bind``: the step's numbers into
    ``Pk`` (the layout of :data:`PARAMS`), with the same operations in the same order;
    ``Ck`` holds the column's :data:`BATCH_CONSTANTS`, ``vmax`` is ``max |v^n|``. Returns the
    predicted thickness ``h_guess``."""
    tpc, tpe, chi, D, wall, H, h_scale = Ck[0], Ck[1], Ck[2], Ck[3], Ck[4], Ck[5], Ck[6]
    has_floor = not math.isnan(H)
    # MovingGrid.pose / _thickness_guess
    change = dt * (e - d)
    h_guess = hn + max(min(change, 0.25 * hn), -0.25 * hn)
    h_arrest = 1e-3 * min(D, chi * D, hn)
    G = g * (tt - tpc)
    U = max(vmax, abs(G) * dt, g * (tpe - tpc) * dt)
    if not (U > 0.0 and math.isfinite(U)):
        U = 1.0
    free_rate = tpe == tpc and not has_floor
    thin_max = max(hn - h_arrest, 0.0) / (dt * U)
    Pk[I_N] = N
    Pk[I_DETA] = 1.0 / N
    Pk[I_HN] = hn
    Pk[I_DT] = dt
    Pk[I_G] = G
    Pk[I_GP] = g
    Pk[I_WALL] = wall
    Pk[I_VISC] = chi * D * math.sqrt(g)
    Pk[I_GMC] = (tpe - tpc) / (chi * D)
    Pk[I_H] = H
    Pk[I_ELL] = max(hn, h_scale)
    Pk[I_HARR] = h_arrest
    Pk[I_U] = U
    Pk[I_HSC] = h_scale
    Pk[I_REST] = 0.0
    Pk[I_FREE] = 1.0 if free_rate else 0.0
    Pk[I_FLOOR] = 1.0 if has_floor else 0.0
    Pk[I_LB] = -thin_max
    Pk[I_UB] = thin_max
    return h_guess


def _pack_rates(P, Kg, vn, vl, h, zt):
    """The rates of :func:`pack` (``zt = z[N:]``), ``vl = v_{N-1}`` of the sweep at ``h``."""
    U, dt, hn = P[I_U], P[I_DT], P[I_HN]
    if P[I_FREE] != 0.0:
        zt[0] = (h - hn) / dt / U
        return
    zt[0] = max(h - hn, 0.0) / dt / U
    zt[1] = max(hn - h, 0.0) / dt / U
    if P[I_FLOOR] != 0.0:
        phi = 0.0
        if h >= P[I_H]:
            gb = shear(P, Kg, vn, vl, h)
            phi = max(-P[I_ELL] * (gamma_max(P, h) - gb), 0.0)
        zt[2] = phi / U


#: Why :func:`chunk` stopped before the end of its steps: it ran them all; a start from rest
#: (``h^n = 0`` and driven); the compiled search left the step undecided (the Python search
#: decides); a velocity or a residual that is not finite.
C_DONE, C_START, C_UNDECIDED, C_NAN = 0, 1, 2, 3
#: The per-step state scalars of :func:`chunk` (``st``), in this order.
CHUNK_STATE = ("h", "e", "d", "surface_velocity", "discharge", "basal_shear_rate",
               "max_shear_rate")


def chunk(Ck, tts, gps, times, j0, j1, st, ua, ya, ub, yb, Kg, eta, P, S, z, out, rtol,
          max_secant, roundoff, mode_tol, tol, rec_f, rec_i, rec_m, rec_s, hint):
    """The fixed steps ``times[j0 - 1] -> times[j0] -> ... -> times[j1 - 1]`` of one column,
    each exactly as the compiled per-step route takes it (``MovingGrid.pose``, ``enumeration``'s
    bypass test and secant search :func:`thickness`, the core's residual check
    :func:`residuals` -- the very function the verdict calls on this route --, and
    ``MovingGrid._read_compiled``: ``settle``, the mode label, :func:`profile`), or a step at
    rest and not driven as ``Formulation.advance`` takes it; the same operations in the same
    order, so the numbers are those of the per-step route to the bit.

    It does not judge: each step's scaled residual goes to its record (``rec_f[i, 8]``) and the
    time loop applies the core's verdict to them afterwards (:func:`lcp_basal.verdict.accepts`;
    it re-runs the chunk up to a rejected step, which the per-step route then takes). It stops
    before a step it cannot take. Returns ``(i, reason, swapped)``: ``i`` steps taken,
    ``reason`` one of :data:`C_START`, :data:`C_UNDECIDED`, :data:`C_NAN` (:data:`C_DONE`
    after all), ``swapped`` True when the last state is in ``ub, yb`` (else ``ua, ya``).

    ``Ck``: the column's :data:`BATCH_CONSTANTS`; ``tts, gps``: ``tan theta`` and ``g_perp``
    at each step's middle (one entry: the same for every step); ``st``: the state's
    :data:`CHUNK_STATE` (updated); ``ua, ya``: its profile ``u, y`` (``N + 1`` nodes),
    ``ub, yb`` the buffers of the next one (the two swap at every step solved); ``hint =
    (has_hint, rel_change)``: ``MovingGrid.warm_start``'s hint after the last step that solved
    (updated). Records per step: ``rec_f[i]`` the
    StepBuffer row (t, h, u(0), q, gamma_b, max shear rate, e, d, residual, complementarity,
    setup 0, solve time left to the caller), ``rec_i[i] = (evaluations, solves)``,
    ``rec_m[i]`` the mode (codes of :func:`thickness`, 5 = rest), ``rec_s[i]`` 2 (solved) or 3
    (taken by the formulation: ``none``).
    """
    N = ua.size - 1
    swapped = False
    inf = math.inf
    tpe = Ck[1]
    H, h_scale = Ck[5], Ck[6]
    has_floor = not math.isnan(H)
    snap = max(tol, 1e-12)
    const = tts.size == 1
    for i in range(j1 - j0):
        j = j0 + i
        t_new = times[j]
        dt = t_new - times[j - 1]
        tt = tts[0] if const else tts[i]
        g = gps[0] if const else gps[i]
        hn = st[0]
        row = rec_f[i]
        if hn == 0.0:
            if tt > tpe:       # a start from rest: the per-step route takes it
                return i, C_START, swapped
            # Formulation.advance: the column stays at rest, moved to t_new
            rest_record(row, st, t_new)
            rec_i[i, 0], rec_i[i, 1] = 0, 0
            rec_m[i], rec_s[i] = 5, 3
            continue
        vn = ua[:N]
        vmax = absmax(vn)
        if vmax != vmax:
            return i, C_NAN, swapped
        guess = _pose(P, N, dt, hn, st[1], st[2], tt, g, Ck, vmax)
        free_rate = P[I_FREE] != 0.0
        nz = N + (1 if free_rate else (2 if not has_floor else 3))
        zz = z[:nz]
        m, hz, evals = thickness(P, Kg, vn, S, guess, rtol, max_secant, roundoff, mode_tol, zz)
        if m == UNDECIDED:
            return i, C_UNDECIDED, swapped
        # the core's residual check (its verdict on it is the caller's)
        residuals(P, Kg, vn, zz, out)
        res, comp = out[4], out[2]
        if not res < inf:
            return i, C_NAN, swapped
        # MovingGrid._read_compiled: settle (exact), the label, the profile
        U = P[I_U]
        if free_rate:
            hnew = hn + dt * U * zz[N]
        else:
            hnew = hn + dt * U * (zz[N] - zz[N + 1])
        ell_h = max(hn, hnew, h_scale)
        if has_floor and abs(hnew - H) <= snap * ell_h:
            hnew = H
        if abs(hnew - hn) <= 1e-12 * ell_h:
            hnew = hn
        if hnew <= P[I_HARR] * (1.0 + 1e-6):
            hnew = 0.0
        if m == ENTRAIN or m == DETRAIN:
            if hnew <= 0.0:
                m = 5
            else:
                sc = snap * max(hn, hnew, h_scale)
                dh = hnew - hn
                if has_floor and hnew >= H - sc:
                    m = FLOOR
                elif dh > sc:
                    m = ENTRAIN
                elif dh < -sc:
                    m = DETRAIN
                else:
                    m = BYPASS
        un, yn = ub, yb
        if hnew == 0.0:
            m = 5
            e_new, d_new = 0.0, hn / dt
            for k in range(N + 1):
                un[k] = 0.0
                yn[k] = eta[k] * 0.0
            gb, smax, q = 0.0, 0.0, 0.0
        else:
            e_new = max(hnew - hn, 0.0) / dt
            d_new = max(hn - hnew, 0.0) / dt
            gb, sm, q = profile(P, Kg, vn, zz, hnew, eta, un, yn)
            smax = max(sm, gb)
        ua, ub, ya, yb = ub, ua, yb, ya
        swapped = not swapped
        st[0], st[1], st[2], st[3] = hnew, e_new, d_new, un[0]
        st[4], st[5], st[6] = q, gb, smax
        row[0], row[1], row[2], row[3] = t_new, hnew, un[0], q
        row[4], row[5], row[6], row[7] = gb, smax, e_new, d_new
        row[8], row[9], row[10], row[11] = res, comp, 0.0, 0.0
        rec_i[i, 0], rec_i[i, 1] = evals, 1
        rec_m[i], rec_s[i] = m, 2
        # FixedSteps: MovingGrid.warm_start's hint after every step that solved
        has = hnew > 0.0 and hn > 0.0
        hint[0] = 1.0 if has else 0.0
        hint[1] = abs(hnew - hn) / hn if has else 0.0
    return j1 - j0, C_DONE, swapped


#: the entry points (compiled) and the functions they call (registered as jitable)
_FUNCTIONS = ("forward", "back", "shear", "reduced", "bypass", "secant", "residuals",
              "pack", "thickness", "profile", "absmax", "batch_step", "chunk")
_CALLED = ("_coefficients", "_scalars", "gamma_max", "forward", "back", "shear",
           "reduced", "bypass", "secant", "pack", "thickness", "residuals", "profile",
           "absmax", "forward_many", "back_many", "thickness_many",
           "_residual_tail", "residuals_many", "profile_many", "_pack_rates", "_batch_block",
           "v0_many", "_pose", "rest_record")


# ---------------------------------------------------------------------------------------------
# compilation (numba is imported on the first compiled step, never by ``import``; the loading,
# the fallback and the compile statistics are lcp_basal._compiled.Kernel's, as for Lemke's
# kernel and the verdict's)

#: IEEE division (inf/nan as numpy) instead of Python's ZeroDivisionError check per division
_JIT = MappingProxyType({"error_model": "numpy", "cache": True})
_INLINE = MappingProxyType({"error_model": "numpy"})


def numba_available() -> bool:
    """True if numba imports (imports it)."""
    return _compiled.numba() is not None


def _build(numba):
    from numba.extending import register_jitable
    t0 = time.perf_counter()
    g = globals()
    # the functions the kernels call are registered as jitable (they stay these Python
    # functions, and compile inline where a kernel calls them); the entry points are compiled
    for name in _CALLED:
        register_jitable(**_INLINE)(g[name])
    compiled = {name: numba.njit(**_JIT)(g[name]) for name in _FUNCTIONS}
    _compiled.drop_stale_caches(list(compiled.values()))
    ns = SimpleNamespace(**compiled)
    # compile (or load) every kernel now, on a small step, so that the first real step is not
    # slowed and the time is reported
    _warm(ns)
    stats = [compiled[k].stats for k in _FUNCTIONS]
    hits = sum(sum(s.cache_hits.values()) for s in stats)
    return ns, dict(numba=numba.__version__, seconds=time.perf_counter() - t0, cache=True,
                    cache_hit=bool(hits), cache_path=stats[0].cache_path)


def _warm(ns):
    N = 8
    P = np.zeros(NP)
    P[I_N], P[I_DETA], P[I_HN], P[I_DT], P[I_G], P[I_GP] = N, 1.0 / N, 0.01, 0.01, 1.0, 9.8
    P[I_VISC], P[I_GMC], P[I_H], P[I_ELL], P[I_HARR], P[I_U] = 0.01, 1.0, math.nan, 0.01, 1e-6, 1.0
    P[I_HSC], P[I_UB] = 0.001, 1.0
    K = np.ones((4, N))
    vn = np.zeros(N)
    S = np.empty((3, N))
    x = np.empty(N)
    z = np.zeros(N + 2)
    ns.bypass(P, K, vn, S, x)
    ns.secant(P, K, vn, S, True, 0.01, 1.0, 0.011, 0.01, math.inf, 4e-15, 3, 1e-10)
    ns.thickness(P, K, vn, S, 0.011, 4e-15, 3, 1e-10, 1e-11, z)
    ns.residuals(P, K, vn, z, np.empty(5))
    ns.profile(P, K, vn, z, 0.01, np.ones(N + 1), np.empty(N + 1), np.empty(N + 1))
    ns.reduced(P, K, vn, S, 0.01, False)
    ns.back(S, x, 1.0)
    ns.pack(P, K, vn, S, 0.01, z)
    ns.shear(P, K, vn, 0.1, 0.01)
    ns.forward(P, K, vn, S, 0.01)
    ns.absmax(vn)
    # one step of a chunk, at rest and not driven, and one from a layer
    Ck = np.array((0.5, 0.6, 0.5, 0.001, 0.0, math.nan, 0.001))
    tts, gps, times = np.array((0.4,)), np.array((9.8,)), np.array((0.0, 0.01, 0.02))
    ua, ub = np.full(N + 1, 0.1), np.empty(N + 1)
    ya, yb = np.linspace(0.0, 0.01, N + 1), np.empty(N + 1)
    ua[N] = 0.0
    st = np.array((0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    rec_f, rec_i = np.empty((2, 12)), np.empty((2, 2), dtype=np.int64)
    rec_m, rec_s = np.empty(2, dtype=np.int8), np.empty(2, dtype=np.int8)
    for h0 in (0.0, 0.01):
        st[0] = h0
        ns.chunk(Ck, tts, gps, times, 1, 3, st, ua, ya, ub, yb, K, np.linspace(0.0, 1.0, N + 1),
                 np.zeros(NP), np.empty((3, N)), np.empty(N + 3), np.empty(5), 4e-15, 3, 1e-10,
                 1e-11, 1e-9, rec_f, rec_i, rec_m, rec_s, np.zeros(2))


#: The compiled kernels (a namespace of this module's functions), built on the first compiled
#: step: a code cache, not solver state (it holds nothing of a problem or run and changes no
#: result beyond round-off, which tests/test_moving_grid_kernel.py bounds).
KERNELS = _compiled.Kernel("the moving-grid kernels", None, build=_build, owner="moving_grid",
                           fallback="the numpy reference runs instead")


def get(kind: str = "auto"):
    """The compiled kernels (a namespace of the functions of this module), or ``None`` for the
    numpy reference path: ``"python"`` always, ``"auto"`` when numba is missing or cannot
    compile them (said once, with a warning), ``"numba"`` raises ``ImportError`` then."""
    ns, _ = KERNELS.get(kind)
    return ns


def compile_stats() -> dict:
    """How the compiled kernels were obtained in this process: ``seconds`` (compiling or
    loading from numba's on-disk cache, and a first call of each), ``cache``, ``cache_hit``,
    ``cache_path``, ``numba`` (version); empty before the first compiled step."""
    return KERNELS.stats()
