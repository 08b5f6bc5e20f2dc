r"""Chunks of the lagged moving grid's fixed steps with OSQP (issue 15).

The time loop may hand a formulation runs of consecutive fixed steps
(:class:`lcp_basal.stepping.FixedSteps`, ``fixed_chunks``). For ``moving_grid_linear`` with the
lean OSQP route, :class:`LaggedChunks` takes such a run with OSQP's call kept per step -- its
vector update and solve on the run's own workspace (the session's), from Python through the
extension object, so OSQP solves every step's QP as on the per-step route -- and the Python
around it replaced by one compiled call per step (:func:`_next`): the read of the last answer
(the core's KKT residuals of the QP, the verdict's tolerance, ``settle``, the profile, the
mode, the lag check) and the pose of the next step (``MovingGrid.pose`` and ``MovingGridStep``'s
numbers, the condensation, the dimensionless QP of ``MovingGridLinearStep``), on buffers the
runner owns. The operations are those of the per-step route in the same order
(``_moving_grid_kernel._pose``, ``shear``, ``reduced``; ``_lagged_kernel._condense``,
``_kkt``, ``_profile``; the scalar arithmetic of ``MovingGridLinearStep.__init__``, ``read``,
``implicit_thickness``, ``settle`` and ``_classify`` written out, ``h ** 2`` with a run-time
exponent so that it is ``pow`` as in Python and not a product), so the numbers are the per-step
route's to the bit (``tests/test_lagged_chunks.py``).

The chunk stops before a step it does not take, which the per-step path then takes from the
last accepted state:

* before solving: a start from rest, a step whose lagged QP is not convex (``k < 0``) or has
  non-finite data, no OSQP workspace yet (the per-step path sets it up);
* after solving (the per-step path then takes that step with OSQP's answer the chunk got,
  :func:`lcp_basal.solvers.osqp_.leave_pending`, so the step's QP is solved once, from the
  same workspace state, as on the per-step route): an OSQP status other than solved, a
  reversed lagged profile and a step the lag check flags (``REVERSE_FLOW``, ``_check_lag``:
  reported and taken as ``read`` takes them), and a step whose residual the verdict's
  tolerance rejects -- that one is in the block, so that the loop's verdict rejects it, and
  the loop's re-take of the chunk to just before it returns the steps already taken.

Timing: as :class:`lcp_basal_formulations.moving_grid._Chunks`, every solved step of a chunk
records the chunk's wall time over its solved steps as its ``solve_time``, ``setup_time = 0``.
"""

from __future__ import annotations

import math
import time
from types import MappingProxyType, SimpleNamespace

import numpy as np

from lcp_basal import _compiled
from lcp_basal.formulation import State

from . import _lagged_kernel as lk
from . import _moving_grid_kernel as mk

__all__ = ["LaggedChunks", "KERNEL"]

#: What :func:`_next` returns: a QP posed at step ``i`` (to be solved), every step taken, or why
#: it stopped at step ``i`` (module docstring)
(POSED, DONE, START, NOT_CONVEX, NOT_FINITE, REJECTED, REVERSED, LAGGED) = range(8)
#: the stops after a solve: the per-step path takes the step with OSQP's answer
AFTER_SOLVE = (REJECTED, REVERSED, LAGGED)
REASONS = ("posed", "done", "start from rest", "the lagged QP is not convex",
           "not finite", "rejected", "the lagged profile reverses the flow",
           "the lag check flags the step", "OSQP did not solve the QP",
           "no OSQP workspace yet")
_OSQP_STATUS, _NO_WORKSPACE = 8, 9
#: mode codes of the records (those of moving_grid's chunks)
MODES = ("?", "bypass", "floor", "entrain", "detrain", "rest")
STATUSES = ("?", "?", "solved", "none")

