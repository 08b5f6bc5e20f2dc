"""Parallel sweeps: the wall time of one 40-member sweep on 1 and on 2 worker processes.

::

    python -m lcp_basal.bench.parallel [--repeats 3] [--engine processes|dask] [--json FILE]

The sweep is a regime map of ``trento-brittle-start`` (brittle bed, walls): ``theta`` 38-46 deg
(8 values) times ``tan_phi_e`` 0.60-0.70 (5 values), every member flowing, each run 6 s of
flow with ``dt = 0.5 ms`` on 100 cells (12 000 steps on the compiled route of the moving grid,
``kernel = "numba"``: about 0.6 s of one core), written to a fresh output directory as a user's
sweep would be (``out=``). The speed-up is the ratio of the median wall times, 1 worker over 2;
the members' own CPU times (timed inside each member) are reported too, so that a loaded
machine shows as a higher member cost rather than as a lower speed-up only. The load average is read before and after each sweep: the machine is shared,
and a ratio measured while others compute is a lower bound. The datasets of every worker
count are checked to be identical (timings aside): parallel members are the same runs.

This is a benchmark, not a test: nothing here asserts a time.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = ["CASE", "measure", "main"]

#: The 40-member sweep.
CASE = {
    "scene": "trento-brittle-start",
    "params": {"protocol.theta_deg": [float(v) for v in np.linspace(38.0, 46.0, 8)],
               "bed.tan_phi_e": [0.6, 0.625, 0.65, 0.675, 0.7]},
    # the compiled moving-grid route, asked for by name: where its kernels cannot compile, the
    # members fail and are counted, instead of silently taking the numpy reference (about 16x
    # slower), which would make two sweeps incomparable
    "settings": {"t_end": 6.0, "dt": 0.0005, "cells": 100,
                 "formulation_options": {"kernel": "numba"}},
}


def _load() -> float:
    return float(os.getloadavg()[0])


def measure(workers=(1, 2), repeats: int = 1, engine: str = "processes",
            case: dict = CASE, log=None) -> dict:
    """Run the sweep ``repeats`` times for each worker count (alternating the order) and return
    the wall times, the members' CPU times, the load averages and the speed-up.

    Returns
    -------
    dict
        ``runs`` (one record per sweep: workers, wall [s], members' and this process's CPU
        [s], load average before/after), ``median_wall`` and ``best_wall`` per worker count,
        ``speedup`` (median wall of the fewest workers over that of the most),
        ``speedup_best`` (the same of the fastest sweeps: others' jobs only add time),
        ``identical`` (the datasets agree) and ``differ`` (the variables that do not).
    """
    from lcp_basal.sweep import sweep
    runs, datasets = [], []
    order = list(workers)
    for r in range(repeats):
        for w in (order if r % 2 == 0 else order[::-1]):
            with tempfile.TemporaryDirectory(prefix="lcp_basal-parallel-") as tmp:
                before = _load()
                c0, t0 = time.process_time(), time.perf_counter()
                ds = sweep(case["scene"], case["params"], engine=engine, workers=w,
                           out=Path(tmp) / "sweep", progress=False, **case["settings"])
                wall = time.perf_counter() - t0
                parent = time.process_time() - c0   # this process: the engine's own cost
                after = _load()
            rec = {"workers": w, "repeat": r, "wall_s": wall,
                   "members": int(ds.status.size),
                   "complete": int((ds.status.values == "complete").sum()),
                   "member_cpu_s": float(ds.cpu_time.sum()), "parent_cpu_s": parent,
                   "load_before": before, "load_after": after}
            runs.append(rec)
            datasets.append(ds.drop_vars(["cpu_time", "wall_time"]))
            if log is not None:
                log(f"workers = {w}: {wall:.2f} s wall, members {rec['member_cpu_s']:.2f} s "
                    f"CPU, parent {parent:.2f} s CPU, {rec['complete']}/{rec['members']} "
                    "complete, load average "
                    f"{before:.2f} -> {after:.2f}")
    med = {w: statistics.median(x["wall_s"] for x in runs if x["workers"] == w)
           for w in workers}
    # the least disturbed sweep of each count (others' jobs only ever add time)
    best = {w: min(x["wall_s"] for x in runs if x["workers"] == w) for w in workers}
    first = datasets[0]
    differ = sorted({name for d in datasets for name in first.data_vars
                     if not first[name].identical(d[name])})
    identical = not differ
    return {"case": case, "engine": engine, "cpus": len(os.sched_getaffinity(0)),
            "runs": runs, "median_wall": med, "best_wall": best,
            "speedup": med[min(workers)] / med[max(workers)],
            "speedup_best": best[min(workers)] / best[max(workers)], "identical": identical,
            "differ": differ}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m lcp_basal.bench.parallel",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--repeats", type=int, default=1, help="sweeps per worker count (median)")
    p.add_argument("--engine", default="processes", choices=("processes", "dask"))
    p.add_argument("--json", default=None, help="also write the numbers to this file")
    args = p.parse_args(argv)
    res = measure(repeats=args.repeats, engine=args.engine, log=print)
    print(f"40-member sweep, {args.engine}: median wall "
          + ", ".join(f"{w} worker(s) {t:.2f} s" for w, t in res["median_wall"].items())
          + f"; speed-up {res['speedup']:.2f}x (of the fastest sweeps: "
          f"{res['speedup_best']:.2f}x) on {res['cpus']} CPUs; datasets identical: "
          f"{res['identical']}" + (f" (differ: {res['differ']})" if res["differ"] else ""))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1, default=str), encoding="utf-8")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
