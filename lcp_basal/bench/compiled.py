"""The compiled exact route and batched columns (issue 15): what a step of ``moving_grid`` +
``enumeration`` costs with the compiled kernels and with the numpy reference, how that grows
with ``N``, where the time goes, and what ``simulate_batch`` costs per column-step.

Every cost is a multiple of the gtsv floor of the same ``N`` measured in the same process just
before (:mod:`lcp_basal.bench.floor`), timed as the rest of the benchmark times it:

* ``exact``: :func:`lcp_basal.bench.runner.run` (the public :func:`lcp_basal.simulate` loop,
  a step timed from the start of ``pose`` to the end of ``read``, the core's residual check
  included), the median over the steps, on the five benchmark cases at ``N = 200`` (their
  ``dt0``) and on the scaling case (``columbia-decelerating``, ``dt = 5 ms``, every step
  detrains) from ``N = 200`` to ``1e5``; ``kernel = "numba"`` (compiled) and ``"python"``
  (the numpy reference), with the evaluations of ``g(h)`` per step;
* ``breakdown``: :func:`lcp_basal.bench.breakdown.breakdown` of the two kernels (pose, the
  solver's own work, the core's residual check, read, the loop's bookkeeping);
* ``batch``: :func:`lcp_basal.simulate_batch` of ``K`` variants of the scaling case (``chi``
  spread over 50 %), the median time of one step of all the columns over ``K`` (bookkeeping
  included), the compiled calls alone, and the whole call (set-up, the first step taken the
  ordinary way, the results) per column-step.

The first row (``section = "compile"``) says how long obtaining the compiled kernels took in
this process and whether numba's on-disk cache served them. :func:`run` returns the rows
(``section``, ...); :func:`lcp_basal.bench.suite.run` writes them to ``compiled.csv`` (sweep
``"compiled"``).
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

__all__ = ["run", "exact_rows", "breakdown_rows", "batch_rows", "compile_row", "QUICK_SIZES",
           "SIZES"]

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


def _row(section, case, rec, kernel) -> dict:
    return {"section": section, "case": case, "kernel": kernel, "N": rec.N, "K": 1,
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
    return ([first] + exact_rows(quick, progress) + breakdown_rows(quick)
            + batch_rows(quick, progress))


def _say(progress, row):
    if progress is not None:
        progress(f"compiled {row['section']:13s} {row['case']:12s} {row['kernel']:6s} "
                 f"N={row['N']:<6d} K={row['K']:<5d} cost={row['cost']:.2f} floors")
