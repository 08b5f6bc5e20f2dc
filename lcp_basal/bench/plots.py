"""The benchmark's figures: work-precision diagrams, performance profiles, scaling.

Colours name the solver, markers the formulation, in every figure; the ``regularized``
baseline is black stars. PNGs at 100 dpi.
"""

from __future__ import annotations

import math
from pathlib import Path

__all__ = ["work_precision_figure", "profiles_figure", "scaling_figure", "style"]

_SOLVER_COLORS = {"enumeration": "tab:blue", "lemke": "tab:orange", "casadi_newton": "tab:green",
                  "osqp": "tab:red", "cvxpy": "tab:purple", "solve_ivp": "black"}
_FORM_MARKERS = {"moving_grid": "o", "moving_grid_linear": "s", "fixed_grid": "D",
                 "regularized": "*"}
_DPI = 100
#: Pairs whose path points are labelled with N (every path has the same (N, dt) sequence).
_ANNOTATED = ("moving_grid/enumeration", "regularized/solve_ivp")


def _log_axes(ax):
    from matplotlib.ticker import NullFormatter
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.yaxis.set_minor_formatter(NullFormatter())
    ax.grid(True, which="major", alpha=0.4)
    ax.grid(True, which="minor", alpha=0.1)


def style(pair: str) -> dict:
    """Matplotlib keyword arguments of a ``formulation/solver`` pair."""
    f, s = pair.split("/")
    return {"color": _SOLVER_COLORS.get(s, "tab:gray"), "marker": _FORM_MARKERS.get(f, "x"),
            "markersize": 9 if f == "regularized" else 6}


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _positive(v):
    return max(v, 1e-16) if math.isfinite(v) else math.nan


def work_precision_figure(records, case, reference: dict, path: Path) -> Path:
    """Error versus CPU time for one case: the default-settings refinement paths (left) and the
    accuracy levels at fixed ``(N, dt)`` (right)."""
    plt = _plt()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12.5, 5.2), sharey=True,
                                   gridspec_kw={"width_ratios": [1.35, 1]})
    recs = [r for r in records if r.case == case.key]
    pairs = sorted({r.pair for r in recs if r.sweep in ("path", "level")})
    failed = []
    for pair in pairs:
        st = style(pair)
        line = sorted((r for r in recs if r.pair == pair and r.sweep == "path"),
                      key=lambda r: r.N)
        good = [r for r in line if r.ok]
        if good:
            ax1.plot([r.cpu_time for r in good], [_positive(r.error) for r in good], "-",
                     label=pair, **st)
            if pair in _ANNOTATED:
                for r in good:
                    ax1.annotate(f"N={r.N}", (r.cpu_time, _positive(r.error)), fontsize=6.5,
                                 color=st["color"], xytext=(4, 3), textcoords="offset points")
        if any(not r.ok for r in line):
            failed.append(pair)
        lev = [r for r in recs if r.pair == pair and r.sweep == "level" and r.ok]
        order = {"low": 0, "mid": 1, "high": 2}
        lev.sort(key=lambda r: order.get(r.settings, 3))
        if lev:
            ax2.plot([r.cpu_time for r in lev], [_positive(r.error) for r in lev], ":",
                     **st)
            for r in lev:
                ax2.annotate(r.settings[0].upper(), (r.cpu_time, _positive(r.error)),
                             fontsize=7, color=st["color"], xytext=(4, -3),
                             textcoords="offset points")
    unc = max(reference.get("uncertainty", {}).values(), default=0.0)
    vals = reference.get("values", {})
    rel_unc = max((u / abs(vals[k]) for k, u in reference.get("uncertainty", {}).items()
                   if vals.get(k)), default=0.0) if unc > 0 else 0.0
    for ax in (ax1, ax2):
        _log_axes(ax)
        ax.set_xlabel("CPU time of the run [s]")
        if rel_unc > 0:
            ax.axhline(rel_unc, color="gray", ls="--", lw=1)
    if rel_unc > 0:
        ax1.text(0.01, rel_unc, " reference uncertainty", transform=ax1.get_yaxis_transform(),
                 fontsize=7, color="gray", va="bottom")
    ax1.set_ylabel("relative error [-]")
    ax1.set_title("default settings, (N, dt) refined together:\n(50, 2 dt0), (100, dt0), "
                  f"(200, dt0/2), ... with dt0 = {case.dt0:g} s", fontsize=9)
    N_lev = sorted({r.N for r in recs if r.sweep == "level"})
    dt_lev = sorted({r.dt for r in recs if r.sweep == "level"})
    ax2.set_title(f"accuracy levels L/M/H = 1e-3/1e-6/1e-9\nat N = "
                  f"{','.join(map(str, N_lev))}, dt = {','.join(f'{d:g}' for d in dt_lev)} s",
                  fontsize=9)
    fig.suptitle(case.heading, fontsize=11)
    handles, labels = ax1.get_legend_handles_labels()
    labels = [lab + (" *" if lab in failed else "") for lab in labels]
    fig.tight_layout(rect=(0, 0, 0.79, 0.95))
    fig.legend(handles, labels, loc="center left", bbox_to_anchor=(0.795, 0.5), fontsize=7.5,
               frameon=False, title="* a finer run failed or was capped" if failed else None,
               title_fontsize=7)
    fig.savefig(path, dpi=_DPI)
    plt.close(fig)
    return Path(path)


