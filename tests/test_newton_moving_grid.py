"""moving_grid with casadi_newton: no false success at rest, bypass plateaus labelled as such,
and the numpy and CasADi evaluations of the step being the same equations (issue 11, items 5,
9 and "physics written once").

Runs are short (64-100 cells, 1-3.4 s of flow). The regression tests below failed at commit
c62d28f (the old verdict, a monotone Newton search, the similarity thickness as the first
step's guess, labels from round-off) and pass now: the false rest, S' - 1 = 1.4e-3, the
watchdog and the bypass labels. The S' - 1 = 1.4e-2 run (tan theta = 1.001 tan phi_e) is the
acceptance case of the issue; it also grew at c62d28f.
"""

import math
from dataclasses import dataclass

import numpy as np
import pytest

import lcp_basal
from lcp_basal import physics
from lcp_basal.analytic import SimilaritySolution
from lcp_basal.errors import ConvergenceError, SettingError
from lcp_basal.problems.residuals import box_residuals
from lcp_basal.solvers.base import Solution, Solver, Status
from lcp_basal.solvers.casadi_newton import CasadiNewton
from lcp_basal.solvers.enumeration import Enumeration
from lcp_basal_formulations.moving_grid import (MovingGrid, MovingGridStep, _symbolic_residual,
                                                first_step_thickness)

PAREZ = lcp_basal.builtin_scene("parez-brittle-start")


def near_threshold(factor):
    """Parez's brittle bed without floor, tilted from rest to tan(theta) = factor tan(phi_e)."""
    deg = math.degrees(math.atan(factor * PAREZ.tan_phi_e))
    return PAREZ.replace(floor=None, protocol=lcp_basal.Protocol.constant(deg))


def similarity_of(scene):
    return SimilaritySolution(scene.tan_theta(0), scene.g_perp(0), scene.tan_phi_c,
                              scene.tan_phi_e, scene.grains.chi, scene.grains.D)


# --------------------------------------------------------------------------------------------
# item 5: a driven bed from rest never "succeeds" at rest


@dataclass(frozen=True)
class FalseRest(Solver):
    """Claims the arrest branch of a step from rest: e = 0 (so h = h_arrest) with velocities
    5 % below the momentum solution there, which makes gamma_b <= gamma_max."""

    name = "false_rest"
    accepts = (MovingGridStep,)

    def _solve(self, problem, warm_start, session):
        v = 0.95 * problem.solve_momentum(problem.h_arrest)
        z = np.concatenate((v, [0.0, 0.0])) / problem.U
        return Solution(z=z, status=Status.SOLVED, message="at rest")


def test_a_false_rest_from_rest_is_rejected():
    """The answer meets both pairs and, in F's own scaling (momentum rows divided by their
    diagonals, ~1e10 here), its natural-map residual is far below 1e-9; the verdict judges the
    momentum rows as velocity errors (5 %) and rejects it, and the run fails with a typed
    error instead of reporting a flow that never starts."""
    scene = near_threshold(1.001)
    form = MovingGrid(cells=100)
    step = form.pose(scene, form.initial_state(scene), 0.01, 0.01)
    raw = FalseRest()._solve(step, None, None).z
    v, h = step.unpack(raw)
    assert h < step.h_arrest  # e = 0: the residual clamps the layer at h_arrest
    assert step.basal_shear_rate(v, step.h_arrest) <= step.gamma_max(step.h_arrest)
    assert box_residuals(raw, step.F(raw), step.lb, step.ub).natural < 1e-9  # the old trap
    sol = FalseRest().solve(step)
    assert sol.status is Status.REJECTED and sol.info["claimed"] == "solved"
    assert sol.residuals.scaled > 0.01
    with pytest.raises(ConvergenceError):
        lcp_basal.simulate(scene, "moving_grid", FalseRest(), t_end=0.05, dt=0.01, cells=100,
                           save_times=[], progress=False)


@pytest.mark.parametrize("factor,rtol", [(1.001, 1e-6), (1.0001, 2e-5)],
                         ids=["S'-1=1.4e-2", "S'-1=1.4e-3"])
