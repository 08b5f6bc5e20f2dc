r"""Chunks of fixed steps for ``moving_grid`` + ``casadi_newton(one_call=...)`` (issue 15).

The time loop (:class:`lcp_basal.stepping.FixedSteps`) hands consecutive fixed steps of one run
to :class:`NewtonChunks` (through :meth:`MovingGrid.fixed_chunks`), which takes each of them
exactly as the per-step route does, without its Python objects:

* the pose (:func:`_moving_grid_kernel._pose`, the compiled route's step numbers ``P``), the
  one-call Function's parameter vector ``p`` and bounds (the layout of
  ``MovingGridStep._build_mcp``, infinite bounds as ``+-_BIG`` as
  :class:`lcp_basal.solvers._casadi_onecall._Staged` stages them), and its start (the
  momentum solution at the predicted thickness, ``MovingGridStep.x0``, projected on the box
  as ``casadi_newton._mcp_start``) -- written straight into the buffers the Function reads;
* the Newton call itself, on the same buffers as the per-step route: the compiled library
  called from numba through its address (``one_call="jit"``, or ``"cached"``/``"auto"`` with
  a compiled library: the whole chunk is one compiled call), or CasADi's virtual machine on
  bound buffers, one call a step between two compiled calls (``"vm"``);
* the core's residual check (:func:`_moving_grid_kernel.residuals`, the very function the
  verdict calls on the compiled route) and ``MovingGrid._read_compiled`` with an iterative
  solver's answer: ``settle`` with the verdict's ``tol`` (a change of ``h`` within ``tol`` of
  none is a bypass), the label of ``_classify``, the profile.

A step whose one call does not reach ``tol`` (the per-step route then runs the Python
iteration), gives a non-finite answer, or fails, and a start from rest, are left to the
per-step route, from the last state the chunk took; the loop applies the core's verdict to
every recorded step (:func:`lcp_basal.verdict.accepts`), as for the exact route's chunks. The
arithmetic is the per-step route's, in the same order, so the numbers are equal to the bit
(``tests/test_casadi_onecall.py``). Timing: as the exact chunks, every step records the
chunk's wall time over its steps as its ``solve_time`` (``setup_time = 0``).

Compilation: numba, ``cache=True`` (about 3 s the first time, 0.1 s from the cache), on the
first chunk of a process. The functions of :mod:`._moving_grid_kernel` are inlined here, so
numba's cache of this file alone would not see an edit of that one: a hash of both sources is
kept beside the cache and a cache made from other sources is dropped before it is loaded
(:func:`lcp_basal._compiled.drop_stale_caches`).
"""

from __future__ import annotations

import math
import time
from types import MappingProxyType, SimpleNamespace

import numpy as np

from lcp_basal import _compiled
from lcp_basal.formulation import State

from . import _moving_grid_kernel as _k

__all__ = ["NewtonChunks", "get"]

#: ``MovingGrid._read_compiled``'s mode codes as the exact chunk's (5 = rest)
MODES = ("?", "bypass", "floor", "entrain", "detrain", "rest")
#: why a chunk stopped: all taken; a start from rest; a velocity, start or answer that is not
#: finite; the one call's answer above ``tol`` (the Python iteration takes that step); the
#: compiled call returned an error
C_DONE, C_START, C_NAN, C_TOL, C_ERROR = 0, 1, 2, 3, 4
REASONS = ("done", "start from rest", "not finite", "one call above tol", "call failed")
#: the one-call Function's infinite bounds (:data:`lcp_basal.solvers._casadi_onecall._BIG`)
_BIG = 1e300


def _call(addr, arg, res, iw, w):
    """Placeholder of the compiled call (replaced by the numba intrinsic in :func:`_build`)."""
    raise NotImplementedError  # pragma: no cover


