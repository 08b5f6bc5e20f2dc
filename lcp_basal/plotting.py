"""Figures of a :class:`~lcp_basal.result.Result` (matplotlib, Agg backend, PNG files)."""

from __future__ import annotations

from pathlib import Path

__all__ = ["plot_result"]

_MODE_COLOURS = {"rest": "0.6", "bypass": "tab:green", "entrain": "tab:red",
                 "detrain": "tab:blue", "floor": "k"}


def _pyplot():
    import matplotlib
    if matplotlib.get_backend().lower() not in ("agg", "module://matplotlib_inline.backend_inline"):
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def plot_result(result, out: str | Path) -> dict:
    """Write ``thickness.png``, ``surface_velocity.png`` and ``profiles.png`` into ``out``.

    Returns the mapping of figure names to paths.
    """
    plt = _pyplot()
    out = Path(out)
    scene = result.scene
    title = f"{scene.name} — {result.formulation} / {result.solver}"
    paths = {}

    fig, ax = plt.subplots(figsize=(6.4, 4.0), constrained_layout=True)
    ax.plot(result.t, result.h, "k-", lw=1.5, label="h(t)")
    _shade_modes(ax, result)
    if scene.H is not None:
        ax.axhline(scene.H, color="0.4", ls=":", lw=1, label=f"floor H = {scene.H:g} m")
    ax.set_xlabel("time t [s]")
    ax.set_ylabel("flow thickness h [m]")
    ax.set_title(title, fontsize=9)
    ax.set_xlim(result.t[0], result.t[-1])
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=8, loc="best")
    paths["thickness"] = out / "thickness.png"
    fig.savefig(paths["thickness"], dpi=130)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6.4, 4.0), constrained_layout=True)
    ax.plot(result.t, result.surface_velocity, "k-", lw=1.5, label="surface velocity ũ(t)")
    ax.plot(result.t, result.mean_velocity, "k--", lw=1, label="mean velocity U = q/h")
    _shade_modes(ax, result)
    ax.set_xlabel("time t [s]")
    ax.set_ylabel("velocity [m/s]")
    ax.set_title(title, fontsize=9)
    ax.set_xlim(result.t[0], result.t[-1])
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=8, loc="best")
    paths["surface_velocity"] = out / "surface_velocity.png"
    fig.savefig(paths["surface_velocity"], dpi=130)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(4.8, 5.2), constrained_layout=True)
    profiles = [p for p in result.profiles if p.h > 0]
    cmap = plt.get_cmap("viridis")
    tmax = max((p.t for p in result.profiles), default=1.0) or 1.0
    for p in profiles:
        ax.plot(p.u, p.y, "-", color=cmap(p.t / tmax), lw=1.3, label=f"t = {p.t:.3g} s")
    depth = max([p.h for p in profiles], default=1.0)
    if scene.H is not None:
        depth = max(depth, scene.H)
        ax.axhline(scene.H, color="0.4", ls=":", lw=1)
    ax.set_ylim(depth * 1.05, 0.0)  # depth y grows downwards, as in the paper
    ax.set_xlim(left=0)
    ax.set_xlabel("velocity u [m/s]")
    ax.set_ylabel("depth below the free surface y [m]")
    ax.set_title(f"{scene.name}: velocity profiles", fontsize=9)
    if profiles:
        ax.legend(fontsize=7, loc="lower right", ncol=1 if len(profiles) <= 10 else 2)
    paths["profiles"] = out / "profiles.png"
    fig.savefig(paths["profiles"], dpi=130)
    plt.close(fig)
    return paths


def _shade_modes(ax, result):
    """Colour the background by step mode; step ``k`` covers ``[t[k-1], t[k]]``."""
    t, modes = result.t, result.mode
    seen = set()
    k = 1
    while k < len(t):
        j = k
        while j + 1 < len(t) and modes[j + 1] == modes[k]:
            j += 1
        m = str(modes[k])
        ax.axvspan(t[k - 1], t[j], color=_MODE_COLOURS.get(m, "w"), alpha=0.10, lw=0,
                   label=None if m in seen else f"mode: {m}")
        seen.add(m)
        k = j + 1
