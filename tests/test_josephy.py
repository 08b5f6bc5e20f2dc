"""Josephy--Newton (issue 13): the linearised MCP per iteration, its condensation and symmetric
PSD view, the globalisation, the moving grid with every inner solver, generic MCPs.

The default run takes about 15 s (the moving-grid agreement runs dominate); the cost per step
at N = 200 is behind ``-m slow``.
"""

import math
from pathlib import Path

import numpy as np
import pytest

import lcp_basal
from lcp_basal import registry
from lcp_basal.api import solve, solve_mcp
from lcp_basal.bench import josephy_table as jt
from lcp_basal.errors import SettingError, UnsupportedProblem
from lcp_basal.problems import checks
from lcp_basal.solvers.base import Session, Status
from lcp_basal.solvers.josephy import INNER_DEFAULTS, Josephy, condense, psd_view

SCENES = lcp_basal.builtin_scene_names()
INNERS = ("lemke", "osqp", "cvxpy")
DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


# ------------------------------------------------------------------------------------------
# one iteration by hand
# ------------------------------------------------------------------------------------------
def _tiny(x):
    """x1 free, 0 <= x2 ⊥ F2: F = (x1^2 - x2 - 1, x1 + x2 - 3); solution x1 = (sqrt(17)-1)/2."""
    return np.array([x[0] ** 2 - x[1] - 1.0, x[0] + x[1] - 3.0])


def _tiny_jac(x):
    return np.array([[2.0 * x[0], -1.0], [1.0, 1.0]])


LB, UB, X0 = np.array([-np.inf, 0.0]), np.array([np.inf, np.inf]), np.array([2.0, 0.0])


def test_one_iteration_by_hand():
    # at x0 = (2, 0): F = (3, -1), J = [[4, -1], [1, 1]]. The free row gives
    # x1 = 2 + (x2 - 3)/4; the reduced LCP is 0 <= x2 ⊥ S x2 + q with
    # S = 1 - 1 * (1/4) * (-1) = 5/4 and q = -1 - 1 * (3/4) - S * 0 = -7/4, so x2 = 7/5 and
    # x1 = 2 + (7/5 - 3)/4 = 8/5: the Josephy point (1.6, 1.4), where F = (0.16, 0).
    red = condense(_tiny_jac(X0), _tiny(X0), X0, LB, UB)
    assert red.S.shape == (1, 1) and red.S[0, 0] == pytest.approx(1.25, abs=1e-15)
    assert red.q[0] == pytest.approx(-1.75, abs=1e-15)
    assert np.allclose(red.lift([1.4]), [1.6, 1.4], atol=1e-15)
    for inner in ("lemke", "enumeration", "osqp", "cvxpy"):
        one = solve_mcp(_tiny, LB, UB, x0=X0, jac=_tiny_jac, solver="josephy", inner=inner,
                        max_iter=1)
        assert one.status is Status.MAX_ITERATIONS, inner
        assert np.allclose(one.z, [1.6, 1.4], atol=1e-9), (inner, one.z)
        # the natural-map residual per iterate: |F1| = 3 at x0, then |F1| = 0.16
        assert one.info["history"][0] == pytest.approx(3.0)
        assert one.info["history"][1] == pytest.approx(0.16, abs=1e-9)
        full = solve_mcp(_tiny, LB, UB, x0=X0, jac=_tiny_jac, solver="josephy", inner=inner)
        x1 = (math.sqrt(17.0) - 1.0) / 2.0
        assert full.status.ok and np.allclose(full.z, [x1, 3.0 - x1], atol=1e-9), inner
    # without jac the Jacobian comes from CasADi AD, with the same first iterate
    ad = solve_mcp(_tiny, LB, UB, x0=X0, solver="josephy", max_iter=1)
    assert ad.info["jacobian"] == "casadi AD" and np.allclose(ad.z, [1.6, 1.4], atol=1e-12)


# ------------------------------------------------------------------------------------------
# the moving grid: structure of the reduced problem, agreement with enumeration
# ------------------------------------------------------------------------------------------
def _reduced(scene, step, N=64):
    problem, sol = jt._capture_step(scene, N, step)
    jos = Josephy()
    Jac, source = jos._maps(problem, jos.prepare().store)
    assert source == "casadi AD"
    z = np.asarray(sol.z, dtype=float)
    red = condense(Jac(z), problem.F(z), z, problem.lb, problem.ub)
    assert red.method == "tridiagonal LU (LAPACK gtsv)"
    return problem, z, red