# the float settings of a run (F) and the per-step QP quantities (Q), by index
F_TOL, F_TWO, F_BIG, F_CHECK, F_REVERSE, F_LAG_MAX, F_RATIO_MAX = range(7)
Q_P, Q_QE, Q_QD, Q_LO, Q_UP, Q_R, Q_G0, Q_G1, Q_GMAX, Q_TV = range(10)
#: the packed buffer ``W`` of :func:`_next`: name -> slice
W_SLICES = MappingProxyType({
    "C": slice(0, 7), "F": slice(7, 14), "st": slice(14, 21), "lag": slice(21, 22),
    "cur": slice(22, 23), "Q": slice(23, 33), "Bq": slice(33, 35), "Bl": slice(35, 38),
    "Bu": slice(38, 41), "Blc": slice(41, 44), "Buc": slice(44, 47), "BPx": slice(47, 50),
    "hint": slice(50, 52)})
W_SIZE = 52
_I_DETA, _I_HN, _I_DT, _I_VISC = mk.I_DETA, mk.I_HN, mk.I_DT, mk.I_VISC
_I_GP, _I_GMC, _I_ELL, _I_U, _I_HARR = mk.I_GP, mk.I_GMC, mk.I_ELL, mk.I_U, mk.I_HARR


def _pose(Ck, N, dt, hn, e, d, tt, g, vn, P, K, X, cp, F, Q, Bq, Bl, Bu, Blc, Buc, BPx):
    """``MovingGridLinear.pose`` of a step from a layer ``hn > 0`` [m]: the step's numbers
    into ``P`` (``_moving_grid_kernel._pose``), ``v0, v1`` into ``X``, the QP's numbers into
    ``Q`` and its OSQP vectors (``q``, ``l``, ``u``, their clipped copies, ``P``'s CSC data)
    into ``B*``. Returns :data:`POSED`, :data:`NOT_CONVEX` or :data:`NOT_FINITE`."""
    vmax = mk.absmax(vn)
    if vmax != vmax:
        return NOT_FINITE
    mk._pose(P, N, dt, hn, e, d, tt, g, Ck, vmax)
    lk._condense(P, K, vn, X, cp)
    v0l = X[0, N - 1]
    v1l = X[1, N - 1]
    g0 = mk.shear(P, K, vn, v0l, hn)
    g01 = mk.shear(P, K, vn, v0l + v1l, hn)
    # MovingGridLinearStep.__init__, operation for operation
    c = P[_I_VISC] / hn ** 1.5
    w = 1.0 - 0.25 * P[_I_DETA]
    g1 = g01 - g0 - w * vn[N - 1] / (2.0 * c * hn ** F[F_TWO])
    gmax = P[_I_GMC] * math.sqrt(P[_I_GP] * max(hn, 0.0))
    ell = P[_I_ELL]
    k = -ell * g1
    if not k >= 0.0:
        return NOT_CONVEX
    gam = max(gmax, P[_I_U] / hn)
    stiff = max(1.0, k / (dt * gam))
    R = ell / (dt * stiff)
    p = k / (dt * gam * stiff)
    lo = -hn / (dt * R)
    H = Ck[5]
    floor = not math.isnan(H)
    up = (H - hn) / (dt * R) if floor else math.inf
    qe, qd = (gmax - g0) / gam, g0 / gam
    if not math.isfinite(p + qe + qd + lo + (up if floor else 0.0)):
        return NOT_FINITE
    Q[Q_P], Q[Q_QE], Q[Q_QD], Q[Q_LO], Q[Q_UP] = p, qe, qd, lo, up
    Q[Q_R], Q[Q_G0], Q[Q_G1], Q[Q_GMAX], Q[Q_TV] = R, g0, g1, gmax, 1.0 / c
    big = F[F_BIG]
    Bq[0], Bq[1] = qe, qd
    Bl[0], Bl[1], Bl[2] = 0.0, 0.0, lo
    Bu[0], Bu[1], Bu[2] = math.inf, math.inf, up
    # np.maximum(l, -OSQP_INFTY), np.minimum(u, OSQP_INFTY) of the lean route
    Blc[0], Blc[1], Blc[2] = 0.0, 0.0, lo if lo >= -big else -big
    Buc[0], Buc[1], Buc[2] = big, big, up if up <= big else big
    BPx[0], BPx[1], BPx[2] = p, -p, p
    return POSED


