"""The generic complementarity solvers against each other and against their peers (issue 18).

Instances (:func:`instances`)
    the Siconos LCPs of ``../shared/data/lcp`` (when present), Murty's example ``n = 8 ... 16``
    (Lemke needs ``2^n - 1`` pivots), a random P-matrix LCP at ``n = 100`` and a random
    symmetric positive semidefinite one at ``n = 300`` (seeded; the PSD one is built solvable,
    ``q = w* - M z*`` with complementary ``z*, w* >= 0``). Quick mode: the Siconos set, Murty
    ``n = 8, 10, 12`` and ``n = 50, 100``.
Solvers (:func:`solvers`)
    every lcp_basal solver that accepts an LCP, through the public :func:`lcp_basal.solve_lcp`
    (``enumeration`` only for ``n <= 10``: ``2^n`` bases; ``osqp``, ``cvxpy`` only for a
    symmetric PSD ``M``), and, when installed, the peers: quantecon's numba-compiled
    ``quantecon.optimize.lcp_lemke`` and every installed ``qpsolvers`` backend on the QP
    ``min z'Mz/2 + q'z, z >= 0`` of a symmetric PSD ``M`` (whose KKT conditions are the LCP).
    The peers are optional benchmark dependencies, never needed by the library or its tests.
Measure
    every answer's residual is recomputed here, independently of the solver and of the core's
    verdict: ``rho = ||min(z, Mz + q)||_inf / max(1, ||q||_inf)``; a run succeeds when
    ``rho <= SUCCESS_TOL``. Times are the median of ``repeats`` calls (wall time; default 3),
    in units of one LAPACK ``dgesv`` of the same ``n`` timed in the same process (median of 21).
    Every solver gets the same C-ordered copies of ``M`` and ``q``, made before the clock
    starts (quantecon's compiled function is specialised per memory layout), and is called
    once on a 2 x 2 LCP before the first timing (a first call's compilation or import is not
    a solve). As in qpbenchmark, the shifted geometric mean (shift 10) counts a failure at the
    time limit ``FAIL_UNITS`` dgesv units, and is reported over all instances and over those
    every listed solver solves; :func:`siconos_summary` compares each solver with ``lemke`` on
    the Siconos instances alone (issue 18's speed criterion).

``python -m lcp_basal.bench.generic [--quick] [--repeats R] [--out DIR]`` writes
``generic.csv`` (one row per instance and solver), ``generic_summary.csv`` (per solver: success
rate, shifted geometric means) and ``generic_siconos.csv``, and prints the two summaries as
Markdown; :func:`run` returns the rows and the summary.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np

__all__ = ["instances", "solvers", "run", "summary", "siconos_summary", "SUCCESS_TOL", "SHIFT",
           "FAIL_UNITS"]

SUCCESS_TOL = 1e-6
SHIFT = 10.0
#: The time a failure counts in the shifted geometric means [dgesv units].
FAIL_UNITS = 1e7


def _data_folder():
    here = Path(__file__).resolve()
    for parent in here.parents:
        cand = parent.parent / "shared" / "data" / "lcp"
        if cand.is_dir():
            return cand
    return None


def murty(n: int):
    """Murty's example (Murty 1978): ``M`` upper triangular with ones on the diagonal and twos
    above it, ``q_i = -(2^(n+1) - 2^i)``: Lemke's method with the covering vector of ones takes
    ``2^n`` pivots (with ``q = -1`` the same ``M`` takes one)."""
    M = np.eye(n) + 2.0 * np.triu(np.ones((n, n)), 1)
    q = -np.array([2.0 ** (n + 1) - 2.0 ** i for i in range(1, n + 1)])
    return M, q


def random_p_matrix(n: int, seed: int = 0):
    """A nonsymmetric P-matrix (positive definite symmetric part plus a skew part)."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    S = rng.standard_normal((n, n))
    M = A @ A.T / n + np.eye(n) + 0.5 * (S - S.T)
    return M, rng.standard_normal(n)


def random_psd(n: int, seed: int = 1, rank: int | None = None):
    """A symmetric PSD (rank ``n/2``) LCP built solvable: ``q = w* - M z*``."""
    rng = np.random.default_rng(seed)
    r = rank or n // 2
    A = rng.standard_normal((n, r))
    M = A @ A.T / r
    z = np.where(rng.random(n) < 0.5, rng.random(n), 0.0)
    w = np.where(z == 0.0, rng.random(n), 0.0)
    return M, w - M @ z


def instances(quick: bool = False) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """``(name, M, q)`` of the benchmark's instances (module docstring)."""
    out = []
    folder = _data_folder()
    if folder is not None:
        from lcp_basal.siconos import read_siconos
        for path in sorted(folder.glob("*.dat")):
            p = read_siconos(path)
            M = p.M.toarray() if hasattr(p.M, "toarray") else np.asarray(p.M, dtype=float)
            out.append((path.stem, M, np.asarray(p.q, dtype=float)))
    for n in ((8, 10, 12) if quick else (8, 10, 12, 14, 16)):
        out.append((f"murty_{n}", *murty(n)))
    for n in ((50,) if quick else (100,)):
        out.append((f"random_P_{n}", *random_p_matrix(n)))
    for n in ((100,) if quick else (300,)):
        out.append((f"random_PSD_{n}", *random_psd(n)))
    return out


