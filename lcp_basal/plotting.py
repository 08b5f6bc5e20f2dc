"""Figures of a :class:`~lcp_basal.result.Result` (matplotlib, Agg backend, PNG files).

The plots are bounded whatever the run's length: the series are drawn from at most
:data:`MAX_POINTS` evenly spaced instants (read from the file without loading the whole run; a
mode that lasts less than the spacing may not be shaded) and at most :data:`MAX_PROFILES`
profiles, evenly chosen among the saved ones (the data keep all of them).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["plot_result", "plot_step_size", "MAX_POINTS", "MAX_PROFILES"]

#: Instants drawn per series (a 10^6-step run is decimated; a line plot shows no more anyway).
MAX_POINTS = 20_000
#: Profiles drawn in ``profiles.png`` (5 000 profiles took 18 s and showed a solid block).
MAX_PROFILES = 40

_MODE_COLOURS = {"rest": "0.6", "bypass": "tab:green", "entrain": "tab:red",
                 "detrain": "tab:blue", "floor": "k"}


def _pyplot():
    import matplotlib
    if matplotlib.get_backend().lower() not in ("agg", "module://matplotlib_inline.backend_inline"):
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def plot_result(result, out: str | Path, *, max_points: int = MAX_POINTS,
                max_profiles: int = MAX_PROFILES) -> dict:
    """Write ``thickness.png``, ``surface_velocity.png`` and ``profiles.png`` into ``out``.

    Parameters
    ----------
    result : Result
    out : path
        An existing directory.
    max_points : int
        Instants drawn per series (evenly spaced, the last one included).
    max_profiles : int
        Profiles drawn (evenly chosen among the saved profiles with h > 0).

    Returns
    -------
    dict
        The mapping of figure names to paths.
    """
    from .result import _mean_velocity
    plt = _pyplot()
    out = Path(out)
    scene = result.scene
    title = f"{scene.name} — {result.formulation} / {result.solver}"
    paths = {}
    s = result.sample(("t", "h", "surface_velocity", "discharge", "mode"), max_points)
    t = s["t"]

    fig, ax = plt.subplots(figsize=(6.4, 4.0), constrained_layout=True)
    ax.plot(t, s["h"], "k-", lw=1.5, label="h(t)")
    loc = _shade_modes(ax, t, s["mode"])
    if scene.H is not None:
        ax.axhline(scene.H, color="0.4", ls=":", lw=1, label=f"floor H = {scene.H:g} m")
    ax.set_xlabel("time t [s]")
    ax.set_ylabel("flow thickness h [m]")
    ax.set_title(title, fontsize=9)
    ax.set_xlim(t[0], t[-1])
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=8, loc=loc)
    paths["thickness"] = out / "thickness.png"
    fig.savefig(paths["thickness"], dpi=130)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6.4, 4.0), constrained_layout=True)
    ax.plot(t, s["surface_velocity"], "k-", lw=1.5, label="surface velocity ũ(t)")
    ax.plot(t, _mean_velocity(s["discharge"], s["h"]), "k--", lw=1,
            label="mean velocity U = q/h")
    loc = _shade_modes(ax, t, s["mode"])
    ax.set_xlabel("time t [s]")
    ax.set_ylabel("velocity [m/s]")
    ax.set_title(title, fontsize=9)
    ax.set_xlim(t[0], t[-1])
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=8, loc=loc)
    paths["surface_velocity"] = out / "surface_velocity.png"
    fig.savefig(paths["surface_velocity"], dpi=130)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(4.8, 5.2), constrained_layout=True)
    saved = result.profiles
    flowing = np.flatnonzero(saved.h > 0)
    pick = _evenly(flowing, max_profiles)
    profiles = saved.take(pick)
    cmap = plt.get_cmap("viridis")
    tmax = float(saved.t.max()) if len(saved) else 1.0
    tmax = tmax or 1.0
    legend = len(profiles) <= 10
    for p in profiles:
        ax.plot(p.u, p.y, "-", color=cmap(p.t / tmax), lw=1.3,
                label=f"t = {p.t:.3g} s" if legend else None)
    depth = float(saved.h[flowing].max()) if flowing.size else 1.0
    if scene.H is not None:
        depth = max(depth, scene.H)
        ax.axhline(scene.H, color="0.4", ls=":", lw=1)
    ax.set_ylim(depth * 1.05, 0.0)  # depth y grows downwards, as in the paper
    ax.set_xlim(left=0)
    ax.set_xlabel("velocity u [m/s]")
    ax.set_ylabel("depth below the free surface y [m]")
    shown = f" ({len(profiles)} of {flowing.size} shown)" if len(profiles) < flowing.size else ""
    ax.set_title(f"{scene.name}: velocity profiles{shown}", fontsize=9)
    if profiles and legend:
        ax.legend(fontsize=7, loc="lower right")
    elif profiles:
        from matplotlib.cm import ScalarMappable
        from matplotlib.colors import Normalize
        fig.colorbar(ScalarMappable(Normalize(0.0, tmax), cmap), ax=ax, label="time t [s]")
    paths["profiles"] = out / "profiles.png"
    fig.savefig(paths["profiles"], dpi=130)
    plt.close(fig)
    if result.adaptive:
        paths["step_size"] = plot_step_size(result, out / "step_size.png",
                                            max_points=max_points)
    return paths


def plot_step_size(result, path: str | Path, *, max_points: int = MAX_POINTS) -> Path:
    """The step-size history of an adaptive run, ``dt`` against the time the step ends (both
    logarithmic: a start from rest spans decades), with the run's events marked."""
    plt = _pyplot()
    t = np.asarray(result.t)
    dt = np.diff(t)
    te = t[1:]
    keep = _evenly(np.arange(te.size), max_points)
    fig, ax = plt.subplots(figsize=(6.4, 4.0), constrained_layout=True)
    ax.loglog(te[keep], dt[keep], "k.-", lw=0.8, ms=2.5, label="step size Δt")
    colours = {"start": "tab:green", "switch": "tab:red", "inclination": "tab:purple"}
    seen = set()
    for ev in result.events:
        x = ev.t if ev.t > 0.0 else (te[0] if te.size else 1.0)
        label = None if ev.kind in seen else f"event: {ev.kind}"
        seen.add(ev.kind)
        ax.axvline(x, color=colours.get(ev.kind, "0.4"), ls="--", lw=1, label=label)
        if ev.kind != "inclination":
            ax.annotate(f"{ev.before}→{ev.after}", (x, 0.97), xycoords=("data", "axes fraction"),
                        rotation=90, va="top", ha="right", fontsize=7)
    # the steps are split to land on the save times: mark them, so that the dips read
    saves = [p for p in np.asarray(result.profiles.t) if p > 0.0]
    if saves:
        ax.plot(saves, np.full(len(saves), 0.02), "|", color="tab:blue", ms=6,
                transform=ax.get_xaxis_transform(), label="save time (landed on)")
    rtol = result.settings.get("rtol")
    ax.set_xlabel("time t [s] (end of the step)")
    ax.set_ylabel("step size Δt [s]")
    ax.set_title(f"{result.scene.name} — {result.formulation} / {result.solver}: adaptive steps, "
                 f"rtol = {rtol:g}, {dt.size} steps", fontsize=9)
    # upper left: the step sizes grow from the lower left to the upper right
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(0.06, 0.99))
    path = Path(path)
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def _evenly(indices, m: int) -> np.ndarray:
    """At most ``m`` of ``indices``, evenly spread, the first and last included."""
    indices = np.asarray(indices)
    if indices.size <= m:
        return indices
    return indices[np.unique(np.round(np.linspace(0, indices.size - 1, m)).astype(int))]