def _implicit_thickness(P, K, vn, S, Q, h, H):
    """``MovingGridLinearStep.implicit_thickness(h)`` [m] (compiled route)."""
    hn = P[_I_HN]
    entrain = h > hn
    r_h = mk.reduced(P, K, vn, S, h, entrain)
    if entrain:
        r_h = -r_h
    floor = not math.isnan(H)
    if entrain:
        r_n = Q[Q_GMAX] - Q[Q_G0]
        if floor and h >= H and r_h <= 0.0:
            return h
    else:
        r_n = Q[Q_G0]
    if r_h == r_n:
        return h if r_h == 0.0 else hn
    h_star = h - r_h * (h - hn) / (r_h - r_n)
    return min(max(h_star, 0.0), H if floor else math.inf)


def _read(P, K, vn, X, S, Q, Ck, F, xe, xd, y0, y1, y2, eta, un, yn, st, lag, row):
    """``MovingGridLinear.read`` of the answer ``x = (xe, xd)``, ``y`` (finite numbers) to the
    step posed in ``P, X, Q``, after the core's KKT residuals (``_lagged_kernel._kkt``) and the
    verdict's tolerance ``F[F_TOL]``: the new state into ``st``, ``un``, ``yn`` and the record
    ``row`` (and ``lag[0]``, the run's ``h_ref``). Returns ``(code, mode)``: 0 read,
    :data:`REJECTED` (``row[8]`` the residual), :data:`REVERSED` or :data:`LAGGED` (nothing
    written but the residual)."""
    p, qe, qd, lo, up = Q[Q_P], Q[Q_QE], Q[Q_QD], Q[Q_LO], Q[Q_UP]
    H = Ck[5]
    floor = not math.isnan(H)
    nat, comp, eqs, sc, finite = lk._kkt(p, qe, qd, lo, up, floor, xe, xd, y0, y1, y2)
    tol = F[F_TOL]
    row[8] = sc
    if not (finite and sc <= tol):
        return REJECTED, 0
    N = vn.size
    hn, dt = P[_I_HN], P[_I_DT]
    h_scale = Ck[6]
    sigma = (xe - xd) * Q[Q_R]
    h = hn + dt * sigma
    if floor and h > H:
        h = H
    # settle(nl, h, tol, resolved=_resolved(solution, tol))
    resolved = min(tol, sc)
    ell_h = max(max(hn, h), h_scale)
    if floor and abs(h - H) <= max(tol, 1e-12) * ell_h:
        h = H
    if abs(h - hn) <= max(resolved, 1e-12) * ell_h:
        h = hn
    if h <= P[_I_HARR] * (1.0 + 1e-6):
        h = 0.0
    if h > 0.0:
        vmin, vabs, smax, q = lk._profile(X[0], X[1], sigma, h, eta, un, yn)
        if vmin < -F[F_REVERSE] * vabs:
            return REVERSED, 0
        # _classify(nl, None, h, tol)
        scale = max(tol, 1e-12) * max(max(hn, h), h_scale)
        dh = h - hn
        if floor and h >= H - scale:
            mode = 2
        elif dh > scale:
            mode = 3
        elif dh < -scale:
            mode = 4
        else:
            mode = 1
        gb = Q[Q_G0] + (h - hn) / dt * Q[Q_G1]
    else:
        for i in range(N + 1):
            un[i] = 0.0
            yn[i] = eta[i] * h
        vmin, vabs, smax, q = 0.0, 0.0, 0.0, 0.0
        mode = 5
        gb = 0.0
    e = max(h - hn, 0.0) / dt
    d = max(hn - h, 0.0) / dt
    h_ref = max(max(lag[0], hn), h)
    if F[F_CHECK] != 0.0 and h > 0.0 and h != hn:
        ratio = dt / Q[Q_TV]
        h_star = _implicit_thickness(P, K, vn, S, Q, h, H)
        error = abs(h - h_star) / h_ref
        if not (ratio <= F[F_RATIO_MAX] and error <= F[F_LAG_MAX]):
            return LAGGED, 0
    lag[0] = h_ref
    smax = max(smax, gb) if h > 0.0 else 0.0
    st[0], st[1], st[2], st[3] = h, e, d, un[0]
    st[4], st[5], st[6] = q, gb, smax
    row[1], row[2], row[3] = h, un[0], q
    row[4], row[5], row[6], row[7] = gb, smax, e, d
    row[9], row[10], row[11] = comp, 0.0, 0.0
    return 0, mode