def profiles_figure(curves: dict, taus, path: Path) -> Path:
    """Dolan--More profiles, one panel per accuracy level: ``curves[level][pair]`` is the
    fraction of steps solved within ``tau`` of the fastest pair."""
    plt = _plt()
    levels = [k for k in ("low", "mid", "high") if k in curves]
    fig, axes = plt.subplots(1, len(levels), figsize=(4.3 * len(levels) + 2.2, 4.2),
                             sharey=True, squeeze=False)
    handles = {}
    for ax, name in zip(axes[0], levels):
        for pair, frac in sorted(curves[name].items()):
            st = style(pair)
            (h,) = ax.step(taus, frac, where="post", color=st["color"], lw=1.4,
                           ls="-" if pair.startswith("moving_grid/") else
                           "--" if pair.startswith("moving_grid_linear") else ":")
            handles[pair] = h
        ax.set_xscale("log")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(True, alpha=0.3)
        tol = {"low": "1e-3", "mid": "1e-6", "high": "1e-9"}[name]
        ax.set_title(f"{name} accuracy (residual <= {tol})", fontsize=9)
        ax.set_xlabel("tau: solver time / fastest solver time on the step [-]")
    axes[0][0].set_ylabel("fraction of steps solved within tau [-]")
    fig.tight_layout(rect=(0, 0, 0.76, 1))
    fig.legend(list(handles.values()), list(handles), loc="center left",
               bbox_to_anchor=(0.765, 0.5), fontsize=7.5, frameon=False,
               title="solid: moving_grid, dashed: moving_grid_linear,\ndotted: fixed_grid",
               title_fontsize=7)
    fig.savefig(path, dpi=_DPI)
    plt.close(fig)
    return Path(path)


def scaling_figure(records, floors: dict, slopes: dict, path: Path) -> Path:
    """Per-step cost versus ``N``: seconds (left, with the gtsv floor) and multiples of the
    floor (right)."""
    plt = _plt()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(13, 5.2))
    pairs = sorted({r.pair for r in records})
    for pair in pairs:
        rs = sorted((r for r in records if r.pair == pair and r.ok and
                     math.isfinite(r.step_time_median)), key=lambda r: r.N)
        if not rs:
            continue
        st = style(pair)
        N = [r.N for r in rs]
        s = slopes.get(pair, math.nan)
        lab = pair + (f"  (slope {s:.2f})" if math.isfinite(s) else "")
        ax1.plot(N, [r.step_time_median for r in rs], "-", label=lab, **st)
        ax2.plot(N, [r.cost_ratio for r in rs], "-", **st)
    Nf = sorted(floors)
    ax1.plot(Nf, [floors[n] for n in Nf], "k--", lw=2,
             label=f"gtsv floor  (slope {slopes.get('floor', math.nan):.2f})")
    ax2.axhline(1.0, color="k", ls="--", lw=2)
    for ax in (ax1, ax2):
        _log_axes(ax)
        ax.set_xlabel("cells N [-]")
    ax1.set_ylabel("wall time per step (median) [s]")
    ax2.set_ylabel("cost per step / gtsv floor of the same N [-]")
    ax1.set_title("per-step cost (columbia-decelerating)", fontsize=9)
    ax2.set_title("the same as multiples of one tridiagonal solve", fontsize=9)
    fig.tight_layout(rect=(0, 0, 0.76, 1))
    fig.legend(*ax1.get_legend_handles_labels(), loc="center left", bbox_to_anchor=(0.765, 0.5),
               fontsize=7.5, frameon=False, title="slopes fitted over N >= 1000",
               title_fontsize=7)
    fig.savefig(path, dpi=_DPI)
    plt.close(fig)
    return Path(path)
