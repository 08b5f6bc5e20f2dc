"""The regime map of a sweep: final thickness and mode over two swept parameters, with the loci.

:func:`plot_regime_map` draws, for a grid sweep over the inclination ``protocol.theta_deg``
and a second parameter (typically ``bed.tan_phi_e``) of a scene with walls:

(a) the final thickness ``h`` of every member as a colour map, the mode of its last step as a
    symbol, members that did not run (ill-posed) or failed as grey hatched cells, and the
    contours of the entrainment locus ``h_e = (tan theta - tan phi_e) W/mu_w`` (section 4,
    :func:`lcp_basal.analytic.loci`) at the colour bar's levels, with its zero line
    ``tan theta = tan phi_e`` (the onset of erosion from rest) dashed;
(b) ``h`` at the end against ``theta`` for each value of the second parameter, with that
    value's ``h_e(theta)`` (dashed, same colour) and the detrainment locus ``h_c(theta)``
    (black): a run long against ``t_c`` ends on ``h_e``; the band ``h_e <= h <= h_c`` holds every
    stationary state (the hysteresis of section 4).

A sweep over one parameter draws panel (b) only. The loci are computed from the scene recorded
in the dataset (``scene_json``) with each member's values; without walls they are infinite and
are not drawn.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

__all__ = ["plot_regime_map", "loci_of"]

#: marker of each final mode in panel (a)
_MARKERS = {"rest": ("o", "none"), "entrain": ("^", "black"), "bypass": ("s", "black"),
            "detrain": ("v", "black"), "floor": ("D", "black")}
_LABELS = {"protocol.theta_deg": r"$\theta$ (deg)", "bed.tan_phi_e": r"$\tan\phi_e$",
           "grains.tan_phi_c": r"$\tan\phi_c$", "walls.W": "$W$ (m)", "walls.mu_w": r"$\mu_w$",
           "grains.chi": r"$\chi$", "grains.D": "$D$ (m)", "floor.H": "$H$ (m)"}


def loci_of(doc: dict, values: dict, signed: bool = False) -> tuple[float, float]:
    """``(h_e, h_c)`` [m] of the scene document ``doc`` (TOML layout) with the swept
    ``values`` (TOML path -> value) applied; NaN where a locus does not exist (no walls, a
    scheduled inclination, or -- unless ``signed`` -- below its threshold, where the closed
    form is negative)."""
    from .analytic import loci
    from .sweep import _assign
    # copies of the tables a locus reads (a deep copy of the scene per point is slow)
    d = {k: (dict(v) if isinstance(v, dict) else v) for k, v in doc.items() if k != "run"}
    if "schedule" in d.get("protocol", {}):
        d["protocol"]["schedule"] = [dict(p) for p in d["protocol"]["schedule"]]
    d["run"] = {}
    for k, v in values.items():
        _assign(d, k, v, values)
    walls = d.get("walls")
    prot = d.get("protocol", {})
    if "theta_deg" in prot:
        theta = prot["theta_deg"]
    elif len(prot.get("schedule", ())) == 1:
        theta = prot["schedule"][0]["theta_deg"]
    else:
        theta = None
    if not walls or theta is None:
        return math.nan, math.nan
    tan_c = d["grains"]["tan_phi_c"]
    tan_e = d["bed"].get("tan_phi_e", tan_c) if d["bed"].get("kind") == "brittle" else tan_c
    if tan_e < tan_c:
        return math.nan, math.nan
    h_e, h_c = loci(math.tan(math.radians(theta)), tan_e, tan_c, walls["W"], walls["mu_w"])
    h_e, h_c = float(np.asarray(h_e)), float(np.asarray(h_c))
    if signed:
        return h_e, h_c
    return (h_e if h_e >= 0.0 else math.nan), (h_c if h_c >= 0.0 else math.nan)


def _label(key):
    return _LABELS.get(key, key)


def plot_regime_map(ds, path, *, x: str | None = None, y: str | None = None) -> Path:
    """Draw the regime map of the grid sweep ``ds`` (:func:`lcp_basal.sweep`) into ``path``.

    Parameters
    ----------
    ds : xarray.Dataset
        A grid sweep over one or two parameters (a zip sweep is refused).
    x, y : str, optional
        The parameters on the axes; default ``protocol.theta_deg`` (if swept) on x and the
        other one on y.

    Returns
    -------
    Path
        The PNG written.
    """
    from .errors import SettingError
    from .figures._common import STYLE, panel_label, pyplot, save
    dims = list(ds.status.dims)
    if "member" in dims or not 1 <= len(dims) <= 2:
        raise SettingError(f"a regime map needs a grid sweep over one or two parameters; this "
                           f"dataset has the dimensions {dims} (use --grid with one or two "
                           "--param)")
    if x is None:
        x = "protocol.theta_deg" if "protocol.theta_deg" in dims else dims[0]
    if y is None and len(dims) == 2:
        y = next(d for d in dims if d != x)
    doc = json.loads(ds.attrs["scene_json"])
    h = ds.h_final.values[ds.status.values == "complete"]
    unit = (1e3, "mm") if h.size and np.nanmax(h) < 1.0 else (1.0, "m")
    plt = pyplot()
    two = y is not None
    with plt.rc_context(STYLE):
        fig, axes = plt.subplots(1, 2 if two else 1,
                                 figsize=(7.4 if two else 3.8, 3.6 if two else 3.1),
                                 layout="constrained", squeeze=False)
        fig.get_layout_engine().set(wspace=0.12)
        axes = axes[0]
        if two:
            _map_panel(fig, axes[0], ds, doc, x, y, unit)
            panel_label(axes[0], "a")
        _lines_panel(axes[-1], ds, doc, x, y, unit)
        if two:
            panel_label(axes[1], "b")
        sep = " " if two else "\n"
        fig.suptitle(f"{ds.attrs.get('scene', '')}: regime map{sep}({ds.attrs.get('formulation')}/"
                     f"{ds.attrs.get('solver')}, t_end = {_t_end(ds, doc):g} s)", fontsize=9)
        return save(fig, path)


def _t_end(ds, doc):
    s = json.loads(ds.attrs.get("settings_json", "{}"))
    return s.get("t_end") or doc.get("run", {}).get("t_end", math.nan)


def _edges(v):
    v = np.asarray(v, dtype=float)
    if v.size == 1:
        return np.array([v[0] - 0.5, v[0] + 0.5])
    mid = 0.5 * (v[1:] + v[:-1])
    return np.concatenate([[2 * v[0] - mid[0]], mid, [2 * v[-1] - mid[-1]]])


def _map_panel(fig, ax, ds, doc, x, y, unit):
    scale, name = unit
    from matplotlib.colors import Normalize
    from matplotlib.ticker import MaxNLocator
    h = ds.h_final.transpose(y, x)
    ok = ds.status.transpose(y, x).values == "complete"
    xs, ys = np.asarray(ds[x].values, float), np.asarray(ds[y].values, float)
    hm = np.where(ok, h.values, np.nan) * scale
    vmax = np.nanmax(hm) if np.any(np.isfinite(hm)) else 1.0
    levels = MaxNLocator(6).tick_values(0.0, vmax)
    norm = Normalize(0.0, levels[-1])
    mesh = ax.pcolormesh(_edges(xs), _edges(ys), np.ma.masked_invalid(hm), cmap="viridis",
                         norm=norm, shading="flat")
    bad = np.ma.masked_where(ok, np.ones_like(hm))
    if np.any(~ok):
        ax.pcolor(_edges(xs), _edges(ys), bad, hatch="///", cmap="Greys", vmin=0, vmax=4,
                  edgecolor="0.6", linewidth=0.0)
    cb = fig.colorbar(mesh, ax=ax, ticks=levels, pad=0.02)
    cb.set_label(f"final $h$ ({name})")
    # the entrainment locus at the colour levels: where the colours should sit at steady state
    fx = np.linspace(_edges(xs)[0], _edges(xs)[-1], 81)
    fy = np.linspace(_edges(ys)[0], _edges(ys)[-1], 81)
    he = np.array([[loci_of(doc, {x: float(a), y: float(b)}, signed=True)[0] for a in fx]
                   for b in fy]) * scale
    # no contours over members that did not run: mask by the nearest member
    near = ok[np.abs(fy[:, None] - ys[None, :]).argmin(axis=1)][:, np.abs(
        fx[:, None] - xs[None, :]).argmin(axis=1)]
    he = np.where(near, he, np.nan)
    if np.any(np.isfinite(he)):
        cs = ax.contour(fx, fy, np.maximum(he, 0.0), levels=levels[1:-1] if
                        len(levels) > 2 else levels, colors="white", linewidths=0.7)
        ax.clabel(cs, fmt="%g", fontsize=6.5, inline_spacing=2)
        # h_e = 0: tan theta = tan phi_e, the onset of erosion from rest
        ax.contour(fx, fy, he, levels=[0.0], colors="white", linestyles="--",
                   linewidths=1.0)
    modes = ds.final_mode.transpose(y, x).values
    seen = []
    for j, b in enumerate(ys):
        for i, a in enumerate(xs):
            m = str(modes[j, i])
            if not ok[j, i] or m not in _MARKERS:
                continue
            mk, face = _MARKERS[m]
            ax.plot(a, b, mk, ms=4.2, mec="white", mew=0.7, mfc=face, zorder=4)
            seen.append(m)
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    handles = [Line2D([], [], ls="none", marker=_MARKERS[m][0], ms=4.2, mec="0.3", mew=0.7,
                      mfc=_MARKERS[m][1], label=f"ends {m}") for m in _MARKERS if m in seen]
    if np.any(~ok):
        handles.append(Patch(facecolor="0.85", edgecolor="0.6", hatch="///",
                             label="ill-posed / failed"))
    handles += [Line2D([], [], color="0.3", lw=0.7, label=f"$h_e$ contours ({name})"),
                Line2D([], [], color="0.3", lw=1.0, ls="--",
                       label=r"$\tan\theta = \tan\phi_e$")]
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=3,
              fontsize=6.8, handlelength=1.6, columnspacing=1.2)
    ax.set_xlabel(_label(x))
    ax.set_ylabel(_label(y))
    ax.set_xlim(_edges(xs)[0], _edges(xs)[-1])
    ax.set_ylim(_edges(ys)[0], _edges(ys)[-1])


def _lines_panel(ax, ds, doc, x, y, unit):
    scale, name = unit
    from matplotlib import colormaps
    from matplotlib.lines import Line2D
    xs = np.asarray(ds[x].values, float)
    fx = np.linspace(xs.min(), xs.max(), 200)
    groups = [None] if y is None else list(ds[y].values)
    cmap = colormaps["plasma"]
    # h_c does not depend on the bed: one black line then; else one per value, in its colour
    shared_hc = y is None or y.startswith("bed.")
    hc_drawn = he_drawn = False
    for n, b in enumerate(groups):
        sel = ds if b is None else ds.sel({y: b})
        ok = sel.status.values == "complete"
        if not np.any(ok):
            continue
        colour = "tab:blue" if b is None else cmap(0.08 + 0.8 * n / max(len(groups) - 1, 1))
        ax.plot(xs[ok], sel.h_final.values[ok] * scale, "o", color=colour, ms=3.6, mec="none",
                zorder=3)
        vals = [{x: float(a)} if b is None else {x: float(a), y: float(b)} for a in fx]
        lo = np.array([loci_of(doc, v) for v in vals]) * scale
        if np.any(np.isfinite(lo[:, 0])):
            he_drawn = True
            ax.plot(fx, lo[:, 0], "--", color=colour, lw=0.9)
            if b is not None:
                ax.annotate(f"{b:g}", (fx[-1], lo[-1, 0]), xytext=(3, 0),
                            textcoords="offset points", va="center", fontsize=6.5,
                            color=colour)
        if np.any(np.isfinite(lo[:, 1])) and not (shared_hc and hc_drawn):
            ax.plot(fx, lo[:, 1], "-", color="black" if shared_hc else colour, lw=1.1)
            hc_drawn = True
    handles = [Line2D([], [], ls="none", marker="o", ms=3.6, mec="none", color="0.3",
                      label="final $h$ (sweep)")]
    if he_drawn:
        handles.append(Line2D([], [], ls="--", lw=0.9, color="0.3",
                              label=r"$h_e(\theta)$" + (f", labelled by {_label(y)}" if y
                                                         else "")))
    if hc_drawn:
        handles.append(Line2D([], [], ls="-", lw=1.1, color="black", label=r"$h_c(\theta)$"))
    ax.legend(handles=handles, loc="upper left", fontsize=6.8)
    ax.set_xlabel(_label(x))
    ax.set_ylabel(f"final $h$ ({name})")
    ax.set_ylim(bottom=0.0)
    ax.set_xlim(xs.min() - 0.02 * np.ptp(xs), xs.max() + 0.09 * max(np.ptp(xs), 1e-9))
