"""Batched stepping: ``K`` independent moving-grid columns advanced together, one compiled call
per step.

:func:`simulate_batch` runs scenes that differ in their parameters (material, bed, walls,
floor, inclination protocol, initial state) on one common time grid, with the exact route
(``moving_grid`` + ``enumeration``): each step is one call of the compiled
:func:`lcp_basal_formulations._moving_grid_kernel.batch_step`, which takes every column's
step exactly as :func:`lcp_basal.simulate` takes it on the compiled route (pose, bypass test,
secant search, the core's residual check, read), with the same operations in the same order.
The answers are therefore **bitwise equal** to ``K`` separate ``simulate`` runs
(``tests/test_batch.py`` checks it). Each column keeps its own mode and its own verdict: its
residual is the core's (the step's compiled residual check, :meth:`MovingGridStep.residuals`)
and is accepted by the core's rule (:func:`lcp_basal.verdict.accepts`). A column whose step
the compiled search cannot decide (a start from rest, a secant search that falls back to the
bracketing) takes that step the ordinary way, through the formulation, the solver and the core's
:func:`~lcp_basal.verdict.judge`, in a session of its own; a column whose step fails stops
there (its result is partial, ``success = False``), the others go on.

What it costs and what bounds it is measured in the benchmark (``lcp-basal bench``, section
"batch"; ``benchmarks/README.md``).
"""

from __future__ import annotations

import math
import time

import numpy as np

from . import limits, registry
from .errors import SettingError, SolverUnavailable
from .result import INITIAL_RECORD, Profile, StepBuffer, memory_result
from .scene import get_scene
from .simulate import _solve_step
from .solvers.base import WarmStart
from .stepping import time_grid
from .verdict import accepts

__all__ = ["simulate_batch"]

#: mode names by the codes of the batch kernel
_MODE_NAMES = (None, "bypass", "floor", "entrain", "detrain", "rest")
#: the labels recorded as small codes during the run (names at the end)
_MODES = ("initial-none", "bypass", "floor", "entrain", "detrain", "rest")
_STATUSES = ("unrecorded", "initial", "solved", "none")


