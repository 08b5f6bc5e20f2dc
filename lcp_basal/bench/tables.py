"""The benchmark's tables, computed from the run records: costs at N = 200, warm starts,
scaling, work-precision summaries (fixed-step and adaptive paths), the targets of issues 6 and
14, failures; CSV and Markdown output.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from .scaling import slope

__all__ = ["cost_table", "warm_table", "scaling_table", "cost_at_error", "observed_order",
           "wp_table", "adaptive_table", "targets", "failures", "md_table", "write_csv"]

EXACT_SOLVERS = ("enumeration", "lemke")


def _median(values):
    v = [x for x in values if x is not None and math.isfinite(x)]
    return float(np.median(v)) if v else math.nan


def _fmt(x, digits=3):
    if isinstance(x, str):
        return x
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    if x != 0 and (abs(x) >= 1e4 or abs(x) < 1e-2):
        return f"{x:.{digits - 1}e}"
    return f"{x:.{digits}g}"


def md_table(headers, rows) -> str:
    """A Markdown table."""
    out = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    for r in rows:
        out.append("| " + " | ".join(_fmt(v) for v in r) + " |")
    return "\n".join(out)


def write_csv(path: Path, rows: list[dict]) -> Path:
    """Rows of dicts to CSV (the union of their keys as columns)."""
    cols = []
    for r in rows:
        for k in r:
            if k not in cols:
                cols.append(k)
    with Path(path).open("w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if v is None else v) for k, v in r.items()})
    return Path(path)


# ---------------------------------------------------------------------------------------------


def _by(records, sweep_prefix):
    out = {}
    for r in records:
        if r.sweep.startswith(sweep_prefix):
            out.setdefault((r.pair, r.case), []).append(r)
    return out


def cost_table(records, case_keys) -> list[dict]:
    """Per pair at N = 200 (default settings): the median step cost / floor per case (median
    over repeats), its median over cases, solve and setup shares, iterations."""
    groups = _by(records, "cost#")
    rows = []
    for pair in sorted({p for p, _ in groups}):
        row = {"pair": pair}
        allc, solve, setup, its, over, ok = [], [], [], [], [], 0
        for c in case_keys:
            rs = [r for r in groups.get((pair, c), []) if r.ok]
            ok += bool(rs)
            v = _median([r.cost_ratio for r in rs])
            row[c] = v
            allc.append(v)
            solve.append(_median([r.solve_ratio for r in rs]))
            setup.append(_median([r.setup_ratio for r in rs]))
            its.append(_median([r.iterations_median for r in rs]))
            over.append(_median([1.0 - (r.solve_ratio + r.setup_ratio) / r.cost_ratio
                                 for r in rs if r.cost_ratio > 0]))
        row.update(all=_median(allc), solve=_median(solve), setup=_median(setup),
                   iterations=_median(its), overhead=_median(over), cases_ok=ok)
        rows.append(row)
    return rows


def warm_table(records, case_keys) -> list[dict]:
    """Warm-start variants against the default: step cost / floor and iterations, and their
    ratio to the default's (median over cases)."""
    base = _by(records, "cost#")
    warm = _by(records, "warm")
    rows = []
    for pair in sorted({p for p, _ in warm}):
        variants = sorted({r.settings for (p, _), rs in warm.items() if p == pair for r in rs})
        for name in ["default"] + variants:
            ratios, its, rel, rel_it = [], [], [], []
            for c in case_keys:
                d = [r for r in base.get((pair, c), []) if r.ok]
                v = d if name == "default" else [r for r in warm.get((pair, c), [])
                                                 if r.settings == name and r.ok]
                cr, it = _median([r.cost_ratio for r in v]), _median([r.iterations_mean
                                                                      for r in v])
                ratios.append(cr)
                its.append(it)
                dc, di = _median([r.cost_ratio for r in d]), _median([r.iterations_mean
                                                                      for r in d])
                rel.append(cr / dc if dc > 0 else math.nan)
                rel_it.append(it / di if di > 0 else math.nan)
            rows.append({"pair": pair, "variant": name, "step/floor": _median(ratios),
                         "iterations (mean)": _median(its), "cost vs default": _median(rel),
                         "iterations vs default": _median(rel_it)})
    return rows