def _next(i, n, j0, xe, xd, y0, y1, y2, W, tts, gps, times, UY, K, eta, P, WK, rows, MS):
    """Read the answer ``(xe, xd), (y0, y1, y2)`` to the step ``i`` posed last (``i < 0``: none),
    then take the steps at rest that are not driven (``Formulation.advance``) and pose the next
    step: returns ``(i, code)``, the step the chunk stands at and :data:`POSED` (its QP in
    ``Q``, ``B*``) or why it stops there (:data:`DONE` with ``i = n``).

    The buffers come packed (a call costs about 0.1 us per array argument, a fifth of what
    the step's work does): ``W`` holds the scene's constants ``Ck`` (moving_grid's
    ``BATCH_CONSTANTS``), the settings ``F``, the state's scalars ``st`` (moving_grid's
    ``CHUNK_STATE``), the run's ``h_ref``, which of the two profile buffers holds the
    state's, the QP's numbers ``Q`` and OSQP vectors ``B*``, and ``MovingGrid.warm_start``'s
    hint after the last step that solved (the layout of :data:`W_SLICES`); ``UY``: the two
    profile buffers ``u`` and then the two ``y``; ``WK``: ``v0, v1``, the condensation's
    scratch and the forward sweep's; records per step in ``rows`` (the StepBuffer row) and
    ``MS`` (modes, statuses)."""
    Ck, F, st, lag, cur = W[0:7], W[7:14], W[14:21], W[21:22], W[22:23]
    Q, Bq, Bl, Bu = W[23:33], W[33:35], W[35:38], W[38:41]
    Blc, Buc, BPx, hint = W[41:44], W[44:47], W[47:50], W[50:52]
    U, Y = UY[0:2], UY[2:4]
    X, cp, S = WK[0:2], WK[2], WK[3:6]
    modes, stats = MS[0], MS[1]
    N = U.shape[1] - 1
    if i >= 0:
        c = int(cur[0])
        hn = st[0]
        vn = U[c, :N]
        code, mode = _read(P, K, vn, X, S, Q, Ck, F, xe, xd, y0, y1, y2, eta, U[1 - c],
                           Y[1 - c], st, lag, rows[i])
        if code != 0:
            return i, code
        cur[0] = 1.0 - c
        rows[i, 0] = times[j0 + i]
        modes[i], stats[i] = mode, 2
        h = st[0]
        has = h > 0.0 and hn > 0.0
        hint[0] = 1.0 if has else 0.0
        hint[1] = abs(h - hn) / hn if has else 0.0
        i += 1
    else:
        i = 0
    const = tts.size == 1
    tpe = Ck[1]
    while i < n:
        j = j0 + i
        t_new = times[j]
        dt = t_new - times[j - 1]
        tt = tts[0] if const else tts[i]
        g = gps[0] if const else gps[i]
        hn = st[0]
        if hn == 0.0:
            if tt > tpe:
                return i, START
            # Formulation.advance: the column stays at rest, moved to t_new
            row = rows[i]
            mk.rest_record(row, st, t_new)
            modes[i], stats[i] = 5, 3
            i += 1
            continue
        c = int(cur[0])
        code = _pose(Ck, N, dt, hn, st[1], st[2], tt, g, U[c, :N], P, K, X, cp, F, Q, Bq, Bl,
                     Bu, Blc, Buc, BPx)
        return i, code
    return n, DONE


