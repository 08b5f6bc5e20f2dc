"""Scaling: per-step cost versus the number of cells, from 50 to 1e5, for every pair.

Each pair (``default`` settings; the baseline at its second refinement point) runs a few steps
of ``columbia-decelerating`` -- a steady flow lowered to a gentler slope, so that every step
detrains and none is trivial -- at each ``N`` (20 steps up to ``N = 2000``, 10 above), after a
one-step warm-up at the same ``N`` that fills the caches a time loop fills on its first step
(CasADi's traced functions, OSQP's workspace). The cost of a step is the median of its step
wall times (formulation included).
A pair stops growing ``N`` at its first run that is capped or slower than ``max_step`` seconds
per step; the table says where. The log-log slope of cost versus ``N`` is fitted over
``N >= 1000`` (where the fixed cost of a step no longer dominates) and over the whole range.
"""

from __future__ import annotations

import math

import numpy as np

from .cases import Case
from .pairs import baseline_spec, level_spec

__all__ = ["SIZES", "QUICK_SIZES", "scaling", "slope"]

SIZES = (50, 100, 200, 500, 1000, 2000, 5000, 10_000, 20_000, 50_000, 100_000)
QUICK_SIZES = (50, 200, 1000)
_SCENE, _DT = "columbia-decelerating", 0.005


def slope(N, cost, N_min: float = 0.0) -> float:
    """Least-squares slope of ``log cost`` against ``log N`` over ``N >= N_min`` (NaN with
    fewer than three points)."""
    N, cost = np.asarray(N, float), np.asarray(cost, float)
    use = (N >= N_min) & np.isfinite(cost) & (cost > 0)
    if use.sum() < 3:
        return math.nan
    return float(np.polyfit(np.log(N[use]), np.log(cost[use]), 1)[0])


def scaling(pair_list, *, quick=False, steps=None, budget=60.0, max_step=2.0, progress=None,
            baseline=True):
    """Records of the scaling runs (``sweep = "scaling"``), one per pair and ``N``, and a dict
    ``{pair: note}`` of where each pair was capped."""
    from .runner import run
    sizes = QUICK_SIZES if quick else SIZES
    warm = Case("scaling-warmup", _SCENE, _DT, _DT, (), ())
    no_ref = {"values": {}}
    specs = [level_spec(f, s, "default") for f, s in pair_list]
    if baseline:
        specs.append(baseline_spec(1))
    out, notes = [], {}
    for spec in specs:
        for N in sizes:
            n = steps or (3 if quick else 20 if N <= 2000 else 10)
            timed = Case("scaling", _SCENE, n * _DT, _DT, (), ())
            w = run(spec, warm, N, _DT, no_ref, budget=budget, sweep="scaling-warmup")
            rec = w if not w.ok else run(spec, timed, N, _DT, no_ref, budget=budget,
                                         sweep="scaling")
            rec.sweep = "scaling"
            out.append(rec)
            if progress is not None:
                progress(f"scaling {spec.pair:32s} N={N:<6d} step={rec.step_time_median:.3g}s "
                         f"ratio={rec.cost_ratio:.1f}" + ("" if rec.ok else
                                                          f" FAILED: {rec.message[:80]}"))
            if not rec.ok:
                notes[spec.pair] = f"stopped at N = {N}: {rec.message[:160]}"
                break
            if rec.step_time_median > max_step:
                notes[spec.pair] = (f"stopped after N = {N}: {rec.step_time_median:.2g} s per "
                                    f"step > {max_step:g} s")
                break
    return out, notes