def test_a_bed_just_above_threshold_grows_like_the_similarity_solution(factor, rtol):
    """tan(theta) = factor tan(phi_e), no walls, no floor, from rest: both solvers entrain at
    every step, end within 1 % of (5.18) after 1 s, and agree (the guess of the first step
    and the watchdog: at c62d28f casadi_newton stalled at 1.0001 with 100 cells, and reported a
    first step 25 % thin as solved with 200). At S' - 1 = 1.4e-3 the verdict accepts the first step's guess,
    1.1e-5 from enumeration's root: its shear-rate scale U/h is 1/(2.5 (S' - 1)) = 290 times
    gamma_max there, hence rtol 2e-5. (At tan theta = 1.001 tan phi_e both solvers grew at
    c62d28f as well; at 1.0001 casadi_newton raised ConvergenceError on the first step.)"""
    scene = near_threshold(factor)
    sim = similarity_of(scene)
    kw = dict(t_end=1.0, dt=0.01, cells=100, save_times=[], progress=False)
    # the Python iteration (the watchdog and the guess are its subject) and the one call per
    # step (in CasADi's virtual machine: nothing to compile), which iterates to round-off
    runs = {s: lcp_basal.simulate(scene, "moving_grid", s.split(":")[0], **kw,
                                  solver_options={"one_call": s.split(":")[1]} if ":" in s
                                  else None)
            for s in ("enumeration", "casadi_newton:off", "casadi_newton:vm")}
    for s, res in runs.items():
        assert res.success, (s, res.message)
        assert np.all(res.mode[1:] == "entrain"), s
        assert np.all(np.diff(res.h) > 0.0), s
        assert res.h[-1] == pytest.approx(float(sim.h(res.t[-1])), rel=0.01), s
    a, b, c = runs["enumeration"], runs["casadi_newton:off"], runs["casadi_newton:vm"]
    np.testing.assert_allclose(b.h, a.h, rtol=rtol, atol=0.0)
    np.testing.assert_allclose(c.h, a.h, rtol=rtol, atol=0.0)
    assert np.mean(b.iterations[1:]) < 3.0   # Newton needs its guess and no more
    assert np.mean(c.iterations[1:]) <= 4.0  # ... and to round-off, one or two more


def test_first_step_thickness_is_the_first_backward_euler_step():
    """The continuous first step (Bessel functions, module docstring of moving_grid) against
    the discrete one at N = 400 (O(deta^2) apart: 0.07-0.15/N^2 measured, 5.3/N^2 at S' = 31
    where the basal layer is thin), and its limit S' -> 1: (5/3)^(2/3) times the similarity
    thickness (5.18) at dt."""
    dt = 0.01
    for excess, c2 in ((1e-6, 0.2), (1e-3, 0.2), (0.1, 0.2), (1.0, 0.2), (30.0, 6.0)):
        tt = PAREZ.tan_phi_e + excess * (PAREZ.tan_phi_e - PAREZ.tan_phi_c)
        scene = PAREZ.replace(floor=None,
                              protocol=lcp_basal.Protocol.constant(math.degrees(math.atan(tt))))
        form = MovingGrid(cells=400)
        step = form.pose(scene, form.initial_state(scene), dt, dt)
        h1 = step.unpack(Enumeration().solve(step).z)[1]
        guess = first_step_thickness(scene.tan_theta(0), scene.g_perp(0), scene.tan_phi_c,
                                     scene.tan_phi_e, scene.grains.chi, scene.grains.D, dt)
        assert guess == pytest.approx(h1, rel=c2 / 400 ** 2), excess
        assert step.h_guess == guess
    scene = near_threshold(1.0 + 1e-9)
    ratio = first_step_thickness(scene.tan_theta(0), scene.g_perp(0), scene.tan_phi_c,
                                 scene.tan_phi_e, scene.grains.chi, scene.grains.D, dt) \
        / similarity_of(scene).h(dt)
    assert ratio == pytest.approx((5.0 / 3.0) ** (2.0 / 3.0), rel=1e-6)