def simulate_batch(scenes, *, t_end: float | None = None, dt: float | None = None,
                   cells: int | None = None, save_times=None, solver_options: dict | None = None,
                   kernel: str = "numba") -> list:
    """Simulate ``K`` scenes together with ``moving_grid`` + ``enumeration``, one compiled
    call per step (see the module docstring).

    Parameters
    ----------
    scenes : sequence of Scene or str
        The columns (scenes, built-in names or TOML paths); they may differ in every physical
        parameter but must share one time grid (``t_end``, ``dt``, the save times and the
        protocols' breakpoints).
    t_end, dt : float, optional
        Duration and fixed step [s]; default from the scenes' ``[run]`` tables (then they
        must agree; likewise ``cells`` and ``save_times``).
    cells : int, optional
        Cells ``N`` across each layer; default from the first scene.
    save_times : sequence of float, optional
        Times of the saved profiles [s]; default from the first scene.
    solver_options : dict, optional
        Settings of ``enumeration`` (``tol``, ``rtol``, ``mode_tol``, ``max_secant``).
    kernel : {"numba"}
        The batch needs the compiled kernels (numba); without them use :func:`simulate` per
        scene.

    Returns
    -------
    list of Result
        One per scene, as :func:`lcp_basal.simulate` would return it (``success`` False for a
        column whose step failed). ``settings["batch"]`` has the batch's timing: ``steps``,
        ``columns``, ``loop_seconds`` (the whole time loop, every column),
        ``kernel_seconds`` (the compiled calls) and ``median_step_seconds`` (the median time
        of one step of all the columns, bookkeeping included); a step's ``solve_time`` is its
        call's time over the columns it stepped.
    """
    from lcp_basal_formulations import _moving_grid_kernel as mk
    from lcp_basal_formulations.moving_grid import MovingGrid, _kernel_grid, _nodes
    if kernel != "numba":
        raise SettingError(f"simulate_batch kernel = {kernel!r}; the batch runs compiled "
                           "kernels only ('numba'); run simulate() per scene for the numpy "
                           "reference")
    scenes = [get_scene(s) for s in scenes]
    if not scenes:
        raise SettingError("simulate_batch needs at least one scene")
    run0 = scenes[0].run
    for name, given in (("t_end", t_end), ("dt", dt), ("cells", cells),
                        ("save_times", save_times)):
        if given is None and any(getattr(sc.run, name) != getattr(run0, name)
                                 for sc in scenes):
            other = next(sc for sc in scenes if getattr(sc.run, name) != getattr(run0, name))
            raise SettingError(
                f"simulate_batch: the scenes' [run] {name} differ ({scenes[0].name!r}: "
                f"{getattr(run0, name)!r}, {other.name!r}: {getattr(other.run, name)!r}); "
                f"pass {name}= to run them on one time grid")
    t_end = run0.t_end if t_end is None else float(t_end)
    dt = run0.dt if dt is None else float(dt)
    N = run0.cells if cells is None else int(cells)
    save_times = run0.save_times if save_times is None else tuple(float(s) for s in save_times)
    grids = []
    for sc in scenes:
        limits.check_run(sc, t_end=t_end, dt=dt, cells=N, max_steps=None,
                         n_save=len(save_times))
        marks = tuple(sc.protocol.breakpoints()) + tuple(save_times)
        grids.append(time_grid(t_end, dt, marks))
    times = grids[0]
    for sc, g in zip(scenes, grids):
        if g.shape != times.shape or np.any(g != times):
            raise SettingError(
                f"simulate_batch: scene {sc.name!r} has another time grid than "
                f"{scenes[0].name!r} (its protocol's breakpoints differ); batch only scenes "
                "that share t_end, dt, save times and breakpoints")
    try:
        k_ns = mk.get("numba")
    except ImportError as exc:
        raise SolverUnavailable(f"simulate_batch runs compiled kernels and cannot here: {exc}; "
                                "pip install lcp_basal[numba], or run simulate() per scene "
                                "(the numpy reference)") from exc
    form = MovingGrid(cells=N, kernel="numba")
    solv = registry.solver("enumeration", **dict(solver_options or {}))
    K = len(scenes)
    # per-column constants and state
    C = np.empty((K, len(mk.BATCH_CONSTANTS)))
    states = [form.initial_state(sc) for sc in scenes]
    for k, sc in enumerate(scenes):
        C[k] = (sc.tan_phi_c, sc.tan_phi_e, sc.grains.chi, sc.grains.D, sc.wall_coefficient,
                math.nan if sc.H is None else sc.H, min(sc.grains.D, sc.H or math.inf))
    h = np.array([s.h for s in states])
    e = np.array([s.e for s in states])
    d = np.array([s.d for s in states])
    u = np.array([s.u for s in states])   # one row per column
    y = np.array([s.y for s in states])
    n_steps = times.size - 1
    # the recorded columns, one row per instant (the initial state first)
    rec_f = np.empty((n_steps + 1, K, 12))
    rec_i = np.zeros((n_steps + 1, K, 2), dtype=np.int64)
    rec_m = np.zeros((n_steps + 1, K), dtype=np.int8)    # codes of _MODES
    rec_s = np.zeros((n_steps + 1, K), dtype=np.int8)    # codes of _STATUSES (0: no row)
    for k, s in enumerate(states):
        rec_f[0, k] = (s.t, s.h, s.surface_velocity, s.discharge, s.basal_shear_rate,
                       s.max_shear_rate, s.e, s.d, *INITIAL_RECORD[2:6])
    rec_m[0] = [_MODES.index(s.mode) for s in states]
    rec_s[0] = _STATUSES.index(INITIAL_RECORD[0])
    save_at = {int(np.argmin(np.abs(times - s))) for s in save_times if 0.0 < s <= t_end}
    eta = _nodes(N)
    profiles = [[Profile(s.t, s.h, np.array(s.y), np.array(s.u))] for s in states]
    Kg = _kernel_grid(N)
    P = np.zeros((K, mk.NP))
    code = np.empty(K, dtype=np.int64)
    mode = np.zeros(K, dtype=np.int64)
    evals = np.zeros(K, dtype=np.int64)
    res, comp, gbs, smax, q = (np.zeros(K) for _ in range(5))
    u_new, y_new = np.empty((K, N + 1)), np.empty((K, N + 1))
    alive = np.ones(K, dtype=bool)
    failed = [None] * K
    # the enumeration hints of each column (MovingGrid.warm_start: the last relative change of
    # h, kept as FixedSteps keeps it: after every step that solved)
    rel, has_hint = np.zeros(K), np.zeros(K, dtype=bool)
    have_state = np.ones(K, dtype=bool)   # last_state[k] is the column's state
    columns = [None] * K           # (state, session) of a column taken the ordinary way
    tt, gp = np.empty(K), np.empty(K)
    tan_phi_e = C[:, 1].copy()
    # the inclination of a constant protocol is evaluated once (the same call, the same
    # number), the others at every step's middle
    varying = []
    for k, sc in enumerate(scenes):
        if len(sc.protocol.schedule) == 1:
            tt[k], gp[k] = sc.tan_theta(0.0), sc.g_perp(0.0)
        else:
            varying.append(k)
    last_state = list(states)
    t_prev = float(times[0])
    last_saved = [0] * K
    roundoff = _roundoff()
    loop0 = time.perf_counter()
    kernel_time = 0.0
    step_times = np.empty(n_steps)
    for j in range(1, n_steps + 1):
        s0 = time.perf_counter()
        t_new = float(times[j])
        step = t_new - t_prev
        t_mid = t_new - 0.5 * step
        todo = alive.copy()
        for k in varying:
            if alive[k]:
                tt[k] = scenes[k].tan_theta(t_mid)
                gp[k] = scenes[k].g_perp(t_mid)
        # at rest and not driven (MovingGrid.pose returns None): the column stays at rest
        todo &= ~((h == 0.0) & ~(tt > tan_phi_e))
        h_old, e_old, d_old = h.copy(), e.copy(), d.copy()
        c0 = time.perf_counter()
        # the kernel records the rows of the columns it answered (rec_f[j] ...) and their
        # hints for the next solve (MovingGrid.warm_start's, made a dict only where a column
        # next takes the ordinary path)
        k_ns.batch_step(C, tt, gp, step, h, e, d, u, todo, Kg, eta, P, solv.rtol,
                        solv.max_secant, roundoff, solv.mode_tol, solv.tol, code, mode,
                        evals, res, comp, gbs, smax, q, u_new, y_new, t_new, rec_f[j],
                        rec_i[j], rec_m[j], rec_s[j], rel, has_hint)
        wall = time.perf_counter() - c0
        kernel_time += wall
        wall /= max(int(todo.sum()), 1)
        # the core's verdict on every answer; the columns answered and accepted
        done_k = todo & (code == mk.B_SOLVED) & accepts(res, solv.tol)
        all_done = bool(done_k.all())
        if all_done:   # the usual step: the new profiles are the state (swap the buffers)
            u, u_new = u_new, u
            y, y_new = y_new, y
            rec_f[j, :, 11] = wall
            have_state[:] = False
        elif done_k.any():
            u[done_k] = u_new[done_k]
            y[done_k] = y_new[done_k]
            rec_f[j, done_k, 11] = wall
            have_state[done_k] = False
        if done_k.any() and j in save_at:
            for k in np.flatnonzero(done_k):
                profiles[k].append(Profile(t_new, float(h[k]), np.array(y[k]), np.array(u[k])))
                last_saved[k] = j
        for k in () if all_done else np.flatnonzero(alive & ~done_k):
            if not todo[k]:  # Formulation.advance: the state at rest, moved to t_new
                rec_f[j, k] = rec_f[j - 1, k]
                rec_f[j, k, 0], rec_f[j, k, 6], rec_f[j, k, 7] = t_new, 0.0, 0.0
                rec_f[j, k, 8:] = (0.0, 0.0, 0.0, 0.0)
                rec_m[j, k], rec_s[j, k] = 5, 3
                rec_i[j, k] = (0, 0)
                have_state[k] = False
            elif code[k] == mk.B_SOLVED:
                # the core's verdict rejects the answer: the column stops at its last state
                # (the kernel's row of it is dropped)
                rec_s[j, k] = 0
                h[k], e[k], d[k] = h_old[k], e_old[k], d_old[k]
                alive[k] = False
                failed[k] = (f"failed at t = {t_new:.6g} s: the core's scaled residual "
                             f"{res[k]:.3g} exceeds tol = {solv.tol:.3g}")
                continue
            else:   # the ordinary path: pose, solve, judge, read (its own session)
                state = _state_of(last_state[k] if have_state[k] else None, rec_f[j - 1, k],
                                  _MODES[rec_m[j - 1, k]], u[k], y[k], h_old[k])
                hint = {"rel_change": float(rel[k])} if has_hint[k] else None
                s, rec, diag = _ordinary(form, solv, scenes[k], state, t_new, step, columns,
                                         k, hint)
                if diag is not None:
                    alive[k] = False
                    failed[k] = (f"failed at t = {t_new:.6g} s: {diag['status_message']} "
                                 f"({diag['message']})")
                    continue
                h[k], e[k], d[k] = s.h, s.e, s.d
                u[k] = s.u
                y[k] = s.y
                rec_f[j, k] = (s.t, s.h, s.surface_velocity, s.discharge, s.basal_shear_rate,
                               s.max_shear_rate, s.e, s.d, rec[2], rec[3], rec[4], rec[5])
                rec_m[j, k], rec_s[j, k] = _MODES.index(s.mode), _STATUSES.index(rec[0])
                rec_i[j, k] = (rec[1], rec[6])
                last_state[k] = s
                have_state[k] = True
            if j in save_at:
                profiles[k].append(Profile(t_new, float(h[k]), np.array(y[k]), np.array(u[k])))
                last_saved[k] = j
            if todo[k]:
                # FixedSteps: the hints for the next solve, after every step that solved
                has_hint[k] = h[k] > 0.0 and h_old[k] > 0.0
                rel[k] = abs(h[k] - h_old[k]) / h_old[k] if has_hint[k] else 0.0
        t_prev = t_new
        step_times[j - 1] = time.perf_counter() - s0
    timing = {"steps": n_steps, "columns": K, "loop_seconds": time.perf_counter() - loop0,
              "kernel_seconds": kernel_time,
              "median_step_seconds": float(np.median(step_times)) if n_steps else math.nan}
    return [_result(scenes[k], form, solv, rec_f[:, k], rec_i[:, k], rec_m[:, k],
                    rec_s[:, k], profiles[k], failed[k], last_saved[k], u[k], y[k], h[k],
                    t_end, dt, _done(rec_s[:, k]), timing)
            for k in range(K)]