def test_moving_grid_reduced_matrix_brittle_bed_with_floor():
    problem, z, red = _reduced("parez-brittle-start", 3)
    S = red.S
    assert S.shape == (3, 3)
    # h depends on e - d only: the columns e and d are exact negatives
    assert np.array_equal(S[:, 0], -S[:, 1])
    # the floor multiplier enters the e row only; its row is -(e - d)
    assert S[0, 2] == 1.0 and S[1, 2] == 0.0 and S[2, 2] == 0.0
    # (its entries are -(dt U)/dt/U: exactly 1 only up to the rounding of that ratio, one ulp
    # for some velocity scales U, e.g. 0.04599367078063031 at dt = 0.05)
    np.testing.assert_allclose(S[2, :2], [-1.0, 1.0], rtol=2 * np.finfo(float).eps, atol=0)
    a1, a2 = S[0, 0], S[1, 0]
    assert a1 > 0.0 > a2           # thickening relieves the basal shear within the step
    # a1 + a2 = ell dt gmax'(h), gmax' = gmax/(2h): S is NOT symmetric as posed (brittle bed)
    _, h = problem.unpack(z)
    assert a1 + a2 == pytest.approx(problem.ell * problem.dt * problem.gamma_max(h) / (2 * h),
                                    rel=1e-8)
    assert not checks.is_symmetric(S[:2, :2])
    # the PSD view: row scaling r_d/r_e = a1/(-a2), the floor as a QP row e - d <= q_phi
    view = psd_view(S, red.q, red.lb, red.ub)
    assert view.multipliers == {2: 0}
    r = view.r
    assert r[1] / r[0] == pytest.approx(a1 / -a2, rel=1e-12)
    P = view.qp.P if not hasattr(view.qp.P, "toarray") else view.qp.P.toarray()
    assert np.allclose(P, r[0] * a1 * np.array([[1.0, -1.0], [-1.0, 1.0]]), rtol=1e-12)
    A = view.qp.A.toarray() if hasattr(view.qp.A, "toarray") else np.asarray(view.qp.A)
    # the floor row of S (to its one rounding, as above)
    np.testing.assert_allclose(A[-1], [-1.0, 1.0], rtol=2 * np.finfo(float).eps, atol=0)
    assert view.qp.l[-1] == -red.q[2]


def test_moving_grid_reduced_matrix_fragile_beds():
    # fragile bed with a floor (gmax = 0): the rate block is symmetric as posed
    _, _, red = _reduced("parez-stop", 5)
    S = red.S
    assert S.shape == (3, 3) and S[0, 0] == -S[1, 0] and S[0, 0] > 0.0
    view = psd_view(S, red.q, red.lb, red.ub)
    assert np.all(view.r == 1.0) and view.multipliers == {2: 0}
    # a fragile bed without floor: one free rate, a 1 x 1 positive S
    _, _, red = _reduced("columbia-decelerating", 5)
    assert red.S.shape == (1, 1) and red.S[0, 0] > 0.0


def short_run(scene, formulation, solver, **options):
    return lcp_basal.simulate(scene, formulation=formulation, solver=solver, cells=64,
                              t_end=min(scene.run.t_end, 2.0), dt=4 * scene.run.dt,
                              save_times=[], progress=False, solver_options=options or None)


@pytest.fixture(scope="module")
def references():
    return {name: short_run(lcp_basal.builtin_scene(name), "moving_grid", "enumeration")
            for name in SCENES}


@pytest.mark.parametrize("inner", INNERS)
@pytest.mark.parametrize("name", SCENES)
def test_moving_grid_agrees_with_enumeration_at_every_step(references, name, inner):
    ref = references[name]
    res = short_run(lcp_basal.builtin_scene(name), "moving_grid", "josephy", inner=inner)
    assert res.success and np.all(res.steps_ok)
    assert res.h.shape == ref.h.shape
    scale_h = np.max(ref.h)
    scale_u = max(np.max(np.abs(ref.surface_velocity)), 1e-12)
    assert np.max(np.abs(res.h - ref.h)) <= 1e-8 * scale_h
    assert np.max(np.abs(res.surface_velocity - ref.surface_velocity)) <= 1e-8 * scale_u
    assert list(res.mode) == list(ref.mode)


