"""Figure 4 of Capart (2023): time evolution of the three section 6 runs, normalised.

(a) surface velocity, (b) discharge, (c) thickness, (d) maximum shear rate over the layer, each
divided by its value in the critical-base steady state (thickness ``h_c`` of the final
inclination, ``gamma_b = 0``), against ``t / t_c`` (6.1). Blue: fragile start
(``columbia-fragile-start``); red: brittle start (``trento-brittle-start``); green: decelerating
flow (``columbia-decelerating``). Solid: the simulation (with wall friction); dashed red: the
similarity solution (5.17)-(5.18) of the brittle start without wall friction, with
``q = (3/5) h u_s`` and ``gamma_max = (3/2) u_s / h``. The experimental symbols of the paper are
not reproduced (the data are not public).

Key numbers: the jump ``h(0+)`` of the fragile start against ``h_c / 2`` (extrapolated to
``dt -> 0``, see :func:`fragile_jump`), and the normalised values reached at the end of the
runs against their steady limits (1 over the fragile beds; the ``h_e`` steady state over the
brittle bed, which stays below the critical-base values).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lcp_basal.figures._common import STYLE, panel_label, pyplot, run, save
from lcp_basal.figures.experiments import (EXPERIMENTS, RESOLUTION, T_END, experiment_run,
                                           steady_scales)
from lcp_basal.figures.table import KeyTable, Row

__all__ = ["compute", "plot", "Fig4Data", "fragile_jump", "QUANTITIES", "T_PLOT"]

NAME = "fig4"

#: Result series -> (panel letter, axis label)
QUANTITIES = {
    "surface_velocity": ("a", r"surface velocity $\tilde u / \tilde u_c$"),
    "discharge": ("b", r"discharge $q / q_c$"),
    "h": ("c", r"thickness $h / h_c$"),
    "max_shear_rate": ("d", r"max. shear rate $\dot\gamma_{max} / \dot\gamma_{max,c}$"),
}
#: plotted range of t / t_c
T_PLOT = 3.0


@dataclass(frozen=True)
class Fig4Data:
    cases: dict            # key -> (scene, result, scales)
    similarity: dict       # quantity -> (t/t_c, normalised similarity values)
    jump: dict             # fragile_jump() output
    table: KeyTable
    quick: bool


def fragile_jump(quick: bool = False) -> dict:
    """``h(0+)`` of ``columbia-fragile-start`` from single steps, extrapolated to ``dt -> 0``.

    The first step lands above ``h_c / 2`` because the layer keeps growing after the jump,
    like ``sqrt(t)``; single steps ``dt = 1e-4`` and ``1e-5`` s and that law give the limit (as
    in ``tests/test_moving_grid.py``). ``quick`` changes nothing: two steps are cheap.
    """
    import lcp_basal
    scene = lcp_basal.builtin_scene("columbia-fragile-start")
    cells = 800   # resolves the basal boundary layer of the smallest step; two steps only
    dts = (1e-4, 1e-5)
    hs = [float(run(scene, dt, dt, cells).h[1]) for dt in dts]
    r = math.sqrt(dts[0] / dts[1])
    return {"dts": dts, "h": hs, "h0": (r * hs[1] - hs[0]) / (r - 1.0), "h_c": scene.h_c(0.0),
            "cells": cells}


def _similarity(scene, scales, t_over_tc):
    from lcp_basal.analytic import SimilaritySolution
    sim = SimilaritySolution(scene.tan_theta(0), scene.g_perp(0), scene.tan_phi_c,
                             scene.tan_phi_e, scene.grains.chi, scene.grains.D)
    t = t_over_tc * scales.t_c
    values = {"surface_velocity": sim.surface_velocity(t), "discharge": sim.discharge(t),
              "h": sim.h(t), "max_shear_rate": sim.max_shear_rate(t)}
    return {k: (t_over_tc, scales.normalise(k, v)) for k, v in values.items()}


def compute(quick: bool = False) -> Fig4Data:
    cases = {key: experiment_run(key, quick) for key in EXPERIMENTS}
    scene_b, _, scales_b = cases["brittle"]
    similarity = _similarity(scene_b, scales_b, np.linspace(0.0, T_PLOT, 601))
    jump = fragile_jump(quick)

    rows = [Row("fragile_h0", "columbia-fragile-start: jump h(0+) / h_c",
                jump["h0"] / jump["h_c"], 0.5, "-",
                f"single steps dt = {jump['dts'][0]:g}, {jump['dts'][1]:g} s (N = "
                f"{jump['cells']}) extrapolated with h - h(0+) ~ sqrt(dt); paper: h_c/2")]
    _, res_f, _ = cases["fragile"]
    rows.append(Row("fragile_h_first", "columbia-fragile-start: h / h_c after the first step "
                    "of the plotted run", float(res_f.h[1]) / jump["h_c"], 0.5, "-",
                    f"dt = {RESOLUTION[quick].dt:g} s: above h_c/2 by ~sqrt(dt)"))
    for key, (scene, result, scales) in cases.items():
        limit = steady_scales(scene, scene.h_e(0.0)) if key == "brittle" else scales
        where = "h_e steady state" if key == "brittle" else "1 (h_c steady state)"
        for q in QUANTITIES:
            value = scales.normalise(q, getattr(result, q)[-1])
            expected = float(scales.normalise(q, getattr(limit, q)))
            rows.append(Row(f"{key}_{q}_end", f"{scene.name}: {q} normalised at t = "
                            f"{T_END:g} t_c", float(value), expected, "-", f"limit: {where}"))
        h_lim = limit.h
        dev = np.abs(result.h / h_lim - 1.0)
        far = np.nonzero(dev > 0.01)[0]
        t99 = result.t[far[-1] + 1] / scales.t_c if far.size and far[-1] + 1 < dev.size \
            else math.nan
        rows.append(Row(f"{key}_t99", f"{scene.name}: time after which h stays within 1 % of "
                        f"its limit", float(t99), None, "t_c",
                        "limit h_e" if key == "brittle" else "limit h_c"))
    # the similarity solution as the short-time asymptote of the brittle start
    _, res_b, _ = cases["brittle"]
    for m in (0.02, 0.1):
        t = m * scales_b.t_c
        sim_h = float(np.interp(m, *similarity["h"]))
        rows.append(Row(f"brittle_h_sim_{m:g}tc", f"trento-brittle-start: h / h_similarity at "
                        f"t = {m:g} t_c", res_b.at("h", t) / scales_b.h / sim_h, 1.0, "-",
                        "wall friction slows the growth as h approaches h_e"))
    res = RESOLUTION[quick]
    table = KeyTable(f"Figure 4: normalised time series (N = {res.cells}, dt = {res.dt:g} s)",
                     tuple(rows))
    return Fig4Data(cases, similarity, jump, table, quick)


def plot(data: Fig4Data, path: str | Path) -> Path:
    plt = pyplot()
    from matplotlib.lines import Line2D
    with plt.rc_context(STYLE):
        fig, axes = plt.subplots(2, 2, figsize=(7.6, 6.4), constrained_layout=True,
                                 sharex=True)
        for ax, (q, (letter, label)) in zip(axes.flat, QUANTITIES.items()):
            ax.axhline(1.0, color="0.6", lw=0.7, ls=":")
            top = 1.0
            for key, (scene, result, scales) in data.cases.items():
                x = result.t / scales.t_c
                keep = x <= T_PLOT * (1 + 1e-9)
                y = scales.normalise(q, getattr(result, q))[keep]
                ax.plot(x[keep], y, "-", color=EXPERIMENTS[key].colour, lw=1.6)
                top = max(top, float(np.max(y)))
            xs, ys = data.similarity[q]
            ax.plot(xs, ys, "--", color=EXPERIMENTS["brittle"].colour, lw=1.2)
            ax.set_xlim(0.0, T_PLOT)
            ax.set_ylim(0.0, 1.06 * top)
            ax.set_ylabel(label)
            panel_label(ax, letter)
            if q == "h":
                scene_b, _, scales_b = data.cases["brittle"]
                ratio = scene_b.h_e(0.0) / scales_b.h
                ax.axhline(ratio, color=EXPERIMENTS["brittle"].colour, lw=0.7, ls=":")
                ax.text(T_PLOT, ratio + 0.015, "$h_e / h_c$ (Trento) ", ha="right",
                        va="bottom", fontsize=7.5, color=EXPERIMENTS["brittle"].colour)
                ax.annotate("fragile start:\njump to $h_c/2$ at $t = 0^+$", xy=(0.0, 0.5),
                            xytext=(0.9, 0.17), fontsize=7.5, color=EXPERIMENTS["fragile"].colour,
                            arrowprops={"arrowstyle": "->", "color": EXPERIMENTS["fragile"].colour,
                                        "lw": 0.8})
        for ax in axes[1]:
            ax.set_xlabel("time $t / t_c$")
        handles = [Line2D([], [], color=e.colour, lw=1.6, label=f"{e.label}, {e.theta_label}")
                   for e in EXPERIMENTS.values()]
        handles.append(Line2D([], [], color=EXPERIMENTS["brittle"].colour, ls="--", lw=1.2,
                              label="similarity solution (5.17)–(5.18), no wall friction"))
        fig.legend(handles=handles, loc="outside lower center", ncol=2, fontsize=7)
        res = RESOLUTION[data.quick]
        fig.suptitle("Capart (2023), figure 4: model time series normalised by the "
                     "critical-base steady state ($h_c$, $\\dot\\gamma_b = 0$) at the final "
                     f"inclination\nmoving grid, N = {res.cells} cells, Δt = {res.dt:g} s",
                     fontsize=8.5)
        return save(fig, path)
