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

Compilation
-----------
:func:`get` returns the compiled functions (a namespace), building them on the first call of a
process with ``cache=True`` (numba's on-disk cache: later processes load them), or ``None`` for
the Python path (``kernel="python"``, or numba absent with ``kernel="auto"``), where the numpy
reference runs instead. :func:`compile_stats` says how long obtaining them took and whether the
cache served them. Nothing here keeps state of a problem or a run.
"""

from __future__ import annotations

import math
import threading
import time
from types import MappingProxyType, SimpleNamespace

import numpy as np

__all__ = ["get", "compile_stats", "numba_available", "Workspace", "PARAMS", "NP"]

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
    c = P[I_VISC] / h ** 1.5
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
    hoist loads from ``P`` over the stores into ``S``)."""
    N = vn.size
    k, A, dts, wall2 = _scalars(P, h)
    old = 0.0 if P[I_REST] != 0.0 else 1.0
    pw, pe, E, es = K[0], K[1], K[2], K[3]
    cp, dp = S[0], S[1]
    pw0 = pw[0]
    diag = 1.0 + k * 2.0 * pw0 + 0.25 * A
    upper = -k * 2.0 * pw0 - 0.25 * A
    rhs = (dts - wall2 * es[0]) + old * vn[0]
    c = upper / diag
    d = rhs / diag
    cp[0] = c
    dp[0] = d
    for i in range(1, N):
        pei = pe[i]
        pwi = pw[i]
        AE = A * E[i]
        lower = -k * pei + AE
        m = (1.0 + k * (pei + pwi)) - lower * c
        c = (-k * pwi - AE) / m
        d = (((dts - wall2 * es[i]) + old * vn[i]) - lower * d) / m
        cp[i] = c
        dp[i] = d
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
    has_floor = P[I_FLOOR] != 0.0
    rate = z[N] if free_rate else z[N] - z[N + 1]
    h = max(P[I_HN] + dt * U * rate, P[I_HARR])
    k, A, dts, wall2 = _scalars(P, h)
    old = 0.0 if P[I_REST] != 0.0 else 1.0
    pw, pe, E, es = K[0], K[1], K[2], K[3]
    tiny = ROUNDOFF_ULPS * _EPS
    eq = 0.0
    scaled = 0.0
    v_prev = 0.0
    vi = U * z[0]
    for i in range(N):
        v_next = U * z[i + 1] if i < N - 1 else 0.0
        if i == 0:
            pw0 = pw[0]
            lower = 0.0
            diag = 1.0 + k * 2.0 * pw0 + 0.25 * A
            upper = -k * 2.0 * pw0 - 0.25 * A
        else:
            pei = pe[i]
            pwi = pw[i]
            AE = A * E[i]
            lower = -k * pei + AE
            diag = 1.0 + k * (pei + pwi)
            upper = -k * pwi - AE
        rhs = (dts - wall2 * es[i]) + old * vn[i]
        t0 = diag * vi
        t1 = lower * v_prev
        t2 = upper * v_next
        Av = t0 + t1 + t2
        F = (Av - rhs) / diag / U
        aF = abs(F)
        if not aF <= inf:  # NaN
            aF = inf
        if aF > eq:
            eq = aF
        a = tiny * (abs(t0) + abs(rhs) + abs(t1) + abs(t2)) / (diag * U)
        s = max(aF - a, 0.0) / (1.0 / diag)
        if s > scaled:
            scaled = s
        v_prev = vi
        vi = v_next
    nat = eq
    feas = 0.0
    comp = 0.0
    bad = not eq < inf
    # the pair rows
    gb = shear(P, K, vn, U * z[N - 1], h)
    ell = P[I_ELL]
    gm = gamma_max(P, h)
    gam = gm if gm > 0.0 else max(abs(U * z[0]) / h, U / h)
    ell_h = max(P[I_HN], h, P[I_HSC])
    rate_scale = ell_h / (dt * U)
    pair_scale = ell * gam / U
    for j in range(n - N):
        zi = z[N + j]
        if free_rate:
            F = -ell * gb / U
            lb, ub = P[I_LB], inf
            sv, sm = rate_scale, pair_scale
        elif j == 0:
            F = ell * (gm - gb) / U
            if has_floor:
                F = F + z[N + 2]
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


#: Outcomes of a column's step in :func:`batch_step`.
B_SOLVED, B_PYTHON = 0, 1
#: The per-column constants of :func:`batch_step` (columns of ``C``).
BATCH_CONSTANTS = ("tan_phi_c", "tan_phi_e", "chi", "D", "wall", "H", "h_scale")


def batch_step(C, tt, gp, dt, h, e, d, u, todo, Kg, eta, P, S, z, out, rtol, max_secant,
               roundoff, mode_tol, tol, code, mode, evals, res, comp, gbs, smax, q, u_new,
               y_new):
    """One step of ``K`` independent columns (:func:`lcp_basal.batch.simulate_batch`): for
    each column ``k`` with ``todo[k]``, exactly what one run's step does on the compiled
    route -- ``MovingGrid.pose`` (the guess, the arrest thickness, the step's numbers),
    ``enumeration``'s bypass test and secant search (:func:`thickness`), the core's residual
    check (:func:`residuals`; the verdict itself is applied by the caller), ``read``
    (``settle``, the mode label, the profile) -- with the same operations in the same order,
    so the answers are the same to the bit.

    ``code[k]``: :data:`B_SOLVED` (an answer, its residuals in ``res``, ``comp``: the caller
    applies the core's verdict, :func:`lcp_basal.verdict.accepts`) or :data:`B_PYTHON` (the
    Python search must decide, or a start from rest: the caller takes that step the ordinary
    way). The new state goes to ``h, e, d`` (in place), ``u_new``,
    ``y_new``, ``mode`` (the codes of :func:`thickness`, 5 = rest), ``gbs``, ``smax``, ``q``.
    """
    K, N = u.shape[0], u.shape[1] - 1
    for k in range(K):
        if not todo[k]:
            continue
        hn = h[k]
        if not hn > 0.0:
            code[k] = B_PYTHON
            continue
        tpc, tpe, chi, D, wall, H, h_scale = C[k, 0], C[k, 1], C[k, 2], C[k, 3], C[k, 4], \
            C[k, 5], C[k, 6]
        has_floor = not math.isnan(H)
        vn = u[k, :N]
        # MovingGrid.pose / _thickness_guess
        change = dt * (e[k] - d[k])
        h_guess = hn + max(min(change, 0.25 * hn), -0.25 * hn)
        h_arrest = 1e-3 * min(D, chi * D, hn)
        # MovingGridStep.__init__ and bind
        g = gp[k]
        G = g * (tt[k] - tpc)
        U = max(absmax(vn), abs(G) * dt, g * (tpe - tpc) * dt)
        if not (U > 0.0 and math.isfinite(U)):
            U = 1.0
        free_rate = tpe == tpc and not has_floor
        thin_max = max(hn - h_arrest, 0.0) / (dt * U)
        Pk = P[k]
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
        n = N + (1 if free_rate else (2 if not has_floor else 3))
        zk = z[:n]
        m, hz, ev = thickness(Pk, Kg, vn, S, h_guess, rtol, max_secant, roundoff, mode_tol, zk)
        evals[k] = ev
        if m == UNDECIDED:
            code[k] = B_PYTHON
            continue
        # the core's residual check of the answer (the verdict on it is the caller's)
        residuals(Pk, Kg, vn, zk, out)
        res[k] = out[4]
        comp[k] = out[2]
        code[k] = B_SOLVED
        # MovingGrid._read_compiled: settle (exact), the label, the profile
        hnew = hn + dt * U * z[N] if free_rate else hn + dt * U * (z[N] - z[N + 1])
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
        gb, sm, qk = profile(Pk, Kg, vn, zk, hnew, eta, u_new[k], y_new[k])
        gbs[k] = gb
        smax[k] = max(sm, gb)
        q[k] = qk


#: the entry points (compiled) and the functions they call (registered as jitable)
_FUNCTIONS = ("forward", "back", "shear", "reduced", "bypass", "secant", "residuals",
              "pack", "thickness", "profile", "absmax", "batch_step")
_CALLED = ("_coefficients", "_scalars", "gamma_max", "forward", "back", "shear",
           "reduced", "bypass", "secant", "pack", "thickness", "residuals", "profile",
           "absmax")


# ---------------------------------------------------------------------------------------------
# compilation (numba is imported on the first compiled step, never by ``import``)
# The compiled code of these pure functions, per process: a code cache, not solver state (it
# holds nothing of a problem or run and changes no result beyond round-off, which
# tests/test_moving_grid_kernel.py bounds); tests/test_sessions.py lists these names.
_NUMBA: list = []
_STATS: dict = {}
_BROKEN: list = []
_COMPILED: list = []
_LOCK = threading.Lock()

#: IEEE division (inf/nan as numpy) instead of Python's ZeroDivisionError check per division
_JIT = MappingProxyType({"error_model": "numpy", "cache": True})
_INLINE = MappingProxyType({"error_model": "numpy"})


def _import_numba():
    if not _NUMBA:
        try:
            import numba
        except Exception:  # noqa: BLE001 - numba missing or broken: the Python path is used
            numba = None
        _NUMBA.append(numba)
    return _NUMBA[0]


def numba_available() -> bool:
    """True if numba imports (imports it)."""
    return _import_numba() is not None


def _build():
    numba = _import_numba()
    from numba.extending import register_jitable
    t0 = time.perf_counter()
    g = globals()
    # the functions the kernels call are registered as jitable (they stay these Python
    # functions, and compile inline where a kernel calls them); the entry points are compiled
    for name in _CALLED:
        register_jitable(**_INLINE)(g[name])
    compiled = {name: numba.njit(**_JIT)(g[name]) for name in _FUNCTIONS}
    ns = SimpleNamespace(**compiled)
    # compile (or load) every kernel now, on a small step, so that the first real step is not
    # slowed and the time is reported
    _warm(ns)
    stats = [compiled[k].stats for k in _FUNCTIONS]
    hits = sum(sum(s.cache_hits.values()) for s in stats)
    _STATS.update(numba=numba.__version__, seconds=time.perf_counter() - t0, cache=True,
                  cache_hit=bool(hits), cache_path=stats[0].cache_path)
    return ns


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


def get(kind: str = "auto"):
    """The compiled kernels (a namespace of the functions of this module), or ``None`` for the
    numpy reference path: ``"python"`` always, ``"auto"`` when numba is missing or cannot
    compile them (said once, with a warning), ``"numba"`` raises ``ImportError`` then."""
    if kind == "python":
        return None
    if _COMPILED:
        return _COMPILED[0]
    if _import_numba() is None:
        if kind == "numba":
            raise ImportError("numba is not importable")
        return None
    if _BROKEN:
        if kind == "numba":
            raise ImportError(f"numba cannot compile the moving-grid kernels here: {_BROKEN[0]}")
        return None
    with _LOCK:
        if _COMPILED:
            return _COMPILED[0]
        try:
            ns = _build()
        except Exception as exc:  # noqa: BLE001 - a numba that cannot compile: numpy, once said
            _BROKEN.append(f"{type(exc).__name__}: {exc}")
            if kind == "numba":
                raise ImportError(f"numba cannot compile the moving-grid kernels here: "
                                  f"{_BROKEN[0]}") from exc
            import warnings
            warnings.warn(f"moving_grid: numba cannot compile the step's kernels "
                          f"({_BROKEN[0]}); the numpy reference runs instead", RuntimeWarning,
                          stacklevel=3)
            return None
        _COMPILED.append(ns)
        return ns


def compile_stats() -> dict:
    """How the compiled kernels were obtained in this process: ``seconds`` (compiling or
    loading from numba's on-disk cache, and a first call of each), ``cache``, ``cache_hit``,
    ``cache_path``, ``numba`` (version); empty before the first compiled step."""
    return dict(_STATS)
