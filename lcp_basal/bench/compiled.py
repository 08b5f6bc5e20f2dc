"""The compiled exact route and batched columns (issue 15): what a step of ``moving_grid`` +
``enumeration`` costs with the compiled kernels and with the numpy reference, how that grows
with ``N``, where the time goes, and what ``simulate_batch`` costs per column-step.

Every cost is a multiple of the gtsv floor of the same ``N`` measured in the same process just
before (:mod:`lcp_basal.bench.floor`):

* ``exact-loop`` (``route`` ``chunked`` or ``per-step``): the public :func:`lcp_basal.simulate`
  as a user calls it, not instrumented, timed whole. The cost of a step is the *marginal* one,
  ``(W_n - W_1)/(n - 1)`` from the wall times of an ``n``-step and a one-step run (so the
  run's fixed cost -- the scene, the plugins, the initial state, assembling the result -- is
  left out, and everything a step costs is in: pose, search, the core's residual check and
  verdict, read, the loop's bookkeeping and the record), the median over a few repeats (each
  with the floor measured just before; ``W_1`` the least of the repeats' one-step runs, and a
  garbage collection before every timed run, so that a full collection owed to earlier
  allocations is not timed in a run that allocates little). The
  ``chunked`` route is the default (the loop hands the compiled kernel runs of consecutive
  steps, :mod:`lcp_basal.stepping`); ``per-step`` is ``MovingGrid(chunked=False)``. On the five
  benchmark cases at ``N = 200`` (their ``dt0``, ``t_end`` and save times; the full cases in
  the quick run too, about 3 s) and on the scaling
  case (``columbia-decelerating``, ``dt = 5 ms``, every step detrains) from ``N = 200`` to
  ``1e5``. ``whole_call`` is the whole ``n``-step call over ``n``; ``slope`` (the scaling
  rows) the log-log slope of the seconds per step against ``N`` (1: linear).
* ``exact``: :func:`lcp_basal.bench.runner.run` (the benchmark's runner: an instrumented
  formulation times each step from the start of ``pose`` to the end of ``read``, the core's
  residual check included; an instrumented subclass sees every step, so this is the per-step
  route), the median over the steps, on the same cases and sizes; ``kernel = "numba"``
  (compiled) and ``"python"`` (the numpy reference), with the evaluations of ``g(h)`` per
  step;
* ``breakdown``: :func:`lcp_basal.bench.breakdown.breakdown` of the two kernels (pose, the
  solver's own work, the core's residual check, read, the loop's bookkeeping);
* ``batch``: :func:`lcp_basal.simulate_batch` of ``K`` variants of the scaling case (``chi``
  spread over 50 %), the median time of one step of all the columns over ``K`` (bookkeeping
  included), the compiled calls alone, and the whole call (set-up, the first step taken the
  ordinary way, the results) per column-step.

* ``newton-loop`` (issue 15's casadi_newton target): ``moving_grid`` + ``casadi_newton`` with
  its one call (``one_call`` ``"jit"`` where a C compiler is found, and ``"vm"``) through the
  public :func:`lcp_basal.simulate`, chunked (the default: the loop hands the runner of
  :mod:`lcp_basal_formulations._moving_grid_newton` consecutive fixed steps), on the five
  cases at ``N = 200``. The marginal cost of a step is ``(C_T - C_{T/2})`` over the steps
  between ``T/2`` and ``T``, in CPU time over a gtsv floor in CPU time (``cost``; the
  wall-clock variant ``cost_wall``, noisier on a shared machine; a difference of two long
  runs because each run builds -- or loads from the disk cache -- its one-call Function per
  structure, a fixed cost of the run that a one-step run would not pay for the layer's
  structure; ``C_{T/2}`` the least over the repeats, so that a spike of that build in a half
  run cannot make a cost negative); steps the one call leaves to the Python iteration (the stop case's two steps at
  the arrest) are included. The quick run measures ``"vm"`` only (no compiling),
  on two of the cases (trento, columbia).
  :func:`newton_targets` makes the target rows (the median over the cases and the worst).
* ``osqp-loop`` (issue 15's OSQP target): ``moving_grid_linear`` + ``osqp`` (the lean route)
  through the public :func:`lcp_basal.simulate` on the five cases at ``N = 200``, chunked
  (the default: the loop hands :mod:`lcp_basal_formulations._lagged_chunks` consecutive fixed
  steps, OSQP solving each step's QP) and per step (``chunked=False``), the routes alternated
  within each repeat so both see the same load. The marginal cost of a step is ``(W_T -
  W_{T/2})`` over the steps between ``T/2`` and ``T`` posed to the solver (the start from rest
  and OSQP's set-up are in both runs; the stop case's steps at rest are timed, not counted),
  in CPU time over a gtsv floor in CPU time (``cost``) and in wall-clock time (``cost_wall``);
  :func:`osqp_targets` makes the target rows from the chunked route (the median over the
  cases and the worst).

The first row (``section = "compile"``) says how long obtaining the compiled kernels took in
this process and whether numba's on-disk cache served them. :func:`run` returns the rows
(``section``, ...); :func:`lcp_basal.bench.suite.run` writes them to ``compiled.csv`` (sweep
``"compiled"``).
"""