def _hard_cases():
    from lcp_basal import Bed, Floor, Grains, InitialState, Protocol, RunSettings
    parez = lcp_basal.builtin_scene("parez-brittle-start")
    trento = lcp_basal.builtin_scene("trento-brittle-start")
    fragile = lcp_basal.builtin_scene("parez-fragile-start").replace(
        grains=Grains(tan_phi_c=0.2, chi=1.828125, D=0.001), bed=Bed("fragile"),
        protocol=Protocol(schedule=((0.0, 25.5, 0.0), (0.05, 1.375, 0.0), (0.5, 2.0, 0.0))),
        initial=InitialState(state="rest"), walls=None, floor=Floor(H=0.01),
        run=RunSettings(t_end=1.0, dt=0.01, cells=32, save_times=()))
    dt = 1e-6 * parez.t_c()
    return {
        # S' - 1 = 1e-4: a non-monotone linearisation with two solutions at the first Newton
        # point (the nearest-solution rule)
        "S'-1=1e-4": (parez.replace(bed=Bed("brittle", tan_phi_e=parez.tan_theta(0)
                                            - 1e-4 * 0.0457)), dict(t_end=0.1, dt=0.05)),
        # the first step from rest at dt = 1e-6 t_c: rates of 1e6 in the MCP's units (the
        # descent test in the verdict's variables)
        "dt=1e-6 t_c": (parez, dict(t_end=3 * dt, dt=dt)),
        # a steady state with chi = 100: the inner problem in the verdict's scales
        "chi=100": (trento.replace(grains=Grains(trento.grains.tan_phi_c, 100.0,
                                                 trento.grains.D)), dict(t_end=0.3, dt=0.01)),
        # a fragile bed on a 1 cm floor, detraining after theta drops (hypothesis found it)
        "fragile floor": (fragile, dict(t_end=0.15, dt=0.01, cells=32)),
    }


@pytest.mark.parametrize("inner", INNERS)
@pytest.mark.parametrize("case", sorted(_hard_cases()))
def test_hard_moving_grid_steps(case, inner):
    """Cases of the stress suite where an earlier version failed: with lemke each agrees with
    enumeration; osqp and cvxpy agree too, or refuse a linearisation that has no convex QP
    view (near S' = 1 thickening raises the basal shear, Γ' > 0; the detraining fragile
    layer's is indefinite) with the reason."""
    scene, kw = _hard_cases()[case]
    ref = lcp_basal.simulate(scene, "moving_grid", "enumeration", save_times=[], progress=False,
                             **kw)
    res = lcp_basal.simulate(scene, "moving_grid", "josephy", save_times=[], progress=False,
                             throw=False, solver_options={"inner": inner}, **kw)
    if inner != "lemke" and case in ("S'-1=1e-4", "fragile floor"):
        assert not res.success
        assert ("no symmetric positive semidefinite view" in res.message
                or "indefinite" in res.message), res.message
        n = res.h.size
        assert np.max(np.abs(res.h - ref.h[:n])) <= 1e-5 * np.max(ref.h)   # what it did solve
        return
    assert res.success and res.h.shape == ref.h.shape
    # near S' = 1 the step's residual depends on h only through S' - 1, so the verdict's
    # tol = 1e-9 fixes h to about tol / (S' - 1) = 1e-5 (enumeration and josephy: 2.7e-6)
    rtol = 1e-5 if case.startswith("S'") else 1e-8
    assert np.max(np.abs(res.h - ref.h)) <= rtol * np.max(ref.h)


def test_local_convergence_is_quadratic_on_the_moving_grid():
    histories = []
    orig = Josephy._solve

    def spy(self, problem, warm_start, session):
        sol = orig(self, problem, warm_start, session)
        histories.append(sol.info["history"])
        return sol

    Josephy._solve = spy
    try:
        short_run(lcp_basal.builtin_scene("trento-brittle-start"), "moving_grid", "josephy")
    finally:
        Josephy._solve = orig
    long = [h for h in histories if len(h) >= 4]
    assert long
    for h in long:
        assert h[-1] <= 1e-9
        # r_{k+1} / r_k^2 bounded once r_k < 0.1 (and r_{k+1} above round-off, 1e-13):
        # quadratic, not linear
        ratios = [h[k + 1] / h[k] ** 2 for k in range(len(h) - 1)
                  if h[k] < 0.1 and h[k + 1] > 1e-13]
        assert ratios and max(ratios) < 20.0, h