def scaling_table(records, notes: dict, floors: dict) -> tuple[list[dict], dict]:
    """Per pair: cost ratio at a few N, fitted slopes; and the slopes by pair (with the
    floor's as ``"floor"``)."""
    rows, slopes = [], {}
    pairs = sorted({r.pair for r in records})
    for pair in pairs:
        rs = sorted((r for r in records if r.pair == pair and r.ok), key=lambda r: r.N)
        N = [r.N for r in rs]
        t = [r.step_time_median for r in rs]
        s_hi, s_all = slope(N, t, 1000), slope(N, t)
        slopes[pair] = s_hi
        row = {"pair": pair}
        for n in (200, 1000, 10_000, 100_000):
            row[f"N={n}"] = next((r.cost_ratio for r in rs if r.N == n), math.nan)
        row.update({"largest N": max(N) if N else math.nan, "slope N>=1000": s_hi,
                    "slope all N": s_all, "note": notes.get(pair, "")})
        rows.append(row)
    Nf = sorted(floors)
    slopes["floor"] = slope(Nf, [floors[n] for n in Nf], 1000)
    return rows, slopes


def cost_at_error(points, target: float):
    """CPU time at which a refinement path reaches ``target`` error, interpolated log-log
    between its bracketing points: ``(cpu, how)`` with ``how`` in ``"interpolated", "at most"
    (the coarsest point is already better), "not reached"``."""
    pts = sorted((p for p in points if math.isfinite(p[0]) and math.isfinite(p[1])
                  and p[1] > 0), key=lambda p: p[0])
    if not pts:
        return math.nan, "not reached"
    if pts[0][1] <= target:
        return pts[0][0], "at most"
    for (c0, e0), (c1, e1) in zip(pts, pts[1:]):
        if e0 > target >= e1:
            w = (math.log(target) - math.log(e0)) / (math.log(e1) - math.log(e0))
            return math.exp(math.log(c0) + w * (math.log(c1) - math.log(c0))), "interpolated"
    return math.nan, "not reached"


def observed_order(points, floor: float = 0.0, last: int = 3) -> float:
    """The observed order of a refinement path: ``p`` in ``error ~ cost^-p``, the least-squares
    slope of ``-log error`` against ``log cost`` over its ``last`` points (by cost) whose error
    is above ``floor`` (the reference's own uncertainty, times 10: errors below it measure
    the reference). The finest points are the path's asymptotic part. NaN with fewer than two
    such points."""
    pts = sorted((p for p in points if math.isfinite(p[0]) and math.isfinite(p[1])
                  and p[0] > 0 and p[1] > floor and p[1] > 0), key=lambda p: p[0])[-last:]
    if len(pts) < 2 or len({p[0] for p in pts}) < 2:
        return math.nan
    x = np.log([p[0] for p in pts])
    y = np.log([p[1] for p in pts])
    return float(-np.polyfit(x, y, 1)[0])


def path_kind(r) -> str:
    """``adaptive`` (error-controlled steps), ``fixed`` (steps ``dt``), or ``own (BDF)`` for
    the baseline (``solve_ivp`` picks its steps)."""
    if r.sweep == "adaptive":
        return "adaptive"
    return "own (BDF)" if r.formulation == "regularized" else "fixed"


def _floor_of(reference) -> float:
    if not reference:
        return 0.0
    vals, unc = reference.get("values", {}), reference.get("uncertainty", {})
    rel = [u / abs(vals[k]) for k, u in unc.items() if vals.get(k)]
    return 10.0 * max(rel, default=0.0)


def wp_table(records, case_keys, targets_err=(1e-2, 1e-3, 1e-4), refs=None) -> list[dict]:
    """Per case and pair, for its fixed-step path (sweep ``path``) and its adaptive path (sweep
    ``adaptive``): the best error reached and its CPU time, the CPU time to reach each target
    error (with the baseline's over it), and the observed order (:func:`observed_order`)
    against the CPU time and against the formulation steps taken (``solves``: the time
    order)."""
    rows = []
    for c in case_keys:
        floor = _floor_of((refs or {}).get(c))
        paths, solves = {}, {}
        for r in records:
            if r.case == c and r.sweep in ("path", "adaptive") and r.ok:
                key = (r.pair, path_kind(r))
                paths.setdefault(key, []).append((r.cpu_time, r.error))
                solves.setdefault(key, []).append((float(r.solves or r.steps), r.error))
        base = paths.get(("regularized/solve_ivp", "own (BDF)"), [])
        for (pair, kind), pts in sorted(paths.items()):
            best = min(pts, key=lambda p: p[1])
            row = {"case": c, "pair": pair, "steps": kind, "points": len(pts),
                   "best error": best[1], "cpu at best [s]": best[0]}
            for e in targets_err:
                cpu, how = cost_at_error(pts, e)
                bcpu, bhow = cost_at_error(base, e)
                row[f"cpu@{e:g} [s]"] = cpu if how != "at most" else f"<= {_fmt(cpu)}"
                row[f"baseline/pair @{e:g}"] = (bcpu / cpu if math.isfinite(cpu) and
                                                math.isfinite(bcpu) and cpu > 0 else math.nan)
            row["order (cpu)"] = observed_order(pts, floor)
            row["order (solves)"] = observed_order(solves[(pair, kind)], floor)
            rows.append(row)
    return rows


