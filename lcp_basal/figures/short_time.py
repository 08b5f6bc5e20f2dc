"""Short-time power laws of the brittle start (the log-log companion of figure 4).

Section 6: from rest over a brittle bed, ``u_s ~ t``, ``h ~ t^(2/3)``, ``q ~ t^(5/3)`` and
``gamma_max ~ t^(1/3)`` (the similarity solution (5.17)-(5.18), exact without wall friction and
the short-time asymptote with it). This figure plots the simulated ``trento-brittle-start``
(wall friction on) on log-log axes, normalised as in figure 4, from ``1e-6 t_c`` to ``t_c``,
with the similarity solution dashed, and tabulates the log-log slopes fitted decade by decade.

The run takes geometric time steps (the save times are landmarks the time loop lands on): on a
geometric grid backward Euler reproduces the self-similar growth up to a constant factor, so
the fitted slopes measure the physics (the wall friction bending the curves as ``h`` approaches
``h_e``), not a step error that would decay like ``dt / t`` on a uniform grid. The wall-free
``parez-brittle-start`` is fitted too, as a control where the power laws are exact.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lcp_basal.figures._common import STYLE, pyplot, run, save
from lcp_basal.figures.experiments import experiment_run
from lcp_basal.figures.table import KeyTable, Row

__all__ = ["compute", "plot", "ShortTimeData", "EXPONENTS", "WINDOWS", "SHOWN",
           "fit_slope"]

NAME = "fig4_short_time"

#: Result series -> (similarity exponent, label, colour)
EXPONENTS = {
    "surface_velocity": (1.0, r"$\tilde u/\tilde u_c \propto t$", "tab:blue"),
    "discharge": (5.0 / 3.0, r"$q/q_c \propto t^{5/3}$", "tab:purple"),
    "h": (2.0 / 3.0, r"$h/h_c \propto t^{2/3}$", "tab:orange"),
    "max_shear_rate": (1.0 / 3.0, r"$\dot\gamma_{max}/\dot\gamma_{max,c} \propto t^{1/3}$",
                       "tab:green"),
}
#: fitting windows in units of t_c
WINDOWS = ((1e-6, 1e-5), (1e-5, 1e-4), (1e-4, 1e-3), (1e-3, 1e-2), (1e-2, 1e-1))
#: the window whose slopes the figure's legend quotes
SHOWN = WINDOWS[1]
#: quick? -> (save times per decade, cells)
RESOLUTION = {False: (40, 100), True: (20, 50)}
#: first step, in units of the run's duration; the start transient of the geometric grid
#: (the step from rest is not on the discrete self-similar solution) fades within 3 decades
T_FIRST = 1e-10
#: wall-free control: parez-brittle-start over [1e-4, 1e-1] x 10 s (the floor is hit at 33 s)
CONTROL_T = 10.0
CONTROL_WINDOW = (1e-4, 1e-1)


@dataclass(frozen=True)
class ShortTimeData:
    scene: object
    result: object
    scales: object
    slopes: dict         # (window, quantity) -> slope, Trento
    control: dict        # quantity -> slope, Parez (no walls), window WINDOWS[1]
    table: KeyTable
    quick: bool


def fit_slope(t, x, t1: float, t2: float) -> float:
    """Least-squares slope of ``log x`` against ``log t`` over ``t1 <= t <= t2``."""
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    m = (t >= t1 * (1 - 1e-9)) & (t <= t2 * (1 + 1e-9)) & (x > 0.0)
    if m.sum() < 3:
        raise ValueError(f"fewer than 3 samples in [{t1:g}, {t2:g}] s")
    return float(np.polyfit(np.log(t[m]), np.log(x[m]), 1)[0])


def _geometric_run(scene, t_end: float, quick: bool):
    """Steps at geometric times ``T_FIRST t_end ... t_end`` (landmarks of the time loop).

    The uniform ``dt = t_end / 100`` only adds steps where the geometric ones are coarser;
    it must stay small because the time loop merges landmarks closer than ``1e-9 dt``.
    """
    per_decade, cells = RESOLUTION[quick]
    n = int(round(-np.log10(T_FIRST) * per_decade)) + 1
    save_times = tuple(float(t) for t in np.geomspace(T_FIRST * t_end, t_end, n))
    return run(scene, t_end, t_end / 100.0, cells, save_times)


def compute(quick: bool = False) -> ShortTimeData:
    import lcp_basal
    scene, _, scales = experiment_run("brittle", quick)
    result = _geometric_run(scene, scales.t_c, quick)   # from 0 to t_c
    slopes = {}
    rows = []
    for w in WINDOWS:
        for q, (expo, _, _) in EXPONENTS.items():
            s = fit_slope(result.t / scales.t_c, getattr(result, q), *w)
            slopes[(w, q)] = s
            rows.append(Row(f"slope_{q}_{w[0]:g}", f"trento-brittle-start: d ln {q} / d ln t, "
                            f"t/t_c in [{w[0]:g}, {w[1]:g}]", s, expo, "-",
                            "similarity exponent; wall friction on"))
    ctrl = _geometric_run(lcp_basal.builtin_scene("parez-brittle-start"), CONTROL_T, quick)
    control = {}
    t1, t2 = (CONTROL_T * f for f in CONTROL_WINDOW)
    for q, (expo, _, _) in EXPONENTS.items():
        s = fit_slope(ctrl.t, getattr(ctrl, q), t1, t2)
        control[q] = s
        rows.append(Row(f"control_slope_{q}", f"parez-brittle-start (no walls): d ln {q} / "
                        f"d ln t, t in [{t1:g}, {t2:g}] s", s, expo, "-",
                        "control: similarity is exact without wall friction"))
    per_decade, cells = RESOLUTION[quick]
    table = KeyTable(f"Short-time power laws of the brittle start ({per_decade} geometric steps "
                     f"per decade, N = {cells})", tuple(rows))
    return ShortTimeData(scene, result, scales, slopes, control, table, quick)


def plot(data: ShortTimeData, path: str | Path) -> Path:
    plt = pyplot()
    from lcp_basal.analytic import SimilaritySolution
    scene, scales = data.scene, data.scales
    sim = SimilaritySolution(scene.tan_theta(0), scene.g_perp(0), scene.tan_phi_c,
                             scene.tan_phi_e, scene.grains.chi, scene.grains.D)
    x = data.result.t / scales.t_c
    keep = x >= 1e-6
    xs = np.geomspace(1e-6, 1.0, 200)
    ts = xs * scales.t_c
    sim_values = {"surface_velocity": sim.surface_velocity(ts), "discharge": sim.discharge(ts),
                  "h": sim.h(ts), "max_shear_rate": sim.max_shear_rate(ts)}
    w = SHOWN
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(5.6, 4.6), constrained_layout=True)
        for q, (expo, label, colour) in EXPONENTS.items():
            y = scales.normalise(q, getattr(data.result, q))
            s = data.slopes[(w, q)]
            ax.loglog(x[keep], y[keep], "-", color=colour, lw=1.8,
                      label=f"{label}: fitted slope {s:.3f}")
            ax.loglog(xs, scales.normalise(q, sim_values[q]), "--", color=colour, lw=1.0)
        ax.axvspan(*w, color="0.9", lw=0, zorder=0)
        ax.text(np.sqrt(w[0] * w[1]), 0.03, "fit\nwindow", transform=ax.get_xaxis_transform(),
                ha="center", va="bottom", fontsize=7, color="0.35")
        ax.set_xlim(1e-6, 1.0)
        ax.set_ylim(1e-8, 3.0)
        ax.set_xlabel("time $t / t_c$")
        ax.set_ylabel("normalised by the critical-base steady state")
        ax.set_title("brittle start (trento-brittle-start, θ = 41.4°): solid, simulated with "
                     "wall friction;\ndashed, similarity solution (5.17)–(5.18) without",
                     fontsize=8.5)
        ax.legend(loc="lower right", fontsize=7.5)
        return save(fig, path)