from __future__ import annotations

import dataclasses
import gc
import math
import time

import numpy as np

__all__ = ["run", "loop_rows", "target", "exact_rows", "breakdown_rows", "batch_rows", "compile_row",
           "newton_loop_rows", "newton_targets", "osqp_loop_rows", "osqp_targets",
           "QUICK_SIZES", "SIZES"]

SIZES = (200, 1000, 10_000, 100_000)
QUICK_SIZES = (200, 1000)
_SCENE, _DT = "columbia-decelerating", 0.005


def _python_grid():
    """``moving_grid`` with the numpy reference as its default kernel (a class, so that the
    benchmark's instrumented subclasses keep it)."""
    from lcp_basal_formulations.moving_grid import MovingGrid

    @dataclasses.dataclass(frozen=True)
    class MovingGridNumpy(MovingGrid):
        kernel: str = "python"

    return MovingGridNumpy


def exact_rows(quick: bool = False, progress=None) -> list[dict]:
    """The ``exact`` rows: cost per step, numba against python (module docstring)."""
    from .cases import Case, cases
    from .pairs import Spec
    from .runner import run as run_one
    rows = []
    no_ref = {"values": {}}
    for kernel in ("numba", "python"):
        spec = Spec("moving_grid", "enumeration", "default", None, {}, {"kernel": kernel})
        for case in cases(quick):
            rec = run_one(spec, case, 200, case.dt0, no_ref, budget=60.0)
            rows.append(_row("exact", case.key, rec, kernel))
            _say(progress, rows[-1])
        for N in QUICK_SIZES if quick else SIZES:
            n = 3 if quick else (20 if N <= 2000 else 10)
            warm = Case("scaling-warmup", _SCENE, _DT, _DT, (), ())
            run_one(spec, warm, N, _DT, no_ref, budget=120.0)
            rec = run_one(spec, Case("scaling", _SCENE, n * _DT, _DT, (), ()), N, _DT, no_ref,
                          budget=120.0)
            rows.append(_row("exact-scaling", "scaling", rec, kernel))
            _say(progress, rows[-1])
    return rows


