"""fixed_grid/osqp: what bounds the ADMM iteration count, and what the documented remedies do
(issue 15). Run: ``python benchmarks/osqp_fixed_grid_study.py [N ...]`` (about 5 min for the
default sizes on one core); prints a markdown table for ``benchmarks/README.md``.

For each grid size ``N`` the scene ``columbia-decelerating`` (every step a sheared layer over a
fragile bed, walls, no floor) runs 10 steps of ``dt = 0.005 s`` with ``fixed_grid/osqp`` at the
formulation's settings before issue 15 (``eps 1e-7``, polishing, Ruiz scaling 10, rho 0.1,
verdict ``tol 1e-6``) and one change per variant. Reported per variant: the median ADMM iterations per solve (every solve of the run,
re-poses included) and whether every step passed the core's verdict. Beside them, the
condition number of the posed ``P``'s velocity block (kinetic diagonal plus the viscous
Laplacian, dimensionless: ``1 + O(nu dt / dy^2)``), before and after a Ruiz equilibration of
the kind OSQP applies (a diagonal scaling), from its extreme eigenvalues.
"""

from __future__ import annotations

import sys
import time

import numpy as np

import lcp_basal
from lcp_basal.scene import get_scene

SCENE, DT, STEPS = "columbia-decelerating", 0.005, 10
#: fixed_grid's OSQP settings before issue 15 (every variant is a change from these)
BEFORE = {"eps_abs": 1e-7, "eps_rel": 1e-7, "tol": 1e-6, "scaling": 10, "rho": 0.1}
SIZES = (50, 100, 200, 400, 800, 1600, 2000)
#: name -> solver options on top of fixed_grid's OSQP_SETTINGS
#: (``cold``: no starting point at all -- the step's x0 = u^n dropped and OSQP's own warm start
#: off -- against the default, which starts from u^n and OSQP's previous dual)
VARIANTS = {
    "default": {},
    "cold": {"warm_starting": False, "_cold": True},
    "fixed rho": {"adaptive_rho": False},
    "rho update every 10 it, tol 2": {"adaptive_rho_interval": 10, "adaptive_rho_tolerance": 2.0},
    "rho0 = 1": {"rho": 1.0},
    "no scaling": {"scaling": 0},
    "scaling 50": {"scaling": 50},
    "no scaling, rho0 = 1": {"scaling": 0, "rho": 1.0},
}


def velocity_block_condition(N: int) -> tuple[float, float]:
    """Condition number of the first posed step's P velocity block, raw and after 25 Ruiz
    (symmetric, infinity-norm) equilibration passes."""
    from lcp_basal_formulations.fixed_grid import FixedGrid
    scene = get_scene(SCENE)
    form = FixedGrid(cells=N)
    state = form.initial_state(scene)
    step = form.pose(scene, state, DT, DT)
    step = getattr(step, "problem", step)
    n = step.n_free
    Pv = step.P.tocsc()[:n, :n].toarray()
    ev = np.linalg.eigvalsh(Pv)
    raw = ev[-1] / ev[0]
    d = np.ones(n)
    for _ in range(25):
        S = d[:, None] * Pv * d[None, :]
        d = d / np.sqrt(np.abs(S).max(axis=1))
    ev = np.linalg.eigvalsh(d[:, None] * Pv * d[None, :])
    return raw, ev[-1] / ev[0]


class _ColdFixedGrid:
    """fixed_grid whose steps carry no starting point (built on first use)."""

    cls = None

    @classmethod
    def get(cls):
        if cls.cls is None:
            from lcp_basal_formulations.fixed_grid import FixedGrid

            class ColdFixedGrid(FixedGrid):
                def pose(self, scene, state, t_new, dt):
                    posed = super().pose(scene, state, t_new, dt)
                    problem = getattr(posed, "problem", posed)
                    if problem is not None:
                        problem.x0 = None
                    return posed

                def read(self, scene, state, problem, solution, t_new):
                    out = super().read(scene, state, problem, solution, t_new)
                    again = getattr(out, "problem", None)
                    if again is not None:  # a re-posed step
                        again.x0 = None
                    return out

            cls.cls = ColdFixedGrid
        return cls.cls


def iterations(N: int, options: dict) -> tuple[float, int, bool, float]:
    """(median iterations per solve, largest, every step solved, wall time per solve [s])."""
    options = dict(options)
    form = _ColdFixedGrid.get() if options.pop("_cold", False) else "fixed_grid"
    t0 = time.perf_counter()
    r = lcp_basal.simulate(SCENE, form, "osqp", t_end=STEPS * DT, dt=DT, cells=N,
                           save_times=[], progress=False, throw=False,
                           solver_options=dict(BEFORE, max_iter=100_000, **options))
    wall = time.perf_counter() - t0
    it = np.asarray(r.iterations[1:], dtype=float)
    sv = np.asarray(r.solves[1:], dtype=float)
    per = it[sv > 0] / sv[sv > 0]
    ok = bool(r.success and np.all(np.asarray(r.status[1:]) == "solved"))
    if per.size == 0:  # the first step failed
        return float("nan"), 0, False, float("nan")
    return float(np.median(per)), int(per.max()), ok, wall / max(sv.sum(), 1.0)


def main(sizes=SIZES):
    rows = []
    for N in sizes:
        raw, ruiz = velocity_block_condition(N)
        row = {"N": N, "cond": raw, "cond_ruiz": ruiz}
        for name, opts in VARIANTS.items():
            med, mx, ok, per = iterations(N, opts)
            row[name] = (med, ok, per)
            print(f"N={N} {name}: median {med:.0f} max {mx} ok={ok} {per * 1e3:.1f} ms/solve",
                  file=sys.stderr, flush=True)
        rows.append(row)
    head = "| N | cond(P_v) | after Ruiz | " + " | ".join(VARIANTS) + " |"
    print(head)
    print("|" + "---|" * (3 + len(VARIANTS)))
    for row in rows:
        cells = [f"{row['N']}", f"{row['cond']:.3g}", f"{row['cond_ruiz']:.3g}"]
        for name in VARIANTS:
            med, ok, _ = row[name]
            cells.append(f"{med:.0f}" + ("" if ok else " (failed)"))
        print("| " + " | ".join(cells) + " |")
    # fitted slopes of log(iterations) against log(N) over N >= 200
    big = [r for r in rows if r["N"] >= 200]
    if len(big) >= 2:
        x = np.log([r["N"] for r in big])
        for key in ("cond", "cond_ruiz"):
            print(f"slope of {key}: {np.polyfit(x, np.log([r[key] for r in big]), 1)[0]:.2f}")
        for name in VARIANTS:
            y = np.log([max(r[name][0], 1.0) for r in big])
            print(f"slope of iterations, {name}: {np.polyfit(x, y, 1)[0]:.2f}")


if __name__ == "__main__":
    main(tuple(int(a) for a in sys.argv[1:]) or SIZES)