def _before(Ck, tt, g, dt, st, ua, Kg, P, S, z0, p, lb, ub):
    """Pose the step from the state ``st``/``ua`` and stage the one call's inputs: the step's
    numbers into ``P``, the Function's ``p``, ``lb``, ``ub`` and start ``z0``. Returns a
    reason code (:data:`C_DONE`: staged)."""
    N = ua.size - 1
    vn = ua[:N]
    hn = st[0]
    vmax = _k.absmax(vn)
    if vmax != vmax:
        return C_NAN
    guess = _k._pose(P, N, dt, hn, st[1], st[2], tt, g, Ck, vmax)
    H = Ck[5]
    has_floor = not math.isnan(H)
    free = P[_k.I_FREE] != 0.0
    # MovingGridStep._build_mcp: p = (v^n, h_n, dt, tan theta, g_perp, tan phi_c, tan phi_e,
    # chi, D, mu_w/W, H or 0, ell, h_arrest, U)
    for i in range(N):
        p[i] = vn[i]
    p[N], p[N + 1], p[N + 2], p[N + 3] = hn, dt, tt, g
    p[N + 4], p[N + 5], p[N + 6], p[N + 7], p[N + 8] = Ck[0], Ck[1], Ck[2], Ck[3], Ck[4]
    p[N + 9] = H if has_floor else 0.0
    p[N + 10], p[N + 11], p[N + 12] = P[_k.I_ELL], P[_k.I_HARR], P[_k.I_U]
    n = z0.size
    for i in range(n):
        lb[i] = -_BIG
        ub[i] = _BIG
    thin = P[_k.I_UB]
    if free:
        lb[N] = -thin
    else:
        for i in range(N, n):
            lb[i] = 0.0
        ub[N + 1] = thin
    # MovingGridStep.x0: the momentum solution at the predicted thickness
    h0 = min(max(guess, P[_k.I_HARR]), H if has_floor else math.inf)
    _k.forward(P, Kg, vn, S, h0)
    _k.pack(P, Kg, vn, S, h0, z0)
    finite = True
    for i in range(n):
        if not math.isfinite(z0[i]):
            finite = False
    if not finite:  # casadi_newton._mcp_start skips it (zeros): leave that to the per-step route
        return C_NAN
    # ... projected on the box (velocities are free; +-_BIG stands for an infinite bound)
    for i in range(N, n):
        x = z0[i]
        if lb[i] > -_BIG:
            x = max(x, lb[i])
        if ub[i] < _BIG:
            x = min(x, ub[i])
        z0[i] = x
    return C_DONE


def _after(Ck, t_new, dt, tol, st, ua, ub, yb, Kg, eta, P, z, out, row):
    """The core's residual check of the one call's answer ``z`` and ``MovingGrid.
    _read_compiled`` of it: the new state into ``st`` and ``ub, yb`` (its profile), the
    record into ``row``. Returns ``(reason, mode)``; a reason other than :data:`C_DONE`
    leaves the step (nothing recorded) to the per-step route."""
    N = ua.size - 1
    vn = ua[:N]
    n = z.size
    for i in range(n):
        if not math.isfinite(z[i]):
            return C_NAN, 0
    _k.residuals(P, Kg, vn, z, out)
    res, comp = out[4], out[2]
    if not res <= tol:   # casadi_newton: the Python iteration takes this step
        return C_TOL, 0
    hn, U = st[0], P[_k.I_U]
    H, h_scale = Ck[5], Ck[6]
    has_floor = not math.isnan(H)
    snap = max(tol, 1e-12)
    # MovingGridStep.thickness_of, then settle (resolved = tol: an iterative answer)
    if P[_k.I_FREE] != 0.0:
        h = hn + dt * U * z[N]
    else:
        h = hn + dt * U * (z[N] - z[N + 1])
    ell_h = max(hn, h, h_scale)
    if has_floor and abs(h - H) <= snap * ell_h:
        h = H
    if abs(h - hn) <= snap * ell_h:
        h = hn
    if h <= P[_k.I_HARR] * (1.0 + 1e-6):
        h = 0.0
    # _classify
    if h <= 0.0:
        m = 5
    else:
        sc = snap * max(hn, h, h_scale)
        dh = h - hn
        if has_floor and h >= H - sc:
            m = _k.FLOOR
        elif dh > sc:
            m = _k.ENTRAIN
        elif dh < -sc:
            m = _k.DETRAIN
        else:
            m = _k.BYPASS
    if h == 0.0:
        e_new, d_new = 0.0, hn / dt
        for i in range(N + 1):
            ub[i] = 0.0
            yb[i] = eta[i] * 0.0
        gb, smax, q = 0.0, 0.0, 0.0
    else:
        e_new = max(h - hn, 0.0) / dt
        d_new = max(hn - h, 0.0) / dt
        gb, sm, q = _k.profile(P, Kg, vn, z, h, eta, ub, yb)
        smax = max(sm, gb)
    st[0], st[1], st[2], st[3] = h, e_new, d_new, ub[0]
    st[4], st[5], st[6] = q, gb, smax
    row[0], row[1], row[2], row[3] = t_new, h, ub[0], q
    row[4], row[5], row[6], row[7] = gb, smax, e_new, d_new
    row[8], row[9], row[10], row[11] = res, comp, 0.0, 0.0
    return C_DONE, m