def loop_rows(quick: bool = False, progress=None, repeats: int | None = None) -> list[dict]:
    """The ``exact-loop`` rows: the marginal cost of a step through the public loop, chunked
    and per step (module docstring)."""
    from .cases import cases
    from .floor import measure_floor
    import lcp_basal
    repeats = (2 if quick else 5) if repeats is None else repeats
    # the full cases in the quick run too: the quick cases' 20-70 coarse steps leave the
    # chunk's fixed cost in the marginal (11.5 floors on the quick similarity case, 2-3 on
    # the full one), and the full cases' 200-700 compiled steps take milliseconds
    runs = [(c.key, c.get_scene(), 200, c.dt0, c.t_end, c.times) for c in cases(False)]
    for N in QUICK_SIZES if quick else SIZES:
        # (enough steps that the marginal cost is not the noise of a few: at N = 1e5, 12
        # steps gave 3.5-5.8 floors, 30 steps 3.1-3.4)
        n = 200 if N <= 1000 else (60 if N <= 10_000 else 30)
        if quick:
            n = min(n, 40)
        runs.append(("scaling", lcp_basal.get_scene(_SCENE), N, _DT, n * _DT, ()))
    rows = []
    for key, scene, N, dt, t_end, times in runs:
        for route in ("chunked", "per-step"):
            opts = {"kernel": "numba", "chunked": route == "chunked"}

            def wall(t):
                # a collection first, so that a full one triggered by earlier allocations (a
                # few ms: 2.5 floors a step over 400 chunked steps) is not timed here
                gc.collect()
                t0 = time.perf_counter()
                res = lcp_basal.simulate(scene, "moving_grid", "enumeration", cells=N, dt=dt,
                                         t_end=t, save_times=tuple(s for s in times if s <= t),
                                         formulation_options=opts, progress=False, throw=False)
                return time.perf_counter() - t0, res

            # warm: the kernels loaded (the chunk kernel too: a one-step run takes none, and in
            # a fresh worker process its first call loaded it inside the timed run, 105 floors
            # a step on the quick similarity case against 12.6 once loaded), the grid constants
            # of N cached
            wall(t_end)
            w1s, wns, fls = [], [], []
            for _ in range(repeats):
                fls.append(measure_floor(N, repeats=15 if N < 10_000 else 31).median)
                w1s.append(wall(dt)[0])
                wn, res = wall(t_end)
                wns.append(wn)
            n = res.status.size
            # the run's fixed cost is the least one-step run (a load spike only adds to it)
            w1 = min(w1s)
            costs = [(wn - w1) / max(n - 1, 1) / fl for wn, fl in zip(wns, fls)]
            wholes = [wn / n / fl for wn, fl in zip(wns, fls)]
            fl = fls[-1]
            solved = np.asarray(res.solves) > 0
            rows.append({"section": "exact-loop", "case": key, "kernel": "numba",
                         "route": route, "N": N, "K": 1, "steps": n, "floor_us": fl * 1e6,
                         "cost": float(np.median(costs)), "cost_min": float(np.min(costs)),
                         "cost_max": float(np.max(costs)), "solve": math.nan,
                         "evaluations": float(np.mean(res.iterations[solved])),
                         "kernel_only": math.nan, "whole_call": float(np.median(wholes)),
                         "ok": bool(res.success),
                         "note": "" if res.success else res.message[:160]})
            _say(progress, rows[-1])
    for route in ("chunked", "per-step"):
        sc = [r for r in rows if r["case"] == "scaling" and r["route"] == route]
        # the log-log slope of the seconds per step against N, over the sizes whose marginal
        # cost came out positive (on a loaded machine a short run's difference of two wall
        # times can be <= 0: noise, not a cost); NaN with fewer than two
        use = [r for r in sc if r["cost"] > 0]
        slope = math.nan
        if len(use) >= 2:
            x = np.log([r["N"] for r in use])
            y = np.log([r["cost"] * r["floor_us"] for r in use])
            slope = float(np.polyfit(x, y, 1)[0])
        for r in sc:
            r["slope"] = slope
    return rows


def target(rows) -> dict:
    """Issue 15's first target from the ``exact-loop`` rows: the fastest exact pair's cost per
    step at ``N = 200`` through the public loop (the chunked route; the largest over the cases,
    so that every case meets it), in the layout of :func:`lcp_basal.bench.tables.targets`.
    (The benchmark's cost table times steps from ``pose`` to ``read`` with an instrumented
    formulation, which sees every step: the per-step route.)"""
    vals = [r["cost"] for r in rows if r.get("section") == "exact-loop"
            and r.get("route") == "chunked" and r.get("N") == 200 and r.get("case") != "scaling"
            and math.isfinite(r["cost"])]
    v = max(vals) if vals else math.nan
    return {"target": "fastest exact pair <= 4x floor per step at N = 200 (through simulate, "
                      "chunked; worst case)", "pair": "moving_grid/enumeration", "value": v,
            "met": v <= 4}


def _marginal(values) -> float:
    """The median of the repeats' marginal costs, or NaN where it is not positive: a step
    costs something, so a median <= 0 says the difference of two run times drowned in the
    machine's noise (seen: a wall-clock median of -66 floors from two repeats at load 3),
    not that the step was free."""
    m = float(np.median(values))
    return m if m > 0.0 else math.nan


def _median_and_worst(vals):
    """The targets' two values over the cases: a case whose cost is NaN (not resolved) makes
    both NaN, so that a target is never met by leaving a case out."""
    if not all(math.isfinite(v) for v in vals):
        return math.nan, math.nan
    return float(np.median(vals)), max(vals)


