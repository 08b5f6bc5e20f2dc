"""The sweeps: work-precision paths, accuracy levels, repeated cost runs and warm-start variants.

Work-precision path
    Every pair at its ``default`` settings along ``(N, dt) = (50, 2 dt0), (100, dt0),
    (200, dt0/2), (400, dt0/4), (800, dt0/8)`` (quick: the first two points): each point costs
    about four
    times the previous one and, for a first-order scheme, halves the error. The ``regularized``
    baseline follows the same grid and output steps with its regularisation and integrator
    tolerance refined along :data:`lcp_basal.bench.pairs.REGULARIZED_PATH`. A path stops at its
    first capped point (the next one would cost more).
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
case, so that every case has its comparison); a run that hits its cap is recorded as
``capped``, and once a pair has used its total its remaining runs of that sweep are recorded as
``skipped`` without running.
"""

from __future__ import annotations

import logging

import time

from .pairs import Spec, baseline_spec, level_spec
from .runner import Record, expected_steps, run

__all__ = ["Budget", "PATH", "QUICK_PATH", "WARM_VARIANTS", "work_precision", "levels", "cost_runs",
           "warm_variants"]

log = logging.getLogger(__name__)

#: (cells, dt / dt0) along a work-precision path.
PATH = ((50, 2.0), (100, 1.0), (200, 0.5), (400, 0.25), (800, 0.125))
QUICK_PATH = ((50, 2.0), (100, 1.0))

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
    kind (``level``, ``cost``, ``warm``, ``path``)."""

    def __init__(self, run_budget: float, pair_budgets: dict):
        self.run_budget, self.pair_budgets = run_budget, dict(pair_budgets)
        self.used: dict = {}

    def run(self, spec: Spec, case, N: int, dt: float, reference: dict, sweep: str):
        """:func:`lcp_basal.bench.runner.run` within the budgets (or a ``skipped`` record)."""
        kind = sweep.split("#")[0]
        # the baseline is what every pair is compared with, so it gets its budget per case
        # (else a slow case would leave the next ones without a comparison)
        key = (spec.pair, kind) + ((case.key,) if spec.formulation == "regularized" else ())
        total = self.pair_budgets.get(kind, float("inf"))
        left = total - self.used.get(key, 0.0)
        if left <= 0.0:
            return Record(case.key, spec.formulation, spec.solver, spec.settings, N, dt, sweep,
                          level=spec.level, expected_steps=expected_steps(case, dt),
                          message=f"skipped: the pair used its {total:g} s budget of the "
                                  f"{kind} sweep")
        t0 = time.perf_counter()
        rec = run(spec, case, N, dt, reference, budget=min(self.run_budget, left), sweep=sweep)
        self.used[key] = self.used.get(key, 0.0) + time.perf_counter() - t0
        return rec


def _stopped(rec) -> bool:
    return rec.message.startswith(("capped", "skipped"))


def _say(progress, rec):
    msg = (f"{rec.case:10s} {rec.pair:32s} {rec.settings:22s} N={rec.N:<5d} dt={rec.dt:<8.4g} "
           f"err={rec.error:9.3g} cpu={rec.cpu_time:7.2f}s step/floor={rec.cost_ratio:8.1f}"
           + ("" if rec.ok else f"  FAILED: {rec.message[:90]}"))
    log.info(msg)
    if progress is not None:
        progress(msg)


def work_precision(pair_list, case_list, refs, budget: Budget, *, quick=False, progress=None,
                   baseline=True):
    """The work-precision paths of every pair (and the baseline) on every case."""
    path = QUICK_PATH if quick else PATH
    specs = [level_spec(f, s, "default") for f, s in pair_list]
    out = []
    for case in case_list:
        for spec in specs + ([None] if baseline else []):
            for k, (N, factor) in enumerate(path):
                sp = baseline_spec(k) if spec is None else spec
                rec = budget.run(sp, case, N, case.dt0 * factor, refs[case.key], "path")
                out.append(rec)
                _say(progress, rec)
                if _stopped(rec):
                    break
    return out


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
