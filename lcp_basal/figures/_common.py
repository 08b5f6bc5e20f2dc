"""Shared plumbing of the figure modules: resolutions, cached runs, style, output records."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from lcp_basal.figures.table import KeyTable

__all__ = ["Resolution", "FigureOutput", "run", "pyplot", "save", "depth_value",
           "onset_time", "panel_label"]


@dataclass(frozen=True)
class Resolution:
    """Time step [s] and cells across the layer of one simulation."""

    dt: float
    cells: int


@dataclass(frozen=True)
class FigureOutput:
    """What a figure module's ``make`` returns: the PNG, the table and its two files."""

    name: str
    png: Path
    csv: Path
    md: Path
    table: KeyTable


@lru_cache(maxsize=32)
def run(scene, t_end: float, dt: float, cells: int, save_times: tuple = ()):
    """:func:`lcp_basal.simulate` with the default plugins, cached on its arguments.

    Figures 3 and 4 use the same runs, and the tests, notebooks and ``lcp-basal figures`` call
    the figure modules repeatedly in one process; the cache keeps each run to one computation.
    The returned :class:`~lcp_basal.result.Result` is frozen, so sharing it is safe.
    """
    from lcp_basal import simulate
    return simulate(scene, t_end=t_end, dt=dt, cells=cells, save_times=save_times,
                    progress=False)


def pyplot():
    """matplotlib.pyplot on the Agg backend (see :mod:`lcp_basal.plotting`)."""
    from lcp_basal.plotting import _pyplot
    return _pyplot()


#: rc settings of every figure: print-sized fonts, thin axes, no top/right spines.
STYLE = {
    "font.size": 9.0,
    "axes.labelsize": 9.0,
    "axes.titlesize": 9.5,
    "legend.fontsize": 7.5,
    "xtick.labelsize": 8.0,
    "ytick.labelsize": 8.0,
    "axes.linewidth": 0.8,
    "lines.linewidth": 1.3,
    "lines.markersize": 3.5,
    "legend.frameon": False,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "savefig.dpi": 200,
    "figure.dpi": 100,
}


def save(fig, path: str | Path) -> Path:
    """Save ``fig`` as a PNG and close it."""
    plt = pyplot()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=STYLE["savefig.dpi"])
    plt.close(fig)
    return path


def panel_label(ax, letter: str, inside: bool = False):
    """The paper's ``(a)``, ``(b)`` ... label at the top-left corner of a panel."""
    if inside:
        ax.text(0.03, 0.97, f"({letter})", transform=ax.transAxes, ha="left", va="top",
                fontsize=10, fontweight="bold")
    else:
        ax.set_title(f"({letter})", loc="left", fontsize=10, fontweight="bold")


def depth_value(profile, y: float) -> float:
    """Velocity of a saved profile at depth ``y`` [m]: interpolated inside, 0 in the bed."""
    if profile.h <= 0.0 or y > profile.h:
        return 0.0
    return float(np.interp(y, profile.y, profile.u))


def onset_time(t, x, k: int) -> float:
    """When the smooth series ``x`` reaches 0 in the step ending at ``t[k]`` [s].

    ``k`` is the first sample of the new regime (e.g. the first ``detrain`` step, where the
    basal shear rate has reached 0, or the first ``rest`` state, where the surface velocity has).
    The line through the last two samples before it is extrapolated to 0 and the result clipped
    to the step ``[t[k-1], t[k]]``; this is second order where ``x`` is smooth, instead of the
    ``dt`` uncertainty of reading the mode label.
    """
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    if k < 2:
        return float(t[max(k, 0)])
    t1, t2, x1, x2 = t[k - 2], t[k - 1], x[k - 2], x[k - 1]
    if not x1 > x2 > 0.0:
        return float(t[k - 1])
    return float(min(max(t2 + x2 * (t2 - t1) / (x1 - x2), t[k - 1]), t[k]))