def _warm(ns):
    N = 8
    W = np.zeros(W_SIZE)
    W[W_SLICES["C"]] = (0.5, 0.6, 0.5, 0.001, 0.0, math.nan, 0.001)
    W[W_SLICES["F"]] = (1e-6, 2.0, 1e30, 1.0, 1e-9, 0.25, 1.0)
    W[W_SLICES["st"]] = (0.01, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0)
    W[W_SLICES["lag"]] = 0.01
    UY = np.zeros((4, N + 1))
    UY[0, :N] = 0.1
    UY[2] = np.linspace(0.0, 0.01, N + 1)
    eta = np.linspace(0.0, 1.0, N + 1)
    eta.flags.writeable = False   # moving_grid's nodes and grid constants are read-only
    K = np.ones((4, N))
    K.flags.writeable = False
    args = (W, np.array((0.7,)), np.array((9.8,)), np.array((0.0, 0.01, 0.02, 0.03)), UY, K,
            eta, np.zeros(mk.NP), np.empty((6, N)), np.empty((3, 12)),
            np.zeros((2, 3), dtype=np.int8))
    i, code = ns.next(-1, 3, 1, 0.0, 0.0, 0.0, 0.0, 0.0, *args)
    ns.next(i, 3, 1, 0.01, 0.0, 0.0, 0.0, 0.0, *args)


def _build(numba):
    from numba.extending import register_jitable
    t0 = time.perf_counter()
    # the kernels call moving_grid's and the lagged step's functions, registered as jitable by
    # their own builds (and _lagged_kernel's compiled ones by this one)
    mk.get("numba")
    lk.KERNEL.get("numba")
    for fn in (lk._condense, lk._kkt, lk._profile, _pose, _implicit_thickness, _read):
        register_jitable(**_compiled.JIT)(fn)
    nxt = numba.njit(**dict(_compiled.JIT, cache=True))(_next)
    # the kernels inline the two kernel files' functions: numba's cache of this file alone
    # would not see an edit of them
    _compiled.drop_stale_caches([nxt], inlined=(lk, mk))
    ns = SimpleNamespace(next=nxt)
    _warm(ns)
    hits = sum(nxt.stats.cache_hits.values())
    return ns, dict(numba=numba.__version__, seconds=time.perf_counter() - t0, cache=True,
                    cache_hit=bool(hits), cache_path=nxt.stats.cache_path)


#: The compiled chunk kernel (a namespace ``next``; a code cache: nothing of a problem or run)
KERNEL = _compiled.Kernel("the lagged moving grid's chunk kernel", None, build=_build,
                          owner="moving_grid_linear",
                          fallback="the lagged steps are taken one by one")