def _roundoff():
    from .solvers.enumeration import _ROUNDOFF
    return _ROUNDOFF


def _state_of(last, row, mode, u, y, h):
    """The column's state at the start of a step taken the ordinary way: the State of its last
    ordinary step, else one made of its recorded row (the same numbers)."""
    from .formulation import State
    if last is not None:
        return last
    return State(t=float(row[0]), h=float(h), y=np.array(y), u=np.array(u), e=float(row[6]),
                 d=float(row[7]), mode=mode, surface_velocity=float(row[2]),
                 discharge=float(row[3]), basal_shear_rate=float(row[4]),
                 max_shear_rate=float(row[5]), data=None)


def _ordinary(form, solv, scene, state, t_new, step, columns, k, warm):
    """One step of column ``k`` through the formulation, its own solver session and the
    core's verdict (as :func:`lcp_basal.simulate` takes it)."""
    if columns[k] is None:
        columns[k] = {None: (solv, solv.prepare())}
    posed = form.pose(scene, state, t_new, step)
    if posed is None:  # pragma: no cover - the batch checks the rest case itself
        return form.advance(scene, state, t_new, step), ("none", 0, 0.0, 0.0, 0.0, 0.0, 0), \
            None
    return _solve_step(form, scene, state, posed, t_new, step, columns[k],
                       WarmStart.coerce(warm))


