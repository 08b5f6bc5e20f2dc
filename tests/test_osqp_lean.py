"""The lean OSQP route of moving_grid_linear (issue 15): the QP posed directly, its residuals in
closed form, OSQP's workspace updated in vectors only, stdout silenced by a per-session
silencer.

References are independent computations: the generic QP checks and KKT residuals of the core
(``lcp_basal.problems.QP``), OSQP's generic route (scipy.sparse matrices, pattern hashes), and
moving_grid/enumeration (the exact step) for the runs.
"""

import math
import os

import numpy as np
import pytest

import lcp_basal
from lcp_basal import registry
from lcp_basal.problems import QP
from lcp_basal.solvers.osqp_ import _Quiet
from lcp_basal_formulations.moving_grid_linear import MovingGridLinear, MovingGridLinearStep

SCENES = ("trento-brittle-start", "columbia-decelerating", "parez-fragile-start", "parez-stop")


def _steps(scene_name, cells=24, n=12, dt=0.01):
    """The lagged QPs of the first ``n`` steps of a run (from rest: the later steps)."""
    scene = lcp_basal.builtin_scene(scene_name)
    form = MovingGridLinear(cells=cells)
    state = form.initial_state(scene)
    enum = registry.solver("enumeration")
    osqp = registry.solver("osqp")
    session = osqp.prepare()
    out, t = [], 0.0
    for _ in range(n):
        t += dt
        posed = form.pose(scene, state, t, dt)
        if posed is None:
            break
        problem = getattr(posed, "problem", posed)
        if isinstance(problem, MovingGridLinearStep):
            out.append(problem)
            sol = osqp.solve(problem, None, session)
        else:
            sol = enum.solve(problem)
        state = form.read(scene, state, problem, sol, t)
    return out


@pytest.mark.parametrize("scene_name", SCENES)
def test_the_posed_qp_is_the_qp_the_generic_constructor_checks(scene_name):
    """P, q, A, l, u posed directly are those QP() accepts (symmetric, finite, l <= u), and
    the OSQP pattern data are the CSC upper triangle of P and A."""
    steps = _steps(scene_name)
    assert steps
    for p in steps:
        ref = QP(p.P, p.q, p.A, p.l, p.u)  # the generic checks pass on the same data
        np.testing.assert_array_equal(ref.P, p.P)
        np.testing.assert_array_equal(ref.l, p.l)
        np.testing.assert_array_equal(ref.u, p.u)
        Pc, Ac = p.osqp_csc()
        np.testing.assert_array_equal(Pc.toarray(), np.triu(p.P))
        np.testing.assert_array_equal(Ac.toarray(), np.asarray(p.A))
        np.testing.assert_array_equal(Pc.data, p.osqp_Px)
        np.testing.assert_array_equal(Ac.data, p.osqp_Ax)


@pytest.mark.parametrize("scene_name", ("trento-brittle-start", "parez-stop"))
def test_closed_form_residuals_equal_the_core_generic_ones_at_random_points(scene_name):
    """The closed-form KKT residuals agree with QP.residuals (the core's KKT layout) at random
    primal-dual points, solutions or not, with and without the floor row."""
    rng = np.random.default_rng(15)
    steps = _steps(scene_name)
    for p in steps:
        for _ in range(20):
            x = rng.normal(scale=10.0 ** rng.uniform(-3, 2), size=2)
            y = rng.normal(scale=10.0 ** rng.uniform(-3, 2), size=3)
            if rng.uniform() < 0.3:
                x[rng.integers(2)] = 0.0
            fast = p.residuals(x, y)
            slow = QP.residuals(p, x, y)
            for name in ("natural", "feasibility", "complementarity", "equations", "scaled"):
                a, b = getattr(fast, name), getattr(slow, name)
                assert a == pytest.approx(b, rel=1e-13, abs=1e-15), name
    assert any(p.H is not None for p in steps) or scene_name != "parez-stop"  # the floor row


def test_closed_form_residuals_of_a_bad_point_are_inf_like_the_generic_ones():
    p = _steps("trento-brittle-start")[0]
    bad = p.residuals([np.nan, 0.0], [0.0, 0.0, 0.0])
    assert bad.scaled == np.inf and QP.residuals(p, [np.nan, 0.0], [0.0, 0.0, 0.0]).scaled == np.inf
    huge = p.residuals([1e308, -1e308], [0.0, 0.0, 0.0])
    assert huge.scaled == np.inf


