"""The time loop: pose each step with a formulation, solve it with a solver, record the state.

The loop keeps only the current state (and the formulation's warm-start hints): every step's
scalars go to compact arrays (:class:`~lcp_basal.result.StepBuffer`) or, with ``out=``, to the
netCDF stream on disk (:mod:`lcp_basal.output`), so memory does not grow with the steps when
streaming.

With fixed steps the loop may take runs of consecutive steps in one compiled call where the
formulation offers it (``moving_grid`` with numba and ``enumeration``; see
:mod:`lcp_basal.stepping`): the same numbers, every step judged by the core, recorded as a
block; such steps record the chunk's time spread evenly as their ``solve_time``.
"""

from __future__ import annotations

import contextlib
import logging
import math
import signal
import sys
import threading
import time

import numpy as np

from . import limits, output, registry
from .errors import (ConvergenceError, Interrupted, PluginError, SceneError, SettingError,
                     UnsupportedProblem)
from .formulation import Request
from .result import (INITIAL_RECORD, NETCDF_NAME, Profile, Result, StepBuffer, file_result,
                     memory_result)
from .scene import Scene, get_scene
from .solvers.base import WarmStart
from .stepping import AdaptiveSteps, FixedSteps, StepBlock, StepFailure, time_grid

__all__ = ["simulate", "time_grid"]

log = logging.getLogger(__name__)


def simulate(scene: Scene | str, formulation="moving_grid", solver=None, *,
             t_end: float | None = None, dt: float | None = None, cells: int | None = None,
             save_times=None, formulation_options: dict | None = None,
             solver_options: dict | None = None, progress: bool | None = None,
             throw: bool = True, max_steps: int | None = None, out=None, force: bool = False,
             handle_signals: bool = False, rtol: float | None = None,
             atol: float | None = None) -> Result:
    """Simulate a scene.

    Parameters
    ----------
    scene : Scene, str or path
        A :class:`~lcp_basal.scene.Scene`, the name of a built-in scene, or a TOML file.
    formulation, solver : str, class or instance
        Registered names (``lcp-basal list``), or plugin classes/instances. ``solver=None``
        takes the formulation's ``default_solver`` (``enumeration`` for the moving grids,
        ``osqp`` for the fixed grid); a formulation that poses nothing (``regularized``) runs
        with ``solver=None`` only.
    t_end, dt : float, optional
        Duration and step [s]; default from the scene's ``[run]`` table. With ``rtol`` the
        steps are adaptive and ``dt``, when given, is the largest step (the scene's ``dt`` is
        only the first step tried).
    cells : int, optional
        Cells across the layer (passed to the formulation); default from the scene.
    save_times : sequence of float, optional
        Times at which to save profiles [s]; default from the scene. The initial and final
        states are always saved. The steps land exactly on these times.
    formulation_options, solver_options : dict, optional
        Settings of the plugins (fields of their dataclasses). A formulation may recommend
        settings for a named solver (:meth:`~lcp_basal.formulation.Formulation.solver_defaults`,
        e.g. ``fixed_grid`` for ``osqp``); ``solver_options`` override them. The solver's
        ``tol`` is the verdict tolerance every step is judged against
        (:mod:`lcp_basal.verdict`).
    progress : bool, optional
        Show a progress bar; default: only when stderr is a terminal.
    max_steps : int, optional
        Largest number of steps the run may take (default: :data:`lcp_basal.limits.MAX_STEPS`);
        a run that would take more is refused before the first step.
    throw : bool
        On a failed step raise :class:`~lcp_basal.errors.ConvergenceError` (carrying the partial
        result); with ``throw=False`` return the partial result with ``success=False``.
    out : path, optional
        Stream the run into this directory as it goes (``result.nc``, then ``timeseries.csv``,
        ``summary.json`` and the PNG plots; see :mod:`lcp_basal.output`), written in a
        temporary directory next to it and renamed into place at the end. An unusable place
        is refused before the first step (:class:`~lcp_basal.errors.OutputError`). The returned
        result reads its arrays from the file, so memory stays flat in the number of steps.
        A failed or interrupted run is written too, marked so, and never replaces an earlier
        result (it goes next to it: ``out.partial-<stamp>``; ``result.path`` says where).
    force : bool
        Replace an earlier result in ``out`` when this run completes.
    handle_signals : bool
        Catch SIGINT and SIGTERM during the run (main thread only; the previous handlers are
        restored after): the run stops at the end of the current step and raises
        :class:`~lcp_basal.errors.Interrupted` carrying the partial result. A second signal
        stops at once (``KeyboardInterrupt``), still saving the completed steps. Off by
        default: a library does not take the process's signals unasked.

    rtol, atol : float, optional
        Error-controlled adaptive steps (:mod:`lcp_basal.stepping`): step doubling with local
        extrapolation (second order where the formulation can combine its states), mode
        switches located to ``rtol`` in time and listed in ``Result.events``, the start from
        rest graded. The error of every step is held below ``atol * scale + rtol * |x|`` for
        the thickness (scale: the scene's reference thickness) and each velocity (scale: its
        velocity scale, :mod:`lcp_basal.scales`); ``atol`` defaults to ``rtol``. Without
        ``rtol`` the steps are fixed (``dt``), as before.

    Returns
    -------
    Result
        ``success`` follows the core's verdict on every step (and is False for a partial run).
    """
    scene = get_scene(scene)
    run = scene.run
    t_end = run.t_end if t_end is None else _positive("t_end", t_end)
    dt_given = dt is not None
    dt = run.dt if dt is None else _positive("dt", dt)
    save_times = run.save_times if save_times is None else tuple(float(s) for s in save_times)
    tols = None
    if rtol is not None or atol is not None:
        tols = limits.check_tolerances(rtol, atol)
        if not dt_given:  # the scene's dt is only the first step tried
            dt = min(dt, t_end)
    limits.check_run(scene, t_end=t_end, dt=dt, cells=run.cells if cells is None else cells,
                     max_steps=max_steps, n_save=len(save_times), adaptive=tols is not None)
    with contextlib.ExitStack() as stack:
        guard = stack.enter_context(_SignalGuard()) if handle_signals else None
        # the output place is checked (and locked) before any plugin is built or step taken
        place = None if out is None else stack.enter_context(output.RunDirectory(out,
                                                                                 force=force))
        return _run(scene, formulation, solver, t_end, dt, cells, save_times,
                    formulation_options, solver_options, progress, throw, place, guard,
                    tols, max_steps, dt_given)