def _cpu_floor(N: int) -> float:
    """A gtsv solve of size ``N`` in CPU seconds (``time.process_time``): the least of 7
    batches of 200 (as ``benchmarks/issue15_costs.py``'s)."""
    from scipy.linalg import lapack
    from .floor import _system
    dl, d, du, b = _system(N)
    best = math.inf
    for _ in range(7):
        c0 = time.process_time()
        for _ in range(200):
            lapack.dgtsv(dl, d, du, b)
        best = min(best, (time.process_time() - c0) / 200)
    return best


def newton_loop_rows(quick: bool = False, progress=None, repeats: int | None = None,
                     modes=None) -> list[dict]:
    """The ``newton-loop`` rows: the marginal cost of a chunked step of moving_grid +
    casadi_newton's one call through the public loop (module docstring): ``cost`` in CPU time
    over a gtsv floor timed the same way (the shared machine's load hardly moves it),
    ``cost_wall`` in wall-clock time over the wall-clock floor."""
    from lcp_basal.solvers._casadi_onecall import compiler
    from .cases import cases
    from .floor import measure_floor
    import lcp_basal
    repeats = (2 if quick else 3) if repeats is None else repeats
    if modes is None:
        modes = ("vm",) if quick else (("jit",) if compiler() else ()) + ("vm",)
    # (the quick cases are too short for a difference of two run times: 10 steps; the quick
    # run takes two of the full cases instead)
    case_list = [c for c in cases(False) if not quick or c.key in ("trento", "columbia")]
    rows = []
    for mode in modes:
        for case in case_list:
            scene, dt, t_end = case.get_scene(), case.dt0, case.t_end

            def run(t):
                gc.collect()
                c0, w0 = time.process_time(), time.perf_counter()
                res = lcp_basal.simulate(scene, "moving_grid", "casadi_newton", cells=200,
                                         dt=dt, t_end=t,
                                         save_times=tuple(s for s in case.times if s <= t),
                                         solver_options={"one_call": mode}, progress=False,
                                         throw=False)
                return time.process_time() - c0, time.perf_counter() - w0, res

            run(t_end)   # compiled (or loaded), the chunk kernels loaded
            half = dt * round(0.5 * t_end / dt)
            cpu, wall, fls = [], [], []
            halves, wholes = [], []
            for _ in range(repeats):
                fc, fw = _cpu_floor(200), measure_floor(200, repeats=15).median
                fls.append(fw)
                halves.append(run(half))
                wholes.append(run(t_end) + (fc, fw))
            # the half run's least time over the repeats (as the exact loop's one-step run):
            # each run builds its one-call Function (0.1-0.2 s for the virtual machine), whose
            # spikes under load exceed the 200 steps' difference, so a slow half run had read
            # -97 floors; a spike now only adds to a cost
            ch, wh = min(x[0] for x in halves), min(x[1] for x in halves)
            n = max(wholes[-1][2].status.size - halves[-1][2].status.size, 1)
            for cn, wn, res, fc, fw in wholes:
                cpu.append((cn - ch) / n / fc)
                wall.append((wn - wh) / n / fw)
            solved = np.asarray(res.solves) > 0
            rows.append({"section": "newton-loop", "case": case.key, "kernel": mode,
                         "route": "chunked", "N": 200, "K": 1, "steps": res.status.size,
                         "floor_us": fls[-1] * 1e6, "cost": _marginal(cpu),
                         "cost_min": float(np.min(cpu)), "cost_max": float(np.max(cpu)),
                         "cost_wall": _marginal(wall), "solve": math.nan,
                         "evaluations": float(np.mean(res.iterations[solved])),
                         "kernel_only": math.nan, "whole_call": math.nan,
                         "ok": bool(res.success),
                         "note": "" if res.success else res.message[:160]})
            _say(progress, rows[-1])
    return rows