def _symmetric_psd(M) -> bool:
    if not np.allclose(M, M.T, rtol=0.0, atol=1e-12 * max(1.0, float(np.abs(M).max()))):
        return False
    return float(np.linalg.eigvalsh(0.5 * (M + M.T)).min()) >= -1e-10 * max(
        1.0, float(np.abs(M).max()))


def solvers() -> list[tuple[str, object, object]]:
    """``(label, applies(M), solve(M, q) -> z)`` of every solver and installed peer."""
    import lcp_basal
    from lcp_basal import registry
    from lcp_basal.problems import LCP
    out = []
    for name, cls in registry.loadable(registry.SOLVER_GROUP).items():
        if not any(issubclass(LCP, a) for a in getattr(cls, "accepts", ())):
            continue
        if name in ("osqp", "cvxpy", "qpsolvers"):  # the QP solvers: symmetric PSD M only
            applies = _symmetric_psd
        elif name == "enumeration":
            def applies(M):
                return M.shape[0] <= 10
        else:
            def applies(M):
                return True

        def solve(M, q, _name=name):
            sol = lcp_basal.solve_lcp(M, q, solver=_name)
            return np.asarray(sol.z, dtype=float)
        out.append((name, applies, solve))
    try:
        from quantecon.optimize import lcp_lemke
    except ImportError:
        pass
    else:
        def solve_qe(M, q):
            res = lcp_lemke(M, q)      # (run() passes C-ordered arrays, as it expects)
            return np.asarray(res.z, dtype=float)
        out.append(("quantecon.lcp_lemke", lambda M: True, solve_qe))
    try:
        import qpsolvers
    except ImportError:
        pass
    else:
        for backend in sorted(qpsolvers.available_solvers):
            def solve_qp(M, q, _b=backend):
                n = M.shape[0]
                z = qpsolvers.solve_qp(P=M, q=q, lb=np.zeros(n), ub=np.full(n, np.inf),
                                       solver=_b, verbose=False)
                return np.full(n, np.nan) if z is None else np.asarray(z, dtype=float)
            out.append((f"qpsolvers[{backend}]", _symmetric_psd, solve_qp))
    return out


def _dgesv_time(n: int, repeats: int = 21) -> float:
    from scipy.linalg import lapack
    rng = np.random.default_rng(n)
    A = rng.standard_normal((n, n)) + n * np.eye(n)
    b = rng.standard_normal(n)
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        lapack.dgesv(A, b)
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def residual(M, q, z) -> float:
    """The natural-map residual ``||min(z, Mz + q)||_inf / max(1, ||q||_inf)``."""
    if z is None or not np.all(np.isfinite(z)):
        return math.inf
    w = M @ z + q
    return float(np.max(np.abs(np.minimum(z, w)), initial=0.0) / max(1.0, float(np.max(
        np.abs(q), initial=0.0))))


def run(quick: bool = False, repeats: int | None = None, progress=None) -> tuple[list, list]:
    """``(rows, summary)``: one row per (instance, solver), and :func:`summary` of them."""
    import warnings
    repeats = repeats or 3
    rows = []
    solver_list = solvers()
    for _label, _applies, solve in solver_list:     # first calls: compilation, imports
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                solve(np.array([[2.0, 1.0], [1.0, 2.0]]), np.array([-5.0, -6.0]))
        except Exception:  # noqa: BLE001 -- a peer that fails here fails below, as a result
            pass
    for name, M, q in instances(quick):
        n = M.shape[0]
        M, q = np.ascontiguousarray(M, dtype=float), np.ascontiguousarray(q, dtype=float)
        unit = _dgesv_time(n)
        for label, applies, solve in solver_list:
            if not applies(M):
                continue
            times, z, err = [], None, ""
            for _ in range(repeats):
                t0 = time.perf_counter()
                try:
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore")
                        z = solve(M, q)
                except Exception as exc:  # noqa: BLE001 -- a peer's failure is a result
                    z, err = None, f"{type(exc).__name__}: {str(exc)[:120]}"
                times.append(time.perf_counter() - t0)
                if z is None:
                    break
            rho = residual(M, q, z)
            ok = rho <= SUCCESS_TOL
            t = float(np.median(times))
            rows.append({"instance": name, "n": n, "solver": label, "success": ok,
                         "residual": rho, "time_s": t, "dgesv_s": unit,
                         "time_units": t / unit, "message": err})
            if progress is not None:
                progress(f"{name:32s} n={n:<4d} {label:24s} ok={ok!s:5s} rho={rho:9.2e} "
                         f"t={t / unit:10.3g} dgesv")
    return rows, summary(rows)