def adaptive_table(records) -> list[dict]:
    """Every point of the adaptive paths: case, pair, rtol, N, error, CPU time (the median of
    ``runs`` runs), accepted steps, formulation steps (solves), cost per formulation step /
    floor, outcome."""
    rows = []
    for r in records:
        if r.sweep != "adaptive":
            continue
        rows.append({"case": r.case, "pair": r.pair, "rtol": r.rtol, "N": r.N,
                     "error": r.error if r.ok else math.nan, "error/rtol":
                     r.error / r.rtol if r.ok and r.rtol else math.nan,
                     "cpu [s]": r.cpu_time, "runs": r.repeats, "steps": r.steps,
                     "solves": r.solves,
                     "solve/floor": r.cost_ratio,
                     "outcome": "ok" if r.ok else r.message[:120]})
    return rows


def _label(row) -> str:
    return row["pair"] + (" [adaptive]" if row.get("steps") == "adaptive" else "")


def targets(cost_rows, wp_rows) -> list[dict]:
    """The targets of issues 6 and 14, met or missed."""
    def best(pred):
        cands = [(r["all"], r["pair"]) for r in cost_rows if pred(r["pair"])
                 and math.isfinite(r["all"])]
        return min(cands) if cands else (math.nan, "-")

    out = []
    v, p = best(lambda q: q.split("/")[1] in EXACT_SOLVERS)
    out.append({"target": "fastest exact pair <= 4x floor per step at N = 200 (cost table: "
                          "instrumented, per-step route)", "pair": p, "value": v, "met": v <= 4})
    v, p = best(lambda q: q.endswith("/casadi_newton"))
    out.append({"target": "casadi_newton <= 15x", "pair": p, "value": v, "met": v <= 15})
    v, p = best(lambda q: q.endswith("/osqp"))
    out.append({"target": "OSQP route <= 20x", "pair": p, "value": v, "met": v <= 20})
    sim = [r for r in wp_rows if r["case"] == "similarity" and r["pair"] !=
           "regularized/solve_ivp"]
    for key in [k for k in (sim[0] if sim else {}) if k.startswith("baseline/pair")]:
        cands = [(r[key], _label(r)) for r in sim if math.isfinite(r[key])]
        v, p = max(cands) if cands else (math.nan, "-")
        out.append({"target": f">= 10x cheaper than regularized at equal accuracy "
                              f"(similarity, error {key.split('@')[1]})", "pair": p,
                    "value": v, "met": v >= 10})
    # issue 14: the adaptive moving_grid/enumeration path
    ref = "moving_grid/enumeration"
    for case in ("similarity", "series"):
        row = next((r for r in wp_rows if r["case"] == case and r["pair"] == ref
                    and r.get("steps") == "adaptive"), None)
        if row is None:
            continue
        v = row.get("baseline/pair @0.0001", math.nan)
        out.append({"target": f"adaptive >= 10x cheaper than regularized at error 1e-4 "
                              f"({case})", "pair": _label(row), "value": v, "met": v >= 10})
        v = row.get("order (cpu)", math.nan)
        out.append({"target": f"adaptive: observed order of error vs cost >= 2 ({case})",
                    "pair": _label(row), "value": v, "met": v >= 2})
    return out


def failures(records) -> list[dict]:
    """Runs that did not complete, grouped by pair, case, sweep and the start of the message."""
    seen = {}
    for r in records:
        if r.ok:
            continue
        key = (r.pair, r.case, r.message[:110])
        d = seen.setdefault(key, {"pair": r.pair, "case": r.case, "runs": 0, "rejected": 0,
                                  "sweeps": set(), "message": r.message[:220]})
        d["runs"] += 1
        d["rejected"] += int(getattr(r, "rejected", 0))
        d["sweeps"].add(f"{r.sweep}:{r.settings}:N{r.N}")
    out = []
    for d in seen.values():
        d["sweeps"] = ", ".join(sorted(d["sweeps"]))
        out.append(d)
    return sorted(out, key=lambda d: (d["pair"], d["case"]))