def test_inner_session_lives_in_the_run_session_and_runs_are_bit_identical():
    jos = registry.solver("josephy", inner="osqp")
    session = jos.prepare()
    sol = jos.solve(LinearMCPs.relay(), None, session)
    assert sol.status.ok
    entry = session.store["josephy"]
    assert isinstance(entry["session"], Session) and entry["session"].solves == 1
    assert entry["session"].store["osqp_workspaces"]

    def run():
        return short_run(lcp_basal.builtin_scene("columbia-decelerating"), "moving_grid",
                         "josephy", inner="osqp")
    a, b = run(), run()
    np.testing.assert_array_equal(a.h, b.h)
    np.testing.assert_array_equal(a.surface_velocity, b.surface_velocity)


class LinearMCPs:
    @staticmethod
    def relay():
        from lcp_basal.problems import LinearMCP
        return LinearMCP(np.array([[2.0, 1.0], [1.0, 2.0]]), [-5.0, 1.0], -1.0, 1.0)


# ------------------------------------------------------------------------------------------
# refusals: a PSD inner solver never returns a wrong answer
# ------------------------------------------------------------------------------------------
def test_psd_inner_refuses_a_nonsymmetric_linearisation_with_the_reason():
    sol = solve_mcp(jt.kojima_shindo, np.zeros(4), np.full(4, np.inf), x0=np.ones(4),
                    solver="josephy", inner="osqp")
    assert sol.status is Status.FAILED
    assert "no symmetric positive semidefinite view" in sol.message
    assert "iteration 0" in sol.message


def test_psd_view_refuses_indefinite_and_asymmetric_matrices():
    with pytest.raises(UnsupportedProblem, match="indefinite"):
        psd_view(np.array([[1.0, 2.0], [2.0, 1.0]]), np.zeros(2), np.zeros(2),
                 np.full(2, np.inf))
    with pytest.raises(UnsupportedProblem, match="opposite signs"):
        psd_view(np.array([[1.0, 1.0], [-1.0, 1.0]]), np.zeros(2), np.full(2, -np.inf),
                 np.full(2, np.inf))
    # a 2 x 2 with off-diagonals of one sign is always symmetric after a row scaling
    view = psd_view(np.array([[2.0, 1.0 + 1e-7], [1.0, 2.0]]), np.zeros(2), np.zeros(2),
                    np.full(2, np.inf))
    assert view.r[1] / view.r[0] == pytest.approx(1.0 + 1e-7, rel=1e-12)
    # a 3-cycle whose ratios disagree by 1e-7 is not; it is symmetrised only when allowed
    S = np.array([[2.0, 1.0, 1.0], [1.0, 2.0, 1.0], [1.0, 1.0 + 1e-7, 2.0]])
    with pytest.raises(UnsupportedProblem, match="symmetry_tol"):
        psd_view(S, np.zeros(3), np.zeros(3), np.full(3, np.inf))
    view = psd_view(S, np.zeros(3), np.zeros(3), np.full(3, np.inf), symmetry_tol=1e-6)
    assert "symmetrised" in view.note


# ------------------------------------------------------------------------------------------
# generic MCPs: Kojima--Shindo, Josephy, Siconos
# ------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def ncp_rows():
    return jt.ncp_rows()


def test_kojima_shindo_and_josephy_converge_from_every_mcplib_start(ncp_rows):
    for r in ncp_rows:
        if r["solver"] == "josephy[lemke]":
            assert r["converged"] and r["solution"] != "other", r
    # both solutions of Kojima--Shindo are verified to be solutions
    for x in jt.KOJIMA_SHINDO_SOLUTIONS:
        assert np.max(np.abs(np.minimum(x, jt.kojima_shindo(np.array(x))))) < 1e-12
    # the first one is not strongly regular (the Schur complement of the basic block {1, 4}
    # on the degenerate index 3 is 2 - 6 = -4); with the linearised solution nearest x_k,
    # Josephy reaches it from the MCPLIB start next to it and the second from the others
    x = np.array(jt.KOJIMA_SHINDO_SOLUTIONS[0])
    s = math.sqrt(6.0) / 2.0
    J = np.array([[6 * s, 2 * s, 1, 3], [4 * s + 1, 0, 10, 2], [6 * s, s, 2, 9], [2 * s, 0, 2, 3]])
    B, d = [0, 3], [2]
    schur = J[2, 2] - J[np.ix_(d, B)] @ np.linalg.solve(J[np.ix_(B, B)], J[np.ix_(B, d)])
    assert schur.item() == pytest.approx(-4.0) and jt.kojima_shindo(x)[2] == pytest.approx(0.0)
    found = {r["start"]: r["solution"] for r in ncp_rows
             if r["solver"] == "josephy[lemke]" and r["problem"] == "kojima-shindo"}
    assert found == {**{k: "x2" for k in range(1, 8)}, 8: "x1"}
    near = solve_mcp(jt.kojima_shindo, np.zeros(4), np.full(4, np.inf),
                     x0=np.array(jt.MCPLIB_STARTS[7]), solver="josephy")
    h = near.info["history"]
    assert near.info["nearer"] >= 1 and len(h) <= 5 and h[-1] < 1e-13
    assert all(h[k + 1] <= 0.1 * h[k] ** 2 for k in range(len(h) - 1) if h[k + 1] > 1e-13)
    for merit in ("fb", "min"):
        for F in (jt.kojima_shindo, jt.josephy_ncp):
            for x0 in jt.MCPLIB_STARTS:
                sol = solve_mcp(F, np.zeros(4), np.full(4, np.inf), x0=np.array(x0),
                                solver="josephy", merit=merit)
                assert sol.status.ok, (F.__name__, merit, x0, sol.message)