def newton_targets(rows) -> list[dict]:
    """Issue 15's casadi_newton targets from the ``newton-loop`` rows: <= 15 floors a step at
    N = 200 with a C compiler (``one_call="jit"``), <= 40 without (``"vm"``), through the
    public loop, chunked: the median over the cases and the worst case, in the layout of
    :func:`lcp_basal.bench.tables.targets` (a mode not measured has no rows)."""
    out = []
    for mode, bound in (("jit", 15), ("vm", 40)):
        vals = [r["cost"] for r in rows if r.get("section") == "newton-loop"
                and r.get("kernel") == mode]
        if not vals:
            continue
        median, worst = _median_and_worst(vals)
        for what, v in (("median of the cases", median), ("worst case", worst)):
            out.append({"target": f"casadi_newton <= {bound}x floor per step at N = 200 "
                                  f"(one_call={mode}, through simulate, chunked; {what})",
                        "pair": "moving_grid/casadi_newton", "value": v, "met": v <= bound})
    return out


def osqp_loop_rows(quick: bool = False, progress=None, repeats: int | None = None) -> list[dict]:
    """The ``osqp-loop`` rows: the marginal cost of a step of moving_grid_linear + osqp
    through the public loop, chunked and per step (module docstring): ``cost`` in CPU time
    over a gtsv floor timed the same way (the shared machine's load hardly moves it),
    ``cost_wall`` in wall-clock time over the wall-clock floor."""
    from .cases import cases
    from .floor import measure_floor
    import lcp_basal
    repeats = (2 if quick else 5) if repeats is None else repeats
    rows = []
    # (the quick cases are too short for a difference of two run times: the full ones, each
    # run a fraction of a second)
    for case in cases(False):
        scene, dt, t_end = case.get_scene(), case.dt0, case.t_end
        half = dt * round(0.5 * t_end / dt)

        def run(t, chunked):
            gc.collect()
            c0, w0 = time.process_time(), time.perf_counter()
            res = lcp_basal.simulate(scene, "moving_grid_linear", "osqp", cells=200, dt=dt,
                                     t_end=t, save_times=tuple(s for s in case.times if s <= t),
                                     formulation_options={"chunked": chunked}, progress=False,
                                     throw=False)
            return time.process_time() - c0, time.perf_counter() - w0, res

        cpu, wall, out = {True: [], False: []}, {True: [], False: []}, {}
        for chunked in (True, False):
            run(t_end, chunked)   # the kernels loaded, the grid constants of N cached
        for _ in range(repeats):
            for chunked in (True, False):
                fc, fw = _cpu_floor(200), measure_floor(200, repeats=15).median
                ch, wh, rh = run(half, chunked)
                cn, wn, res = run(t_end, chunked)
                # per step posed to the solver (the stop case's steps at rest, a fifth of its
                # second half, are cheaper: their time is counted, not their number)
                n = max(int(np.count_nonzero(np.asarray(res.solves)[rh.status.size:] > 0)), 1)
                cpu[chunked].append((cn - ch) / n / fc)
                wall[chunked].append((wn - wh) / n / fw)
                out[chunked] = (res, fw)
        for chunked in (True, False):
            res, fw = out[chunked]
            solved = np.asarray(res.solves) > 0
            c = cpu[chunked]
            rows.append({"section": "osqp-loop", "case": case.key, "kernel": "numba",
                         "route": "chunked" if chunked else "per-step", "N": 200, "K": 1,
                         "steps": res.status.size, "floor_us": fw * 1e6,
                         "cost": _marginal(c), "cost_min": float(np.min(c)),
                         "cost_max": float(np.max(c)),
                         "cost_wall": _marginal(wall[chunked]), "solve": math.nan,
                         "evaluations": float(np.mean(res.iterations[solved])),
                         "kernel_only": math.nan, "whole_call": math.nan,
                         "ok": bool(res.success),
                         "note": "" if res.success else res.message[:160]})
            _say(progress, rows[-1])
    return rows


def osqp_targets(rows) -> list[dict]:
    """Issue 15's OSQP target from the ``osqp-loop`` rows: <= 20 floors a step at N = 200
    through the public loop, chunked: the median over the cases and the worst case, in the
    layout of :func:`lcp_basal.bench.tables.targets`."""
    vals = [r["cost"] for r in rows if r.get("section") == "osqp-loop"
            and r.get("route") == "chunked"]
    if not vals:
        return []
    median, worst = _median_and_worst(vals)
    return [{"target": f"OSQP route <= 20x floor per step at N = 200 (moving_grid_linear, "
                       f"through simulate, chunked; {what})", "pair": "moving_grid_linear/osqp",
             "value": v, "met": v <= 20}
            for what, v in (("median of the cases", median), ("worst case", worst))]