def _run(scene, formulation, solver, t_end, dt, cells, save_times, formulation_options,
         solver_options, progress, throw, place, guard, tols=None, max_steps=None,
         dt_given=False) -> Result:
    run = scene.run
    fopts = dict(formulation_options or {})
    fcls = registry.load(registry.FORMULATION_GROUP, formulation)
    if getattr(fcls, "takes_cells", True):
        fopts.setdefault("cells", run.cells if cells is None else cells)
    form = _make(registry.formulation, formulation, fopts, "formulation")
    solv, sessions = _solver_for(form, solver, solver_options)
    names = (form.name, solv.name if solv is not None else "none")
    settings = {"t_end": t_end, "dt": dt, "formulation": repr(form), "solver": repr(solv),
                "tol": None if solv is None else solv.tol}
    landmarks = tuple(scene.protocol.breakpoints()) + tuple(save_times)
    if tols is None:
        steps = FixedSteps(t_end, dt, landmarks, save_times)
    else:
        reason = getattr(form, "adaptive_unsupported", "")
        if reason:
            raise SettingError(f"formulation {form.name!r} cannot take adaptive steps "
                              f"(rtol/atol): {reason}")
        settings.update(rtol=tols[0], atol=tols[1], dt=None,
                        max_step=dt if dt_given else None)
        steps = AdaptiveSteps(scene, t_end, tols[0], tols[1], landmarks,
                              scene.protocol.breakpoints(), save_times,
                              first_step=dt, max_step=dt if dt_given else t_end,
                              max_steps=limits.MAX_STEPS if max_steps is None else int(max_steps))
    state = form.initial_state(scene)
    if place is None:
        sink = _MemorySink()
    else:
        sink = output.Stream(place.tmp / NETCDF_NAME,
                             attrs=output.run_attributes(scene, *names, settings))
        place.keep = True  # from here on there is something to keep
    sink.append(state, INITIAL_RECORD)
    sink.profile(state)
    last_saved = done = 0
    failure = None  # (message, diagnostics, t) of the step that failed
    show = sys.stderr.isatty() if progress is None else progress
    bar = None
    if show:
        from tqdm import tqdm
        bar = tqdm(total=steps.bar_total, desc=scene.name, unit=steps.bar_unit, leave=False)
    try:
        stepper = steps.run(form, scene, state, sessions, _solve_step)
        while True:
            if guard is not None and guard.caught is not None:
                break  # a signal arrived during the previous step: stop at its end
            try:
                new, rec, save, advance = next(stepper)
            except StopIteration:
                break
            except StepFailure as exc:
                failure = (str(exc), exc.diagnostics, exc.t)
                break
            except ConvergenceError as exc:  # an adaptive run's collapse
                failure = (str(exc), exc.diagnostics, state.t)
                break
            state = new
            if type(rec) is StepBlock:   # consecutive steps taken in one chunk
                sink.extend(rec)
                done += rec.n
            else:
                sink.append(state, rec)
                done += 1
            if save:
                sink.profile(state)
                last_saved = done
            if bar is not None:
                bar.update(advance)
    except BaseException as exc:
        # a bug in a plugin, a second signal, Ctrl-C without handle_signals: keep the steps
        # done, then let the exception go on
        if place is not None:
            kind = "interrupted" if isinstance(exc, KeyboardInterrupt) else "failed"
            outcome = f"{kind} at t = {state.t:.6g} s ({type(exc).__name__})"
            dest = _save_anyway(sink, place, outcome, f"{outcome}: {exc}", steps.events)
            if dest is not None and hasattr(exc, "add_note"):
                exc.add_note(f"lcp_basal: the {done} steps done are saved in {dest} "
                             f"(marked {kind})")
        raise
    finally:
        if bar is not None:
            bar.close()
    if last_saved != done:
        sink.profile(state)

    signame = None
    events = tuple(steps.events)
    if failure is not None:
        message, diag, t_fail = failure
        outcome = f"failed at t = {t_fail:.6g} s"
    elif guard is not None and guard.caught is not None and state.t < t_end:
        signame = signal.Signals(guard.caught).name
        outcome = f"interrupted at t = {state.t:.6g} s by {signame}"
        of = f" of {steps.n_steps}" if not steps.adaptive else ""
        message = f"interrupted by {signame} at t = {state.t:.6g} s after {done}{of} steps"
    else:
        outcome, message = "complete", "completed"
    success = outcome == "complete"
    if place is None:
        res = memory_result(scene, *names, sink.buffer, sink.profiles, success=success,
                            message=message, settings=settings, outcome=outcome,
                            events=events)
        where = "the exception's .partial"
    else:
        sink.close(outcome=outcome, success=success, message=message, events=events)
        # the exports of an interrupted run skip the plots: a stopped run should exit promptly
        file_result(scene, *names, place.tmp, success=success, message=message,
                    settings=settings, outcome=outcome, events=events).export(place.tmp,
                                                                plots=signame is None)
        dest = place.commit(success)
        res = file_result(scene, *names, dest, success=success, message=message,
                          settings=settings, outcome=outcome, events=events)
        where = f"{dest} (marked {outcome.split()[0]})"
    if failure is not None:
        if throw:
            raise ConvergenceError(
                message + ". Try a smaller dt, more cells, or another solver; the partial "
                f"result is in {where}", res, diag)
        return res
    if signame is not None:
        raise Interrupted(f"{message}; the partial result is in {where}", res,
                          signal.Signals(guard.caught))
    return res


