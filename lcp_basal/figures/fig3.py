"""Figure 3(d-f) of Capart (2023): model velocity profiles of the three section 6 experiments.

(d) ``columbia-fragile-start``, (e) ``trento-brittle-start``, (f) ``columbia-decelerating``:
profiles every 120 ms coloured by ``t/t_c`` from 0 (red) to 1.5 (blue), the steady profile of
depth ``h_c`` (``gamma_b = 0``) at the final inclination in solid black and, for the brittle bed,
the steady profile of depth ``h_e`` (``gamma_b = gamma_max``) in dashed black. Dots mark the
base ``y = h(t)`` of each profile. The measured profiles of panels (a-c) are not public and are
not reproduced.

Key numbers: how far each run has come towards its steady state at ``t = t_c`` and
``1.5 t_c`` (``h`` and surface velocity), and the basal condition along the profiles
(``gamma_b = 0`` over the fragile beds, ``gamma_b = gamma_max(h)`` while the brittle bed erodes).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lcp_basal.figures._common import STYLE, pyplot, save
from lcp_basal.figures.experiments import (EXPERIMENTS, PROFILE_SPAN, RESOLUTION,
                                           experiment_run, steady_scales)
from lcp_basal.figures.table import KeyTable, Row

__all__ = ["compute", "plot", "Fig3Data", "colour_map"]

NAME = "fig3"


@dataclass(frozen=True)
class Fig3Data:
    cases: dict          # key -> (scene, result, critical scales, target scales)
    table: KeyTable
    quick: bool


def _target(key, scene, scales):
    """The steady state each run tends to: ``h_e`` for the brittle bed, else ``h_c``."""
    if key == "brittle":
        return steady_scales(scene, scene.h_e(0.0))
    return scales


def compute(quick: bool = False) -> Fig3Data:
    cases = {}
    rows = []
    for key in EXPERIMENTS:
        scene, result, scales = experiment_run(key, quick)
        target = _target(key, scene, scales)
        cases[key] = (scene, result, scales, target)
        locus = "h_e" if key == "brittle" else "h_c"
        for m in (1.0, PROFILE_SPAN):
            t = m * scales.t_c
            rows.append(Row(f"{key}_h_{m:g}tc", f"{scene.name}: h / {locus} at t = {m:g} t_c",
                            result.at("h", t) / target.h, 1.0, "-",
                            f"{locus} = {1e3 * target.h:.3f} mm, t_c = {scales.t_c:.4g} s"))
            rows.append(Row(f"{key}_us_{m:g}tc",
                            f"{scene.name}: surface velocity / steady value at t = {m:g} t_c",
                            result.at("surface_velocity", t) / target.surface_velocity, 1.0, "-",
                            f"steady u_s = {target.surface_velocity:.4g} m/s at {locus}"))
        saved = [p for p in result.profiles if p.h > 0.0 and p.t > 0.0]
        k = np.array([np.argmin(np.abs(result.t - p.t)) for p in saved])
        gb = result.basal_shear_rate[k]
        if key == "brittle":
            gmax = np.array([scene.gamma_max(h, 0.0) for h in result.h[k]])
            rows.append(Row(f"{key}_gamma_b", f"{scene.name}: max |gamma_b / gamma_max(h) - 1| "
                            "over the profiles", float(np.max(np.abs(gb / gmax - 1.0))), None,
                            "-", "entrainment condition (3.5) at every saved profile"))
        else:
            rows.append(Row(f"{key}_gamma_b", f"{scene.name}: max |gamma_b| / steady max shear "
                            "rate over the profiles",
                            float(np.max(np.abs(gb))) / scales.max_shear_rate, None, "-",
                            "fragile bed: gamma_b = 0 (3.1)"))
    res = RESOLUTION[quick]
    table = KeyTable(f"Figure 3(d-f): model velocity profiles (N = {res.cells}, "
                     f"dt = {res.dt:g} s)", tuple(rows))
    return Fig3Data(cases, table, quick)


def colour_map():
    """Red (``t/t_c = 0``) to blue (``t/t_c = 1.5``), through orange, green and cyan.

    The paper's colour scale runs from red to blue; this is matplotlib's ``turbo`` reversed
    and trimmed of its darkest ends, so that every line stays visible on white.
    """
    from matplotlib.colors import ListedColormap
    plt = pyplot()
    base = plt.get_cmap("turbo_r")
    return ListedColormap(base(np.linspace(0.04, 0.90, 256)), name="red_to_blue")


_TITLES = {"fragile": "(d) accelerating, fragile bed", "brittle": "(e) accelerating, brittle bed",
           "decelerating": "(f) decelerating, fragile bed"}


def plot(data: Fig3Data, path: str | Path) -> Path:
    plt = pyplot()
    from matplotlib.colors import Normalize
    from matplotlib.lines import Line2D
    cmap = colour_map()
    norm = Normalize(0.0, PROFILE_SPAN)
    with plt.rc_context(STYLE):
        fig, axes = plt.subplots(1, 3, figsize=(9.2, 4.3), constrained_layout=True)
        for ax, (key, (scene, result, scales, target)) in zip(axes, data.cases.items()):
            exp = EXPERIMENTS[key]
            for p in result.profiles:
                if p.h <= 0.0 or p.t > PROFILE_SPAN * scales.t_c + 1e-9:
                    continue
                c = cmap(norm(p.t / scales.t_c))
                ax.plot(p.u, 1e3 * p.y, "-", color=c, lw=1.0)
                ax.plot([0.0], [1e3 * p.h], "o", color=c, ms=3.2, mec="none", clip_on=False)
            y = np.linspace(0.0, scales.h, 200)
            ax.plot(scales.state.u(y), 1e3 * y, "k-", lw=1.8)
            handles = [Line2D([], [], color="k", lw=1.8,
                              label=f"steady, $h_c$ = {1e3 * scales.h:.1f} mm")]
            if key == "brittle":
                y = np.linspace(0.0, target.h, 200)
                ax.plot(target.state.u(y), 1e3 * y, "k--", lw=1.8)
                handles.append(Line2D([], [], color="k", lw=1.8, ls="--",
                                      label=f"steady, $h_e$ = {1e3 * target.h:.1f} mm"))
            handles.append(Line2D([], [], color="0.4", marker="o", ls="none", ms=3.2,
                                  label="base of the flowing layer"))
            ymax = max(max(p.h for p in result.profiles), scales.h)
            ax.set_ylim(1.08e3 * ymax, 0.0)
            ax.set_xlim(left=0.0)
            ax.set_xlabel("velocity $u$ [m/s]")
            ax.set_ylabel("depth $y$ [mm]")
            ax.set_title(_TITLES[key], loc="left", fontsize=9.5)
            ax.text(0.97, 0.03, f"{scene.name}\n{exp.theta_label}\n"
                    f"$t_c$ = {scales.t_c:.2f} s", transform=ax.transAxes, ha="right",
                    va="bottom", fontsize=7.5, color="0.25")
            ax.legend(handles=handles, loc="lower right", bbox_to_anchor=(1.0, 0.17),
                      fontsize=7)
        sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
        cb = fig.colorbar(sm, ax=axes, shrink=0.85, pad=0.01, aspect=30)
        cb.set_label("$t / t_c$ (profiles every 120 ms)")
        res = RESOLUTION[data.quick]
        fig.suptitle("Capart (2023), figure 3(d–f): model velocity profiles "
                     f"(moving grid, N = {res.cells} cells, Δt = {res.dt:g} s)", fontsize=9)
        return save(fig, path)