def chunk(Ck, tts, gps, times, j0, j1, st, ua, ya, ub, yb, Kg, eta, P, S, z0, p, lb, ub_,
          stop, psi_stop, z, count, addr, out, tol, rec_f, rec_i, rec_m, hint):
    """The fixed steps ``times[j0 - 1] -> ... -> times[j1 - 1]``, each posed, solved by the
    compiled one-call Function at ``addr`` (``(function, arg, res, iw, w)``: it reads ``z0,
    p, lb, ub_, stop`` and writes ``z, count``), checked and read (module docstring). Returns
    ``(steps taken, reason, swapped)`` as :func:`_moving_grid_kernel.chunk` (``swapped``: the
    last state is in ``ub, yb``)."""
    swapped = False
    tpe = Ck[1]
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
            _k.rest_record(row, st, t_new)
            rec_i[i, 0], rec_i[i, 1] = 0, 0
            rec_m[i] = 5
            continue
        code = _before(Ck, tt, g, dt, st, ua, Kg, P, S, z0, p, lb, ub_)
        if code != C_DONE:
            return i, code, swapped
        stop[0] = psi_stop
        if _call(addr[0], addr[1], addr[2], addr[3], addr[4]) != 0:
            return i, C_ERROR, swapped
        code, m = _after(Ck, t_new, dt, tol, st, ua, ub, yb, Kg, eta, P, z, out, row)
        if code != C_DONE:
            return i, code, swapped
        rec_i[i, 0], rec_i[i, 1] = int(count[0]), 1
        rec_m[i] = m
        ua, ub, ya, yb = ub, ua, yb, ya
        swapped = not swapped
        has = st[0] > 0.0 and hn > 0.0
        hint[0] = 1.0 if has else 0.0
        hint[1] = abs(st[0] - hn) / hn if has else 0.0
    return j1 - j0, C_DONE, swapped


def before(Ck, tt, g, dt, st, ua, Kg, P, S, z0, p, lb, ub):
    """:func:`_before` as an entry point (the virtual machine's chunks call it per step)."""
    return _before(Ck, tt, g, dt, st, ua, Kg, P, S, z0, p, lb, ub)


def after(Ck, t_new, dt, tol, st, ua, ub, yb, Kg, eta, P, z, out, row):
    """:func:`_after` as an entry point."""
    return _after(Ck, t_new, dt, tol, st, ua, ub, yb, Kg, eta, P, z, out, row)


_JIT = MappingProxyType({"error_model": "numpy", "cache": True})


def _build(numba):
    from llvmlite import ir
    from numba import types
    from numba.extending import intrinsic, register_jitable
    t0 = time.perf_counter()
    _k.get("numba")   # registers the kernel module's functions as jitable (inlined here)

    @intrinsic
    def call(typingctx, addr, arg, res, iw, w):
        # int f(const double** arg, double** res, casadi_int* iw, double* w, int mem): CasADi's
        # generated entry point, called at a run-time address (so numba's cache holds no
        # address); pointers travel as 64-bit integers (_Direct checks casadi_int's size)
        sig = types.int32(types.int64, types.int64, types.int64, types.int64, types.int64)

        def codegen(context, builder, signature, args):
            i64, i32 = ir.IntType(64), ir.IntType(32)
            fnty = ir.FunctionType(i32, [i64, i64, i64, i64, i32])
            fp = builder.inttoptr(args[0], fnty.as_pointer())
            return builder.call(fp, [args[1], args[2], args[3], args[4], ir.Constant(i32, 0)])
        return sig, codegen

    g = globals()
    g["_call"] = call
    for name in ("_before", "_after"):
        register_jitable(error_model="numpy")(g[name])
    ns = SimpleNamespace(**{name: numba.njit(**_JIT)(g[name])
                            for name in ("chunk", "before", "after")})
    # the functions inline the kernel module's: numba's cache of this file alone would not
    # see an edit of it
    _compiled.drop_stale_caches([ns.chunk, ns.before, ns.after], inlined=(_k,))
    return ns, dict(numba=numba.__version__, seconds=time.perf_counter() - t0)


