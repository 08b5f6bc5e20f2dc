"""One benchmark run: a spec on a case at ``(N, dt)``, measured and compared with the reference.

A run is a :func:`lcp_basal.simulate` call with an instrumented formulation
(:mod:`lcp_basal.bench.instrument`). Its :class:`Record` has the error against the reference,
the process CPU time and wall time of the whole run, and per-step arrays: step wall time
(formulation included), solver setup and solve times, iterations, status and the core's
natural-map residual. Runs that fail (a solver failure, an exception, the time budget) are
recorded with ``ok = False`` and the reason; the steps they did not reach count as failures in
the performance profiles.

A spec with ``rtol`` (:func:`lcp_basal.bench.pairs.adaptive_spec`) runs the same
:func:`lcp_basal.simulate` call with ``rtol=`` and no ``dt`` (error-controlled adaptive steps,
:mod:`lcp_basal.stepping`; the largest step is then ``t_end``); its record has ``rtol`` set,
``dt`` NaN, ``steps`` the accepted steps and ``solves`` every step of the formulation the run
took (each accepted step takes at least three: the whole step and two halves; rejected tries
and the location of switches count too). Its ``step_time`` array then has one entry per
formulation step, and ``cost_ratio`` is the median of those over the floor: the same unit as a
fixed step's, so the two compare per formulation step. The run's ``cpu_time`` (the
work-precision diagrams' cost) is measured the same way for both.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from .cases import Case, relative_error, values
from .instrument import BudgetExceeded, instrumented
from .pairs import Spec

__all__ = ["Record", "run", "expected_steps"]


@dataclass
class Record:
    """The measurements of one run (see the module docstring).

    ``cost_ratio`` is the median step wall time over the steps posed to a solver (all steps
    for the baseline) divided by the gtsv floor of size ``N``, measured in the same process
    just before the run (``floor``, so that a drift of the machine's load between runs cancels).
    ``rtol`` is the tolerance of an adaptive run (``None``: fixed steps ``dt``), ``solves`` the
    formulation steps the run took (for fixed steps: ``steps``; re-poses not counted).
    """

    case: str
    formulation: str
    solver: str
    settings: str
    N: int
    dt: float
    sweep: str = ""
    ok: bool = False
    message: str = ""
    error: float = math.nan
    error_parts: dict = field(default_factory=dict)
    cpu_time: float = math.nan
    wall_time: float = math.nan
    steps: int = 0
    expected_steps: int = 0
    solver_steps: int = 0
    floor: float = math.nan
    step_time_median: float = math.nan
    cost_ratio: float = math.nan
    solve_ratio: float = math.nan
    setup_ratio: float = math.nan
    iterations_median: float = math.nan
    iterations_mean: float = math.nan
    max_residual: float = math.nan
    #: 1 when the run stopped on a step whose solver's claim the core's verdict rejected
    rejected: int = 0
    warnings: int = 0
    level: float | None = None
    rtol: float | None = None
    solves: int = 0
    #: runs whose median CPU and wall times these are (a short path point is repeated)
    repeats: int = 1
    extra: dict = field(default_factory=dict)
    # per-step arrays (not written to the CSV table)
    step_time: np.ndarray = field(default=None, repr=False)
    solver_time: np.ndarray = field(default=None, repr=False)
    residual: np.ndarray = field(default=None, repr=False)
    status: np.ndarray = field(default=None, repr=False)
    posed: np.ndarray = field(default=None, repr=False)

    @property
    def pair(self) -> str:
        return f"{self.formulation}/{self.solver}"

    @property
    def adaptive(self) -> bool:
        """True for a run with error-controlled adaptive steps."""
        return self.rtol is not None

    def row(self) -> dict:
        """The scalar fields, for the CSV table."""
        skip = {"step_time", "solver_time", "residual", "status", "posed", "error_parts",
                "extra"}
        out = {k: v for k, v in self.__dict__.items() if k not in skip}
        out["level"] = "" if self.level is None else self.level
        out["rtol"] = "" if self.rtol is None else self.rtol
        out.update({f"err[{k}]": v for k, v in self.error_parts.items()})
        return out


def expected_steps(case: Case, dt: float) -> int:
    """Number of steps of a run of ``case`` with step ``dt`` (landmarks included); 0 for an
    adaptive run (``dt`` NaN), whose steps are not known in advance."""
    from lcp_basal.simulate import time_grid
    if not math.isfinite(dt):
        return 0
    scene = case.get_scene()
    marks = tuple(scene.protocol.breakpoints()) + tuple(case.times)
    return len(time_grid(case.t_end, dt, marks)) - 1


def _classes(spec: Spec, deadline, variant):
    from lcp_basal import registry
    fcls = registry.load(registry.FORMULATION_GROUP, spec.formulation)
    # the baseline integrates its own steps (solve_ivp): it runs without a solver
    scls = None if spec.baseline else spec.solver
    return instrumented(fcls, deadline, variant), scls


def run(spec: Spec, case: Case, N: int, dt: float, reference: dict, *, budget: float | None = None,
        sweep: str = "") -> Record:
    """Run ``spec`` on ``case`` with ``N`` cells and step ``dt``, compare with ``reference``
    (:func:`lcp_basal.bench.references.reference`), and measure it. ``budget`` [s] caps the
    wall time of the run. An adaptive spec (``spec.rtol``) ignores ``dt`` (module docstring)."""
    from lcp_basal import simulate
    from lcp_basal.errors import ConvergenceError
    from .floor import measure_floor
    # right before the run: the machine's load drifts
    fl = measure_floor(N, repeats=15 if N < 10_000 else 31).median
    adaptive = spec.rtol is not None
    if adaptive:
        dt = math.nan
    rec = Record(case.key, spec.formulation, spec.solver, spec.settings, N, dt, sweep,
                 level=spec.level, floor=fl, expected_steps=expected_steps(case, dt),
                 rtol=spec.rtol)
    steps_kw = {"rtol": spec.rtol} if adaptive else {"dt": dt}
    deadline = None if budget is None else time.perf_counter() + budget
    form, solver = _classes(spec, deadline, spec.variant)
    result, failure = None, ""
    c0, w0 = time.process_time(), time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            result = simulate(case.get_scene(), form, solver, t_end=case.t_end, cells=N,
                              save_times=case.times, solver_options=spec.solver_options,
                              formulation_options=spec.formulation_options, progress=False,
                              throw=True, **steps_kw)
        except ConvergenceError as exc:
            # a failed step: keep the partial result, and count a verdict's rejection
            failure = str(exc)
            result = exc.partial
            rec.rejected = int(exc.diagnostics.get("status") == "rejected")
        except BudgetExceeded as exc:
            failure = f"capped: {exc} (budget {budget:g} s)"
        except Exception as exc:  # noqa: BLE001 - any failure of a pair is a result
            failure = f"{type(exc).__name__}: {exc}"
            partial = getattr(exc, "partial", None)
            result = partial if partial is not None else None
    rec.cpu_time = time.process_time() - c0
    rec.wall_time = time.perf_counter() - w0
    rec.warnings = len(caught)
    times = np.asarray(form.step_times, dtype=float)
    posed = np.asarray(form.solver_steps, dtype=bool)
    if result is not None:
        n = result.status.size
        rec.steps = n
        rec.status = np.asarray(result.status)
        rec.residual = np.asarray(result.residual, dtype=float)
        rec.solver_time = np.asarray(result.setup_time + result.solve_time, dtype=float)
        if adaptive:
            _adaptive_stats(rec, result, times, posed, fl)
        else:
            times, posed = times[:n], posed[:n]
            rec.solves = n
            rec.step_time, rec.posed = times, posed
            use = posed if (posed.any() and not spec.baseline) else np.ones(n, dtype=bool)
            if use.any() and times.size == n:
                rec.step_time_median = float(np.median(times[use]))
                rec.cost_ratio = rec.step_time_median / fl
                rec.solve_ratio = float(np.median(result.solve_time[use])) / fl
                rec.setup_ratio = float(np.median(result.setup_time[use])) / fl
                rec.iterations_median = float(np.median(result.iterations[use]))
                rec.iterations_mean = float(np.mean(result.iterations[use]))
            rec.solver_steps = int(posed.sum())
            if rec.residual.size and posed.any():
                rec.max_residual = float(np.nanmax(rec.residual[posed]))
        if spec.baseline:
            rec.extra = dict(form.counters)
        ok = result.success and not failure and not rec.rejected
        rec.message = failure or result.message
        if ok:
            got = values(case, result)
            if reference["values"]:
                rec.error, rec.error_parts = relative_error(got, reference["values"])
            rec.ok = math.isfinite(rec.error) or not reference["values"]
            if not rec.ok:
                rec.message = ("completed, but the compared values could not be read from "
                               f"the run: {got}")
    else:
        rec.message = failure
        rec.solves = int(times.size) if adaptive else 0
    return rec


def _adaptive_stats(rec: Record, result, times, posed, floor: float) -> None:
    """The per-step statistics of an adaptive run: ``times``, ``posed`` have one entry per
    formulation step taken, the result's arrays one per accepted step (each summing its
    solves)."""
    rec.solves = int(times.size)
    rec.step_time, rec.posed = times, posed
    rec.solver_steps = int(posed.sum())
    use = posed if posed.any() else np.ones(times.size, dtype=bool)
    if use.any():
        rec.step_time_median = float(np.median(times[use]))
        rec.cost_ratio = rec.step_time_median / floor
    solved = np.asarray(result.solves) > 0
    if solved.any():
        rec.max_residual = float(np.nanmax(rec.residual[solved]))
        # per accepted step: all the solves it took
        rec.iterations_median = float(np.median(result.iterations[solved]))
        rec.iterations_mean = float(np.mean(result.iterations[solved]))
    rec.extra = {"events": [e.to_dict() for e in result.events], "accepted_steps": rec.steps}
