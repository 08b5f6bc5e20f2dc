"""The calibration benchmark: what a fit costs and how honest its uncertainties are.

``python -m lcp_basal.bench.fitting [--realisations 20] [--workers 1 2]``

On a Trento-like scene (``trento-brittle-start``, 1 s, 40 cells, dt = 0.02 s) the simulator
makes synthetic data at the paper's sampling (30 ms bins; h, surface velocity, discharge and
maximum shear rate by the experiment operators; 2 % Gaussian noise, seeded), and
:func:`lcp_basal.fit` recovers (χ, tan φe) from a start 30 % off (χ up, the excess
``tan φe - tan φc`` up). Reported per engine: the fits' wall times and simulations, the largest
relative error, and the fraction of realisations whose 1σ interval covers the truth.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

__all__ = ["run", "main"]

TRUTH = {"grains.chi": 0.34, "bed.tan_phi_e": 0.70}
START = {"grains.chi": 0.34 * 1.3, "bed.tan_phi_e": 0.55 + 0.15 * 1.3}
RUN = {"dt": 0.02, "cells": 40}
T_END = 1.0


def run(realisations: int = 20, workers=(1, 2), seed0: int = 100) -> dict:
    """The measurements (module docstring) as a dict."""
    import lcp_basal
    from lcp_basal.fit import fit, synthetic_observations
    scene = lcp_basal.get_scene("trento-brittle-start")
    times = np.arange(0.015, T_END, 0.03)
    res = lcp_basal.simulate(scene, t_end=T_END, save_times=list(times), progress=False, **RUN)
    data = [synthetic_observations(res, times, ("h", "surface_velocity", "discharge",
                                                "max_shear_rate"), seed=seed0 + k)
            for k in range(realisations)]
    out = {"scene": scene.name, "t_end": T_END, **RUN, "realisations": realisations,
           "load_average": os.getloadavg(), "engines": {}}
    for w in workers:
        walls, sims, errs, cover = [], [], [], {k: 0 for k in TRUTH}
        for obs in data:
            t0 = time.perf_counter()
            fr = fit(scene, obs, list(TRUTH), start=START, t_end=T_END,
                     engine="serial" if w == 1 else "processes", workers=w, **RUN)
            walls.append(time.perf_counter() - t0)
            sims.append(fr.simulations)
            errs.append(max(abs(fr.values[k] / v - 1) for k, v in TRUTH.items()))
            for k, v in TRUTH.items():
                cover[k] += abs(fr.values[k] - v) <= fr.stderr[k]
        out["engines"][f"{w} worker(s)"] = {
            "wall_time_median_s": float(np.median(walls)), "wall_time_max_s": float(max(walls)),
            "simulations_median": float(np.median(sims)), "max_relative_error": float(max(errs)),
            "coverage_1sigma": {k: c / realisations for k, c in cover.items()}}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m lcp_basal.bench.fitting",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--realisations", type=int, default=20)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    args = ap.parse_args(argv)
    print(json.dumps(run(args.realisations, args.workers), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