def _row(section, case, rec, kernel) -> dict:
    return {"section": section, "case": case, "kernel": kernel, "route": "per-step",
            "N": rec.N, "K": 1,
            "steps": rec.steps, "floor_us": rec.floor * 1e6, "cost": rec.cost_ratio,
            "solve": rec.solve_ratio, "evaluations": rec.iterations_mean,
            "kernel_only": math.nan, "whole_call": math.nan, "ok": rec.ok,
            "note": "" if rec.ok else rec.message[:160]}


def breakdown_rows(quick: bool = False) -> list[dict]:
    """Where a step's time goes, numba against python (``breakdown`` rows)."""
    from .breakdown import breakdown
    from .floor import measure_floor
    rows = []
    for kernel, form in (("numba", "moving_grid"), ("python", _python_grid())):
        for r in breakdown([(form, "enumeration")], steps=5 if quick else 60):
            rows.append({"section": "breakdown", "case": _SCENE, "kernel": kernel, "N": 200,
                         "K": 1, "floor_us": measure_floor(200, repeats=15).median * 1e6,
                         **{k: v for k, v in r.items() if k != "pair"}})
    return rows


def batch_rows(quick: bool = False, progress=None, Ks=None, Ns=None) -> list[dict]:
    """The ``batch`` rows: ``simulate_batch`` of ``K`` variants (module docstring)."""
    import lcp_basal
    from .floor import measure_floor
    base = lcp_basal.get_scene(_SCENE)
    Ks = (100,) if quick and Ks is None else (Ks or (100, 1000))
    Ns = (200,) if quick and Ns is None else (Ns or (200, 2000))
    rows = []
    for N in Ns:
        for K in Ks:
            steps = (20 if quick else 100) if N <= 200 else (5 if quick else 20)
            scenes = [dataclasses.replace(base, grains=dataclasses.replace(
                base.grains, chi=base.grains.chi * (1.0 + 0.5 * i / K))) for i in range(K)]
            lcp_basal.simulate_batch(scenes[:2], t_end=2 * _DT, cells=N, save_times=())
            fl = measure_floor(N, repeats=15 if N < 10_000 else 31).median
            t0 = time.perf_counter()
            res = lcp_basal.simulate_batch(scenes, t_end=steps * _DT, cells=N, save_times=())
            whole = time.perf_counter() - t0
            b = res[0].settings["batch"]
            cs = b["steps"] * b["columns"]
            rows.append({"section": "batch", "case": _SCENE, "kernel": "numba", "N": N, "K": K,
                         "steps": b["steps"], "floor_us": fl * 1e6,
                         "cost": b["median_step_seconds"] / K / fl,
                         "solve": math.nan,
                         "evaluations": float(np.mean([r.iterations[1:].mean() for r in res])),
                         "kernel_only": b["kernel_seconds"] / cs / fl,
                         "whole_call": whole / cs / fl,
                         "ok": all(r.success for r in res), "note": ""})
            _say(progress, rows[-1])
    return rows


def compile_row() -> dict:
    """How the kernels were obtained in this process (``section = "compile"``: ``seconds`` of
    compiling or loading them from numba's on-disk cache, and whether the cache served them)."""
    from lcp_basal_formulations import _moving_grid_kernel as mk
    mk.get("auto")
    st = mk.compile_stats()
    return {"section": "compile", "case": "", "kernel": "numba" if st else "python",
            "seconds": st.get("seconds", math.nan), "cache_hit": st.get("cache_hit", False),
            "note": f"numba {st['numba']}" if st else "numba not available"}


def run(quick: bool = False, progress=None) -> list[dict]:
    """All the rows of this section."""
    first = compile_row()
    return ([first] + loop_rows(quick, progress) + newton_loop_rows(quick, progress)
            + osqp_loop_rows(quick, progress) + exact_rows(quick, progress)
            + breakdown_rows(quick) + batch_rows(quick, progress))


def _say(progress, row):
    if progress is not None:
        progress(f"compiled {row['section']:13s} {row['case']:12s} {row['kernel']:6s} "
                 f"{row.get('route', ''):9s} "
                 f"N={row['N']:<6d} K={row['K']:<5d} cost={row['cost']:.2f} floors")