class LaggedChunks:
    """Consecutive fixed steps of one ``moving_grid_linear`` run with the lean OSQP route
    (module docstring); one runner per run, made by
    :meth:`~lcp_basal_formulations.moving_grid_linear.MovingGridLinear.fixed_chunks`, holding
    the run's buffers and using the run's OSQP session (its workspace, its silencer)."""

    MODES, STATUSES = MODES, STATUSES

    def __init__(self, form, scene, solver, session, ns):
        from lcp_basal.solvers import osqp_
        from .moving_grid import _kernel_grid, _nodes
        from .moving_grid_linear import (LAG_ERROR_MAX, REVERSE_FLOW, VISCOUS_RATIO_MAX,
                                         LagRecord, MovingGridLinearStep, _A_CSC_DATA, _record)
        self._record, self._LagRecord = _record, LagRecord
        N = form.cells
        self.cells, self.form, self.scene, self.ns = N, form, scene, ns
        self.solver, self.session, self.osqp = solver, session, osqp_
        self.key = ("osqp_lean", MovingGridLinearStep.osqp_pattern) + \
            (() if session.solver is solver else (solver,))
        H = scene.H
        # the kernel's packed buffer (W_SLICES)
        self.W = W = np.zeros(W_SIZE)
        for name, where in W_SLICES.items():
            setattr(self, name, W[where])   # views: what the kernel and OSQP read and write
        # MovingGrid.pose's numbers of the scene (moving_grid's BATCH_CONSTANTS)
        self.C[:] = (scene.tan_phi_c, scene.tan_phi_e, scene.grains.chi, scene.grains.D,
                     scene.wall_coefficient, math.nan if H is None else H,
                     min(scene.grains.D, H or math.inf))
        self.F[:] = (solver.tol, 2.0, math.nan, 0.0, REVERSE_FLOW, LAG_ERROR_MAX,
                     VISCOUS_RATIO_MAX)
        self.constant = len(scene.protocol.schedule) == 1
        if self.constant:
            self.tts = np.array((scene.tan_theta(0.0),))
            self.gps = np.array((scene.g_perp(0.0),))
        self.Kg, self.eta = _kernel_grid(N), _nodes(N)
        self.UY = np.empty((4, N + 1))
        self.U, self.Y = self.UY[0:2], self.UY[2:4]
        self.P, self.WK = np.zeros(mk.NP), np.empty((6, N))
        self.Ax = _A_CSC_DATA
        self._last = None

    def take(self, state: State, times, j0: int, j1: int):
        """The steps to ``times[j0]``, ..., ``times[j1 - 1]`` from ``state`` (at
        ``times[j0 - 1]``), up to the first the chunk does not take: a
        :class:`lcp_basal.stepping.StepBlock`, unjudged."""
        from lcp_basal.stepping import StepBlock
        last = self._last
        self._last = None
        if last is not None and last[0] is state and last[1] == j0:
            # the loop's re-take to just before the step its verdict rejected: the steps taken
            # (OSQP's workspace has moved past them; they cannot be solved again)
            if j1 != j0 + last[2]:  # pragma: no cover - the loop re-takes to that step only
                raise RuntimeError(f"a lagged chunk from step {j0} was re-taken to step {j1}, "
                                   f"not to the step {j0 + last[2]} its verdict rejected")
            return last[3]
        t0 = time.perf_counter()
        form, scene, n = self.form, self.scene, j1 - j0
        rows = np.empty((n, 12))
        ints = np.zeros((n, 2), dtype=np.int64)
        MS = np.zeros((2, n), dtype=np.int8)
        modes, stats = MS[0], MS[1]
        session = self.session
        ws = session.store.get(self.key)
        if ws is not None and (ws["ext"] is None or not ws["fresh"]):
            # an osqp layout without the extension's fresh solution arrays: every step goes the
            # per-step way
            return StepBlock(rows[:0], ints[:0], modes[:0], MODES, stats[:0], STATUSES, None,
                             None, False, REASONS[_NO_WORKSPACE])
        if self.constant:
            tts, gps = self.tts, self.gps
        else:   # at each step's middle, as MovingGrid.pose samples it
            from .moving_grid import step_forcing
            tts, gps = step_forcing(scene, times, j0, j1)
        record = self._record(state)
        st, F, lag, cur, U, Y = self.st, self.F, self.lag, self.cur, self.U, self.Y
        st[:] = (state.h, state.e, state.d, state.surface_velocity, state.discharge,
                 state.basal_shear_rate, state.max_shear_rate)
        cur[0] = 0
        U[0] = state.u
        Y[0] = state.y
        lag[0] = record.h_ref
        F[2] = ws["inf"] if ws is not None else math.inf
        F[3] = 1.0 if form._checks(record) else 0.0
        self.hint[:] = 0.0
        osqp_ = self.osqp
        send, ext = osqp_.lean_send, None if ws is None else ws["ext"]
        Bq, Bl, Bu, Blc, Buc, BPx, Ax = self.Bq, self.Bl, self.Bu, self.Blc, self.Buc, \
            self.BPx, self.Ax
        nxt = self.ns.next
        args = (self.W, tts, gps, times, self.UY, self.Kg, self.eta, self.P, self.WK, rows, MS)
        iters = ints[:, 0]
        clock = time.perf_counter
        before = None   # the state before the step the verdict rejects
        raised = None   # what OSQP raised
        solved = 0
        with osqp_._quiet(session):
            i, code = nxt(-1, n, j0, 0.0, 0.0, 0.0, 0.0, 0.0, *args)
            if code == POSED and ws is None:
                # the per-step path sets the run's workspace up (steps at rest before are kept)
                code = _NO_WORKSPACE
            while code == POSED:
                # the lean route's update and solve (OSQP._lean_solve), on the run's workspace
                ta = clock()
                try:
                    how = send(ws, Bq, Bl, Bu, BPx, Ax, Blc, Buc)
                    tb = clock()
                    ext.solve()
                    info, sol = ext.info, ext.solution
                    x, y = sol.x, sol.y
                except Exception as exc:  # noqa: BLE001 - OSQP refused the data: the per-step
                    # path reports it as its lean route does (a failed solve)
                    raised = exc
                    code = _OSQP_STATUS
                    break
                tc = clock()
                backend = info.status
                if backend != "solved":
                    code = _OSQP_STATUS
                    break
                it = info.iter
                (xe, xd), (y0, y1, y2) = x.tolist(), y.tolist()
                if not math.isfinite(xe + xd + y0 + y1 + y2):
                    code = _OSQP_STATUS
                    break
                iters[i] = it
                i, code = nxt(i, n, j0, xe, xd, y0, y1, y2, *args)
                if code in AFTER_SOLVE:
                    break
                solved += 1
        if raised is not None:
            osqp_.leave_pending(session, self.key, Bq, Bl, Bu, BPx, Ax, raised)
        elif code == _OSQP_STATUS or code in AFTER_SOLVE:
            # the per-step path takes this step with the answer OSQP gave here
            osqp_.leave_pending(session, self.key, Bq, Bl, Bu, BPx, Ax, (
                x, y, backend, int(info.iter), int(info.status_polish),
                float(info.setup_time), float(info.solve_time), how, tb - ta, tc - tb))
        session.solves += solved
        m = i
        if code == REJECTED:
            before = self._state(times, j0, m, modes, record)
            rows[m, :8] = math.nan
            rows[m, 9:] = math.nan
            rows[m, 0] = times[j0 + m]
            ints[m, 1] = 1
            modes[m], stats[m] = 0, 2
            m += 1
        rows, ints, modes, stats = rows[:m], ints[:m], modes[:m], stats[:m]
        done = stats == 2
        ints[done, 1] = 1
        n_solved = int(np.count_nonzero(done))
        if n_solved:   # the chunk's time, spread evenly over its solved steps
            rows[done, 11] = (time.perf_counter() - t0) / n_solved
        warm = {"rel_change": float(self.hint[1])} if self.hint[0] else None
        if code == REJECTED:
            k = m - 1
            kept = StepBlock(rows[:k], ints[:k], modes[:k], MODES, stats[:k], STATUSES,
                             before, warm, bool(k and np.any(done[:k])), REASONS[code])
            self._last = (state, j0, k, kept)
            return StepBlock(rows, ints, modes, MODES, stats, STATUSES, before, warm,
                             n_solved > 0, REASONS[code])
        after = self._state(times, j0, m, modes, record)
        return StepBlock(rows, ints, modes, MODES, stats, STATUSES, after, warm, n_solved > 0,
                         REASONS[code] if code != DONE else "done")

    def _state(self, times, j0, m, modes, record):
        """The state after the ``m`` steps taken (None for none), its ``data`` the run's
        record with the ``h_ref`` reached."""
        if not m:
            return None
        st, c = self.st, int(self.cur[0])
        h_ref = float(self.lag[0])
        data = record if h_ref == record.h_ref else self._LagRecord(h_ref, record.warned,
                                                              record.violations)
        return State(t=float(times[j0 + m - 1]), h=float(st[0]), y=self.Y[c].copy(),
                     u=self.U[c].copy(), e=float(st[1]), d=float(st[2]),
                     mode=MODES[modes[m - 1]], surface_velocity=float(st[3]),
                     discharge=float(st[4]), basal_shear_rate=float(st[5]),
                     max_shear_rate=float(st[6]), data=data)


def make(form, scene, solver, session):
    """A :class:`LaggedChunks` runner, or None where the compiled kernel is unavailable."""
    ns, kind = KERNEL.get("auto")
    if kind != "numba":
        return None
    return LaggedChunks(form, scene, solver, session, ns)