def test_converges_from_at_least_as_many_starts_as_casadi_newton(ncp_rows):
    counts = jt.converged_counts(ncp_rows)
    assert counts["josephy[lemke]"] == 2 * len(jt.MCPLIB_STARTS)
    assert counts["josephy[lemke]"] >= counts["casadi_newton[fb]"]
    assert counts["josephy[lemke]"] >= counts["casadi_newton[min]"]
    # osqp cannot take these nonsymmetric linearisations: refused, never a wrong answer
    assert counts["josephy[osqp]"] == 0


def test_local_convergence_is_quadratic_on_kojima_shindo():
    sol = solve_mcp(jt.josephy_ncp, np.zeros(4), np.full(4, np.inf), x0=np.ones(4),
                    solver="josephy")
    h = sol.info["history"]
    assert sol.status.ok and h[-1] < 1e-13 and sol.info["gradient"] == 0
    ratios = [h[k + 1] / h[k] ** 2 for k in range(len(h) - 1) if h[k] < 0.5 and h[k + 1] > 1e-13]
    assert len(ratios) >= 2 and max(ratios) < 1.0, h


@pytest.mark.skipif(not DATA.is_dir(), reason=f"Siconos data folder {DATA} is absent")
def test_siconos_instances():
    rows = jt.siconos_rows(solvers=jt.SOLVERS[:2], folder=DATA)
    by = {(r["problem"], r["solver"]): r for r in rows}
    symmetric = {"relay1", "relay_2x2", "relay_4x4", "relay_simple2", "step_1x1", "step_2x2",
                 "step_4x4", "PDSym_mlcp"}
    for (name, label), r in by.items():
        if label == "josephy[osqp]" and name in symmetric:
            assert r["converged"], r
        if label == "josephy[osqp]" and not r["converged"]:
            assert "no symmetric positive semidefinite view" in r["message"] or name not in \
                symmetric, r
    # Josephy with the Lemke inner solver solves every instance, also those on which plain
    # Lemke ray-terminates (the singular free blocks of PD and the diode bridges): there the
    # active set's Newton point solves the linearised problem after a few gradient steps
    lemke_fails = []
    for path in sorted(DATA.glob("mcp/*.dat")) + sorted(DATA.glob("mlcp/*.dat")):
        if path.name == "Rectangular_mlcp.dat":
            continue
        assert by[(path.stem, "josephy[lemke]")]["converged"], path.name
        if not solve(lcp_basal.read_siconos(path), "lemke").status.ok:
            lemke_fails.append(path.stem)
    assert "PD_mlcp" in lemke_fails or not (DATA / "mlcp" / "PD_mlcp.dat").exists()


def test_table_functions_return_rows():
    rows = jt.ncp_rows(solvers=jt.SOLVERS[:1], starts=jt.MCPLIB_STARTS[:2])
    assert len(rows) == 4 and {"problem", "start", "solver", "converged", "solution",
                               "iterations", "time"} <= set(rows[0])
    md = jt.markdown(rows, ["problem", "start", "solver", "converged", "iterations"])
    assert md.startswith("| problem |") and md.count("\n") == 5


