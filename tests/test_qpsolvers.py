"""The ``qpsolvers`` solver plugin (issue 18): every QP-posed step through qpsolvers backends.

The agreement asserted is the verdict's tolerance (``tol = 1e-6``, the plugin's default, as for
osqp) relative to the run's largest thickness and surface velocity, against the osqp answers of
the same runs: short runs on built-in scenes (4 x the scene's dt, 32 cells), for the three
backends of the test extra (PIQP, ProxQP, DAQP) and, on the moving grid, Clarabel (a cvxpy
dependency, so always installed). Measured, the largest relative differences are 3.4e-10
(moving grid) and 2.3e-9 (fixed grid). fixed_grid on columbia-fragile-start is left out of the
agreement check: there osqp's own answers (its fixed-grid eps 1e-7) differ from the exact
active-set answers by 1.0e-5 in h (DAQP, ProxQP and HiGHS agree with each other to 4e-15 and
PIQP with them to 1.1e-9; osqp at eps 1e-8 comes to 9.8e-7 of them).
"""

import dataclasses
import importlib.util

import numpy as np
import pytest

import lcp_basal
from lcp_basal import registry
from lcp_basal.api import solve_lcp, solve_qp
from lcp_basal.cli import main, plugin_options
from lcp_basal.errors import SettingError, SolverUnavailable, UnsupportedProblem
from lcp_basal.solvers.base import Status
from lcp_basal.solvers.qpsolvers_ import QPSolvers

TOL = QPSolvers().tol
#: the backends of the test extra (pyproject.toml)
BACKENDS = ["piqp", "proxqp", "daqp"]
MGL_SCENES = ["parez-stop", "trento-brittle-start", "columbia-fragile-start"]
FG_SCENES = ["parez-stop", "trento-brittle-start", "parez-fragile-start"]


def _run(scene, formulation, solver, **options):
    sc = lcp_basal.builtin_scene(scene)
    t_end = min(sc.run.t_end, 1.0 if formulation == "moving_grid_linear" else 0.5)
    return lcp_basal.simulate(sc, formulation=formulation, solver=solver, solver_options=options,
                              cells=32, t_end=t_end, dt=4 * sc.run.dt, save_times=[],
                              progress=False)


@pytest.fixture(scope="module")
def osqp_runs():
    cache = {}

    def get(scene, formulation):
        if (scene, formulation) not in cache:
            cache[(scene, formulation)] = _run(scene, formulation, "osqp")
        return cache[(scene, formulation)]
    return get


def _assert_agrees(res, ref, tol=TOL):
    assert res.success, res.message
    assert np.all(res.steps_ok)
    assert np.max(res.residual, initial=0.0) <= tol     # every step passed the core's verdict
    assert res.h.shape == ref.h.shape
    assert np.max(np.abs(res.h - ref.h)) <= tol * np.max(ref.h)
    assert np.max(np.abs(res.surface_velocity - ref.surface_velocity)) \
        <= tol * max(np.max(np.abs(ref.surface_velocity)), 1e-12)


@pytest.mark.parametrize("scene", MGL_SCENES)
@pytest.mark.parametrize("backend", BACKENDS + ["clarabel"])
def test_moving_grid_linear_agrees_with_osqp(osqp_runs, backend, scene):
    res = _run(scene, "moving_grid_linear", "qpsolvers", backend=backend)
    _assert_agrees(res, osqp_runs(scene, "moving_grid_linear"))


@pytest.mark.parametrize("scene", FG_SCENES)
@pytest.mark.parametrize("backend", BACKENDS)
def test_fixed_grid_agrees_with_osqp(osqp_runs, backend, scene):
    res = _run(scene, "fixed_grid", "qpsolvers", backend=backend)
    _assert_agrees(res, osqp_runs(scene, "fixed_grid"))


@pytest.mark.parametrize("formulation", ["fixed_grid", "moving_grid_linear"])
def test_identical_runs_are_bit_identical(formulation):
    def run():
        return lcp_basal.simulate("columbia-decelerating", formulation, "qpsolvers", t_end=0.1,
                                  dt=0.01, cells=32, save_times=[], progress=False)
    first = run()
    _run("parez-stop", formulation, "qpsolvers", backend="proxqp")    # another run between
    second = run()
    for name in ("h", "surface_velocity", "discharge", "basal_shear_rate", "e", "d"):
        np.testing.assert_array_equal(getattr(first, name), getattr(second, name), err_msg=name)
    assert list(first.mode) == list(second.mode)


# ----------------------------------------------------------------------------------------------
# josephy's inner problems