def test_the_monotone_search_stalls_where_the_watchdog_converges():
    """The second step at S' - 1 = 1.4e-3 from 20 % below its answer: a step in h at fixed
    velocities raises the merit ~1000x before the next restores it, so backtracking on every
    step (watchdog = 0) stalls; full Newton steps converge in a few iterations."""
    scene = near_threshold(1.0001)
    form = MovingGrid(cells=100)
    state = form.initial_state(scene)
    first = form.pose(scene, state, 0.01, 0.01)
    state = form.read(scene, state, first, Enumeration().solve(first), 0.01)
    ref = form.pose(scene, state, 0.02, 0.01)
    h2 = ref.unpack(Enumeration().solve(ref).z)[1]
    outcome = {}
    for watchdog in (0, 5):
        step = form.pose(scene, state, 0.02, 0.01)
        step.h_guess = 0.8 * h2
        step.restarts = lambda: iter(())
        outcome[watchdog] = CasadiNewton(watchdog=watchdog, one_call="off").solve(step)
    assert not outcome[0].status.ok
    good = outcome[5]
    assert good.status.ok and good.iterations <= 10
    assert good.info["full_steps"] > 0
    assert step.unpack(good.z)[1] == pytest.approx(h2, rel=1e-8)
    with pytest.raises(SettingError, match="watchdog"):
        CasadiNewton(watchdog=-1)


# --------------------------------------------------------------------------------------------
# item 9: a bypass plateau is labelled bypass


def test_a_bypass_plateau_is_labelled_bypass_by_newton():
    """A brittle flow entrains, then theta drops below phi_c: gamma_b falls from gamma_max to 0
    at constant h (bypass), then the layer detrains and stops. casadi_newton's labels come
    from the verdict tol (settle/_classify) and equal enumeration's; at c62d28f every bypass
    step was labelled 'detrain' (h drifting by round-off; 20 of 20 steps here)."""
    base = lcp_basal.builtin_scene("trento-brittle-start")
    scene = base.replace(protocol=lcp_basal.Protocol.steps([(0.0, 41.4), (3.0, 28.0)]))
    kw = dict(t_end=3.4, dt=0.01, cells=64, save_times=[], progress=False)
    a = lcp_basal.simulate(scene, "moving_grid", "enumeration", **kw)
    b = lcp_basal.simulate(scene, "moving_grid", "casadi_newton", **kw)
    assert a.success and b.success, b.message
    bypass = a.mode == "bypass"
    assert bypass.sum() >= 10 and "detrain" in set(a.mode)
    assert list(b.mode) == list(a.mode)
    np.testing.assert_allclose(b.h, a.h, rtol=1e-6, atol=0.0)
    # an iterative solver's sub-tol changes are snapped: the plateau is exactly flat
    assert np.ptp(b.h[bypass]) == 0.0 and np.all(b.e[bypass] == 0) and np.all(b.d[bypass] == 0)
    assert np.all(b.basal_shear_rate[bypass] > 0.0)


# --------------------------------------------------------------------------------------------
# physics written once: the numpy F and the traced CasADi F at random states


def random_step(rng, *, fragile, floor, from_rest, walls):
    """A MovingGridStep with random (valid) numbers for the given structure, N in [8, 40)
    (the generator of tests/test_moving_grid_kernel.py, without compiled kernels)."""
    from test_moving_grid_kernel import random_step as kernel_random_step
    return kernel_random_step(rng, fragile=fragile, floor=floor, from_rest=from_rest,
                              walls=walls, N=int(rng.integers(8, 40)))[1]


STRUCTURES = [dict(fragile=f, floor=fl, from_rest=r, walls=w)
              for f in (False, True) for fl in (False, True) for r in (False, True)
              for w in (False, True)]


@pytest.mark.parametrize("structure", STRUCTURES,
                         ids=["{}{}{}{}".format("fragile" if s["fragile"] else "brittle",
                                                "-floor" if s["floor"] else "",
                                                "-rest" if s["from_rest"] else "",
                                                "-walls" if s["walls"] else "")
                              for s in STRUCTURES])
