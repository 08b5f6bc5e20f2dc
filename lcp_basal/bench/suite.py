"""The whole benchmark: ``lcp-basal bench [--quick] [--out DIR]`` calls :func:`run`.

Order of work: the gtsv floors of every size used; the pairs that work (probed on a real step);
the reference values; the accuracy-level runs (the performance profiles' steps), the repeated
cost runs at ``N = 200``, the warm-start variants, the work-precision paths, the adaptive
work-precision paths (issue 14: ``rtol = 1e-2 ... 1e-8``, quick ``1e-2 ... 1e-4``), the
scaling runs, the breakdown of a step's time (:mod:`lcp_basal.bench.breakdown`) and the study of
``enumeration``'s predicted start (:mod:`lcp_basal.bench.prediction`); the floors once more (their
drift over the run says how much the machine's load moved); then the files:

=====================  ============================================================
``runs.csv``           one row per run (every sweep), errors, costs, messages
``steps.npz``          per-step arrays of every run (step and solver times, residuals)
``floors.csv``         the gtsv floors, at the start and at the end
``costs.csv``          cost per step at N = 200 (multiples of the floor)
``warm.csv``           warm-start variants against the defaults
``profiles.csv``       success rates and shifted geometric means per accuracy level
``scaling.csv``        cost versus N and the fitted slopes
``work_precision.csv`` best error, CPU time to reach 1e-2/1e-3/1e-4, ratio to the baseline,
                       observed orders; fixed-step and adaptive paths (column ``steps``)
``adaptive.csv``       every point of the adaptive paths (rtol, N, error, steps, solves)
``targets.csv``        the targets of issues 6 and 14, met or missed
``breakdown.csv``      where a step's time goes (pose, solver, residual check, read, loop)
``prediction_*.csv``   ``enumeration`` with and without its predicted start
                       (:mod:`lcp_basal.bench.prediction`): agreement and breakdown
``generic*.csv``       the generic LCP solvers and their installed peers (quantecon,
                       qpsolvers) on Siconos, Murty and random instances
                       (:mod:`lcp_basal.bench.generic`): per run, and per solver
``compiled.csv``       the compiled exact route against the numpy reference (cost per
                       step, N = 200 to 1e5, breakdown), simulate_batch per column-step,
                       and the chunked one-call Newton and OSQP routes through simulate
                       (:mod:`lcp_basal.bench.compiled`, issue 15)
``units.csv``          the run's independent units (:mod:`lcp_basal.bench.units`): what
                       each ran, in which worker process, its wall and CPU times
``report.md``          all the tables, with the machine and the date
``wp_<case>.png``      work-precision diagram per case
``profiles.png``       Dolan--More performance profiles, ``scaling.png`` cost versus N
=====================  ============================================================

A subset can be run from Python (the command runs everything): ``run(out, cases=("similarity",
"series"), pairs=[("moving_grid", "enumeration")], sweeps=("path", "adaptive"))`` runs only
those cases, pairs (the baseline is always in the paths) and sweeps (of :data:`SWEEPS`); the
tables of the sweeps not run are empty and their figures are not drawn.
"""

from __future__ import annotations

import datetime
import json
import logging
import os
import platform
import subprocess
import time
from pathlib import Path

import numpy as np

from . import floor as floor_mod
from . import plots, profiles, tables
from .cases import cases as all_cases
from .pairs import LEVELS
from .pairs import pairs as benchmarked_pairs
from . import references as references_mod
from .report import markdown
from .scaling import QUICK_SIZES, SIZES
from . import units
from .sweep import _say

__all__ = ["run", "QUICK", "FULL", "SWEEPS"]

log = logging.getLogger(__name__)

#: Budgets [s] and repeats of the two modes.
#: ``case_budgets``: per pair and case (the adaptive sweep), on top of the pair's total.
QUICK = {"run_budget": 1.0, "pair_budgets": {"level": 1.2, "cost": 0.6, "warm": 0.3,
                                          "path": 1.0, "adaptive": 1.0},
         "case_budgets": {"adaptive": 0.6},
         "repeats": 1, "scaling_budget": 1.0, "max_step": 0.1}
FULL = {"run_budget": 60.0, "pair_budgets": {"level": 90.0, "cost": 60.0, "warm": 40.0,
                                             "path": 120.0, "adaptive": 150.0},
        "case_budgets": {"adaptive": 60.0},
        "repeats": 3, "scaling_budget": 30.0, "max_step": 2.0}
#: The parts of a run, in order.
SWEEPS = ("level", "cost", "warm", "path", "adaptive", "scaling", "breakdown", "prediction",
          "generic", "compiled")
TAUS = np.logspace(0, 3, 61)
#: Pairs whose step time is split up in quick mode (all of them in a full run).
QUICK_BREAKDOWN = (("moving_grid", "enumeration"), ("moving_grid_linear", "osqp"))


