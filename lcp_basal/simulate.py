"""The time loop: pose each step with a formulation, solve it with a solver, record the state."""

from __future__ import annotations

import logging
import math
import sys
import time

import numpy as np

from . import registry
from .errors import ConvergenceError, PluginError, SceneError, UnsupportedProblem
from .result import Profile, Result
from .scene import Scene, get_scene

__all__ = ["simulate", "time_grid"]

log = logging.getLogger(__name__)


def time_grid(t_end: float, dt: float, landmarks=()) -> np.ndarray:
    """Times ``0, dt, 2 dt, ..., t_end`` with the ``landmarks`` inserted exactly [s].

    Landmarks (inclination changes, save times) split the step they fall in, so the run lands on
    them; points closer than ``1e-9 dt`` to a grid time are merged into it.
    """
    n = int(math.floor(t_end / dt + 1e-9))
    base = dt * np.arange(n + 1)
    if t_end - base[-1] > 1e-9 * dt:
        base = np.append(base, t_end)
    extra = [t for t in landmarks if 0.0 < t < t_end]
    grid = np.unique(np.concatenate((base, extra)))
    keep = np.concatenate(([True], np.diff(grid) > 1e-9 * dt))
    return grid[keep]


def simulate(scene: Scene | str, formulation="moving_grid", solver="enumeration", *,
             t_end: float | None = None, dt: float | None = None, cells: int | None = None,
             save_times=None, formulation_options: dict | None = None,
             solver_options: dict | None = None, progress: bool | None = None,
             throw: bool = True) -> Result:
    """Simulate a scene.

    Parameters
    ----------
    scene : Scene, str or path
        A :class:`~lcp_basal.scene.Scene`, the name of a built-in scene, or a TOML file.
    formulation, solver : str, class or instance
        Registered names (``lcp-basal list``), or plugin classes/instances.
    t_end, dt : float, optional
        Duration and step [s]; default from the scene's ``[run]`` table.
    cells : int, optional
        Cells across the layer (passed to the formulation); default from the scene.
    save_times : sequence of float, optional
        Times at which to save profiles [s]; default from the scene. The initial and final
        states are always saved. The steps land exactly on these times.
    formulation_options, solver_options : dict, optional
        Settings of the plugins (fields of their dataclasses). A formulation may recommend
        settings for a named solver (:meth:`~lcp_basal.formulation.Formulation.solver_defaults`,
        e.g. ``fixed_grid`` for ``osqp``); ``solver_options`` override them.
    progress : bool, optional
        Show a progress bar; default: only when stderr is a terminal.
    throw : bool
        On a failed step raise :class:`~lcp_basal.errors.ConvergenceError` (carrying the partial
        result); with ``throw=False`` return the partial result with ``success=False``.

    Returns
    -------
    Result
    """
    scene = get_scene(scene)
    run = scene.run
    t_end = run.t_end if t_end is None else _positive("t_end", t_end)
    dt = run.dt if dt is None else _positive("dt", dt)
    save_times = run.save_times if save_times is None else tuple(float(s) for s in save_times)
    fopts = dict(formulation_options or {})
    fopts.setdefault("cells", run.cells if cells is None else cells)
    form = _make(registry.formulation, formulation, fopts, "formulation")
    # the formulation may recommend settings for a named solver; the user's options win
    sopts = dict(form.solver_defaults(solver) if isinstance(solver, str) else {})
    sopts.update(solver_options or {})
    solv = _make(registry.solver, solver, sopts, "solver")
    _check_pair(form, solv)

    times = time_grid(t_end, dt, tuple(scene.protocol.breakpoints()) + tuple(save_times))
    state = form.initial_state(scene)
    states = [state]
    stats = {k: [] for k in ("status", "iterations", "residual", "complementarity", "setup_time",
                             "solve_time")}
    saved = [state]
    save_idx = {int(np.argmin(np.abs(times - s))) for s in save_times if 0.0 < s <= t_end}
    warm = None
    success, message = True, "completed"
    show = sys.stderr.isatty() if progress is None else progress
    bar = None
    if show:
        from tqdm import tqdm
        bar = tqdm(total=len(times) - 1, desc=scene.name, unit="step", leave=False)
    try:
        for k in range(1, len(times)):
            t_new, step = float(times[k]), float(times[k] - times[k - 1])
            problem = form.pose(scene, state, t_new, step)
            if problem is None:
                new = form.advance(scene, state, t_new, step)
                _record(stats, "solved", 0, 0.0, 0.0, 0.0, 0.0)
            else:
                t0 = time.perf_counter()
                sol = solv.solve(problem, warm)
                wall = time.perf_counter() - t0
                res = sol.residuals
                if not sol.status.ok or not math.isfinite(res.natural):
                    diag = {"t": t_new, "dt": step, "status": sol.status.value,
                            "message": sol.message, "iterations": sol.iterations,
                            "residual": res.natural}
                    message = (f"step to t = {t_new:.6g} s failed: {sol.status.value} "
                               f"({sol.message}); natural-map residual {res.natural:.3g}")
                    success = False
                    partial = _assemble(scene, form, solv, states, stats, saved, False, message,
                                        t_end, dt)
                    if throw:
                        raise ConvergenceError(
                            message + ". Try a smaller dt, more cells, or another solver; the "
                            "partial result is in the exception's .partial", partial, diag)
                    return partial
                new = form.read(scene, state, problem, sol, t_new)
                _record(stats, sol.status.value, sol.iterations, res.natural,
                        res.complementarity, sol.setup_time, max(wall - sol.setup_time, 0.0))
                warm = form.warm_start(new, state)
            state = new
            states.append(state)
            if k in save_idx:
                saved.append(state)
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    if saved[-1] is not state:
        saved.append(state)
    return _assemble(scene, form, solv, states, stats, saved, success, message, t_end, dt)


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


def _record(stats, status, iterations, residual, comp, setup, solve):
    stats["status"].append(status)
    stats["iterations"].append(iterations)
    stats["residual"].append(residual)
    stats["complementarity"].append(comp)
    stats["setup_time"].append(setup)
    stats["solve_time"].append(solve)


def _assemble(scene, form, solv, states, stats, saved, success, message, t_end, dt) -> Result:
    def series(attr, dtype=float):
        return np.array([getattr(s, attr) for s in states], dtype=dtype)

    return Result(
        scene=scene, formulation=form.name, solver=solv.name,
        t=series("t"), h=series("h"), surface_velocity=series("surface_velocity"),
        discharge=series("discharge"), basal_shear_rate=series("basal_shear_rate"),
        max_shear_rate=series("max_shear_rate"), e=series("e"), d=series("d"),
        mode=series("mode", object).astype(str),
        status=np.array(stats["status"], dtype=str),
        iterations=np.array(stats["iterations"], dtype=int),
        residual=np.array(stats["residual"], dtype=float),
        complementarity=np.array(stats["complementarity"], dtype=float),
        setup_time=np.array(stats["setup_time"], dtype=float),
        solve_time=np.array(stats["solve_time"], dtype=float),
        profiles=tuple(Profile(s.t, s.h, np.array(s.y), np.array(s.u)) for s in saved),
        success=success, message=message,
        settings={"t_end": t_end, "dt": dt, "formulation": repr(form), "solver": repr(solv)},
    )
