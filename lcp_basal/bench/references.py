"""Reference values of the benchmark cases: analytic where known, else converged runs.

A converged run is ``moving_grid`` + ``enumeration`` with ``N_ref`` cells at three steps
``dt_ref, dt_ref/2, dt_ref/4``. Backward Euler is first order, so the reference is the
Richardson extrapolation of the two finest runs, ``2 v(dt_ref/4) - v(dt_ref/2)``; its
uncertainty is the distance to the second-order extrapolation of all three,
``(8 v4 - 6 v2 + v1)/3``, plus the spatial error estimated from a run with ``N_ref/2`` cells at
``dt_ref`` (second order in space: a third of the difference).

References are cached in ``references.json`` of the output directory, keyed by the case and the
run parameters, so that a second benchmark run reuses them.
"""

from __future__ import annotations

import json
from pathlib import Path

from .cases import Case, exact_values, keys, values

__all__ = ["reference", "references", "compute", "cached", "keep"]


def _plan(case: Case, quick: bool) -> dict:
    if quick:
        return {"N": 100, "dt": case.dt0, "t_end": case.t_end}
    return {"N": 800, "dt": case.dt0 / 4.0, "t_end": case.t_end}


def _run(case: Case, N: int, dt: float) -> dict:
    from lcp_basal import simulate
    res = simulate(case.get_scene(), "moving_grid", "enumeration", t_end=case.t_end, dt=dt,
                   cells=N, save_times=case.times, progress=False)
    return values(case, res)


def converged(case: Case, quick: bool = False) -> dict:
    """``{quantity: (value, uncertainty)}`` from converged runs (see the module docstring)."""
    plan = _plan(case, quick)
    N, dt = plan["N"], plan["dt"]
    v1, v2, v4 = (_run(case, N, dt / k) for k in (1, 2, 4))
    vh = _run(case, N // 2, dt)
    out = {}
    for q in v1:
        r2 = 2.0 * v4[q] - v2[q]
        rq = (8.0 * v4[q] - 6.0 * v2[q] + v1[q]) / 3.0
        spatial = abs(vh[q] - v1[q]) / 3.0
        out[q] = (r2, abs(r2 - rq) + spatial)
    return out


def _key(case: Case, quick: bool) -> str:
    return json.dumps({"case": case.key, "t_end": case.t_end, "times": list(case.times),
                       **_plan(case, quick)}, sort_keys=True)


def _store(cache) -> dict:
    if cache is not None and Path(cache).exists():
        try:
            return json.loads(Path(cache).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            pass
    return {}


def cached(case: Case, quick: bool = False, cache: Path | None = None) -> dict | None:
    """The reference of ``case`` kept in ``cache`` by an earlier run, or ``None``."""
    return _store(cache).get(_key(case, quick))


def keep(case: Case, quick: bool, cache: Path, value: dict) -> None:
    """Add the reference ``value`` of ``case`` to ``cache`` (written whole, atomically)."""
    store = _store(cache)
    store[_key(case, quick)] = value
    path = Path(cache)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(store, indent=1, sort_keys=True), encoding="utf-8")
    tmp.replace(path)


def compute(case: Case, quick: bool = False) -> dict:
    """Reference values of ``case``, computed (no cache): ``{"values": {q: v},
    "uncertainty": {q: u}, "source": {q: "exact" | "converged run"}}``."""
    exact = exact_values(case)
    want = set(keys(case))
    missing = sorted(want - set(exact))
    conv = converged(case, quick) if missing else {}
    vals, unc, src = {}, {}, {}
    for q in sorted(want):
        if q in exact:
            vals[q], unc[q], src[q] = exact[q], 0.0, "exact"
        else:
            vals[q], unc[q] = conv[q]
            src[q] = "converged run"
    if case.key == "stop":  # how far the model's arrest is from the approximation (5.22)
        from .cases import stopping_of
        src["t_a_approximation"] = float(stopping_of(case.get_scene()).t_a)
    return {"values": vals, "uncertainty": unc, "source": src}


def reference(case: Case, quick: bool = False, cache: Path | None = None) -> dict:
    """Reference values of ``case`` (:func:`compute`), from ``cache`` when an earlier run kept
    them there, else computed and kept."""
    got = cached(case, quick, cache)
    if got is None:
        got = compute(case, quick)
        if cache is not None:
            keep(case, quick, cache, got)
    return got


def references(case_list, quick: bool = False, cache: Path | None = None) -> dict:
    """:func:`reference` of every case, by key."""
    return {c.key: reference(c, quick, cache) for c in case_list}