def test_numpy_and_casadi_evaluate_the_same_equations(structure):
    """Random steps and random z (rates of either sign, so h also meets the h_arrest clamp):
    the traced F(z, p) equals the numpy F to round-off of each row's terms."""
    ca = pytest.importorskip("casadi")
    rng = np.random.default_rng(abs(hash(tuple(structure.values()))) % 2 ** 32)
    for _ in range(4):
        step = random_step(rng, **structure)
        assert step.structure[2] == (structure["fragile"] and not structure["floor"])
        zs, ps = ca.SX.sym("z", step.n), ca.SX.sym("p", step.p.size)
        fun = ca.Function("F", [zs, ps], [_symbolic_residual(step.structure)(zs, ps)])
        for _ in range(5):
            z = rng.standard_normal(step.n)
            z[step.N:] = rng.uniform(-2.0, 2.0, step.n - step.N)
            traced = np.array(fun(z, step.p)).ravel()
            numpy_F = step.F(z)
            size = np.maximum(1.0, np.abs(numpy_F)) + np.abs(z)
            assert np.all(np.abs(traced - numpy_F) <= 1e-12 * size)
        h = step.h_arrest * 10.0 ** rng.uniform(0, 4)
        assert step.gamma_max(h) == pytest.approx(float(physics.gamma_max(
            h, step.g_perp, step.tan_phi_e, step.tan_phi_c, step.chi, step.D)), rel=1e-15)


# --------------------------------------------------------------------------------------------
# the MCP view posed without ParametricMCP's checks, and the starting point on the compiled
# route (issue 15)


@pytest.mark.parametrize("structure", STRUCTURES,
                         ids=["{}{}{}{}".format("fragile" if s["fragile"] else "brittle",
                                                "-floor" if s["floor"] else "",
                                                "-rest" if s["from_rest"] else "",
                                                "-walls" if s["walls"] else "")
                              for s in STRUCTURES])
def test_mcp_data_pass_the_checks_and_the_compiled_start_equals_the_numpy_one(structure):
    """The MCP data a step sets without checks are those the checked constructor accepts and
    keeps (bounds, parameters, sizes); the compiled route's starting point (forward sweep and
    back-substitution) equals the numpy one (gtsv and pack) to round-off of the velocities, at
    guesses below, near and (with a floor) at the floor."""
    from lcp_basal.problems import ParametricMCP
    pytest.importorskip("numba", reason="numba is not installed: only the numpy route exists")
    from lcp_basal_formulations import _moving_grid_kernel
    from test_moving_grid_kernel import random_step as kernel_random_step
    numba_kernels = _moving_grid_kernel.get("numba")
    rng = np.random.default_rng(abs(hash(tuple(structure.values()))) % 2 ** 32 + 7)
    for _ in range(4):
        fast, ref = kernel_random_step(rng, kernels=numba_kernels, N=int(rng.integers(8, 300)),
                                       **structure)
        checked = ParametricMCP(_symbolic_residual(ref.structure), ref.lb, ref.ub, ref.p,
                                structure=ref.structure)
        for a, b in ((checked.lb, ref.lb), (checked.ub, ref.ub), (checked.p, ref.p),
                     (fast.lb, ref.lb), (fast.ub, ref.ub), (fast.p, ref.p)):
            np.testing.assert_array_equal(a, b)
        assert ref.p.size == ref.N + 13 and ref.lb.size == ref.n == checked.n
        assert ref.F_p is _symbolic_residual(ref.structure) and ref.jac is None
        z = np.full(ref.n, 0.1)
        np.testing.assert_array_equal(ref.F(z), ref._F(z))   # F(z) is the numpy map
        base = max(ref.h_n, ref.h_scale)
        guesses = list(base * 10.0 ** rng.uniform(-0.5, 0.5, 2))
        if ref.H is not None:
            guesses.append(2.0 * ref.H)   # clipped to the floor: the floor multiplier is set
        for h in guesses:
            fast._x0 = ref._x0 = None
            fast.h_guess = ref.h_guess = h
            zf, zr = fast.x0, ref.x0
            assert zf.shape == zr.shape == (ref.n,)
            vmax = max(np.abs(zr[:ref.N]).max(), 1e-300)
            assert np.all(np.abs(zf[:ref.N] - zr[:ref.N]) <= 1e-11 * vmax)
            np.testing.assert_allclose(zf[ref.N:], zr[ref.N:], rtol=1e-9, atol=1e-12 * vmax)