#: The compiled chunk functions (a code cache: nothing of a problem or a run)
KERNELS = _compiled.Kernel("the moving-grid one-call Newton chunks", None, build=_build,
                           owner="moving_grid", fallback="every step is taken one by one")


def get():
    """The compiled functions (a namespace), or None when numba cannot compile them."""
    ns, _ = KERNELS.get("auto")
    return ns


class NewtonChunks:
    """Consecutive fixed steps of one run of ``moving_grid`` with ``casadi_newton``'s one call
    (module docstring), for the time loop; made by :meth:`MovingGrid.fixed_chunks`, one per
    run. The one-call Function is the solver's own, from the run's session
    (:meth:`CasadiNewton.one_call_function`), built on the first chunk from a step posed by
    the formulation itself (so the session key and the buffers are the per-step route's)."""

    STATUSES = ("?", "?", "solved", "none")

    def __init__(self, form, scene, solver, session, ns):
        N = form.cells
        self.form, self.scene, self.solver, self.session = form, scene, solver, session
        self.cells, self.ns = N, ns
        H = scene.H
        self.C = np.array((scene.tan_phi_c, scene.tan_phi_e, scene.grains.chi, scene.grains.D,
                           scene.wall_coefficient, math.nan if H is None else H,
                           min(scene.grains.D, H or math.inf)))
        self.constant = len(scene.protocol.schedule) == 1
        if self.constant:
            self.tts = np.array((scene.tan_theta(0.0),))
            self.gps = np.array((scene.g_perp(0.0),))
        from .moving_grid import _kernel_grid, _nodes
        self.Kg, self.eta = _kernel_grid(N), _nodes(N)
        self.ua, self.ub = np.empty(N + 1), np.empty(N + 1)
        self.ya, self.yb = np.empty(N + 1), np.empty(N + 1)
        self.P, self.S = np.zeros(_k.NP), np.empty((3, N))
        self.out = np.empty(5)
        self.st, self.hint = np.empty(len(_k.CHUNK_STATE)), np.zeros(2)
        self.tol = float(solver.tol)
        self.psi_stop = solver.one_call_psi_stop
        self.call = None   # the solver's OneCall (None: not yet; False: none)

    def _function(self, state, t_new):
        """The solver's one-call Function of this run's steps from a layer (``h_n > 0``: the
        structure and box kinds are those of every such step), or False."""
        if self.call is None:
            step = self.form.pose(self.scene, state, t_new, t_new - state.t)
            built = False if step is None else self.solver.one_call_function(step,
                                                                             self.session)
            direct = getattr(built, "direct", None) if built else None
            self.call = direct if direct is not None else False
        return self.call

    def take(self, state: State, times, j0: int, j1: int):
        """The steps to ``times[j0]``, ..., ``times[j1 - 1]`` from ``state`` (at
        ``times[j0 - 1]``), up to the first this runner leaves to the per-step route: a
        :class:`lcp_basal.stepping.StepBlock`, unjudged."""
        from lcp_basal.solvers._casadi_onecall import _Direct
        from lcp_basal.stepping import StepBlock
        t0 = time.perf_counter()
        scene, n = self.scene, j1 - j0
        rows = np.empty((n, 12))
        ints = np.zeros((n, 2), dtype=np.int64)
        modes, stats = np.zeros(n, dtype=np.int8), np.full(n, 2, dtype=np.int8)
        call = self._function(state, float(times[j0])) if state.h > 0.0 else self.call
        if not call:   # nothing built yet (a start from rest first) or no one call at all
            return StepBlock(rows[:0], ints[:0], modes[:0], MODES, stats[:0], self.STATUSES,
                             None, None, False, "start from rest" if call is None else
                             "no one-call function")
        if self.constant:
            tts, gps = self.tts, self.gps
        else:   # at each step's middle, as MovingGrid.pose samples it
            from .moving_grid import step_forcing
            tts, gps = step_forcing(scene, times, j0, j1)
        st = self.st
        st[:] = (state.h, state.e, state.d, state.surface_velocity, state.discharge,
                 state.basal_shear_rate, state.max_shear_rate)
        self.ua[:] = state.u
        self.ya[:] = state.y
        hint = self.hint
        hint[:] = 0.0
        ns, c = self.ns, call
        if isinstance(c, _Direct):   # the whole chunk in one compiled call
            m, reason, swapped = ns.chunk(
                self.C, tts, gps, times, j0, j1, st, self.ua, self.ya, self.ub, self.yb,
                self.Kg, self.eta, self.P, self.S, c.z0, c.p, c.lb, c.ub, c.stop,
                self.psi_stop, c.z, c.count, c.addresses, self.out, self.tol, rows, ints,
                modes, hint)
        else:
            m, reason, swapped = self._python_loop(c, tts, gps, times, j0, j1, rows, ints,
                                                   modes)
        stats[:m][ints[:m, 1] == 0] = 3
        rows, ints, modes, stats = rows[:m], ints[:m], modes[:m], stats[:m]
        state_after, solved_any = None, False
        if m:
            u, y = (self.ub, self.yb) if swapped else (self.ua, self.ya)
            state_after = State(t=float(times[j0 + m - 1]), h=float(st[0]), y=y.copy(),
                                u=u.copy(), e=float(st[1]), d=float(st[2]),
                                mode=MODES[modes[m - 1]], surface_velocity=float(st[3]),
                                discharge=float(st[4]), basal_shear_rate=float(st[5]),
                                max_shear_rate=float(st[6]), data=None)
            solved = ints[:, 1] > 0
            n_solved = int(np.count_nonzero(solved))
            solved_any = n_solved > 0
            if solved_any:   # the chunk's time, spread evenly over its solved steps
                rows[solved, 11] = (time.perf_counter() - t0) / n_solved
        warm = {"rel_change": float(hint[1])} if hint[0] else None
        return StepBlock(rows, ints, modes, MODES, stats, self.STATUSES, state_after, warm,
                         solved_any, REASONS[reason])

    def _python_loop(self, c, tts, gps, times, j0, j1, rows, ints, modes):
        """:func:`chunk` with the call between two compiled calls a step (the virtual
        machine's Function, on its bound buffers)."""
        ns, st, C = self.ns, self.st, self.C
        ua, ub, ya, yb = self.ua, self.ub, self.ya, self.yb
        Kg, eta, P, S, out, tol = self.Kg, self.eta, self.P, self.S, self.out, self.tol
        z0, p, lb, ubb, z, count, ev = c.z0, c.p, c.lb, c.ub, c.z, c.count, c._eval
        c.stop[0] = self.psi_stop
        const, tpe = tts.size == 1, C[1]
        swapped, hint = False, self.hint
        for i in range(j1 - j0):
            j = j0 + i
            t_new = float(times[j])
            dt = t_new - float(times[j - 1])
            tt = tts[0] if const else tts[i]
            g = gps[0] if const else gps[i]
            hn = float(st[0])
            row = rows[i]
            if hn == 0.0:
                if tt > tpe:
                    return i, C_START, swapped
                row[:] = (t_new, hn, st[3], st[4], st[5], st[6], 0.0, 0.0, 0.0, 0.0, 0.0,
                          0.0)
                st[1] = st[2] = 0.0
                modes[i] = 5
                continue
            code = ns.before(C, tt, g, dt, st, ua, Kg, P, S, z0, p, lb, ubb)
            if code != C_DONE:
                return i, code, swapped
            try:
                ev()
            except Exception:  # noqa: BLE001 - as casadi_newton: the per-step route retries
                return i, C_ERROR, swapped
            code, m = ns.after(C, t_new, dt, tol, st, ua, ub, yb, Kg, eta, P, z, out, row)
            if code != C_DONE:
                return i, code, swapped
            ints[i] = (int(count[0]), 1)
            modes[i] = m
            ua, ub, ya, yb = ub, ua, yb, ya
            swapped = not swapped
            has = st[0] > 0.0 and hn > 0.0
            hint[0] = 1.0 if has else 0.0
            hint[1] = abs(st[0] - hn) / hn if has else 0.0
        return j1 - j0, C_DONE, swapped
