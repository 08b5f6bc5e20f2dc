"""The sweeps: work-precision paths, accuracy levels, repeated cost runs and warm-start variants.

Work-precision path
    Every pair at its ``default`` settings along ``(N, dt) = (50, 2 dt0), (100, dt0),
    (200, dt0/2), (400, dt0/4), (800, dt0/8)`` (quick: the first two points): each point costs
    about four
    times the previous one and, for a first-order scheme, halves the error. The ``regularized``
    baseline follows the same grid and output steps with its regularisation and integrator
    tolerance refined along :data:`lcp_basal.bench.pairs.REGULARIZED_PATH`; in a full run it
    goes one point further than the pairs (:data:`BASELINE_EXTRA`: ``(1600, dt0/16)``), so that
    the adaptive paths below 1e-4 have a comparison. A path stops at its first capped point
    (the next one would cost more).
Adaptive path (issue 14)
    Every pair whose formulation takes adaptive steps (:func:`lcp_basal.bench.pairs.
    adaptive_pairs`: the ``moving_grid``, ``moving_grid_linear`` and ``fixed_grid`` pairs) at
    default solver settings with ``simulate(..., rtol=r)``, ``r`` along :data:`RTOLS` (quick:
    :data:`QUICK_RTOLS`), with ``N = adaptive_cells(r)`` cells (settings ``adaptive``, sweep
    ``adaptive``, the record's ``rtol`` set). Same ``simulate`` call, same records, same
    per-run cap; the path stops at its first capped point, or at a point whose predicted
    time (the previous point's, times ``sqrt(rtol_prev/rtol)`` and the growth of ``N``
    above 1000) exceeds the time left for it, recorded as ``skipped`` without running.
Repeats
    A path point (fixed-step, baseline or adaptive) whose run takes less than
    :data:`REPEAT_BELOW` = 1 s is run ``repeats`` times in all (full: 3, quick: 1) and its CPU
    time is the median: the short points are where the work-precision ratios are read.
Accuracy levels
    Every pair at ``low, mid, high`` on ``(N = 200, dt0)`` (quick: ``N = 100``); these runs are
    the steps of the performance profiles.
Cost runs
    ``default`` at ``(200, dt0)``, repeated (the per-step medians of the repeats are averaged by
    their median), for the cost table at ``N = 200``.
Warm-start variants
    :data:`WARM_VARIANTS` at ``(200, dt0)``, against the ``default`` cost runs.

Time budgets: every run has a wall-time cap (``run_budget``) and every pair a total per sweep
(``pair_budgets[sweep]``, over all its runs of that sweep; for the ``regularized`` baseline, per
case, so that every case has its comparison); ``case_budgets[sweep]``, where given, caps a
pair's runs of that sweep on one case as well (the adaptive sweep: so that a pair's first case
does not use up the budget of the others); a run that hits its cap is recorded as ``capped``,
and once a pair has used its total its remaining runs of that sweep are recorded as
``skipped`` without running.

The grid of an adaptive run
---------------------------
``cells`` still sets the grid when the steps are adaptive, and only the time error is
controlled, so ``N`` must grow with ``1/rtol`` or the path ends on a spatial-error plateau.
Measured with moving_grid/enumeration at ``rtol = 1e-8`` (time error far below; 2026-12-15),
the spatial error of the compared values is, relative:

==========  ===================  ==================================================
case        quantity             spatial error, N = 50 ... 3200
==========  ===================  ==================================================
similarity  ``h(10 s)``          4.5e-5, 1.1e-5, 2.8e-6, 7.0e-7, 1.6e-7, 2.7e-8, 7.2e-9:
                                 ``~ 0.11 / N^2``
similarity  ``u(0)(10 s)``       2.7e-4, 9.4e-5, 3.3e-5, 1.2e-5, 4.1e-6, 1.4e-6, 5.0e-7:
                                 ``~ 0.1 / N^1.5``
series      ``u(0)(20 s)``       5.7e-5, 3.1e-5, 1.3e-5, 5.4e-6, 2.1e-6, 7.7e-7, 2.8e-7:
                                 ``~ 0.05 / N^1.5``
==========  ===================  ==================================================

The surface velocity converges as ``N^-1.5`` only (the shear rate of a mu(I) profile goes as
the square root of the depth below the surface, so the uniform ``eta`` grid's error there is
``O(d eta^1.5)``), and it is the compared value with the largest spatial error. The rule is
therefore set on it: the smallest ``N = 50 * 2^k`` with ``0.1 N^-1.5 <= rtol / 2``,

    N = 50 * 2^ceil(log2((0.2 / rtol)^(2/3) / 50)),   at least 50,   at most ``n_max``,

which gives ``N = 50, 50, 200, 800, 6400, 25600`` at ``rtol = 1e-2 ... 1e-7`` (and 102 400
at 1e-8, capped): the spatial error stays below half the tolerance, and the time error (about
1.2-1.8 rtol on the similarity case, 0.6 rtol on the series case) dominates. (The rule
``sqrt(0.5/rtol)`` would do for ``h``, whose error is second order, but would leave ``u(0)``
spatial errors of about ``rtol`` at 1e-4 and ``4 rtol`` at 1e-6.) ``n_max``
(:data:`ADAPTIVE_N_MAX`) is what the per-run cap allows: at ``N = 25600`` a formulation step
of moving_grid/enumeration costs about 9 ms on the similarity case (3.7 ms on the series case,
whose steps are floor-bound), and ``rtol = 1e-8`` takes about 14 000 of them there (about
130 s, over the 60 s cap even at N = 25600, where the spatial error would be about 2.4 rtol);
quick runs stop at ``N = 200``.

The consequence for the order: the time error of the second-order schemes falls as
``solves^-2`` (the formulation steps grow by about 3.2 per decade of rtol), but once ``N`` is
in the range where a step's cost is linear in ``N`` (above about 1000; below, the fixed cost of
a step dominates) the cost grows as ``rtol^-(1/2 + 2/3)``, so the error against the cost can
fall asymptotically only as ``cost^-(6/7)`` for the surface velocity, whatever rule keeps the
spatial error below the time error. The tables give both orders: against the CPU time and
against the formulation steps taken (the time order; the order against the cost at a fixed
``N``).
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np

from .pairs import Spec, adaptive_pairs, adaptive_spec, baseline_spec, level_spec
from .runner import Record, expected_steps, run

__all__ = ["Budget", "PATH", "QUICK_PATH", "BASELINE_EXTRA", "RTOLS", "QUICK_RTOLS",
           "ADAPTIVE_N_MAX", "adaptive_cells", "WARM_VARIANTS", "work_precision",
           "adaptive_paths", "levels", "cost_runs", "warm_variants"]

log = logging.getLogger(__name__)

#: (cells, dt / dt0) along a work-precision path.
PATH = ((50, 2.0), (100, 1.0), (200, 0.5), (400, 0.25), (800, 0.125))
QUICK_PATH = ((50, 2.0), (100, 1.0))
#: The baseline's points past the pairs' path in a full run (cells, dt / dt0).
BASELINE_EXTRA = ((1600, 0.0625),)

#: A path point whose run is shorter than this [s] is repeated (``repeats`` in all) and its
#: times are the medians: a run of 0.01-0.4 s measured alone moved by up to 60 % between two
#: runs of the same commit on the shared machine.
REPEAT_BELOW = 1.0

#: Tolerances of an adaptive path, and the short prefix of a quick run.
RTOLS = (1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8)
QUICK_RTOLS = (1e-2, 1e-3, 1e-4)
#: Largest grid of an adaptive run (full, quick): what the per-run cap allows.
ADAPTIVE_N_MAX = {False: 25_600, True: 200}
#: The spatial error of the surface velocity, ~ SPATIAL_C N^-SPATIAL_P (module docstring).
SPATIAL_C, SPATIAL_P = 0.1, 1.5


def adaptive_cells(rtol: float, n_max: int = ADAPTIVE_N_MAX[False]) -> int:
    """Cells of an adaptive run at tolerance ``rtol``: the smallest ``50 * 2^k`` whose spatial
    error ``SPATIAL_C N^-SPATIAL_P`` is at most ``rtol / 2``, capped at ``n_max`` (module
    docstring)."""
    want = (SPATIAL_C / (0.5 * rtol)) ** (1.0 / SPATIAL_P)
    N = 50
    while N < want and N < n_max:
        N *= 2
    return int(min(N, n_max))

#: (formulation, solver, name, variant, solver options): how each solver takes warm starts.
#: ``cold``: no hints from the previous step (and OSQP's own warm start off);
#: ``no-reuse``: OSQP sets up (and factorises) a new workspace every step;
#: ``warm-prev``: the previous (e, d) as the starting point of the two-variable QP.
WARM_VARIANTS = (
    ("moving_grid", "enumeration", "cold", "cold", {}),
    ("moving_grid", "casadi_newton", "cold", "cold", {}),
    ("moving_grid_linear", "osqp", "cold", "cold", {"warm_start": False}),
    ("moving_grid_linear", "osqp", "no-reuse", "", {"reuse": False}),
    ("moving_grid_linear", "casadi_newton", "warm-prev", "warm-prev", {}),
    ("fixed_grid", "osqp", "cold", "cold", {"warm_start": False}),
    ("fixed_grid", "osqp", "no-reuse", "", {"reuse": False}),
)


class Budget:
    """Wall-time caps [s]: ``run_budget`` per run, ``pair_budgets[kind]`` per pair and sweep
    kind (``level``, ``cost``, ``warm``, ``path``, ``adaptive``; for the baseline per case),
    and ``case_budgets[kind]`` per pair and case where given."""

    def __init__(self, run_budget: float, pair_budgets: dict, case_budgets: dict | None = None):
        self.run_budget, self.pair_budgets = run_budget, dict(pair_budgets)
        self.case_budgets = dict(case_budgets or {})
        self.used: dict = {}

    @staticmethod
    def _keys(spec: Spec, case, kind: str):
        # the baseline is what every pair is compared with, so it gets its budget per case
        # (else a slow case would leave the next ones without a comparison)
        pair_key = (spec.pair, kind) + ((case.key,) if spec.formulation == "regularized"
                                        else ())
        return pair_key, (spec.pair, kind, case.key)

    def _left(self, spec: Spec, case, kind: str):
        pair_key, case_key = self._keys(spec, case, kind)
        return (self.pair_budgets.get(kind, math.inf) - self.used.get(pair_key, 0.0),
                self.case_budgets.get(kind, math.inf) - self.used.get(case_key, 0.0))

    def left(self, spec: Spec, case, sweep: str) -> float:
        """The time a run of ``spec`` on ``case`` in ``sweep`` may take [s]: the smallest of
        the run cap and what is left of the pair's (and case's) budgets."""
        left, cleft = self._left(spec, case, sweep.split("#")[0])
        return max(0.0, min(self.run_budget, left, cleft))

    def run(self, spec: Spec, case, N: int, dt: float, reference: dict, sweep: str):
        """:func:`lcp_basal.bench.runner.run` within the budgets (or a ``skipped`` record)."""
        kind = sweep.split("#")[0]
        left, cleft = self._left(spec, case, kind)
        if left <= 0.0 or cleft <= 0.0:
            what = (f"its {self.pair_budgets[kind]:g} s budget of the {kind} sweep"
                    if left <= 0.0 else
                    f"its {self.case_budgets[kind]:g} s budget of the {kind} sweep on this "
                    "case")
            dt_rec = math.nan if spec.rtol is not None else dt
            return Record(case.key, spec.formulation, spec.solver, spec.settings, N, dt_rec,
                          sweep, level=spec.level, rtol=spec.rtol,
                          expected_steps=expected_steps(case, dt_rec),
                          message=f"skipped: the pair used {what}")
        t0 = time.perf_counter()
        rec = run(spec, case, N, dt, reference, budget=min(self.run_budget, left, cleft),
                  sweep=sweep)
        spent = time.perf_counter() - t0
        for key in set(self._keys(spec, case, kind)):  # one key for the baseline
            self.used[key] = self.used.get(key, 0.0) + spent
        return rec


def _stopped(rec) -> bool:
    return rec.message.startswith(("capped", "skipped"))


def _say(progress, rec):
    step = f"rtol={rec.rtol:<7.0e}" if rec.rtol is not None else f"dt={rec.dt:<8.4g}"
    msg = (f"{rec.case:10s} {rec.pair:32s} {rec.settings:22s} N={rec.N:<5d} {step} "
           f"err={rec.error:9.3g} cpu={rec.cpu_time:7.2f}s step/floor={rec.cost_ratio:8.1f}"
           + ("" if rec.ok else f"  FAILED: {rec.message[:90]}"))
    log.info(msg)
    if progress is not None:
        progress(msg)


def _point(budget: Budget, spec: Spec, case, N: int, dt: float, reference: dict, sweep: str,
           repeats: int):
    """One point of a work-precision path: a run, repeated ``repeats`` times in all when it
    completes in less than :data:`REPEAT_BELOW` seconds; its CPU and wall times are then the
    medians of the completed repeats (``extra["cpu_times"]`` lists them). The runs are
    bit-identical, so only the times differ."""
    rec = budget.run(spec, case, N, dt, reference, sweep)
    if repeats <= 1 or not rec.ok or not rec.wall_time < REPEAT_BELOW:
        return rec
    cpu, wall = [rec.cpu_time], [rec.wall_time]
    for _ in range(repeats - 1):
        again = budget.run(spec, case, N, dt, reference, sweep)
        if again.ok:
            cpu.append(again.cpu_time)
            wall.append(again.wall_time)
    rec.cpu_time, rec.wall_time = float(np.median(cpu)), float(np.median(wall))
    rec.repeats = len(cpu)
    rec.extra = dict(rec.extra, cpu_times=cpu)
    return rec


def work_precision(pair_list, case_list, refs, budget: Budget, *, quick=False, progress=None,
                   baseline=True, repeats=1):
    """The work-precision paths of every pair (and the baseline) on every case (a point under
    :data:`REPEAT_BELOW` seconds is run ``repeats`` times, :func:`_point`)."""
    path = QUICK_PATH if quick else PATH
    specs = [level_spec(f, s, "default") for f, s in pair_list]
    out = []
    for case in case_list:
        for spec in specs + ([None] if baseline else []):
            points = path + (BASELINE_EXTRA if spec is None and not quick else ())
            for k, (N, factor) in enumerate(points):
                sp = baseline_spec(k) if spec is None else spec
                rec = _point(budget, sp, case, N, case.dt0 * factor, refs[case.key], "path",
                             repeats)
                out.append(rec)
                _say(progress, rec)
                if _stopped(rec):
                    break
    return out


def adaptive_paths(pair_list, case_list, refs, budget: Budget, *, quick=False, progress=None,
                   rtols=None, n_max=None, repeats=1):
    """The adaptive work-precision paths of every pair that takes adaptive steps, on every case
    (module docstring): ``rtol`` along :data:`RTOLS` (quick: :data:`QUICK_RTOLS`), ``N`` from
    :func:`adaptive_cells` (a point under :data:`REPEAT_BELOW` seconds is run ``repeats``
    times, :func:`_point`)."""
    rtols = tuple(rtols or (QUICK_RTOLS if quick else RTOLS))
    n_max = ADAPTIVE_N_MAX[bool(quick)] if n_max is None else n_max
    out = []
    for case in case_list:
        for f, s in adaptive_pairs(pair_list):
            prev = None
            for rtol in rtols:
                spec, N = adaptive_spec(f, s, rtol), adaptive_cells(rtol, n_max)
                guess = _predicted(prev, rtol, N)
                left = budget.left(spec, case, "adaptive")
                if guess > left:
                    rec = Record(case.key, f, s, spec.settings, N, math.nan, "adaptive",
                                 rtol=rtol, message=f"skipped: predicted to take about "
                                 f"{guess:.3g} s, more than the {left:.3g} s left for it")
                else:
                    rec = _point(budget, spec, case, N, math.nan, refs[case.key], "adaptive",
                                 repeats)
                out.append(rec)
                _say(progress, rec)
                if _stopped(rec):
                    break
                prev = rec
    return out


def _predicted(prev, rtol: float, N: int) -> float:
    """A guess of the wall time of the next point of an adaptive path from the previous one
    [s] (0 for the first point): its formulation steps grow as ``rtol^-1/2`` (second order)
    and, above ``N = 1000`` (where a step's cost becomes linear in ``N``), their cost as
    ``N``. Only used to skip a point that would be capped anyway (it is not a measurement:
    a skipped point is recorded as such)."""
    if prev is None or not math.isfinite(prev.wall_time) or prev.rtol is None:
        return 0.0
    grow = math.sqrt(prev.rtol / rtol)
    if N > 1000:
        grow *= N / max(prev.N, 1000)
    return prev.wall_time * grow


def levels(pair_list, case_list, refs, budget: Budget, *, quick=False, progress=None):
    """Every pair at the three accuracy levels on ``(N, dt0)`` of every case."""
    N = 100 if quick else 200
    out = []
    for case in case_list:
        for f, s in pair_list:
            for name in ("low", "mid", "high"):
                rec = budget.run(level_spec(f, s, name), case, N, case.dt0, refs[case.key],
                                 "level")
                out.append(rec)
                _say(progress, rec)
    return out


def cost_runs(pair_list, case_list, refs, budget: Budget, *, repeats=3, progress=None,
              baseline=True):
    """``default`` settings at ``(200, dt0)``, ``repeats`` times (the baseline at its second
    path point)."""
    specs = [level_spec(f, s, "default") for f, s in pair_list]
    if baseline:
        specs.append(baseline_spec(1))
    out = []
    for case in case_list:
        for spec in specs:
            for r in range(repeats):
                rec = budget.run(spec, case, 200, case.dt0, refs[case.key], f"cost#{r}")
                out.append(rec)
                _say(progress, rec)
                if _stopped(rec):
                    break
    return out


def warm_variants(pair_list, case_list, refs, budget: Budget, *, progress=None):
    """The :data:`WARM_VARIANTS` of the working pairs at ``(200, dt0)``."""
    have = set(map(tuple, pair_list))
    out = []
    for case in case_list:
        for f, s, name, variant, sopts in WARM_VARIANTS:
            if (f, s) not in have:
                continue
            spec = Spec(f, s, name, None, dict(sopts), {}, variant)
            rec = budget.run(spec, case, 200, case.dt0, refs[case.key], "warm")
            out.append(rec)
            _say(progress, rec)
    return out