def machine() -> dict:
    """Machine, software and date, for the report."""
    info = {"date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
            "python": platform.python_version(), "platform": platform.platform(),
            "cpus": os.cpu_count()}
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=10).stdout
        for line in out.splitlines():
            k, _, v = line.partition(":")
            if k.strip() in ("Model name", "CPU(s)", "Thread(s) per core", "L2 cache",
                             "L3 cache", "Hypervisor vendor"):
                info[k.strip()] = v.strip()
    except (OSError, subprocess.SubprocessError):
        pass
    import importlib.metadata as md
    for pkg in ("numpy", "scipy", "casadi", "osqp", "cvxpy", "clarabel"):
        try:
            info[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            pass
    try:
        root = Path(__file__).resolve().parents[2]
        rev = subprocess.run(["git", "-C", str(root), "describe", "--always", "--dirty"],
                             capture_output=True, text=True, timeout=10).stdout.strip()
        if rev:
            info["git"] = rev
    except (OSError, subprocess.SubprocessError):
        pass
    try:
        info["load average"] = " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        pass
    return info


def run(out="lcp-basal-bench", quick: bool = False, progress=None, *, cases=None, pairs=None,
        sweeps=None, workers=None) -> dict:
    """Run the benchmark and write its files into ``out``; returns the summary (tables).

    ``cases`` (keys), ``pairs`` (``(formulation, solver)``) and ``sweeps`` (of :data:`SWEEPS`)
    restrict the run to a subset (module docstring); ``None``: everything. ``workers``: worker
    processes for the independent units of the run (:mod:`lcp_basal.bench.units`; default:
    the CPUs this process may use, as :func:`lcp_basal.sweep`); 1 runs everything in this
    process."""
    from lcp_basal.sweep import _workers
    t_start = time.perf_counter()
    workers = _workers(workers)
    cfg = QUICK if quick else FULL
    sweeps = tuple(SWEEPS if sweeps is None else sweeps)
    unknown = sorted(set(sweeps) - set(SWEEPS))
    if unknown:
        raise ValueError(f"unknown sweeps {unknown}; valid: {', '.join(SWEEPS)}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    say = progress or (lambda msg: log.info(msg))
    info = machine()
    sizes = sorted(set((50, 100, 200, 400) + (QUICK_SIZES if quick else SIZES)))
    floor_mod.clear()
    floors0 = {N: floor_mod.measure_floor(N) for N in sizes}
    floor_mod.remember(floors0.values())
    say("floors: " + ", ".join(f"N={n}: {f.median * 1e6:.3g} us" for n, f in floors0.items()))
    working, refused = benchmarked_pairs(probe=True)
    if pairs is not None:
        want = {tuple(p) for p in pairs}
        missing = sorted(want - set(working))
        if missing:
            raise ValueError(f"pairs {missing} are not expected-working pairs "
                             "(lcp_basal.capabilities)")
        working = [p for p in working if p in want]
    say(f"{len(working)} working pairs; refused: {[(f, s) for f, s, _ in refused]}")
    case_list = all_cases(quick)
    if cases is not None:
        known = {c.key for c in case_list}
        bad = sorted(set(cases) - known)
        if bad:
            raise ValueError(f"unknown cases {bad}; valid: {', '.join(sorted(known))}")
        case_list = tuple(c for c in case_list if c.key in set(cases))
    refs = _references(case_list, quick, out / "references.json", workers)
    say("references ready")
    # the sweeps: independent units (a pair's sweep, a section) on the sweep engine's
    # processes, every measurement taken inside the unit's process (lcp_basal.bench.units)
    todo = units.plan(sweeps, working, case_list, quick, cfg, refs)
    say(f"{len(todo)} units on {workers} worker{'s' if workers > 1 else ''}")

    def done(unit):
        for rec in unit["records"]:
            _say(progress, rec)

    t_units = time.perf_counter()
    outs = units.execute(todo, workers, on_done=done)
    units_wall = time.perf_counter() - t_units
    outs = [outs[u["key"]] for u in todo]
    recs = units.order(outs, sweeps, working, case_list)
    sc_recs = [r for r in recs if r.sweep == "scaling"]
    recs = [r for r in recs if r.sweep != "scaling"]
    sc_notes = {}
    for o in outs:
        if o["kind"] == "scaling":
            sc_notes.update(o["notes"])
    single = {o["kind"]: o["rows"] for o in outs if o["kind"] in units.SINGLE}
    split = single.get("breakdown", [])
    pred = single.get("prediction", {"agreement": [], "breakdown": []})
    generic_rows, generic_summary = single.get("generic", ([], []))
    compiled_rows = single.get("compiled", [])
    say("units done")
    floors1 = {N: floor_mod.measure_floor(N) for N in sizes}
    keys = [c.key for c in case_list]
    floor_s = {n: f.median for n, f in floors0.items()}
    summary = {
        "machine": info, "quick": quick, "budgets": cfg,
        "refused": [{"pair": f"{f}/{s}", "reason": v[:300]} for f, s, v in refused],
        "references": refs,
        "floors": [{"N": n, "start_us": floors0[n].median * 1e6,
                    "start_iqr_us": (floors0[n].q3 - floors0[n].q1) * 1e6,
                    "end_us": floors1[n].median * 1e6,
                    "drift": floors1[n].median / floors0[n].median - 1.0} for n in sizes],
        "costs": tables.cost_table(recs, keys),
        "warm": tables.warm_table(recs, keys),
        "profiles": profiles.profile_table(recs, LEVELS),
        "work_precision": tables.wp_table(recs, keys, refs=refs),
        "adaptive": tables.adaptive_table(recs),
        "sweeps": list(sweeps),
        "failures": tables.failures(recs + sc_recs),
        "breakdown": split,
        "prediction_agreement": pred["agreement"],
        "prediction_breakdown": pred["breakdown"],
        "generic": generic_rows,
        "generic_summary": generic_summary,
        "compiled": compiled_rows,
        "units": units.table(outs),
        "parallel": {"workers": workers, "units": len(outs), "wall_s": units_wall,
                     "units_wall_s": sum(o["wall_time"] for o in outs)},
    }
    sc_rows, slopes = tables.scaling_table(sc_recs, sc_notes, floor_s)
    summary["scaling"] = sc_rows
    summary["slopes"] = slopes
    summary["targets"] = tables.targets(summary["costs"], summary["work_precision"])
    if compiled_rows:
        # issue 15's first target through the public loop: the cost table's instrumented
        # formulation sees every step, so it times the per-step route, not the chunked one
        from .compiled import newton_targets, target
        summary["targets"].insert(1, target(compiled_rows))
        # issue 15's casadi_newton targets through the public loop (the one call, chunked)
        summary["targets"][3:3] = newton_targets(compiled_rows)
        # issue 15's OSQP target through the public loop (the lagged chunks)
        from .compiled import osqp_targets
        at = next((i + 1 for i, t in enumerate(summary["targets"])
                   if t["target"].startswith("OSQP route")), len(summary["targets"]))
        summary["targets"][at:at] = osqp_targets(compiled_rows)
    # files
    all_recs = recs + sc_recs
    tables.write_csv(out / "runs.csv", [r.row() for r in all_recs])
    _write_steps(out / "steps.npz", all_recs)
    for name in ("floors", "costs", "warm", "profiles", "scaling", "work_precision",
                 "adaptive", "targets", "breakdown", "prediction_agreement",
                 "prediction_breakdown", "generic", "generic_summary", "compiled", "units"):
        tables.write_csv(out / f"{name}.csv", summary[name])
    figs = {}
    if {"path", "level", "adaptive"} & set(sweeps):
        for case in case_list:
            figs[case.key] = plots.work_precision_figure(recs, case, refs[case.key],
                                                         out / f"wp_{case.key}.png")
    if "level" in sweeps:
        curves = {name: profiles.dolan_more(recs, name, TAUS) for name in LEVELS}
        figs["profiles"] = plots.profiles_figure(curves, TAUS, out / "profiles.png")
    if "scaling" in sweeps:
        figs["scaling"] = plots.scaling_figure(sc_recs, floor_s, slopes, out / "scaling.png")
    summary["figures"] = {k: str(v) for k, v in figs.items()}
    summary["elapsed_s"] = time.perf_counter() - t_start
    (out / "report.md").write_text(markdown(summary), encoding="utf-8")
    (out / "summary.json").write_text(json.dumps(_jsonable(summary), indent=1),
                                      encoding="utf-8")
    return summary


def _references(case_list, quick: bool, cache: Path, workers: int) -> dict:
    """The references of every case (:mod:`lcp_basal.bench.references`): those kept in
    ``cache`` by an earlier run, the others computed as units (in parallel) and kept."""
    refs = {c.key: references_mod.cached(c, quick, cache) for c in case_list}
    missing = [c for c in case_list if refs[c.key] is None]
    if missing:
        outs = units.execute(units.reference_units(missing, quick), workers)
        for c in missing:
            refs[c.key] = outs[f"ref-{c.key}"]["rows"]
            references_mod.keep(c, quick, cache, refs[c.key])
    return refs


def _write_steps(path: Path, records) -> None:
    arrays = {}
    for i, r in enumerate(records):
        if r.step_time is None:
            continue
        tag = f"{i:05d}:{r.case}:{r.pair}:{r.settings}:{r.sweep}:N{r.N}:dt{r.dt:g}"
        arrays[f"{tag}:step_time"] = r.step_time
        arrays[f"{tag}:solver_time"] = r.solver_time
        arrays[f"{tag}:residual"] = r.residual
        arrays[f"{tag}:posed"] = r.posed
    np.savez_compressed(path, **arrays)


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, (np.bool_,)):
        return bool(x)
    if isinstance(x, float) and not np.isfinite(x):
        return None
    if isinstance(x, set):
        return sorted(x)
    return x
