"""Per-step cost of the lean OSQP route and the one-call CasADi Newton (issue 15), through the
benchmark's own runner (:func:`lcp_basal.bench.runner.run`: the gtsv floor measured in the same
process right before each run, the step timed from ``pose`` to ``read``, the median over the
steps posed to a solver).

``python benchmarks/issue15_costs.py --exact`` instead prints where a step of the exact pair
(moving_grid + enumeration, compiled) goes at N = 200 on the per-step route (pose, the
solver's own work, the core's residual check, read, the loop's bookkeeping:
:func:`lcp_basal.bench.breakdown.breakdown`) and what a step costs through the public
``simulate``, chunked and per step (:func:`lcp_basal.bench.compiled.loop_rows`), about a
minute.

``python benchmarks/issue15_costs.py --osqp [--repeats R]`` measures the OSQP route alone (about
10 s a repeat): per case at N = 200 the benchmark runner's wall-clock floors, and the CPU time
of a step (``time.process_time`` from ``pose`` to ``read``, median over the steps posed to a
solver) over a gtsv floor timed the same way (the least of 7 batches), with the load average
before and after; the medians over the repeats (:func:`osqp_route`).

``python benchmarks/issue15_costs.py --osqp-loop [--repeats R]`` measures the OSQP route
through the public ``simulate``, chunked (the default: ``formulations/_lagged_chunks.py``) and
per step, alternately, on the five cases at N = 200 (:func:`lcp_basal.bench.compiled.
osqp_loop_rows`, the marginal cost of a step in CPU and in wall-clock floors; about 3 s a
repeat), with the load average, and
issue 15's target from it (:func:`lcp_basal.bench.compiled.osqp_targets`). (The ``--osqp``
measurement times steps from ``pose`` to ``read`` in an instrumented formulation, which sees
every step: the per-step route.)

Run: ``python benchmarks/issue15_costs.py [--out DIR]`` (about 5 minutes). Prints one line per
run and a markdown table of the medians over the benchmark's five cases (``default`` dt, N =
200; the OSQP route also at N = 50, 1000, 10^4 on ``columbia``). The one-call runs are preceded
by a warm-up run that compiles (or loads from the disk cache) the Newton function of every
structure the cases use, so the table is the cost of a step, not of the compiler; the compile
times are printed.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from pathlib import Path

from lcp_basal.bench.cases import cases as all_cases
from lcp_basal.bench.pairs import Spec
from lcp_basal.bench.references import references
from lcp_basal.bench.runner import run

ONE_CALL = {"one_call": "jit"}
SPECS = (
    Spec("moving_grid_linear", "osqp", "default"),
    Spec("moving_grid", "enumeration", "default"),
    Spec("moving_grid", "casadi_newton", "default"),
    Spec("moving_grid", "casadi_newton", "one_call=jit", None, dict(ONE_CALL), {}),
    Spec("moving_grid", "casadi_newton", "one_call=vm", None, {"one_call": "vm"}, {}),
)


def main(out: Path, sizes=(50, 1000, 10_000)):
    case_list = all_cases(False)
    refs = references(case_list, False, cache=out / "references.json")
    rows = []
    for spec in SPECS:
        if spec.solver_options.get("one_call"):
            # compile (or load) every structure first: the table is the cost of a step
            t0 = time.perf_counter()
            for case in case_list:
                run(spec, case, 200, case.dt0, refs[case.key], budget=120.0)
            print(f"{spec.pair} {spec.settings}: warm-up (compile or load) "
                  f"{time.perf_counter() - t0:.1f} s", flush=True)
        ratios = {}
        for case in case_list:
            rec = run(spec, case, 200, case.dt0, refs[case.key], budget=120.0)
            ratios[case.key] = rec.cost_ratio
            print(f"{spec.pair} {spec.settings} {case.key}: {rec.cost_ratio:.1f} floors, ok "
                  f"{rec.ok}, error {rec.error:.2g}, solve {rec.solve_ratio:.1f}, "
                  f"iterations {rec.iterations_median:.0f} ({rec.message[:80]})", flush=True)
        rows.append((spec, ratios))
    scaling = []
    columbia = next(c for c in case_list if c.key == "columbia")
    for N in sizes:
        rec = run(SPECS[0], columbia, N, columbia.dt0, refs["columbia"], budget=300.0)
        scaling.append((N, rec.cost_ratio, rec.floor))
        print(f"osqp route N = {N}: {rec.cost_ratio:.1f} floors (floor {rec.floor * 1e6:.3g} us)",
              flush=True)
    keys = [c.key for c in case_list]
    print("\n| pair | settings | " + " | ".join(keys) + " | median |")
    print("|---|---|" + "---|" * (len(keys) + 1))
    for spec, ratios in rows:
        vals = [ratios[k] for k in keys]
        print(f"| {spec.pair} | {spec.settings} | " + " | ".join(f"{v:.1f}" for v in vals)
              + f" | {statistics.median(vals):.1f} |")
    print("\n| N | osqp route, floors | floor [us] |\n|---|---|---|")
    for N, r, fl in scaling:
        print(f"| {N} | {r:.1f} | {fl * 1e6:.3g} |")


def _cpu_floor(N: int) -> float:
    """A gtsv solve of size ``N`` in CPU seconds: the least of 7 batches of 200."""
    import numpy as np
    from scipy.linalg import lapack
    dl, du = np.full(N - 1, -1.0), np.full(N - 1, -1.0)
    d, b = np.full(N, 4.0), np.ones(N)
    gtsv = lapack.dgtsv
    best = math.inf
    for _ in range(7):
        c0 = time.process_time()
        for _ in range(200):
            gtsv(dl, d, du, b)
        best = min(best, (time.process_time() - c0) / 200)
    return best


def _cpu_per_step(case, N: int) -> float:
    """The median CPU time [s] of a step of moving_grid_linear/osqp on ``case`` (from the start
    of ``pose`` to the end of the ``read`` that returns the state; steps a solver took)."""
    import numpy as np
    from lcp_basal import registry, simulate
    from lcp_basal.formulation import Request
    base = registry.load(registry.FORMULATION_GROUP, "moving_grid_linear")
    clock = time.process_time
    times, start = [], [0.0]

    class Timed(base):
        def pose(self, scene, state, t_new, dt):
            start[0] = clock()
            return super().pose(scene, state, t_new, dt)

        def read(self, scene, state, problem, solution, t_new):
            new = super().read(scene, state, problem, solution, t_new)
            if not isinstance(new, Request):
                times.append(clock() - start[0])
            return new

    Timed.__name__ = Timed.__qualname__ = "TimedMovingGridLinear"
    simulate(case.get_scene(), Timed, "osqp", t_end=case.t_end, cells=N, dt=case.dt0,
             save_times=case.times, progress=False, throw=True)
    return float(np.median(times))


def osqp_route(repeats: int = 3, N: int = 200):
    """The OSQP route's cost per step on the five cases at ``N``: wall-clock floors through the
    benchmark's runner and CPU floors (module docstring), ``repeats`` times; prints a line per
    repeat and the medians. Returns ``{case: (wall floors, CPU floors)}`` (medians)."""
    import gc
    import os
    case_list = all_cases(False)
    refs = references(case_list, False, cache=Path("lcp-basal-issue15") / "references.json")
    wall = {c.key: [] for c in case_list}
    cpu = {c.key: [] for c in case_list}
    for r in range(repeats):
        load0 = os.getloadavg()[0]
        for case in case_list:
            rec = run(SPECS[0], case, N, case.dt0, refs[case.key], budget=120.0)
            if not rec.ok:
                print(f"{case.key}: {rec.message}", flush=True)
            wall[case.key].append(rec.cost_ratio)
            fl = _cpu_floor(N)
            gc.collect()
            cpu[case.key].append(_cpu_per_step(case, N) / fl)
        load1 = os.getloadavg()[0]
        print(f"repeat {r + 1}, load {load0:.1f}-{load1:.1f}: wall "
              + " ".join(f"{k} {v[-1]:.1f}" for k, v in wall.items()) + ", CPU "
              + " ".join(f"{k} {v[-1]:.1f}" for k, v in cpu.items()), flush=True)
    out = {k: (statistics.median(wall[k]), statistics.median(cpu[k])) for k in wall}
    print("\n| floors per step | " + " | ".join(out) + " | median |")
    print("|---|" + "---|" * (len(out) + 1))
    for i, what in enumerate(("wall (runner)", "CPU")):
        vals = [v[i] for v in out.values()]
        print(f"| {what} | " + " | ".join(f"{v:.1f}" for v in vals)
              + f" | {statistics.median(vals):.1f} |")
    return out


def exact():
    """The exact pair's per-step breakdown and its cost through the loop (module docstring)."""
    from lcp_basal.bench.breakdown import breakdown
    from lcp_basal.bench.compiled import loop_rows
    for r in breakdown([("moving_grid", "enumeration")], steps=200):
        print("per-step route, columbia-decelerating, N = 200 (floors): "
              + ", ".join(f"{k} {v:.2f}" for k, v in r.items()
                          if isinstance(v, float)), flush=True)
    print("\n| case | N | chunked | per-step | evaluations |\n|---|---|---|---|---|")
    rows = loop_rows(False)
    for r in rows:
        if r["route"] != "chunked":
            continue
        o = next(x for x in rows if x["route"] == "per-step" and x["case"] == r["case"]
                 and x["N"] == r["N"])
        print(f"| {r['case']} | {r['N']} | {r['cost']:.2f} | {o['cost']:.2f} | "
              f"{r['evaluations']:.2f} |")
    for r in rows:
        if "slope" in r:
            print(f"log-log slope of the seconds per step over N ({r['route']}): "
                  f"{r['slope']:.3f}")
            break