def _done(statuses):
    """Steps recorded (rows after the initial one with a status)."""
    return int(np.count_nonzero(statuses[1:]))


class _Columns:
    """The recorded rows of one column in the layout of a :class:`StepBuffer`."""

    def __init__(self, f, i, modes, statuses):
        n = len(modes)
        buf = StepBuffer(capacity=max(n, 1))
        buf._f[:n] = f
        buf._i[:n] = i
        # the labels' codes in the buffer's tables, assigned in order of appearance
        for col, codes, names, table in ((0, modes, _MODES, buf.codes["mode"]),
                                         (1, statuses, _STATUSES, buf.codes["status"])):
            lookup = np.zeros(len(names), dtype=np.int8)
            for c in dict.fromkeys(codes.tolist()):
                lookup[c] = table.code(names[c])
            buf._c[:n, col] = lookup[codes]
        buf.n = n
        self.buffer = buf


def _result(scene, form, solv, f, i, modes, statuses, profiles, failure, last_saved, u, y, h,
            t_end, dt, done, timing):
    n = done + 1
    cols = _Columns(f[:n], i[:n], np.asarray(modes[:n]), np.asarray(statuses[:n]))
    if last_saved != done:
        profiles = profiles + [Profile(float(f[n - 1, 0]), float(h), np.array(y), np.array(u))]
    settings = {"t_end": t_end, "dt": dt, "formulation": repr(form), "solver": repr(solv),
                "tol": solv.tol, "batch": dict(timing)}
    ok = failure is None
    return memory_result(scene, form.name, solv.name, cols.buffer, profiles, success=ok,
                         message="completed" if ok else failure,
                         settings=settings, outcome="complete" if ok else failure.split(":")[0])