def test_the_lean_route_gives_the_generic_routes_answers():
    """Every step's answer of the lean route equals the generic route's (scipy.sparse pattern
    hashing, public OSQP API) to the verdict's tolerance; the lean workspace is set up once
    and then only its vectors are updated."""
    osqp = registry.solver("osqp")
    lean, generic = osqp.prepare(), osqp.prepare()
    hows = []
    for p in _steps("trento-brittle-start", n=20):
        a = osqp.solve(p, None, lean)
        plain = QP(p.P, p.q, p.A, p.l, p.u)  # no osqp_pattern: the generic route
        b = osqp.solve(plain, None, generic)
        assert a.status.ok and b.status.ok
        assert "lean route" in a.message and "lean" not in b.message
        np.testing.assert_allclose(a.z, b.z, rtol=0, atol=1e-6 * max(1.0, np.abs(b.z).max()))
        hows.append(a.info["workspace"])
    assert hows[0] == "setup" and set(hows[1:]) <= {"update vectors", "update matrices"}
    assert "update vectors" in hows[1:]
    assert sum(isinstance(k, tuple) and k[0] == "osqp_lean" for k in lean.store) == 1


def test_a_failed_solve_drops_the_lean_workspace():
    osqp = registry.solver("osqp", max_iter=1, polish=False)
    session = osqp.prepare()
    p = _steps("trento-brittle-start")[3]
    sol = osqp.solve(p, None, session)
    assert not sol.status.ok
    assert not any(isinstance(k, tuple) and k[0] == "osqp_lean" for k in session.store)


def test_moving_grid_linear_osqp_agrees_with_the_exact_steps():
    """A whole run through the lean route against enumeration on the same lagged QPs (the
    exact mode enumeration: equal to OSQP's verdict tolerance, 1e-6, step after step) and
    against moving_grid/enumeration (the exact fully implicit step: the lag error is first
    order in dt, DESIGN.md 3A; 2.4 % here)."""
    kw = dict(t_end=0.5, dt=0.01, cells=32, save_times=[], progress=False)
    lin = lcp_basal.simulate("trento-brittle-start", "moving_grid_linear", "osqp", **kw)
    exact_qp = lcp_basal.simulate("trento-brittle-start", "moving_grid_linear", "enumeration",
                                  **kw)
    ref = lcp_basal.simulate("trento-brittle-start", "moving_grid", "enumeration", **kw)
    assert lin.success and np.all(lin.status == "solved")
    np.testing.assert_allclose(lin.h, exact_qp.h, rtol=1e-5, atol=0)
    assert list(lin.mode) == list(exact_qp.mode)
    np.testing.assert_allclose(lin.h[-1], ref.h[-1], rtol=0.05)


def test_the_session_silencer_hides_fd1_and_sys_stdout_and_restores_them(capfd):
    q = _Quiet()
    with q:
        os.write(1, b"hidden from fd 1\n")
        print("hidden from sys.stdout")
    os.write(1, b"visible\n")
    print("also visible")
    out = capfd.readouterr().out
    assert "hidden" not in out and "visible" in out and "also visible" in out
    with q:  # reusable: the same silencer serves every solve of a session
        os.write(1, b"hidden again\n")
        print("hidden again")
    assert "hidden" not in capfd.readouterr().out


def test_osqp_prints_nothing_on_a_steady_flow(capfd):
    """OSQP says "Polishing not needed" through sys.stdout on every step of a steady flow
    (columbia): nothing reaches the caller's stdout."""
    assert _steps("columbia-decelerating")
    out = capfd.readouterr().out
    assert "Polishing" not in out and out == ""


def test_the_lag_check_on_the_compiled_sweep_equals_the_numpy_reference():
    """implicit_thickness takes gamma_b(h) from moving_grid's compiled forward sweep when the
    step carries the kernels, else from the numpy momentum solve: the same estimate to
    round-off (the sweep does not pivot)."""
    from lcp_basal_formulations.moving_grid import MovingGridStep
    steps = _steps("trento-brittle-start") + _steps("columbia-decelerating")
    compiled = [p for p in steps if p.step.kernels is not None]
    if not compiled:
        pytest.skip("numba is not installed: only the numpy reference runs")
    for p in compiled:
        for factor in (0.9, 1.05, 1.2):
            h = p.h_n * factor
            fast = p.implicit_thickness(h)
            kernels = p.step.kernels
            p.step.kernels = None
            try:
                slow = p.implicit_thickness(h)
            finally:
                p.step.kernels = kernels
            assert fast == pytest.approx(slow, rel=1e-9, abs=1e-15)
    assert isinstance(compiled[0].step, MovingGridStep)