def osqp_loop(repeats: int = 3):
    """The OSQP route through ``simulate``, chunked and per step (module docstring)."""
    import os
    from lcp_basal.bench.compiled import osqp_loop_rows, osqp_targets
    load0 = os.getloadavg()[0]
    rows = osqp_loop_rows(repeats=repeats)
    load1 = os.getloadavg()[0]
    print(f"load average {load0:.2f} -> {load1:.2f}")
    print("| case | chunked, CPU (range) | per-step, CPU (range) | chunked, wall | per-step, "
          "wall | OSQP iterations |\n|---|---|---|---|---|---|")
    for case in dict.fromkeys(r["case"] for r in rows):
        c, p = (next(r for r in rows if r["case"] == case and r["route"] == k)
                for k in ("chunked", "per-step"))
        print(f"| {case} | {c['cost']:.1f} ({c['cost_min']:.1f}-{c['cost_max']:.1f}) | "
              f"{p['cost']:.1f} ({p['cost_min']:.1f}-{p['cost_max']:.1f}) | "
              f"{c['cost_wall']:.1f} | {p['cost_wall']:.1f} | {c['evaluations']:.1f} |")
    for t in osqp_targets(rows):
        print(f"{t['target']}: {t['value']:.1f} ({'met' if t['met'] else 'missed'})")


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="lcp-basal-issue15")
    ap.add_argument("--exact", action="store_true",
                    help="only the exact pair's breakdown and loop cost (about a minute)")
    ap.add_argument("--osqp", action="store_true",
                    help="only the OSQP route, wall and CPU floors (about 10 s a repeat)")
    ap.add_argument("--osqp-loop", action="store_true",
                    help="only the OSQP route through simulate, chunked and per step "
                         "(about 15 s a repeat)")
    ap.add_argument("--repeats", type=int, default=3, help="repeats of --osqp, --osqp-loop")
    a = ap.parse_args()
    if a.exact:
        exact()
    elif a.osqp:
        osqp_route(a.repeats)
    elif a.osqp_loop:
        osqp_loop(a.repeats)
    else:
        Path(a.out).mkdir(parents=True, exist_ok=True)
        main(Path(a.out))
