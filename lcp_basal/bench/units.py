"""The benchmark's work split into independent units, run on the sweep engine (issue 16).

Every sweep of the benchmark budgets its time per pair (:class:`lcp_basal.bench.sweep.Budget`:
a cap per run, a total per pair and sweep, for the baseline per case), and its early stops
(a path ends at its first capped point) are per pair too. So the runs of one pair in one sweep
depend on each other, and the runs of two pairs never do. A **unit** is therefore one sweep of
one pair over all the cases (the baseline's path: one unit per case, as its budget is), or one
whole section that is measured on its own (the breakdown, the predicted-start study, the
generic solvers, the compiled route), or the reference of one case. A unit in a worker process
gives the records the same unit gives in this process: the same runs, budgets and stops.

The units run on :mod:`lcp_basal.sweep`'s engine (``concurrent.futures`` processes, with its
interrupt handling) when ``workers > 1``, else one after the other in this process through
the same function.

**What stays honest.** Every measurement is taken inside the worker that runs it: the gtsv
floor of a run is timed in the same process right before the run (:func:`lcp_basal.bench.
runner.run`), its steps and CPU time in that process, so a cost ratio compares two timings
made under the same conditions. Before its first run a worker takes one step of the unit's
pair on a small scene (imports, CasADi's traced functions, numba's cached kernels), as the
serial benchmark's probe of the pairs does in its process, so that a worker's first run does
not pay for them. What two busy workers can still change is the memory bandwidth and cache
that a run shares with the other core; ``benchmarks/README.md`` gives the costs of a quick
benchmark run with one worker against two.
"""

from __future__ import annotations

import math
import os
import time

__all__ = ["plan", "reference_units", "run_unit", "execute", "order", "table", "SINGLE", "KINDS"]

#: The sections that run as one unit each, in the order of :data:`lcp_basal.bench.suite.SWEEPS`.
SINGLE = ("breakdown", "prediction", "generic", "compiled")
#: Every kind of unit: a pair's sweep, a section, a case's reference.
KINDS = ("level", "cost", "warm", "path", "adaptive", "scaling") + SINGLE + ("reference",)


def plan(sweeps, working, case_list, quick: bool, cfg: dict, refs: dict) -> list:
    """The units of a benchmark run (module docstring), longest first so that the workers
    finish together: the single sections, then the per-pair sweeps by their budget."""
    from .sweep import WARM_VARIANTS, adaptive_pairs
    keys = [c.key for c in case_list]
    base = {"quick": bool(quick), "cfg": cfg, "cases": keys, "refs": refs,
            "working": [tuple(p) for p in working]}
    units = []
    for kind in SINGLE:
        if kind in sweeps:
            units.append(dict(base, kind=kind, pair=None, weight=math.inf))
    warm_pairs = {(f, s) for f, s, *_ in WARM_VARIANTS}
    budgets = cfg["pair_budgets"]
    for kind in ("adaptive", "path", "level", "cost", "warm", "scaling"):
        if kind not in sweeps:
            continue
        if kind == "adaptive":
            pairs = adaptive_pairs(working)
        elif kind == "warm":
            pairs = [p for p in working if tuple(p) in warm_pairs]
        else:
            pairs = list(working)
        weight = cfg["scaling_budget"] if kind == "scaling" else budgets.get(kind, 0.0)
        for p in pairs:
            units.append(dict(base, kind=kind, pair=tuple(p), weight=weight))
        if kind in ("cost", "scaling"):
            units.append(dict(base, kind=kind, pair="baseline", weight=weight))
        elif kind == "path":   # the baseline's path budget is per case
            for k in keys:
                units.append(dict(base, kind=kind, pair="baseline", cases=[k], weight=weight))
    units.sort(key=lambda u: -u["weight"])
    for i, u in enumerate(units):
        u["key"] = f"{i:03d}-{u['kind']}-{_name(u['pair'])}"
    return units