class _MemorySink:
    """The in-memory recorder of a run without ``out``: compact growable arrays and the saved
    profiles (copies; no State is kept)."""

    def __init__(self):
        self.buffer = StepBuffer()
        self.profiles = []

    def append(self, state, record):
        self.buffer.append(state, record)

    def extend(self, block):
        self.buffer.extend(block)

    def profile(self, state):
        self.profiles.append(Profile(state.t, state.h, np.array(state.y), np.array(state.u)))


def _save_anyway(sink, place, outcome, message, events=()):
    """Close the stream and commit the partial directory after an unexpected exception; the
    original exception matters more than a second one from here."""
    try:
        sink.close(outcome=outcome, success=False, message=message, events=tuple(events))
        return place.commit(False)
    except Exception:  # noqa: BLE001
        log.exception("could not save the partial result of an aborted run")
        return None


class _SignalGuard:
    """Turns the first SIGINT/SIGTERM into a flag the loop reads at the end of each step; a
    second one raises KeyboardInterrupt. Installed only when asked, restored on exit."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.caught = None
        self._old = {}

    def _handler(self, signum, frame):
        if self.caught is None:
            self.caught = signum
            return
        raise KeyboardInterrupt

    def __enter__(self):
        # signal.signal works in the main thread only; elsewhere the run is simply not guarded
        if threading.current_thread() is threading.main_thread():
            self._old = {s: signal.signal(s, self._handler) for s in self.SIGNALS}
        return self

    def __exit__(self, *exc):
        for s, h in self._old.items():
            signal.signal(s, h)
        return False


def _solver_for(form, solver, solver_options):
    """The run's solver instance and its sessions (one per solver, owned by this run)."""
    if not form.needs_solver:
        if solver is not None:
            name = solver if isinstance(solver, str) else getattr(solver, "name", solver)
            raise PluginError(
                f"formulation {form.name!r} poses no problems (it integrates its own steps), "
                f"so it runs without a solver; got solver = {name!r}: pass solver=None "
                "(lcp-basal run ... without --solver)")
        if solver_options:
            raise PluginError(f"formulation {form.name!r} runs without a solver, so "
                              f"solver_options {sorted(solver_options)} have nothing to set")
        return None, {}
    if solver is None:
        solver = form.default_solver
        if solver is None:
            raise PluginError(f"formulation {form.name!r} names no default solver; pass one "
                              "(lcp-basal list shows the working pairs)")
    # the formulation may recommend settings for a named solver; the user's options win
    sopts = dict(form.solver_defaults(solver) if isinstance(solver, str) else {})
    sopts.update(solver_options or {})
    solv = _make(registry.solver, solver, sopts, "solver")
    _check_pair(form, solv)
    return solv, {None: (solv, solv.prepare())}


