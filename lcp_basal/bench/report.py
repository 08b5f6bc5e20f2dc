"""The Markdown report of a benchmark run (``report.md``): every table with its definitions."""

from __future__ import annotations

import math

from .tables import md_table

__all__ = ["markdown"]


def _rows(dicts, cols):
    return [[d.get(c, "") for c in cols] for d in dicts]


def _parallel(s: dict) -> list:
    """The sentence on the units and workers of the run (``lcp_basal.bench.units``)."""
    par = s.get("parallel")
    if not par:
        return []
    wall, total = par["wall_s"], par["units_wall_s"]
    return [f"The sweeps ran as {par['units']} independent units on {par['workers']} worker "
            f"process{'es' if par['workers'] > 1 else ''} (`units.csv`): {wall:.0f} s of wall "
            f"time for {total:.0f} s of units' wall time ({total / wall:.2f}x). Every run was "
            "timed, and its floor measured, in the process that ran it.", ""]


def markdown(s: dict) -> str:
    """The report of a :func:`lcp_basal.bench.suite.run` summary."""
    m = s["machine"]
    keys = [k for k in ("similarity", "series", "stop", "trento", "columbia")
            if any(k in r for r in s["costs"]) or k in s.get("references", {})]
    out = [f"# lcp_basal benchmark ({'quick' if s['quick'] else 'full'} run)", "",
           f"Date {m.get('date')}; {m.get('Model name', '?')}, {m.get('CPU(s)', m.get('cpus'))} "
           f"CPUs ({m.get('Hypervisor vendor', 'no')} hypervisor), load average at the start "
           f"{m.get('load average', '?')}; Python {m.get('python')}, numpy {m.get('numpy')}, "
           f"scipy {m.get('scipy')}, casadi {m.get('casadi')}, osqp {m.get('osqp')}, "
           f"cvxpy {m.get('cvxpy')}, clarabel {m.get('clarabel')}; lcp_basal at "
           f"`{m.get('git', '?')}`. "
           f"Elapsed {s.get('elapsed_s', math.nan):.0f} s.", "", *_parallel(s),
           "All costs are multiples of the gtsv floor (one `scipy.linalg.lapack.dgtsv` solve of "
           "the same N) measured in the same process just before each run; a step's cost is "
           "its wall time from `pose` to `read` (formulation included), median over the steps "
           "of a run.", ""]
    out += ["## Floors", "", md_table(
        ["N", "floor at start [us]", "IQR [us]", "floor at end [us]", "drift"],
        [[f["N"], f["start_us"], f["start_iqr_us"], f["end_us"], f["drift"]]
         for f in s["floors"]]), ""]
    out += ["## Targets (issues 6 and 14)", "", md_table(
        ["target", "pair", "value", "met"],
        [[t["target"], t["pair"], t["value"], "yes" if t["met"] else "no"]
         for t in s["targets"]]), ""]
    cols = ["pair"] + keys + ["all", "solve", "setup", "overhead", "iterations"]
    out += ["## Cost per step at N = 200 (default settings)", "",
            "Per case: median step cost / floor (median over repeats). `all`: median over the "
            "cases; `solve`, `setup`: the solver's share (its `solve` includes the core's "
            "residual check); `overhead`: the fraction of the step spent outside the solver "
            "(posing, reading, the time loop); `iterations`: median per step (function "
            "evaluations for enumeration, pivots for lemke, Newton steps, ADMM iterations).",
            "", md_table(cols, _rows(s["costs"], cols)), ""]
    cols = ["pair", "step", "pose", "solver core", "residual check", "read", "loop", "note"]
    out += ["## Where a step's time goes (N = 200, columbia-decelerating)", "",
            "Medians over the steps, multiples of the floor: `pose` (the formulation builds the "
            "problem), `solver core` (the solver's `_solve`), `residual check` (the core's "
            "verdict: the scaled residual recomputed from the problem data, in `Solver.solve`), "
            "`read` (the formulation reads the state back; a fixed_grid front passing a face "
            "is re-posed and solved by the loop, counted as further solves), `loop` (the time "
            "loop's own bookkeeping, mean per step).", "",
            md_table(cols, _rows(s.get("breakdown", []), cols)), ""]
    if s.get("prediction_agreement"):
        cols = list(s["prediction_agreement"][0])
        bcols = ["pair", "step", "pose", "solver core", "residual check", "read", "loop"]
        out += ["### The predicted start of `enumeration` (`lcp_basal.bench.prediction`)", "",
                "`enumeration` starts an entraining or detraining step's root from the "
                "predicted thickness by secant steps (`predict=True`, the default); "
                "`enumeration (bracketing)` is the same solver with `predict=False`. Same "
                "equations and root tolerance, so the differences below are round-off.", "",
                md_table(cols, _rows(s["prediction_agreement"], cols)), "",
                md_table(bcols, _rows(s["prediction_breakdown"], bcols)), ""]
    cols = ["pair", "variant", "step/floor", "iterations (mean)", "cost vs default",
            "iterations vs default"]
    out += ["## Warm starts (N = 200)", "",
            "`cold`: no hint from the previous step (enumeration brackets from its default "
            "offset, casadi_newton starts from zero instead of the momentum solution at the "
            "extrapolated thickness, OSQP with `warm_start=False`); `no-reuse`: OSQP sets up and "
            "factorises a new workspace every step; `warm-prev`: the previous (e, d) as the "
            "starting point of the two-variable QP (casadi_newton otherwise starts it from "
            "zero). Medians over the cases.", "", md_table(cols, _rows(s["warm"], cols)), ""]
    cols = ["level", "pair", "steps", "success_rate", "sgm_time", "sgm_time_rel",
            "sgm_residual"]
    out += ["## Performance profiles (all steps of all cases)", "",
            "Success: status solved and natural-map residual <= the level. Shifted geometric "
            "means (shift 10) of the solver time per step in floor units and of the residual in "
            "units of the level; failed or unreached steps count with the largest time of the "
            "level and a residual of 1. `sgm_time_rel`: divided by the best pair's (qpbenchmark's "
            "slowdown factor); the residual mean is given in units of the level only (the best "
            "pair's is ~1e-15 for the exact solvers, so ratios to it would say nothing).", "",
            md_table(cols, _rows(s["profiles"], cols)), "", "![profiles](profiles.png)", ""]
    cols = ["pair", "N=200", "N=1000", "N=10000", "N=100000", "largest N", "slope N>=1000",
            "slope all N", "note"]
    out += ["## Scaling", "", f"Cost / floor per step; the floor's own slope over N >= 1000 "
            f"is {s['slopes'].get('floor', math.nan):.2f}.", "",
            md_table(cols, _rows(s["scaling"], cols)), "", "![scaling](scaling.png)", ""]
    wp = s["work_precision"]
    cols = [c for c in (wp[0] if wp else {}) if c != "case"]
    out += ["## Work precision", "",
            "Per case and pair, for each path: `steps` = `fixed` (the (N, dt) path), "
            "`adaptive` (error-controlled steps, rtol = 1e-2 ... with N from rtol, "
            "`lcp_basal.bench.sweep.adaptive_cells`) or `own (BDF)` (the baseline). CPU time "
            "of the whole run; `baseline/pair`: the baseline's CPU time at the same error over "
            "the pair's (interpolated log-log along each path). `order (cpu)`: p in "
            "error ~ cpu^-p, the least-squares slope over the path's last three points above "
            "10x the reference's uncertainty; `order (solves)`: the same against the "
            "formulation steps taken (the time order).", ""]
    for k in keys:
        ref = s["references"].get(k, {})
        src = ", ".join(f"{q} = {v:.7g} ({ref['source'].get(q)}, +-{ref['uncertainty'][q]:.2g})"
                        for q, v in ref.get("values", {}).items())
        extra = ref.get("source", {}).get("t_a_approximation")
        if extra:
            src += f"; the stopping approximation (5.22) gives t_a = {extra:.6g} s"
        out += [f"### {k}", "", f"Reference: {src}.", "",
                md_table(cols, _rows([r for r in wp if r["case"] == k], cols)), "",
                f"![{k}](wp_{k}.png)", ""]
    ad = s.get("adaptive", [])
    if ad:
        cols = list(ad[0])
        out += ["## Adaptive paths (issue 14)", "",
                "Every point: `steps` accepted steps, `solves` the formulation steps taken "
                "(three per accepted step with step doubling, plus rejected tries and the "
                "location of switches), `solve/floor` the median cost of one of them in "
                "floors. The stop case's t_d and t_a are read from the located switches "
                "(`Result.events`).", "", md_table(cols, _rows(ad, cols)), ""]
    gs = s.get("generic_summary", [])
    if gs:
        from .generic import FAIL_UNITS, SHIFT, SUCCESS_TOL, markdown as generic_markdown
        out += ["## Generic LCP solvers and their peers (issue 18)", "",
                f"Siconos LCPs, Murty n = 8...16, random P-matrix and PSD instances "
                f"(`lcp_basal.bench.generic`). Success: residual ||min(z, Mz+q)||_inf / "
                f"max(1, ||q||_inf) <= {SUCCESS_TOL:g}, recomputed here. Times in units of one "
                f"LAPACK dgesv of the same n; shifted geometric means (shift {SHIFT:g}), a "
                f"failure counted at {FAIL_UNITS:g}; `*_common_*`: over the instances both "
                "the solver and lemke solve.", "", generic_markdown(gs), ""]
    if s["refused"]:
        out += ["## Pairs refused", "", md_table(["pair", "reason"],
                                                 [[r["pair"], r["reason"]] for r in s["refused"]]),
                ""]
    cols = ["pair", "case", "runs", "rejected", "sweeps", "message"]
    out += ["## Failures", "", "Runs that stopped on a failed step; `rejected` counts those "
            "whose solver claimed a solution that the core's verdict refused (lcp_basal.verdict).",
            "", md_table(cols, _rows(s["failures"], cols)), ""]
    return "\n".join(out)