def reference_units(case_list, quick: bool) -> list:
    """One unit per case whose reference is to be computed."""
    return [{"kind": "reference", "key": f"ref-{c.key}", "quick": bool(quick),
             "cases": [c.key], "pair": None} for c in case_list]


def _name(pair) -> str:
    return "-" if pair is None else pair if isinstance(pair, str) else "/".join(pair)


def _cases(task):
    from .cases import cases
    want = task["cases"]
    by_key = {c.key: c for c in cases(task["quick"])}
    return tuple(by_key[k] for k in want)


def _warm_up(pair) -> None:
    """One step of ``pair`` on the probe scene of :func:`lcp_basal.registry.working_pairs`, in
    this process: what a worker's first run would otherwise pay for (imports, traced and
    compiled functions)."""
    from lcp_basal.scene import builtin_scene
    from lcp_basal.simulate import simulate
    scene = builtin_scene("columbia-decelerating")
    f, s = ("regularized", None) if pair == "baseline" else pair
    try:
        simulate(scene, f, s, t_end=scene.run.dt, cells=16, save_times=[], progress=False,
                 throw=False)
    except Exception:  # noqa: BLE001 - a pair that fails here fails (and is recorded) in its runs
        pass


def run_unit(task: dict) -> dict:
    """Run one unit (module level: picklable by reference for the process pool); returns
    ``{"key", "kind", "pair", "records", "notes", "rows", "pid", "wall_time", "cpu_time"}``
    (the unit's wall and process CPU times [s], warm-up included)."""
    c0, w0 = time.process_time(), time.perf_counter()
    out = _run_unit(task)
    out.update(wall_time=time.perf_counter() - w0, cpu_time=time.process_time() - c0)
    return out


def _run_unit(task: dict) -> dict:
    from . import sweep as sw
    from .sweep import Budget
    kind, pair, quick, cfg = task["kind"], task["pair"], task["quick"], task.get("cfg")
    if kind not in KINDS:
        raise ValueError(f"unknown unit kind {kind!r}; valid: {', '.join(KINDS)}")
    out = {"key": task["key"], "kind": kind, "pair": pair, "records": [], "notes": {},
           "rows": None, "pid": os.getpid()}
    case_list = _cases(task)
    if kind == "reference":
        from .references import compute
        out["rows"] = compute(case_list[0], quick)
        return out
    if kind in SINGLE:
        out["rows"] = _single(kind, task, case_list)
        return out
    refs = task["refs"]
    budget = Budget(cfg["run_budget"], cfg["pair_budgets"], cfg.get("case_budgets"))
    base = pair == "baseline"
    pairs = [] if base else [pair]
    if task.get("warm_up", True):
        _warm_up(pair)
    if kind == "level":
        out["records"] = sw.levels(pairs, case_list, refs, budget, quick=quick)
    elif kind == "cost":
        out["records"] = sw.cost_runs(pairs, case_list, refs, budget, repeats=cfg["repeats"],
                                      baseline=base)
    elif kind == "warm":
        warm_cases = case_list[:1] if quick else case_list
        out["records"] = sw.warm_variants(pairs, warm_cases, refs, budget)
    elif kind == "path":
        out["records"] = sw.work_precision(pairs, case_list, refs, budget, quick=quick,
                                           baseline=base, repeats=cfg["repeats"])
    elif kind == "adaptive":
        out["records"] = sw.adaptive_paths(pairs, case_list, refs, budget, quick=quick,
                                           repeats=cfg["repeats"])
    elif kind == "scaling":
        from .scaling import scaling
        out["records"], out["notes"] = scaling(pairs, quick=quick,
                                               budget=cfg["scaling_budget"],
                                               max_step=cfg["max_step"], baseline=base)
    return out