def test_josephy_with_inner_qpsolvers_agrees_with_inner_osqp():
    for scene in ("trento-brittle-start", "columbia-fragile-start"):
        ref = _run(scene, "moving_grid", "josephy", inner="osqp")
        for backend in ("piqp", "daqp"):
            res = _run(scene, "moving_grid", "josephy", inner="qpsolvers", psd_view="always",
                       inner_options={"backend": backend})
            _assert_agrees(res, ref, tol=1e-9)


def test_josephy_inner_qpsolvers_with_the_automatic_psd_view():
    res = lcp_basal.simulate("trento-brittle-start", "moving_grid", "josephy",
                             solver_options={"inner": "qpsolvers"}, cells=32, t_end=0.08,
                             dt=0.04, save_times=[], progress=False, throw=False)
    assert res.success, res.message


# ----------------------------------------------------------------------------------------------
# generic problems: the dual in OSQP's convention, LCP views, claims


@pytest.mark.parametrize("bounds", [True, False])
@pytest.mark.parametrize("backend", BACKENDS + ["clarabel"])
def test_a_qp_and_its_dual(backend, bounds):
    # an upper row, a two-sided row and a bound row (x_0 >= -1, only with bounds=True a bound)
    P, q = np.array([[2.0, 0.0], [0.0, 2.0]]), np.array([-2.0, -5.0])
    A = np.array([[1.0, 1.0], [1.0, -1.0], [-2.0, 0.0]])
    l, u = np.array([-np.inf, 0.0, -np.inf]), np.array([1.0, 0.5, 2.0])
    sol = solve_qp(P, q, A, l, u, solver="qpsolvers", backend=backend, bounds=bounds)
    assert sol.status is Status.SOLVED, sol.message
    assert np.allclose(sol.z, [0.5, 0.5], atol=1e-7)
    assert np.allclose(sol.info["y"], [2.5, -1.5, 0.0], atol=1e-6)
    assert sol.residuals.scaled <= TOL


@pytest.mark.parametrize("backend", BACKENDS)
def test_an_equality_row_and_an_active_bound_row(backend):
    # min (x0-3)^2 + (x1+1)^2  s.t.  x0 + x1 = 1,  x1 >= 0 (a bound): x = (1, 0)
    P, q = 2 * np.eye(2), np.array([-6.0, 2.0])
    A = np.array([[1.0, 1.0], [0.0, 1.0]])
    sol = solve_qp(P, q, A, [1.0, 0.0], [1.0, np.inf], solver="qpsolvers", backend=backend)
    assert sol.status.ok, sol.message
    assert np.allclose(sol.z, [1.0, 0.0], atol=1e-8)
    # P x + q + A'y = 0: y_eq = 4, y_bound = -6 (negative at a lower bound)
    assert np.allclose(sol.info["y"], [4.0, -6.0], atol=1e-6)


def test_symmetric_lcps_through_their_qp_view_and_others_refused():
    M = np.array([[4.0, 1.0], [1.0, 3.0]])
    for backend in BACKENDS:
        sol = solve_lcp(M, [-1.0, 2.0], solver="qpsolvers", backend=backend)
        assert sol.status.ok and np.allclose(sol.z, [0.25, 0.0], atol=1e-9), sol.message
    with pytest.raises(UnsupportedProblem, match="symmetric"):
        solve_lcp([[1.0, 2.0], [0.0, 1.0]], [-1.0, -1.0], solver="qpsolvers")


def test_an_infeasible_qp_is_not_claimed_solved():
    # x >= 1 and x <= 0
    sol = solve_qp(np.eye(1), [0.0], np.array([[1.0], [1.0]]), [1.0, -np.inf], [np.inf, 0.0],
                   solver="qpsolvers")
    assert sol.status in (Status.NO_SOLUTION, Status.FAILED), sol.message
    assert "piqp" in sol.message


def test_a_failed_solve_discards_the_session_and_the_next_one_starts_afresh():
    s = registry.solver("qpsolvers", max_iter=1)
    session = s.prepare()
    P, q = np.array([[2.0, 0.0], [0.0, 2.0]]), np.array([-2.0, -5.0])
    from lcp_basal.problems import QP
    qp = QP(P, q, np.array([[1.0, 1.0]]), [-np.inf], [1.0])
    sol = s.solve(qp, session=session)
    assert not sol.status.ok and session.discards == 1 and not session.store
    good = registry.solver("qpsolvers")
    assert good.solve(qp, session=session).status.ok   # a session emptied by the failure


def test_nothing_is_printed(capfd):
    for backend in BACKENDS + ["clarabel"]:
        solve_qp(np.eye(2), [-1.0, -1.0], np.eye(2), [0.0, 0.0], [0.5, 0.5],
                 solver="qpsolvers", backend=backend)
    out, _ = capfd.readouterr()
    assert out == ""


