"""What the predicted start of ``enumeration`` buys: the same runs with and without it.

``enumeration`` (``predict=True``, the default) starts the root of an entraining or detraining
step from the formulation's predicted thickness by secant steps and falls back to its
bracketing search when they are not conclusive; :class:`Bracketing` is the same solver with
``predict=False`` (bracketing outward from ``h_n`` and ``brentq`` on every step, the method the
solver's docstring describes as its reference behaviour). :func:`study` runs both on every case
and reports how far apart their answers are (they solve the same equations to the same root
tolerance, so the differences must be round-off), the evaluations per step (momentum solves)
and where a step's time goes for each (:mod:`lcp_basal.bench.breakdown`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lcp_basal.solvers.enumeration import Enumeration

__all__ = ["Bracketing", "study"]


@dataclass(frozen=True)
class Bracketing(Enumeration):
    """``enumeration`` without the predicted start (``predict=False``)."""

    name = "enumeration (bracketing)"
    predict: bool = False


def study(case_list, N: int = 200, steps: int = 60) -> dict:
    """``{"agreement": rows, "breakdown": rows}`` for ``enumeration`` with and without the
    predicted start, on every case at ``(N, dt0)``."""
    from lcp_basal import simulate
    from .breakdown import breakdown
    rows = []
    for case in case_list:
        kw = dict(t_end=case.t_end, dt=case.dt0, cells=N, save_times=case.times, progress=False)
        a = simulate(case.get_scene(), "moving_grid", Bracketing(), **kw)
        b = simulate(case.get_scene(), "moving_grid", Enumeration(), **kw)
        scale = max(float(np.max(np.abs(a.surface_velocity))), 1e-300)
        rows.append({
            "case": case.key, "steps": int(a.status.size),
            "max |dh|/h": float(np.max(np.abs(a.h - b.h) / np.maximum(np.abs(a.h), 1e-300))),
            "max |du|/max u": float(np.max(np.abs(a.surface_velocity - b.surface_velocity))
                                    / scale),
            "evaluations bracketing": float(a.iterations.mean()),
            "evaluations predicted": float(b.iterations.mean()),
            "same modes": float(np.mean(a.mode == b.mode)),
            "max residual predicted": float(np.max(b.residual)),
        })
    split = breakdown([("moving_grid", Bracketing), ("moving_grid", "enumeration")], N=N,
                      steps=steps)
    return {"agreement": rows, "breakdown": split}
