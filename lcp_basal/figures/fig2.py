"""Figure 2 of Capart (2023): starting and stopping transients over a rigid floor (Parez cases).

Rows: (a,b) fragile start ``parez-fragile-start``; (c,d) brittle start ``parez-brittle-start``;
(e,f) stopping ``parez-stop``. Left: velocity profiles ``u(y)`` at selected times, depth ``y``
downwards. Right: velocity against time at selected depths. Lines are the analytic solutions of
section 5, dots the moving-grid simulation (as in the paper; the DEM circles of Parez et al. 2016
are not reproduced, their data are not public).

Analytic lines:

* (a,b) the series (5.3)-(5.6) at ``h = H`` from rest (the fragile layer jumps to the floor at once);
* (c,d) the similarity solution (5.17)-(5.18) until the front reaches the floor at ``t_f``, then
  the series at ``h = H`` started from the similarity profile at ``t_f``;
* (e,f) the series at ``h = H`` from the steady Bagnold profile at 17 deg until ``t_d``, then the
  stopping approximation of section 5.3: thickness (5.22), surface velocity from the series,
  profile shape frozen at ``t_d`` and stretched over ``h(t)``.

Key numbers (:func:`compute` ``.table``): ``t_d`` and ``t_a`` simulated against the analytic
values, the floor-contact time, and the largest gap between dots and lines in each stage.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lcp_basal.figures._common import (STYLE, Resolution, depth_value, onset_time,
                                       panel_label, pyplot, run, save)
from lcp_basal.figures.table import KeyTable, Row

__all__ = ["compute", "plot", "Fig2Data", "RESOLUTION"]

NAME = "fig2"

#: (quick?) -> stage -> resolution. Full: the accuracies of tests/test_moving_grid.py.
RESOLUTION = {
    False: {"start": Resolution(dt=0.05, cells=200), "stop": Resolution(dt=0.005, cells=200)},
    True: {"start": Resolution(dt=0.25, cells=50), "stop": Resolution(dt=0.02, cells=50)},
}

#: depths of panels (b, d, f) as fractions of the floor depth H
DEPTH_FRACTIONS = (0.0, 0.25, 0.5, 0.75)


@dataclass(frozen=True)
class Case:
    """One row of the figure: scene, duration, profile times, dot spacing."""

    scene: str
    stage: str           # "start" or "stop" (which resolution)
    t_end: float
    profile_times: tuple
    dot_spacing: float


CASES = {
    "fragile": Case("parez-fragile-start", "start", 100.0, (5.0, 10.0, 20.0, 40.0, 80.0), 4.0),
    "brittle": Case("parez-brittle-start", "start", 100.0, (5.0, 10.0, 20.0, 30.0, 40.0, 80.0),
                    4.0),
    "stop": Case("parez-stop", "stop", 7.0, (0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0), 0.25),
}


# ----------------------------------------------------------------------------------------------
# analytic solutions of each row: u on a grid of depths y [m] x times t [s]


class _Analytic:
    """``u(y, t)`` for one time, from the vectorised ``grid(y, t)``."""

    def u(self, y, t: float) -> np.ndarray:
        return self.grid(np.atleast_1d(np.asarray(y, dtype=float)), np.array([float(t)]))[:, 0]


class _FragileStart(_Analytic):
    def __init__(self, scene):
        from lcp_basal.analytic import SeriesSolution
        self.H = scene.H
        self.series = SeriesSolution(scene.H, scene.tan_theta(0), scene.g_perp(0),
                                     scene.tan_phi_c, scene.grains.chi, scene.grains.D)

    def h(self, t):
        return self.H

    def grid(self, y, t):
        return self.series.u(y[:, None] / self.H, t[None, :])


class _BrittleStart(_Analytic):
    def __init__(self, scene):
        from lcp_basal.analytic import SeriesSolution, SimilaritySolution
        self.H = scene.H
        self.sim = SimilaritySolution(scene.tan_theta(0), scene.g_perp(0), scene.tan_phi_c,
                                      scene.tan_phi_e, scene.grains.chi, scene.grains.D)
        self.t_floor = float(self.sim.time_to_reach(scene.H))
        us_f = float(self.sim.surface_velocity(self.t_floor))
        self.series = SeriesSolution(scene.H, scene.tan_theta(0), scene.g_perp(0),
                                     scene.tan_phi_c, scene.grains.chi, scene.grains.D,
                                     u0=lambda eta: us_f * (1.0 - np.asarray(eta) ** 1.5))

    def h(self, t):
        return min(float(self.sim.h(t)), self.H)

    def grid(self, y, t):
        early = t <= self.t_floor
        out = np.empty((y.size, t.size))
        out[:, early] = self.sim.u(y[:, None], t[None, early])
        late = t[~early] - self.t_floor
        out[:, ~early] = self.series.u(y[:, None] / self.H, late[None, :])
        return out


class _Stop(_Analytic):
    def __init__(self, scene):
        from lcp_basal.analytic import StoppingApproximation
        th0 = math.radians(scene.initial.theta_deg)
        self.H = scene.steady_initial_thickness()
        self.ref = StoppingApproximation.from_steady_flow(
            self.H, math.tan(th0), scene.g * math.cos(th0), scene.tan_theta(0),
            scene.g_perp(0), scene.tan_phi_c, scene.grains.chi, scene.grains.D)
        self.t_d, self.t_a = self.ref.t_d, self.ref.t_a
        self._us_d = float(self.ref.series.surface_velocity(self.t_d))

    def h(self, t):
        return float(self.ref.h(t))

    def grid(self, y, t):
        out = np.zeros((y.size, t.size))
        bypass = t <= self.t_d
        out[:, bypass] = self.ref.series.u(y[:, None] / self.H, t[None, bypass])
        moving = (t > self.t_d) & (t < self.t_a)
        if np.any(moving):
            tm = t[moving]
            h = np.asarray(self.ref.h(tm))               # (5.22), one pass over sorted times
            us = np.asarray(self.ref.surface_velocity(tm))
            eta = np.minimum(y[:, None] / h[None, :], 1.0)
            shape = self.ref.series.u(eta, self.t_d) / self._us_d   # frozen at t_d
            out[:, moving] = np.where(y[:, None] < h[None, :], us[None, :] * shape, 0.0)
        return out


_ANALYTIC = {"fragile": _FragileStart, "brittle": _BrittleStart, "stop": _Stop}


# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RowData:
    """Everything plotted in one row."""

    case: Case
    scene: object
    result: object
    analytic: object
    depths: tuple
    t_line: np.ndarray          # analytic time axis [s]
    u_line: np.ndarray          # analytic u at the depths, shape (depths, t_line) [m/s]
    t_dots: np.ndarray          # numerical dot times [s]
    u_dots: np.ndarray          # numerical u at the depths, shape (depths, t_dots) [m/s]


@dataclass(frozen=True)
class Fig2Data:
    rows: dict
    table: KeyTable
    quick: bool


def _dot_times(case: Case) -> tuple:
    n = int(round(case.t_end / case.dot_spacing))
    return tuple(case.dot_spacing * k for k in range(1, n + 1))


def _row(key: str, quick: bool) -> RowData:
    import lcp_basal
    case = CASES[key]
    scene = lcp_basal.builtin_scene(case.scene)
    res = RESOLUTION[quick][case.stage]
    t_dots = _dot_times(case)
    save_times = tuple(sorted(set(t_dots) | {t for t in case.profile_times if t > 0.0}))
    result = run(scene, case.t_end, res.dt, res.cells, save_times)
    analytic = _ANALYTIC[key](scene)
    H = scene.H
    depths = tuple(f * H for f in DEPTH_FRACTIONS)
    t_line = np.linspace(0.0, case.t_end, 401)
    extra = [getattr(analytic, name) for name in ("t_floor", "t_d", "t_a")
             if hasattr(analytic, name)]
    t_line = np.unique(np.concatenate((t_line, extra)))
    u_line = analytic.grid(np.array(depths), t_line)
    t_dots = np.array((0.0,) + t_dots)
    profiles = [result.profile(t) for t in t_dots]
    u_dots = np.array([[depth_value(p, y) for p in profiles] for y in depths])
    return RowData(case, scene, result, analytic, depths, t_line, u_line, t_dots, u_dots)


def _profile_gap(row: RowData, times, scale: float) -> float:
    """Largest ``|u_sim - u_analytic|`` over the saved profiles at ``times``, over ``scale``."""
    gap = 0.0
    for t in times:
        p = row.result.profile(t)
        if p.h <= 0.0:
            continue
        gap = max(gap, float(np.max(np.abs(p.u - row.analytic.u(p.y, t)))))
    return gap / scale


def _table(rows: dict, quick: bool) -> KeyTable:
    out = []
    fr, br, st = rows["fragile"], rows["brittle"], rows["stop"]
    res_start, res_stop = RESOLUTION[quick]["start"], RESOLUTION[quick]["stop"]
    grid = f"N = {res_start.cells}, dt = {res_start.dt:g} s"

    u_ref = float(fr.analytic.series.surface_velocity(fr.case.t_end))
    times = [t for t in fr.result.t if t > 0.0 and any(abs(t - p.t) < 1e-12
                                                        for p in fr.result.profiles)]
    out.append(Row("fragile_gap", "(a,b) fragile start: max |u_sim - u_series| / u_s(100 s)",
                   _profile_gap(fr, times, u_ref), None, "-",
                   f"all saved profiles, {grid}"))
    out.append(Row("fragile_us_40", "(b) fragile start: surface velocity at t = 40 s",
                   fr.result.at("surface_velocity", 40.0),
                   float(fr.analytic.series.surface_velocity(40.0)), "m/s", "series (5.3)-(5.6)"))

    t_f = br.analytic.t_floor
    k = int(np.argmax(br.result.mode == "floor"))
    out.append(Row("brittle_t_floor", "(c,d) brittle start: front reaches the floor t_f",
                   float(br.result.t[k]), t_f, "s",
                   f"first floor-bound step (+-dt = {res_start.dt:g} s); similarity (5.18)"))
    out.append(Row("brittle_us_20", "(d) brittle start: surface velocity at t = 20 s",
                   br.result.at("surface_velocity", 20.0),
                   float(br.analytic.sim.surface_velocity(20.0)), "m/s", "similarity (5.17)"))
    out.append(Row("brittle_h_20", "(c) brittle start: thickness at t = 20 s",
                   br.result.at("h", 20.0), float(br.analytic.sim.h(20.0)), "m",
                   "similarity (5.18)"))
    saved = [p.t for p in br.result.profiles if p.t > 0.0]
    u_ref = float(br.analytic.series.surface_velocity(br.case.t_end - t_f))
    out.append(Row("brittle_gap_entrain",
                   "(c,d) brittle, entraining: max |u_sim - u_similarity| / u_s(100 s)",
                   _profile_gap(br, [t for t in saved if t < t_f], u_ref), None, "-",
                   f"saved profiles before t_f, {grid}"))
    out.append(Row("brittle_gap_floor",
                   "(c,d) brittle, on the floor: max |u_sim - u_series| / u_s(100 s)",
                   _profile_gap(br, [t for t in saved if t > t_f + 1.0], u_ref), None, "-",
                   f"saved profiles after t_f + 1 s, {grid}"))

    res = st.result
    k_d = int(np.argmax(res.mode == "detrain"))
    k_a = int(np.argmax(res.mode == "rest"))
    t_d = onset_time(res.t, res.basal_shear_rate, k_d)
    t_a = onset_time(res.t, res.surface_velocity, k_a)
    stop_grid = f"N = {res_stop.cells}, dt = {res_stop.dt:g} s"
    out.append(Row("t_d", "(e,f) stopping: start of detrainment t_d (basal shear rate = 0)",
                   t_d, st.analytic.t_d, "s",
                   f"simulated: gamma_b extrapolated to 0, {stop_grid}; analytic: series"))
    out.append(Row("t_a", "(e,f) stopping: arrest time t_a (surface velocity = 0)", t_a,
                   st.analytic.t_a, "s",
                   "simulated: u_s extrapolated to 0; analytic: series u_s(t_a) = 0"))
    t_mid = st.analytic.t_d + 0.5 * (st.analytic.t_a - st.analytic.t_d)
    out.append(Row("stop_h_mid", "(e) stopping: thickness midway between t_d and t_a",
                   res.at("h", t_mid), st.analytic.h(t_mid), "m",
                   f"t = {t_mid:.3f} s; analytic: (5.22), an approximation"))
    u_ref = float(st.result.surface_velocity[0])
    saved = [p.t for p in res.profiles if 0.0 < p.t]
    out.append(Row("stop_gap_bypass",
                   "(e,f) stopping, bypass stage: max |u_sim - u_series| / u_s(0)",
                   _profile_gap(st, [t for t in saved if t < st.analytic.t_d], u_ref), None,
                   "-", f"saved profiles before t_d, {stop_grid}"))
    out.append(Row("stop_gap_detrain",
                   "(e,f) stopping, detrainment: max |u_sim - u_approx| / u_s(0)",
                   _profile_gap(st, [t for t in saved if st.analytic.t_d < t < st.analytic.t_a],
                                u_ref), None, "-",
                   "self-similarity is not exact (section 5.3)"))
    return KeyTable("Figure 2: transients over a rigid floor (Parez et al. 2016 conditions)",
                    tuple(out))


def compute(quick: bool = False) -> Fig2Data:
    """Run the three Parez cases and evaluate the analytic solutions."""
    rows = {key: _row(key, quick) for key in CASES}
    return Fig2Data(rows, _table(rows, quick), quick)


# ----------------------------------------------------------------------------------------------


_TITLES = {
    "fragile": r"starting transient, fragile bed ($\tan\varphi_e = \tan\varphi_c$)",
    "brittle": r"starting transient, brittle bed ($\tan\varphi_e = 0.28 > \tan\varphi_c$)",
    "stop": "stopping transient (θ: 17° → 0°, from steady flow on the floor)",
}


def plot(data: Fig2Data, path: str | Path) -> Path:
    """Draw the six panels into ``path`` (PNG)."""
    plt = pyplot()
    with plt.rc_context(STYLE):
        fig, axes = plt.subplots(3, 2, figsize=(7.4, 9.6), constrained_layout=True,
                                 gridspec_kw={"width_ratios": [1.0, 1.35]})
        depth_colours = plt.get_cmap("copper")(np.linspace(0.0, 0.8, len(DEPTH_FRACTIONS)))
        for r, key in enumerate(CASES):
            row = data.rows[key]
            _profiles_panel(plt, axes[r, 0], row, "ace"[r])
            _time_panel(axes[r, 1], row, "bdf"[r], depth_colours)
            axes[r, 0].annotate(_TITLES[key], xy=(0.0, 1.0), xycoords="axes fraction",
                                xytext=(0, 17), textcoords="offset points", fontsize=9,
                                ha="left", va="bottom", annotation_clip=False)
        res = RESOLUTION[data.quick]
        fig.suptitle("Capart (2023), figure 2 — lines: analytical solutions; dots: numerical "
                     "(moving grid)\n"
                     f"N = {res['start'].cells} cells, Δt = {res['start'].dt:g} s in (a–d); "
                     f"N = {res['stop'].cells} cells, Δt = {res['stop'].dt:g} s in (e,f)",
                     fontsize=8.5)
        return save(fig, path)


def _profiles_panel(plt, ax, row: RowData, letter: str):
    times = row.case.profile_times
    colours = plt.get_cmap("viridis")(np.linspace(0.0, 0.85, len(times)))
    H = row.scene.H
    for t, c in zip(times, colours):
        h = row.analytic.h(t)
        if h <= 0.0:
            continue
        y = np.linspace(0.0, h, 200)
        ax.plot(row.analytic.u(y, t), y, "-", color=c, lw=1.2, label=f"t = {t:g} s")
        p = row.result.profile(t)
        if p.h > 0.0:
            step = max(1, (len(p.y) - 1) // 16)
            ax.plot(p.u[::step], p.y[::step], "o", color=c, ms=3.0, mfc=c, mec="none")
    ax.axhline(H, color="0.35", lw=0.8, ls=(0, (4, 2)))
    ax.text(0.98, H, "rigid floor", transform=ax.get_yaxis_transform(), ha="right",
            va="bottom", fontsize=7, color="0.35")
    ax.set_ylim(H * 1.04, 0.0)
    ax.set_xlim(left=0.0)
    ax.set_xlabel("velocity $u$ [m/s]")
    ax.set_ylabel("depth $y$ [m]")
    ax.legend(loc="lower right", bbox_to_anchor=(1.0, 0.07), handlelength=1.2)
    panel_label(ax, letter)


def _time_panel(ax, row: RowData, letter: str, colours):
    for y, ul, ud, c in zip(row.depths, row.u_line, row.u_dots, colours):
        ax.plot(row.t_line, ul, "-", color=c, lw=1.2, label=f"y = {y:g} m")
        ax.plot(row.t_dots, ud, "o", color=c, ms=3.0, mec="none")
    an = row.analytic
    marks = []
    if hasattr(an, "t_floor"):
        marks.append((an.t_floor, r"$t_f$ = %.1f s (floor reached)" % an.t_floor))
    if hasattr(an, "t_d"):
        marks += [(an.t_d, r"$t_d$ = %.2f s (detrainment starts)" % an.t_d),
                  (an.t_a, r"$t_a$ = %.2f s (arrest)" % an.t_a)]
    for k, (t, text) in enumerate(marks):
        ax.axvline(t, color="0.5", lw=0.8, ls=":")
        right = t > 0.7 * row.case.t_end
        ax.text(t, 0.99 - 0.06 * k, (text + " ") if right else (" " + text),
                transform=ax.get_xaxis_transform(), ha="right" if right else "left", va="top",
                fontsize=7, color="0.3")
    ax.set_xlim(0.0, row.case.t_end)
    ax.set_ylim(bottom=0.0)
    ax.set_xlabel("time $t$ [s]")
    ax.set_ylabel("velocity $u$ [m/s]")
    ax.legend(loc="lower right" if row.case.stage == "start" else "center right",
              handlelength=1.2)
    panel_label(ax, letter)