def _single(kind, task, case_list):
    quick, cfg = task["quick"], task["cfg"]
    if kind == "breakdown":
        from .breakdown import breakdown
        from .suite import QUICK_BREAKDOWN
        working = [tuple(p) for p in task["working"]]
        bd_pairs = [p for p in working if not quick or p in QUICK_BREAKDOWN]
        return breakdown(bd_pairs, steps=5 if quick else 60, budget=cfg["run_budget"])
    if kind == "prediction":
        from .prediction import study
        return study(case_list[:1] if quick else case_list, steps=5 if quick else 60)
    if kind == "generic":
        from . import generic
        return generic.run(quick)
    if kind == "compiled":
        from . import compiled
        return compiled.run(quick)
    raise ValueError(f"unknown unit kind {kind!r}")


def execute(units, workers: int, on_done=None) -> dict:
    """Run ``units`` and return ``{key: output}``; ``on_done(output)`` is called in this
    process as each ends. ``workers > 1``: on :mod:`lcp_basal.sweep`'s process engine; else
    in this process, one after the other (the same :func:`run_unit`). A unit whose process
    fails (a crash) raises here: a benchmark with a hole in it is not a benchmark. An interrupt
    (Ctrl-C) lets the units in flight end, then raises ``KeyboardInterrupt``."""
    from lcp_basal.sweep import _run_processes, _run_serial, _Stop
    done: dict = {}
    errors: list = []

    def finish(out):
        done[out["key"]] = out
        if on_done is not None:
            on_done(out)

    def failed(task, exc):
        errors.append((task["key"], exc))

    stop = _Stop(False)
    if workers > 1 and len(units) > 1:
        _run_processes(list(units), workers, finish, failed, stop, fn=run_unit)
    else:
        # in this process the serial benchmark's probe has warmed every pair up already
        _run_serial([dict(u, warm_up=False) for u in units], finish, failed, stop, fn=run_unit)
    if stop.signal is not None:
        raise KeyboardInterrupt
    if errors:
        errors.sort(key=lambda e: e[0])   # the first in the plan's order, whichever ended first
        key, exc = errors[0]
        more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
        raise RuntimeError(f"benchmark unit {key} failed{more}: {type(exc).__name__}: "
                           f"{exc}") from exc
    return done


def table(outputs) -> list:
    """One row per unit: what it ran, in which process, its wall and CPU times [s]."""
    rows = []
    for o in outputs:
        rows.append({"unit": o["key"], "kind": o["kind"], "pair": _name(o["pair"]),
                     "pid": o["pid"], "runs": len(o["records"]),
                     "wall_s": o["wall_time"], "cpu_s": o["cpu_time"]})
    return rows


def order(outputs, sweeps, working, case_list) -> list:
    """The records of the per-pair units in the order of the serial benchmark: by sweep (in
    the order of :data:`lcp_basal.bench.suite.SWEEPS`), then case, then pair (the baseline
    last), each unit's own order kept."""
    from .sweep import WARM_VARIANTS
    case_index = {c.key: i for i, c in enumerate(case_list)}
    pair_index = {tuple(p): i for i, p in enumerate(working)}
    pair_index["baseline"] = len(working)
    # the warm-start sweep goes through its variants' table, pair by pair
    warm_index = {}
    for f, s, *_ in WARM_VARIANTS:
        warm_index.setdefault((f, s), len(warm_index))
    from .suite import SWEEPS
    kinds = [k for k in SWEEPS if k in sweeps and k not in SINGLE]
    keyed = []
    for out in outputs:
        if out["kind"] not in kinds:
            continue
        p = out["pair"] if out["pair"] == "baseline" else tuple(out["pair"])
        for j, rec in enumerate(out["records"]):
            # scaling runs are pair-major in the serial benchmark (they have no case)
            c = 0 if out["kind"] == "scaling" else case_index.get(rec.case, 0)
            ip = warm_index[p] if out["kind"] == "warm" else pair_index[p]
            keyed.append(((kinds.index(out["kind"]), c, ip, j), rec))
    keyed.sort(key=lambda kr: kr[0])
    return [r for _, r in keyed]
