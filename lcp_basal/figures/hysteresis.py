"""The hysteresis loop of section 4, computed dynamically (the paper describes it in words).

A brittle bed between walls (the Trento parameters of ``trento-brittle-start``: ``tan_phi_c =
0.55``, ``tan_phi_e = 0.70``, ``W = 50 mm``, ``mu_w = 0.30``) starts at rest at 34 deg, below
``phi_e``. The inclination is raised slowly to 41.4 deg, held there, then lowered slowly to
27 deg, below ``phi_c``. Section 4 predicts the path in the (tan theta, h) plane:

1. no flow until ``tan theta = tan_phi_e``; then growth *along the entrainment locus*
   ``h_e = (tan theta - tan_phi_e) W / mu_w`` (``gamma_b = gamma_max``);
2. when the inclination turns down, *bypass at constant h* (``0 < gamma_b < gamma_max``) across
   the band of stationary states ``h_e <= h <= h_c``, until the detrainment locus is met at
   ``tan theta = tan_phi_c + mu_w h / W``;
3. *detrainment along* ``h_c = (tan theta - tan_phi_c) W / mu_w`` (``gamma_b = 0``), down to
   arrest at ``tan theta = tan_phi_c``.

Panel (a) is that diagram, panel (b) the same run against time. The ramps (0.0185 deg/s) are
slow against the adjustment time ``t_c`` (about 4 s at the top), so the flow stays within a
fraction of a percent of the loci; the key-number table says how close.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lcp_basal.figures._common import (STYLE, Resolution, panel_label, pyplot,
                                       run, save)
from lcp_basal.figures.table import KeyTable, Row

__all__ = ["compute", "plot", "HysteresisData", "scene", "bound_labels",
           "RESOLUTION", "SCHEDULE"]

NAME = "hysteresis"

RESOLUTION = {False: Resolution(dt=0.05, cells=200), True: Resolution(dt=0.5, cells=40)}

#: inclination schedule: rest at 34 deg, ramp to 41.4 deg over 400 s, hold 60 s, ramp to
#: 27 deg over 780 s (the same rate down as up), then 20 s at rest
THETA_START, THETA_TOP, THETA_END = 34.0, 41.4, 27.0
T_UP_START, T_UP, T_HOLD, T_DOWN, T_AFTER = 10.0, 400.0, 60.0, 780.0, 20.0
T_DOWN_START = T_UP_START + T_UP + T_HOLD
T_END = T_DOWN_START + T_DOWN + T_AFTER
SCHEDULE = ((0.0, THETA_START, 0.0), (T_UP_START, THETA_TOP, T_UP),
            (T_DOWN_START, THETA_END, T_DOWN))

_MODE_COLOURS = {"entrain": "tab:red", "bypass": "tab:green", "detrain": "tab:blue",
                 "rest": "0.55"}


def scene():
    """``trento-brittle-start`` with the slow up-and-down schedule :data:`SCHEDULE`."""
    import lcp_basal
    base = lcp_basal.builtin_scene("trento-brittle-start")
    return base.replace(protocol=lcp_basal.Protocol.steps(SCHEDULE),
                        name="trento-hysteresis-loop",
                        description="trento-brittle-start under a slow ramp up and down "
                                    "(Capart 2023, section 4)")


@dataclass(frozen=True)
class HysteresisData:
    scene: object
    result: object
    tan_theta: np.ndarray     # at the saved times [-]
    h_e: np.ndarray           # loci at the saved times [m] (negative: locus absent)
    h_c: np.ndarray
    table: KeyTable
    quick: bool


def compute(quick: bool = False) -> HysteresisData:
    sc = scene()
    res = RESOLUTION[quick]
    result = run(sc, T_END, res.dt, res.cells)
    t = result.t
    tan_theta = np.array([sc.tan_theta(x) for x in t])
    W, mu_w = sc.W, sc.mu_w
    h_e = (tan_theta - sc.tan_phi_e) * W / mu_w
    h_c = (tan_theta - sc.tan_phi_c) * W / mu_w
    tpe, tpc = sc.tan_phi_e, sc.tan_phi_c
    rows = []

    k0 = int(np.argmax(result.h > 0.0))
    rows.append(Row("tan_start", "flow starts at tan theta", float(tan_theta[k0]), tpe, "-",
                    f"tan_phi_e: a brittle bed at rest needs tan theta > tan_phi_e (dt = "
                    f"{res.dt:g} s)"))
    up = (t > t[k0]) & (t <= T_UP_START + T_UP + 1e-9) & (h_e > 0.05 * h_e.max())
    rows.append(Row("entrain_dev_up", "max |h / h_e - 1| on the way up (h_e > 5 % of its top)",
                    float(np.max(np.abs(result.h[up] / h_e[up] - 1.0))), None, "-",
                    "lag behind the moving entrainment locus"))
    k_top_ramp = int(np.argmin(np.abs(t - (T_UP_START + T_UP))))
    k_top = int(np.argmin(np.abs(t - T_DOWN_START)))
    h_e_top = float(h_e[k_top])
    rows.append(Row("h_top_ramp", "h at the end of the ramp up (41.4 deg)",
                    float(result.h[k_top_ramp]), h_e_top, "m", "vs h_e(41.4 deg)"))
    rows.append(Row("h_top", f"h at the top, after the {T_HOLD:g} s hold", float(result.h[k_top]),
                    h_e_top, "m", "vs h_e(41.4 deg): on the entrainment locus"))
    h_top = float(result.h[k_top])

    down = t > T_DOWN_START + 1e-9
    k_d = int(np.argmax(down & (result.mode == "detrain")))
    bypass = down & (t < t[k_d])
    modes_bypass = set(result.mode[bypass])
    hb = result.h[bypass]
    rows.append(Row("bypass_h_range", "bypass stage: (max h - min h) / h_top",
                    float((hb.max() - hb.min()) / h_top), 0.0, "-",
                    f"modes in the stage: {', '.join(sorted(modes_bypass))}; constant h"))
    tan_meet = tpc + mu_w * h_top / W
    rows.append(Row("tan_detrain", "detrainment starts at tan theta", float(tan_theta[k_d]),
                    tan_meet, "-", "quasi-steady: tan_phi_c + mu_w h_top / W (h_c(theta) = "
                    "h_top)"))
    k_a = int(np.argmax(down & (result.h == 0.0)))
    detr = down & (t >= t[k_d]) & (t < t[k_a]) & (h_c > 0.1 * h_top)
    rows.append(Row("detrain_dev", "max |h / h_c - 1| while detraining (h_c > 10 % of h_top)",
                    float(np.max(np.abs(result.h[detr] / h_c[detr] - 1.0))), None, "-",
                    "on the detrainment locus"))
    rows.append(Row("detrain_modes", "fraction of those steps labelled detrain",
                    float(np.mean(result.mode[detr] == "detrain")), 1.0, "-", ""))
    rows.append(Row("tan_arrest", "arrest (h = 0) at tan theta", float(tan_theta[k_a]), tpc,
                    "-", "tan_phi_c: h_c vanishes there"))
    table = KeyTable(f"Section 4 hysteresis loop, brittle bed with walls (Trento parameters; "
                     f"N = {res.cells}, dt = {res.dt:g} s)", tuple(rows))
    return HysteresisData(sc, result, tan_theta, h_e, h_c, table, quick)


def _segments(modes):
    """``(start, stop, mode)`` index runs of equal labels."""
    out, k = [], 0
    while k < len(modes):
        j = k
        while j + 1 < len(modes) and modes[j + 1] == modes[k]:
            j += 1
        out.append((k, j, str(modes[k])))
        k = j + 1
    return out


def bound_labels(data) -> np.ndarray:
    """Which basal condition is active at each saved state: ``entrain`` on the upper bound
    (``gamma_b = gamma_max(h)``), ``detrain`` on the lower one (``gamma_b = 0``), ``bypass``
    strictly between, ``rest`` without flow (relative tolerance 1e-6 of ``gamma_max``).

    Converged on a locus the solver's step labels alternate between ``entrain`` and ``bypass``
    (or ``detrain`` and ``bypass``) at round-off level; the active bound does not.
    """
    res, sc = data.result, data.scene
    labels = np.full(res.t.shape, "rest", dtype=object)
    for k, (t, h, gb) in enumerate(zip(res.t, res.h, res.basal_shear_rate)):
        if h <= 0.0:
            continue
        gmax = float(sc.gamma_max(h, t))
        if gb >= (1.0 - 1e-6) * gmax:
            labels[k] = "entrain"
        elif gb <= 1e-6 * gmax:
            labels[k] = "detrain"
        else:
            labels[k] = "bypass"
    return labels


def plot(data: HysteresisData, path: str | Path) -> Path:
    plt = pyplot()
    from matplotlib.lines import Line2D
    sc, res = data.scene, data.result
    tpe, tpc = sc.tan_phi_e, sc.tan_phi_c
    modes = bound_labels(data)
    mm = 1e3
    with plt.rc_context(STYLE):
        fig, (ax, bx) = plt.subplots(1, 2, figsize=(10.0, 4.4), constrained_layout=True,
                                     gridspec_kw={"width_ratios": [1.0, 1.15]})
        # (a) the diagram
        x = np.linspace(0.45, 0.92, 200)
        he = (x - tpe) * sc.W / sc.mu_w
        hc = (x - tpc) * sc.W / sc.mu_w
        ax.fill_between(x, mm * np.clip(he, 0, None), mm * np.clip(hc, 0, None),
                        where=hc > 0, color="0.92", lw=0)
        ax.plot(x[he >= 0], mm * he[he >= 0], "k--", lw=1.2)
        ax.plot(x[hc >= 0], mm * hc[hc >= 0], "k-", lw=1.2)
        ax.text(0.845, mm * (0.845 - tpe) * sc.W / sc.mu_w - 2.0,
                "entrainment locus $h_e$\n($\\dot\\gamma_b = \\dot\\gamma_{max}$)",
                fontsize=7.5, ha="left", va="top")
        ax.text(0.62, mm * (0.62 - tpc) * sc.W / sc.mu_w + 3.0,
                "detrainment locus $h_c$\n($\\dot\\gamma_b = 0$)", fontsize=7.5, ha="right",
                va="bottom")
        ax.text(0.76, 22.0, "stationary\nstates\n$h_e \\leq h \\leq h_c$", fontsize=7.5,
                ha="center", va="center", color="0.35")
        for k0, k1, m in _segments(modes):
            a, b = max(k0 - 1, 0), k1 + 1
            ax.plot(data.tan_theta[a:b], mm * res.h[a:b], "-", color=_MODE_COLOURS.get(m, "k"),
                    lw=2.4, solid_capstyle="butt")
        _arrows(ax, data, mm)
        ax.axvline(tpc, color="0.6", lw=0.7, ls=":")
        ax.axvline(tpe, color="0.6", lw=0.7, ls=":")
        ax.text(tpc, 1.0, r" $\tan\varphi_c$", transform=ax.get_xaxis_transform(), va="top",
                fontsize=7.5, color="0.3")
        ax.text(tpe, 1.0, r" $\tan\varphi_e$", transform=ax.get_xaxis_transform(), va="top",
                fontsize=7.5, color="0.3")
        ax.set_xlim(0.45, 0.92)
        ax.set_ylim(0.0, 62.0)
        ax.set_xlabel(r"channel inclination $\tan\theta$")
        ax.set_ylabel("flow thickness $h$ [mm]")
        labels = {"entrain": r"entraining, $\dot\gamma_b = \dot\gamma_{max}$",
                  "bypass": r"bypass, $0 < \dot\gamma_b < \dot\gamma_{max}$",
                  "detrain": r"detraining, $\dot\gamma_b = 0$", "rest": "at rest"}
        handles = [Line2D([], [], color=c, lw=2.4, label=labels[m])
                   for m, c in _MODE_COLOURS.items()]
        ax.legend(handles=handles, title="simulated path (active basal condition)",
                  loc="upper left", bbox_to_anchor=(0.0, 0.93), fontsize=7.5,
                  title_fontsize=7.5)
        panel_label(ax, "a")

        # (b) against time
        t = res.t
        for k0, k1, m in _segments(modes):
            bx.axvspan(t[max(k0 - 1, 0)], t[k1], color=_MODE_COLOURS.get(m, "w"), alpha=0.12,
                       lw=0)
        bx.plot(t, mm * np.where(data.h_c > 0, data.h_c, np.nan), "k-", lw=1.0,
                label="$h_c(\\theta(t))$")
        bx.plot(t, mm * np.where(data.h_e > 0, data.h_e, np.nan), "k--", lw=1.0,
                label="$h_e(\\theta(t))$")
        bx.plot(t, mm * res.h, "-", color="tab:purple", lw=2.0, label="simulated $h(t)$")
        bx.set_xlim(0.0, t[-1])
        bx.set_ylim(0.0, 62.0)
        bx.set_xlabel("time $t$ [s]")
        bx.set_ylabel("flow thickness $h$ [mm]")
        tx = bx.twinx()
        tx.spines["right"].set_visible(True)
        tx.plot(t, [sc.protocol.theta_deg(s) for s in t], "-", color="0.5", lw=0.9)
        tx.set_ylabel("inclination θ [deg] (grey)", color="0.4")
        tx.tick_params(axis="y", colors="0.4")
        tx.set_ylim(20.0, 45.0)
        bx.legend(loc="upper right", fontsize=7.5)
        bx.text(0.99, 0.02, "background: active basal condition (colours of panel a)",
                transform=bx.transAxes, ha="right", va="bottom", fontsize=7, color="0.35")
        panel_label(bx, "b")
        r = RESOLUTION[data.quick]
        fig.suptitle("Capart (2023) section 4, computed: hysteresis of a brittle bed between "
                     "walls (Trento parameters)\nθ raised 34° → 41.4° at 0.0185°/s, held "
                     f"{T_HOLD:g} s, lowered to 27° at the same rate; moving grid, "
                     f"N = {r.cells} cells, Δt = {r.dt:g} s", fontsize=8.5)
        return save(fig, path)


def _arrows(ax, data, mm):
    """Direction arrows on the three branches of the loop."""
    res = data.result
    t = res.t
    picks = [T_UP_START + 0.55 * T_UP, T_DOWN_START + 0.10 * T_DOWN,
             T_DOWN_START + 0.55 * T_DOWN]
    for tp in picks:
        k = int(np.argmin(np.abs(t - tp)))
        j = min(k + max(1, len(t) // 400), len(t) - 1)
        if res.h[k] <= 0.0:
            continue
        ax.annotate("", xy=(data.tan_theta[j], mm * res.h[j]),
                    xytext=(data.tan_theta[k], mm * res.h[k]),
                    arrowprops={"arrowstyle": "-|>", "color": "k", "lw": 1.0,
                                "mutation_scale": 12})
