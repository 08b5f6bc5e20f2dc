"""The benchmark's figures: work-precision diagrams, performance profiles, scaling.

Colours name the solver, markers the formulation, in every figure; the ``regularized``
baseline is black stars. In the work-precision diagrams a fixed-step path is a solid line with
filled markers, an adaptive path (error-controlled steps, ``rtol = 1e-2 ...``) a dashed line
with open markers. PNGs at 100 dpi.
"""

from __future__ import annotations

import math
from pathlib import Path

__all__ = ["work_precision_figure", "profiles_figure", "scaling_figure", "style"]

_SOLVER_COLORS = {"enumeration": "tab:blue", "lemke": "tab:orange", "casadi_newton": "tab:green",
                  "osqp": "tab:red", "cvxpy": "tab:purple", "josephy": "tab:brown",
                  "solve_ivp": "black"}
_FORM_MARKERS = {"moving_grid": "o", "moving_grid_linear": "s", "fixed_grid": "D",
                 "regularized": "*"}
_DPI = 100
#: Pairs whose path points are labelled with N (every path has the same (N, dt) sequence),
#: or for their adaptive path with rtol (every adaptive path has the same rtol sequence).
_ANNOTATED = ("moving_grid/enumeration", "regularized/solve_ivp")


def _tol(x: float) -> str:
    """``1e-4`` for 0.0001."""
    m, _, e = f"{x:.0e}".partition("e")
    return f"{m}e{int(e)}"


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
    """Error versus CPU time for one case: the default-settings refinement paths, fixed-step
    and adaptive (left), and the accuracy levels at fixed ``(N, dt)`` (right; left out when no
    level runs were made)."""
    plt = _plt()
    recs = [r for r in records if r.case == case.key]
    with_levels = any(r.sweep == "level" for r in recs)
    if with_levels:
        fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12.5, 5.2), sharey=True,
                                       gridspec_kw={"width_ratios": [1.35, 1]})
        axes = (ax1, ax2)
    else:
        fig, ax1 = plt.subplots(1, 1, figsize=(8.6, 5.4))
        ax2, axes = None, (ax1,)
    pairs = sorted({r.pair for r in recs if r.sweep in ("path", "level", "adaptive")})
    failed, shown = {}, []
    for pair in pairs:
        st = style(pair)
        line = sorted((r for r in recs if r.pair == pair and r.sweep == "path"),
                      key=lambda r: r.N)
        good = [r for r in line if r.ok]
        if good:
            ax1.plot([r.cpu_time for r in good], [_positive(r.error) for r in good], "-", **st)
            if pair in _ANNOTATED:
                for r in good:
                    ax1.annotate(f"N={r.N}", (r.cpu_time, _positive(r.error)), fontsize=6.5,
                                 color=st["color"], xytext=(4, 3), textcoords="offset points")
        if any(not r.ok for r in line):
            failed.setdefault(pair, []).append("f")
        aline = sorted((r for r in recs if r.pair == pair and r.sweep == "adaptive"),
                       key=lambda r: -r.rtol)
        agood = [r for r in aline if r.ok]
        if agood:
            ax1.plot([r.cpu_time for r in agood], [_positive(r.error) for r in agood], "--",
                     markerfacecolor="none", lw=1.2, **st)
            if pair in _ANNOTATED:
                for r in agood:
                    ax1.annotate(_tol(r.rtol), (r.cpu_time, _positive(r.error)),
                                 fontsize=6.5, color=st["color"], xytext=(4, -9),
                                 textcoords="offset points", style="italic")
        if any(not r.ok for r in aline):
            failed.setdefault(pair, []).append("a")
        lev = [r for r in recs if r.pair == pair and r.sweep == "level" and r.ok]
        order = {"low": 0, "mid": 1, "high": 2}
        lev.sort(key=lambda r: order.get(r.settings, 3))
        if good or agood or lev:
            shown.append(pair)
        if lev and ax2 is not None:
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
    for ax in axes:
        _log_axes(ax)
        ax.margins(x=0.08)  # room for the point labels at the ends
        ax.set_xlabel("CPU time of the run [s]")
        if rel_unc > 0:
            ax.axhline(rel_unc, color="gray", ls="--", lw=1)
    if rel_unc > 0:
        ax1.text(0.01, rel_unc, " reference uncertainty", transform=ax1.get_yaxis_transform(),
                 fontsize=7, color="gray", va="bottom")
    ax1.set_ylabel("relative error [-]")
    title = ("default settings; solid, filled: fixed steps, (N, dt) = (50, 2 dt0), (100, dt0), "
             f"(200, dt0/2), ..., dt0 = {case.dt0:g} s")
    ad = sorted({(r.rtol, r.N) for r in recs if r.sweep == "adaptive"}, reverse=True)
    if ad:
        Ns = sorted({n for _, n in ad})
        title += ("\ndashed, open: adaptive steps at rtol = "
                  f"{_tol(ad[0][0])} ... {_tol(ad[-1][0])} (labels), N = "
                  + (f"{Ns[0]} ... {Ns[-1]} growing with 1/rtol" if len(Ns) > 1 else str(Ns[0])))
    ax1.set_title(title, fontsize=8.5)
    if ax2 is not None:
        N_lev = sorted({r.N for r in recs if r.sweep == "level"})
        dt_lev = sorted({r.dt for r in recs if r.sweep == "level"})
        ax2.set_title(f"accuracy levels L/M/H = 1e-3/1e-6/1e-9\nat N = "
                      f"{','.join(map(str, N_lev))}, dt = "
                      f"{','.join(f'{d:g}' for d in dt_lev)} s", fontsize=9)
    fig.suptitle(case.heading, fontsize=11)
    # one legend entry per pair (its colour and marker), and one per line style
    from matplotlib.lines import Line2D
    handles = [Line2D([], [], ls="-", **style(p)) for p in shown]
    labels = [p + (f" ({', '.join(k + '*' for k in failed[p])})" if p in failed else "")
              for p in shown]
    if any(r.sweep == "adaptive" for r in recs):
        handles += [Line2D([], [], color="gray", ls="-", marker="o"),
                    Line2D([], [], color="gray", ls="--", marker="o", markerfacecolor="none")]
        labels += ["fixed steps (path)", "adaptive steps (rtol)"]
    note = ("f* / a*: the fixed / adaptive path ended\nat a failed, capped or skipped run"
            if failed else None)
    right = 0.79 if ax2 is not None else 0.69
    fig.tight_layout(rect=(0, 0, right, 0.95))
    fig.legend(handles, labels, loc="center left", bbox_to_anchor=(right + 0.005, 0.5),
               fontsize=7.5, frameon=False, title=note, title_fontsize=7)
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