def _shade_modes(ax, t, modes):
    """Colour the background by step mode; step ``k`` covers ``[t[k-1], t[k]]``.

    One collection of rectangles per mode (not one patch per run of steps: a run that switches
    mode every few steps has thousands of runs). Returns the legend location: ``"best"`` tests
    every rectangle, so with many of them it is a fixed corner.
    """
    from matplotlib.collections import PolyCollection
    t, modes = np.asarray(t), np.asarray(modes)
    if t.size < 2:
        return "best"
    m = modes[1:]
    # runs of equal modes over the steps 1..n: [start, end) in step indices
    cut = np.flatnonzero(m[1:] != m[:-1]) + 1
    starts = np.concatenate(([0], cut))
    ends = np.concatenate((cut, [m.size]))
    order = []
    for mode in m[starts]:  # modes in order of first appearance, for the legend
        if mode not in order:
            order.append(mode)
    for mode in order:
        sel = m[starts] == mode
        x0, x1 = t[starts[sel]], t[ends[sel]]
        verts = np.stack([np.column_stack((x0, np.zeros_like(x0))),
                          np.column_stack((x0, np.ones_like(x0))),
                          np.column_stack((x1, np.ones_like(x1))),
                          np.column_stack((x1, np.zeros_like(x1)))], axis=1)
        ax.add_collection(PolyCollection(verts, transform=ax.get_xaxis_transform(),
                                         facecolors=_MODE_COLOURS.get(str(mode), "w"),
                                         alpha=0.10, linewidths=0, label=f"mode: {mode}"),
                          autolim=False)
    return "best" if starts.size <= 100 else "upper left"