def test_a_dense_only_backend_refuses_a_large_problem():
    import scipy.sparse as sp
    n = 50
    s = registry.solver("qpsolvers", backend="daqp", max_dense_entries=1000)
    from lcp_basal.problems import QP
    with pytest.raises(UnsupportedProblem, match="dense matrices only.*max_dense_entries"):
        s.solve(QP(sp.identity(n, format="csc"), np.ones(n), sp.identity(n, format="csc"),
                   0.0, np.inf))


# ----------------------------------------------------------------------------------------------
# refusals and settings


def test_a_missing_backend_is_refused_with_the_install_line():
    with pytest.raises(SolverUnavailable, match=r"'gurobi' is not installed.*"
                       r"pip install \"qpsolvers\[gurobi\]\""):
        QPSolvers(backend="gurobi")
    # before any step, in a run and on the command line
    with pytest.raises(SolverUnavailable, match="gurobi"):
        lcp_basal.simulate("parez-stop", "fixed_grid", "qpsolvers",
                           solver_options={"backend": "gurobi"}, t_end=0.02, dt=0.01, cells=8,
                           progress=False)


def test_the_command_line_refuses_a_missing_backend(tmp_path, capsys):
    rc = main(["run", "parez-stop", "--formulation", "fixed_grid", "--solver", "qpsolvers",
               "--solver-option", "backend=gurobi", "--t-end", "0.02", "--dt", "0.01",
               "--cells", "8", "--out", str(tmp_path / "out"), "--no-progress"])
    assert rc == 2
    assert 'pip install "qpsolvers[gurobi]"' in capsys.readouterr().err


def test_a_backend_of_an_extra_and_qpsolvers_itself_are_named_with_their_extra(monkeypatch):
    real = importlib.util.find_spec

    def hide(*names):
        monkeypatch.setattr(importlib.util, "find_spec",
                            lambda name, *a: None if name in names else real(name, *a))
    hide("piqp")
    with pytest.raises(SolverUnavailable, match=r'pip install "lcp_basal\[qpsolvers-piqp\]"'):
        QPSolvers(backend="piqp")
    hide("qpsolvers")
    with pytest.raises(SolverUnavailable, match=r'pip install "lcp_basal\[qpsolvers\]"'):
        QPSolvers()


def test_prepare_checks_what_qpsolvers_can_import(monkeypatch):
    import qpsolvers
    monkeypatch.setattr(qpsolvers, "available_solvers",
                        [s for s in qpsolvers.available_solvers if s != "daqp"])
    solver = QPSolvers(backend="daqp")
    with pytest.raises(SolverUnavailable, match=r"'daqp' is not available.*"
                       r"lcp_basal\[qpsolvers-daqp\]"):
        solver.prepare()


@pytest.mark.parametrize("settings, match", [
    ({"backend": "proxsuit"}, r"backend = 'proxsuit' is not a qpsolvers solver; choose one of"),
    ({"backend": 3}, r"backend = 3 must be a qpsolvers solver name"),
    ({"eps": 0.0}, r"eps = 0.0 must be a number in \(0, 1\)"),
    ({"eps": 2.0}, r"eps = 2.0 must be a number in \(0, 1\)"),
    ({"max_iter": 0}, r"max_iter = 0 must be an integer >= 1"),
    ({"options": "eps_abs"}, r"options = 'eps_abs' must be a dict"),
    ({"options": {"initvals": [0.0]}}, r"'initvals'.*set by the plugin"),
    ({"polish": "yes"}, r"polish = 'yes' must be True or False"),
    ({"dense_max": -1}, r"dense_max = -1 must be an integer >= 0"),
    ({"tol": 0.0}, r"tol = 0.0 must be a number in \(0, 1\)"),
])
def test_bad_settings_are_refused(settings, match):
    with pytest.raises(SettingError, match=match):
        QPSolvers(**settings)


def test_settings_from_the_command_line_and_backend_names():
    opts = plugin_options(registry.SOLVER_GROUP, "qpsolvers",
                          ["backend=proxsuite", "eps=1e-10", "max_iter=200", "polish=false",
                           "options={'rho': 1e-6}"], "--solver-option")
    assert opts == {"backend": "proxsuite", "eps": 1e-10, "max_iter": 200, "polish": False,
                    "options": {"rho": 1e-6}}
    s = QPSolvers(**opts)
    assert s.backend == "proxqp" and s.options == (("rho", 1e-6),)
    assert s.backend_options() == {"eps_abs": 1e-10, "eps_rel": 1e-10, "max_iter": 200,
                                   "rho": 1e-6}
    assert dataclasses.replace(s, backend="daqp").backend_options()["primal_tol"] == 1e-10
    assert QPSolvers().backend == "piqp" and QPSolvers().backend_options()["eps_duality_gap_abs"] == 1e-13