def _solve_step(form, scene, state, posed, t_new, step, sessions, warm):
    """Solve one step with every re-pose the formulation requests.

    Returns ``(state, record, None)``, or ``(None, record, diagnostics)`` on a failure;
    ``record`` is the step's statistics (status, iterations, residual, complementarity, setup
    and solve times, number of solves), summed over its solves.
    """
    iters, setup, solve_t, solves = 0, 0.0, 0.0, 0
    ws = WarmStart.coerce(warm)
    for _ in range(form.max_requests):
        req = posed if isinstance(posed, Request) else Request(posed)
        key = req.solver
        if key not in sessions:
            s = _make(registry.solver, key, {}, "solver")
            sessions[key] = (s, s.prepare())
        s, session = sessions[key]
        t0 = time.perf_counter()
        sol = s.solve(req.problem, ws if key is None else None, session)
        wall = time.perf_counter() - t0
        iters += sol.iterations
        setup += sol.setup_time
        solve_t += max(wall - sol.setup_time, 0.0)
        solves += 1
        res = sol.residuals
        status = sol.status.name.lower()
        rec = (status, iters, res.scaled, res.complementarity, setup, solve_t, solves)
        if not sol.status.ok:
            diag = {"t": t_new, "dt": step, "status": status, "message": sol.message,
                    "status_message": sol.status.value,
                    "iterations": sol.iterations, "residual": res.scaled, "tol": sol.tol,
                    "solver": s.name, "claimed": sol.info.get("claimed", status)}
            return None, rec, diag
        out = form.read(scene, state, req.problem, sol, t_new)
        if not isinstance(out, Request):
            return out, rec, None
        posed = out
    raise ConvergenceError(
        f"formulation {form.name!r} re-posed the step to t = {t_new:.6g} s "
        f"{form.max_requests} times without settling; use a smaller dt", None,
        {"t": t_new, "requests": form.max_requests})


def _positive(name, value) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise SceneError(f"{name} = {value!r} must be a number [s]") from None
    if not (math.isfinite(x) and x > 0.0):
        raise SceneError(f"{name} = {value!r} must be a finite number > 0 [s]")
    return x


def _make(factory, spec, options, kind):
    try:
        return factory(spec, **options)
    except TypeError as exc:
        name = spec if isinstance(spec, str) else getattr(spec, "name", repr(spec))
        raise PluginError(f"bad option for {kind} {name!r}: {exc}; the options are the fields "
                          f"of its settings dataclass") from None


def _check_pair(form, solv):
    poses = getattr(form, "poses", ())
    accepts = getattr(solv, "accepts", ())
    if not any(issubclass(p, a) for p in poses for a in accepts):
        able = []
        for name, cls in registry.loadable(registry.SOLVER_GROUP).items():
            if any(issubclass(p, a) for p in poses for a in getattr(cls, "accepts", ())):
                able.append(name)
        raise UnsupportedProblem(
            f"solver {solv.name!r} accepts {[a.__name__ for a in accepts]}, but formulation "
            f"{form.name!r} poses {[p.__name__ for p in poses]}; solvers that can solve it: "
            f"{able}")