def _sgm(values, shift=SHIFT) -> float:
    v = np.asarray(values, dtype=float)
    return float(np.exp(np.mean(np.log(v + shift))) - shift) if v.size else math.nan


def summary(rows) -> list[dict]:
    """Per solver: instances tried and solved, success rate, the shifted geometric mean of the
    time (failures at :data:`FAIL_UNITS`) over all its instances, and over the instances that
    every solver tried solves (``common``, the fair comparison)."""
    by_solver: dict = {}
    for r in rows:
        by_solver.setdefault(r["solver"], []).append(r)
    tried = {s: {r["instance"] for r in rs} for s, rs in by_solver.items()}
    solved = {s: {r["instance"] for r in rs if r["success"]} for s, rs in by_solver.items()}
    out = []
    for s, rs in by_solver.items():
        units = [r["time_units"] if r["success"] else FAIL_UNITS for r in rs]
        out.append({"solver": s, "tried": len(rs), "solved": sum(r["success"] for r in rs),
                    "success_rate": sum(r["success"] for r in rs) / len(rs),
                    "sgm_units": _sgm(units)})
    # pairwise against lemke: the instances both solve
    if "lemke" in solved:
        for row in out:
            both = solved["lemke"] & solved[row["solver"]]
            t_l = [r["time_units"] for r in by_solver["lemke"] if r["instance"] in both]
            t_s = [r["time_units"] for r in by_solver[row["solver"]] if r["instance"] in both]
            row["common_with_lemke"] = len(both)
            row["sgm_common_units"] = _sgm(t_s)
            row["lemke_sgm_common_units"] = _sgm(t_l)
            row["ratio_to_lemke"] = (row["sgm_common_units"] / row["lemke_sgm_common_units"]
                                     if both else math.nan)
    del tried
    return out


def _is_siconos(name: str) -> bool:
    return not name.startswith(("murty_", "random_"))


def siconos_summary(rows) -> list[dict]:
    """Per solver, on the Siconos instances only: tried, solved, the shifted geometric mean
    over all of them (failures at :data:`FAIL_UNITS`), and against ``lemke`` on the instances
    both solve: the two shifted geometric means, their ratio, and the median call times [us]
    (issue 18's criterion: ``lemke``'s mean at most quantecon's)."""
    rows = [r for r in rows if _is_siconos(r["instance"])]
    by_solver: dict = {}
    for r in rows:
        by_solver.setdefault(r["solver"], []).append(r)
    if "lemke" not in by_solver:
        return []
    lemke = {r["instance"]: r for r in by_solver["lemke"] if r["success"]}
    out = []
    for s, rs in by_solver.items():
        mine = {r["instance"]: r for r in rs if r["success"]}
        both = sorted(set(mine) & set(lemke))
        row = {"solver": s, "tried": len(rs), "solved": len(mine),
               "sgm_units": _sgm([r["time_units"] if r["success"] else FAIL_UNITS
                                  for r in rs]),
               "common_with_lemke": len(both),
               "sgm_common_units": _sgm([mine[i]["time_units"] for i in both]),
               "lemke_sgm_common_units": _sgm([lemke[i]["time_units"] for i in both]),
               "median_us": float(np.median([mine[i]["time_s"] for i in both])) * 1e6
               if both else math.nan,
               "lemke_median_us": float(np.median([lemke[i]["time_s"] for i in both])) * 1e6
               if both else math.nan}
        row["ratio_to_lemke"] = (row["sgm_common_units"] / row["lemke_sgm_common_units"]
                                 if both else math.nan)
        out.append(row)
    return out


SICONOS_COLUMNS = ["solver", "tried", "solved", "sgm_units", "common_with_lemke",
                   "sgm_common_units", "lemke_sgm_common_units", "ratio_to_lemke", "median_us",
                   "lemke_median_us"]


def markdown(summary_rows, cols=None) -> str:
    from .tables import md_table
    cols = cols or ["solver", "tried", "solved", "success_rate", "sgm_units",
                    "common_with_lemke", "sgm_common_units", "lemke_sgm_common_units",
                    "ratio_to_lemke"]
    return md_table(cols, [[r.get(c, "") for c in cols] for r in summary_rows])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m lcp_basal.bench.generic",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeats", type=int, default=None,
                    help="calls timed per instance and solver (the median is kept; default 3)")
    ap.add_argument("--out", default="lcp-basal-bench")
    args = ap.parse_args(argv)
    if args.repeats is not None and args.repeats < 1:
        ap.error(f"--repeats {args.repeats}: give at least 1 timed call")
    from .tables import write_csv
    rows, summ = run(args.quick, repeats=args.repeats)
    sic = siconos_summary(rows)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_csv(out / "generic.csv", rows)
    write_csv(out / "generic_summary.csv", summ)
    write_csv(out / "generic_siconos.csv", sic)
    print(markdown(summ))
    print()
    print("Siconos instances only:")
    print(markdown(sic, SICONOS_COLUMNS))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
