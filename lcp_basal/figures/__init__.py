"""Reproductions of the model panels of Capart (2023): figures 2, 3(d-f), 4 and the section 4 loop.

Each figure is one module with ``NAME``, ``compute(quick)`` (simulations, analytic solutions
and a :class:`~lcp_basal.figures.table.KeyTable` of key numbers) and ``plot(data, path)``;
:func:`make` does both, writing ``<NAME>.png``, ``<NAME>.csv`` and ``<NAME>.md`` into ``out``. ``quick=True`` uses coarse steps and grids, for tests and CI; the default is the
resolution of the published figures.

========================  ====================================================================
name                      panels
========================  ====================================================================
``fig2``                  figure 2(a-f): Parez starting (fragile, brittle) and stopping
                          transients, analytic lines and numerical dots
``fig3``                  figure 3(d-f): model profiles every 120 ms coloured by t/t_c
``fig4``                  figure 4(a-d): normalised u_s, q, h, gamma_max against t/t_c
``fig4_short_time``       log-log companion of figure 4: the brittle short-time power laws
``hysteresis``            section 4: h against tan(theta) on a slow ramp up and down
========================  ====================================================================

>>> from lcp_basal import figures
>>> outputs = figures.make_all("figures-out", quick=True)        # doctest: +SKIP
>>> print(outputs["fig2"].table)                                 # doctest: +SKIP

The figure modules import matplotlib only when drawing; ``import lcp_basal`` does not import
this package.
"""

from __future__ import annotations

import importlib
import os
import sys
from pathlib import Path

from lcp_basal.figures.table import KeyTable, Row

__all__ = ["FIGURES", "make", "make_all", "notebook_args", "KeyTable", "Row",
           "QUICK_ENV", "OUT_ENV", "DEFAULT_OUT"]

#: figure name -> module (imported on first use)
FIGURES = {
    "fig2": "lcp_basal.figures.fig2",
    "fig3": "lcp_basal.figures.fig3",
    "fig4": "lcp_basal.figures.fig4",
    "fig4_short_time": "lcp_basal.figures.short_time",
    "hysteresis": "lcp_basal.figures.hysteresis",
}

#: environment variable that switches notebooks to quick mode (any value but "", "0")
QUICK_ENV = "LCP_BASAL_QUICK"
#: environment variable naming the notebooks' output directory
OUT_ENV = "LCP_BASAL_FIGURES_OUT"
DEFAULT_OUT = "lcp-basal-figures"


def module(name: str):
    """The module of figure ``name`` (a key of :data:`FIGURES`)."""
    try:
        return importlib.import_module(FIGURES[name])
    except KeyError:
        raise KeyError(f"unknown figure {name!r}; the figures are {sorted(FIGURES)}") from None


def make(name: str, out: str | Path = DEFAULT_OUT, quick: bool = False):
    """Compute, draw and write one figure (``<NAME>.png``, ``.csv``, ``.md`` into ``out``).

    Returns its :class:`~lcp_basal.figures._common.FigureOutput`.
    """
    from lcp_basal.figures._common import FigureOutput
    mod = module(name)
    out = Path(out)
    data = mod.compute(quick)
    png = mod.plot(data, out / f"{mod.NAME}.png")
    csv_path, md = data.table.write(out / mod.NAME)
    return FigureOutput(mod.NAME, png, csv_path, md, data.table)


def make_all(out: str | Path = DEFAULT_OUT, quick: bool = False, names=None) -> dict:
    """Write every figure (or those in ``names``) into ``out``; returns name -> output."""
    names = list(FIGURES) if names is None else list(names)
    return {name: make(name, out, quick) for name in names}


def notebook_args(argv=None) -> tuple[bool, Path]:
    """``(quick, out)`` for a notebook script.

    ``quick`` is set by ``--quick`` on the command line or by the environment variable
    :data:`QUICK_ENV`; ``out`` by ``--out DIR``, else :data:`OUT_ENV`, else
    :data:`DEFAULT_OUT`. Unknown arguments (a Jupyter kernel's) are ignored.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    quick = "--quick" in argv or os.environ.get(QUICK_ENV, "") not in ("", "0")
    out = os.environ.get(OUT_ENV) or DEFAULT_OUT
    for k, a in enumerate(argv):
        if a == "--out" and k + 1 < len(argv):
            out = argv[k + 1]
        elif a.startswith("--out="):
            out = a.split("=", 1)[1]
    return quick, Path(out)