def test_fine_grid_osqp_settings_take_fewer_admm_iterations_for_the_same_steps():
    """fixed_grid's OSQP_SETTINGS_FINE (no Ruiz scaling, rho = 1) against its defaults at
    N = 200 (issue 15): the same steps, every one solved, in fewer ADMM iterations (measured
    1450 -> 425 per solve; benchmarks/osqp_fixed_grid_study.py)."""
    from lcp_basal_formulations.fixed_grid import OSQP_SETTINGS, OSQP_SETTINGS_FINE
    kw = dict(t_end=0.02, dt=0.005, cells=200, save_times=[], progress=False)
    a = lcp_basal.simulate("columbia-decelerating", "fixed_grid", "osqp",
                           solver_options=OSQP_SETTINGS, **kw)
    b = lcp_basal.simulate("columbia-decelerating", "fixed_grid", "osqp",
                           solver_options=OSQP_SETTINGS_FINE, **kw)
    assert a.success and b.success and list(a.mode) == list(b.mode)
    per = [np.median(r.iterations[1:] / np.maximum(r.solves[1:], 1)) for r in (a, b)]
    assert per[1] < 0.5 * per[0]
    np.testing.assert_allclose(b.h, a.h, rtol=1e-4)


def test_osqp_adaptive_rho_settings_are_checked():
    from lcp_basal.errors import SettingError
    with pytest.raises(SettingError, match="adaptive_rho_tolerance = 0.5 must be >= 1"):
        registry.solver("osqp", adaptive_rho_tolerance=0.5)
    with pytest.raises(SettingError, match="adaptive_rho_interval = -1 must be an integer"):
        registry.solver("osqp", adaptive_rho_interval=-1)