# ------------------------------------------------------------------------------------------
# settings and the generic API
# ------------------------------------------------------------------------------------------
def test_solve_mcp_generic_api():
    sol = lcp_basal.solve_mcp(jt.kojima_shindo, np.zeros(4), np.full(4, np.inf),
                              x0=np.zeros(4), solver="josephy", inner="lemke")
    assert sol.status.ok and np.allclose(sol.z, jt.KOJIMA_SHINDO_SOLUTIONS[1], atol=1e-9)
    assert sol.info["inner"] == "lemke" and sol.info["inner_solves"] >= sol.iterations


def test_settings_are_validated():
    j = Josephy(inner="osqp", inner_options={"max_iter": 500})
    assert j.inner_options == (("max_iter", 500),) and hash(j)
    assert j.inner_settings() == {**INNER_DEFAULTS["osqp"], "max_iter": 500}
    assert registry.solver("josephy").inner == "lemke"
    bad = [dict(merit="nat"), dict(inner="path"), dict(inner="josephy"), dict(max_iter=0),
           dict(sigma=1.0), dict(beta=0), dict(rho=0.0), dict(p=1.0), dict(watchdog=-1),
           dict(condense="yes"), dict(psd_view=True), dict(symmetry_tol=1.0),
           dict(jacobian="fd"), dict(use_restarts=1), dict(inner_options=5),
           dict(inner="osqp", inner_options={"eps_abs": -1.0}),
           dict(inner="lemke", inner_options={"no_such_setting": 1})]
    for kw in bad:
        with pytest.raises(SettingError):
            Josephy(**kw)


# ------------------------------------------------------------------------------------------
# cost per step (slow)
# ------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_cost_per_step_at_200_cells_is_measured_in_floors():
    rows = jt.cost_rows(N=200, scenes=("trento-brittle-start",), repeats=1, t_end=0.5)
    assert all(r["success"] and math.isfinite(r["cost_floors"]) for r in rows)
    parts = jt.breakdown_rows(N=200, repeats=20)
    assert all(p["floors"] > 0 for p in parts)


def test_condensation_paths_agree():
    # a strongly monotone nonlinear MCP, F = A x + x^3/10 + b with A symmetric diagonally
    # dominant, whose free block is tridiagonal (gtsv), banded, diagonal (scattered free
    # components), has far couplings (sparse LU) or is dense (LU with a condition estimate)
    import scipy.sparse as sp
    rng = np.random.default_rng(7)
    n = 30
    contiguous = np.arange(n) < 15
    scattered = np.arange(n) % 3 == 0
    cases = ((contiguous, 1, "tridiagonal"), (contiguous, 2, "banded LU (bandwidths 2, 2)"),
             (scattered, 2, "banded LU (bandwidths 0, 0)"), (contiguous, 29, "sparse LU"))
    for free, band, method in cases:
        lb = np.where(free, -np.inf, 0.0)
        ub = np.where(free, np.inf, np.where(np.arange(n) % 2 == 1, 2.0, np.inf))
        off = np.zeros((n, n))
        for k in range(1, band + 1):
            off += np.diag(rng.uniform(0.1, 0.5, n - k), k)
        off = off + off.T
        A = np.diag(1.0 + np.abs(off).sum(axis=1)) - off
        b = rng.standard_normal(n)

        def F(x, A=A, b=b):
            return A @ x + 0.1 * x ** 3 + b

        def jac(x, A=A):
            return sp.csr_matrix(A + np.diag(0.3 * x ** 2))

        z = rng.uniform(0.0, 1.0, n)
        Js, Fz = jac(z), F(z)
        dense = condense(Js.toarray(), Fz, z, lb, ub)
        sparse = condense(Js, Fz, z, lb, ub)
        assert dense.method == "dense LU (row-equilibrated)"
        assert sparse.method.startswith(method), (band, sparse.method)
        assert np.allclose(dense.S, sparse.S, atol=1e-12) and np.allclose(dense.q, sparse.q,
                                                                           atol=1e-12)
        sol = solve_mcp(F, lb, ub, x0=z, jac=jac, solver="josephy")
        ref = solve_mcp(F, lb, ub, x0=z, jac=jac, solver="casadi_newton")
        assert sol.status.ok and ref.status.ok and np.allclose(sol.z, ref.z, atol=1e-8)
        assert sol.info["condensed"] == sol.iterations and sol.info["gradient"] == 0
    # a singular free block is not condensed: the whole linearised MCP goes to the inner solver
    J = np.array([[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 2.0]])
    why = condense(J, np.zeros(3), np.zeros(3), np.array([-np.inf, -np.inf, 0.0]),
                   np.full(3, np.inf))
    assert isinstance(why, str) and "singular" in why