def test_the_compiled_condensation_equals_the_numpy_reference():
    """v0, v1 (and so the QP) from formulations._lagged_kernel against the numpy/LAPACK
    reference path of MovingGridLinearStep, at the states of real runs (walls, floor,
    brittle and fragile beds)."""
    from lcp_basal_formulations import _lagged_kernel
    steps = [p for name in SCENES for p in _steps(name, cells=48)]
    compiled = [p for p in steps if getattr(p.step, "kernels", None) is not None]
    if not compiled or _lagged_kernel.KERNEL.get("auto")[1] != "numba":
        pytest.skip("numba is not installed: only the numpy reference runs")
    for p in compiled:
        v0, v1 = MovingGridLinearStep._condense(p.step)
        scale = np.abs(v0).max() + np.abs(v1).max() * abs(p.rate_scale)
        np.testing.assert_allclose(p.v0, v0, rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(p.v1, v1, rtol=0, atol=1e-12 * np.abs(v1).max())
        ref = MovingGridLinearStep.__new__(MovingGridLinearStep)
        kernels, p.step.kernels = p.step.kernels, None
        try:
            ref.__init__(p.step)
        finally:
            p.step.kernels = kernels
        np.testing.assert_allclose(p.q, ref.q, rtol=1e-10, atol=1e-13)
        np.testing.assert_allclose(p.P, ref.P, rtol=1e-10, atol=1e-13)


def _compiled_lagged():
    from lcp_basal_formulations import _lagged_kernel
    if _lagged_kernel.KERNEL.get("auto")[1] != "numba":
        pytest.skip("numba is not installed: only the numpy reference runs")
    return _lagged_kernel


def test_the_compiled_kkt_residuals_equal_their_python_body_bit_for_bit():
    """_lagged_kernel.kkt compiled against the same body run by Python (the residuals the core
    judges the lagged step by): equal to the last bit at random points, with and without the
    floor row, and inf where F overflows."""
    lk = _compiled_lagged()
    ns = lk.KERNEL.get("auto")[0]
    rng = np.random.default_rng(1515)
    for _ in range(400):
        p, qe, qd = rng.uniform(0, 1), *rng.normal(scale=10.0 ** rng.uniform(-9, 1), size=2)
        lo = -10.0 ** rng.uniform(-2, 3)
        up = math.inf if rng.uniform() < 0.5 else 10.0 ** rng.uniform(-2, 3)
        x = rng.normal(scale=10.0 ** rng.uniform(-3, 2), size=2)
        y = rng.normal(scale=10.0 ** rng.uniform(-3, 2), size=3)
        args = (p, qe, qd, lo, up, up != math.inf, *x, *y)
        assert ns.kkt(*args) == lk._kkt(*args)
    huge = (1.0, 0.0, 0.0, -1.0, math.inf, False, 1e308, -1e308, 0.0, 0.0, 0.0)
    assert ns.kkt(*huge) == lk._kkt(*huge) == (math.inf,) * 4 + (False,)


def test_the_compiled_read_makes_the_numpy_state():
    """moving_grid_linear's read on the compiled route (_lagged_kernel.profile) against its
    numpy reference (v0 + sigma v1 and moving_grid's _make_state), on the steps of real runs
    (walls, floor, brittle and fragile beds): the profile and depths to the bit, the shear
    rates too, the discharge to round-off (summed in order, not pairwise)."""
    _compiled_lagged()
    scene_names = SCENES
    seen = 0
    for name in scene_names:
        scene = lcp_basal.builtin_scene(name)
        form = MovingGridLinear(cells=48)
        osqp = registry.solver("osqp")
        session = osqp.prepare()
        enum = registry.solver("enumeration")
        state, t = form.initial_state(scene), 0.0
        for _ in range(12):
            t += 0.01
            posed = form.pose(scene, state, t, 0.01)
            if posed is None:
                break
            problem = getattr(posed, "problem", posed)
            if not isinstance(problem, MovingGridLinearStep):
                state = form.read(scene, state, problem, enum.solve(problem), t)
                continue
            sol = osqp.solve(problem, None, session)
            fast = form.read(scene, state, problem, sol, t)
            kernels, problem.step.kernels = problem.step.kernels, None
            try:
                slow = form.read(scene, state, problem, sol, t)
            finally:
                problem.step.kernels = kernels
            if fast.h > 0.0:
                seen += 1
            for f in ("t", "h", "e", "d", "mode", "surface_velocity", "basal_shear_rate",
                      "max_shear_rate", "data"):
                assert getattr(fast, f) == getattr(slow, f), f
            np.testing.assert_array_equal(fast.u, slow.u)
            np.testing.assert_array_equal(fast.y, slow.y)
            assert fast.discharge == pytest.approx(slow.discharge, rel=1e-14, abs=1e-300)
            state = fast
    assert seen > 20


def test_the_probe_finds_where_osqp_prints_and_a_python_level_silencer_hides_it(capfd):
    """_prints_at_fd_level: the installed osqp prints through sys.stdout only (its wheels'
    PySys_WriteStdout), so a session's silencer swaps sys.stdout and leaves fd 1 alone; a
    verbose OSQP solve under that silencer still reaches neither fd 1 nor sys.stdout."""
    import scipy.sparse as sp
    from lcp_basal.solvers.osqp_ import _osqp, _prints_at_fd_level, _quiet
    fd_level = _prints_at_fd_level()
    capfd.readouterr()
    session = registry.solver("osqp").prepare()
    q = _quiet(session)
    assert q.fd_level == fd_level
    if fd_level:
        pytest.skip("this osqp build may print below Python: the fd-level silencer stays")
    solver = _osqp().OSQP()
    one = sp.csc_matrix(np.ones((1, 1)))
    with q:
        solver.setup(one, np.ones(1), one, np.zeros(1), np.ones(1), verbose=True)
        solver.solve(raise_error=False)
        print("hidden from sys.stdout")
    print("visible")
    out = capfd.readouterr().out
    assert "OSQP" not in out and "hidden" not in out and "visible" in out
    # unsilenced, the same verbose setup and solve do print (so the assertion above could fail)
    other = _osqp().OSQP()
    other.setup(one, np.ones(1), one, np.zeros(1), np.ones(1), verbose=True)
    other.solve(raise_error=False)
    assert "OSQP" in capfd.readouterr().out


def test_the_lean_update_sends_only_what_changed():
    """The workspace keeps the bytes of the data last sent: the same problem twice is a
    vectors-only update, a changed P value a matrix update, and the answers equal a fresh
    workspace's (no stale bound or matrix value is kept)."""
    steps = _steps("columbia-decelerating", n=20)
    osqp = registry.solver("osqp")
    session = osqp.prepare()
    hows = []
    for p in steps:
        sol = osqp.solve(p, None, session)
        hows.append(sol.info["workspace"])
        fresh = osqp.solve(p, None, osqp.prepare())
        # e - d (what the step is; on a fragile bed gamma_max = 0 and e, d are not unique)
        assert sol.status.ok and fresh.status.ok
        assert sol.z[0] - sol.z[1] == pytest.approx(fresh.z[0] - fresh.z[1], rel=1e-7,
                                                    abs=1e-9)
    again = osqp.solve(steps[-1], None, session)
    assert again.info["workspace"] == "update vectors"
    assert hows[0] == "setup" and set(hows[1:]) <= {"update vectors", "update matrices"}


def test_the_read_state_builder_and_gamma_max_match_the_core_ones():
    """moving_grid_linear's _new_state is State(...) (every field, equal, same repr) and its
    _gamma_max is moving_grid's gamma_max to the bit, at thicknesses of real steps."""
    import dataclasses
    from lcp_basal.formulation import State
    from lcp_basal_formulations.moving_grid_linear import _gamma_max, _new_state
    names = [f.name for f in dataclasses.fields(State)]
    values = [0.5, 0.1, np.zeros(3), np.ones(3), 0.0, 1e-3, "detrain", 1.0, 0.05, 2.0, 3.0,
              None]
    fast, ref = _new_state(*values), State(*values)
    assert list(vars(fast)) == names
    assert repr(fast) == repr(ref) and dataclasses.replace(fast, h=0.2).h == 0.2
    for p in _steps("trento-brittle-start") + _steps("parez-stop"):
        for h in (0.0, p.h_n, 1.3 * p.h_n):
            assert _gamma_max(p.step, h) == float(p.step.gamma_max(h))


def test_the_lag_check_by_moving_grids_reduced_residual_equals_sweep_and_shear():
    """implicit_thickness on the compiled route takes r(h) from moving_grid's reduced residual
    (one call): the same number to the bit as the forward sweep, the basal shear rate and
    gamma_max taken one by one."""
    from lcp_basal_formulations.moving_grid_linear import _gamma_max
    steps = _steps("trento-brittle-start") + _steps("columbia-decelerating")
    compiled = [p for p in steps if p.step.kernels is not None]
    if not compiled:
        pytest.skip("numba is not installed: only the numpy reference runs")
    for p in compiled:
        k, P, K, vn, S = p.step.bind()
        for h in (0.9 * p.h_n, 1.05 * p.h_n):
            gamma_h = k.shear(P, K, vn, k.forward(P, K, vn, S, h), h)
            r_h = _gamma_max(p.step, h) - gamma_h if h > p.h_n else gamma_h
            r_n = p.gmax - p.g0 if h > p.h_n else p.g0
            if r_h == r_n:
                continue
            expected = h - r_h * (h - p.h_n) / (r_h - r_n)
            if p.H is not None and h >= p.H and h > p.h_n and r_h <= 0.0:
                expected = h
            expected = min(max(expected, 0.0), math.inf if p.H is None else p.H)
            assert p.implicit_thickness(h) == expected


def test_an_answer_of_the_lean_route_is_not_overwritten_by_the_next_solve():
    """The lean route keeps the extension's solution arrays without copying them only where
    they are fresh arrays (osqp 1.x): the first answer stays as it was after later solves in
    the same workspace."""
    steps = _steps("columbia-decelerating", n=6)
    osqp = registry.solver("osqp")
    session = osqp.prepare()
    first = osqp.solve(steps[0], None, session)
    kept_z, kept_y = first.z.copy(), first.info["y"].copy()
    for p in steps[1:]:
        osqp.solve(p, None, session)
    np.testing.assert_array_equal(first.z, kept_z)
    np.testing.assert_array_equal(first.info["y"], kept_y)
    ws = next(v for k, v in session.store.items() if k[0] == "osqp_lean")
    import osqp
    if osqp.__version__.startswith("1."):  # its pybind11 solution copies x and y out
        assert ws["fresh"] is True
