"""moving_grid_linear: the start from rest through the loop, the validity check of the lag,
labels from the verdict tolerance, and Lemke on a steady flow (issue 11, items 4, 7, 8, 9).

The validity cases are those of issue 11 item 8 (Trento with chi = 1e2, 1e4, or W = 1e-4 m):
``moving_grid``/``enumeration`` ends at the entrainment locus ``h_e``, the lagged formulation
at 1.6-2 ``h_e`` -- O(1) wrong with every step "solved" -- and must say so.
"""

import warnings

import numpy as np
import pytest

import lcp_basal
from lcp_basal import Grains, Walls
from lcp_basal.errors import ConvergenceError, SettingError, ValidityWarning
from lcp_basal.formulation import Request
from lcp_basal.scene import InitialState
from lcp_basal_formulations.moving_grid import MovingGridStep
from lcp_basal_formulations.moving_grid_linear import MovingGridLinear, MovingGridLinearStep

TRENTO = lcp_basal.builtin_scene("trento-brittle-start")

#: issue 11 item 8: the lagged step is far longer than the viscous time of the layer
INVALID = {
    "chi=1e2": TRENTO.replace(grains=Grains(TRENTO.tan_phi_c, 1e2, TRENTO.grains.D)),
    "chi=1e4": TRENTO.replace(grains=Grains(TRENTO.tan_phi_c, 1e4, TRENTO.grains.D)),
    "W=1e-4": TRENTO.replace(walls=Walls(1e-4, 0.3)),
}


def run(scene, formulation="moving_grid_linear", solver="enumeration", **kw):
    kw.setdefault("save_times", [])
    return lcp_basal.simulate(scene, formulation=formulation, solver=solver, progress=False,
                              **kw)


def validity_warnings(record):
    return [w for w in record if issubclass(w.category, ValidityWarning)]


# ------------------------------------------------------------------------------------------
# the start from rest is a request the loop solves


def test_start_from_rest_is_posed_as_a_request_for_the_start_solver():
    form = MovingGridLinear(cells=16)
    posed = form.pose(TRENTO, form.initial_state(TRENTO), 0.01, 0.01)
    assert isinstance(posed, Request)
    assert isinstance(posed.problem, MovingGridStep) and posed.problem.from_rest
    assert posed.solver == "enumeration" and "start from rest" in posed.reason


def test_start_from_rest_is_solved_and_counted_by_the_loop():
    """The first step is a solve of the loop (status, solves, time), not a hidden one, and gives
    moving_grid/enumeration's first step exactly; the next steps are the lagged QP."""
    lin = run(TRENTO, cells=32, t_end=0.03, dt=0.01)
    ref = run(TRENTO, formulation="moving_grid", cells=32, t_end=0.01, dt=0.01)
    assert lin.status[0] == "solved" and lin.solves[0] == 1 and lin.iterations[0] > 0
    assert lin.h[1] == ref.h[1] > 0.0
    assert np.all(lin.status == "solved")


def test_start_solver_setting():
    with pytest.raises(SettingError, match="start_solver = 3 must be the name"):
        MovingGridLinear(start_solver=3)
    with pytest.raises(SettingError, match="not a registered solver"):
        MovingGridLinear(start_solver="no-such-solver")
    with pytest.raises(SettingError, match="does not accept the fully implicit step"):
        MovingGridLinear(start_solver="osqp")  # a QP solver cannot take the nonlinear step
    with pytest.raises(SettingError, match="on_invalid = 'loud' must be one of"):
        MovingGridLinear(on_invalid="loud")
    with pytest.raises(SettingError, match="on_invalid = True"):
        MovingGridLinear(on_invalid=True)


# ------------------------------------------------------------------------------------------
# item 8: the lagged formulation knows its limits


@pytest.mark.parametrize("name", list(INVALID))
def test_the_lag_beyond_the_viscous_time_is_reported_once(name):
    scene = INVALID[name]
    h_e = scene.h_e(0.0)
    ref = run(scene, formulation="moving_grid", cells=16, t_end=0.5, dt=0.01)
    assert ref.h[-1] == pytest.approx(h_e, rel=1e-6)  # the exact answer: the locus
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        lin = run(scene, cells=16, t_end=0.5, dt=0.01)
    assert lin.success and lin.h[-1] > 1.5 * h_e  # O(1) wrong, every step "solved"...
    (w,) = validity_warnings(record)              # ... and now said so, once
    msg = str(w.message)
    assert "times the viscous time" in msg and "not reported" in msg
    assert "use a step dt below the viscous time" in msg and "moving_grid" in msg  # the fix


@pytest.mark.parametrize("name", list(INVALID))
def test_on_invalid_raise_refuses_with_the_reason_and_the_fix(name):
    with pytest.raises(ConvergenceError, match=r"times the viscous time.*moving_grid") as exc:
        run(INVALID[name], cells=16, t_end=0.5, dt=0.01,
            formulation_options={"on_invalid": "raise"})
    assert exc.value.diagnostics["dt_over_t_v"] > 1.0


def test_the_a_posteriori_estimate_catches_a_fragile_sawtooth():
    """Columbia decelerating with chi = 10: dt is only 0.08 t_v, but the lagged wall source
    makes the fragile layer overshoot gamma_b = 0 step after step (entrain/detrain sawtooth,
    h 100 % off by 0.4 s); the secant estimate of the lag error flags it."""
    columbia = lcp_basal.builtin_scene("columbia-decelerating")
    scene = columbia.replace(grains=Grains(columbia.tan_phi_c, 10.0, columbia.grains.D))
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        lin = run(scene, cells=32, t_end=0.4)
    ref = run(scene, formulation="moving_grid", cells=32, t_end=0.4)
    assert np.max(np.abs(lin.h - ref.h) / ref.h) > 0.5
    (w,) = validity_warnings(record)
    msg = str(w.message)
    assert "misplace the step although dt" in msg and "use a smaller step dt" in msg
    assert 0.2 < float(msg.split("t = ")[1].split(" s")[0]) < 0.3


def test_on_invalid_ignore_skips_the_check(monkeypatch):
    calls = []
    original = MovingGridLinearStep.implicit_thickness
    monkeypatch.setattr(MovingGridLinearStep, "implicit_thickness",
                        lambda self, h: calls.append(h) or original(self, h))
    with warnings.catch_warnings():
        warnings.simplefilter("error", ValidityWarning)
        run(INVALID["chi=1e4"], cells=16, t_end=0.2, dt=0.01,
            formulation_options={"on_invalid": "ignore"})
    assert calls == []


def test_one_warning_per_run_with_a_shared_instance():
    form = MovingGridLinear(cells=16)
    for _ in range(2):
        with warnings.catch_warnings(record=True) as record:
            warnings.simplefilter("always")
            res = run(INVALID["chi=1e4"], formulation=form, t_end=0.3, dt=0.01)
        assert len(validity_warnings(record)) == 1
    # the run's record travels with the state
    assert res.success


@pytest.mark.parametrize("name", lcp_basal.builtin_scene_names())
def test_no_validity_warning_on_the_built_in_scenes_at_their_dt(name):
    """Built-in scenes at their own dt stay inside the validity range (largest dt/t_v 0.28 and
    lag error estimate 0.19, at the first lagged step of a brittle start; parez-stop runs to
    its arrest at 6.2 s). Fewer cells and shorter runs than the scenes' own, to stay fast
    (at their own cells and t_end there is no warning either)."""
    scene = lcp_basal.builtin_scene(name)
    # parez-stop to just past its arrest, with osqp: enumeration's 2-variable QP costs ~10 ms
    # a step, and the check does not depend on the solver
    kw = (dict(t_end=6.5, solver="osqp") if name == "parez-stop"
          else dict(t_end=min(scene.run.t_end, 2.0)))
    with warnings.catch_warnings():
        warnings.simplefilter("error", ValidityWarning)
        res = run(scene, cells=32, **kw)
    assert res.success
    if name == "parez-stop":
        assert res.mode[-1] == "rest" and res.h[-1] == 0.0


# ------------------------------------------------------------------------------------------
# item 9: labels follow from the verdict tolerance


@pytest.mark.parametrize("name,dt", [("parez-fragile-start", 0.005), ("parez-stop", 0.005)])
def test_floor_steps_are_labelled_floor_with_a_loose_osqp(name, dt):
    """OSQP converged to its verdict tolerance (1e-6) leaves h a few 1e-10 m under the floor:
    the old 1e-12 snap labelled the first lagged step of parez-fragile-start (which jumps to
    the floor) "detrain" at H - h = 1.8e-10 m. Within tol of H a step is a floor step, snapped
    onto it. (parez-stop, which starts on the floor, is the companion case.)"""
    scene = lcp_basal.builtin_scene(name)
    res = run(scene, solver="osqp", cells=32, t_end=1.0, dt=dt,
              solver_options={"eps_abs": 1e-6, "eps_rel": 1e-6, "polish": False})
    tol = lcp_basal.registry.solver("osqp").tol
    near = np.abs(res.h[1:] - scene.H) <= tol * scene.H
    assert near.sum() >= 190
    assert set(res.mode[1:][near]) == {"floor"}
    assert np.all(res.h[1:][near] == scene.H)


# ------------------------------------------------------------------------------------------
# item 4: Lemke on a steady Columbia flow


@pytest.mark.parametrize("cells", [64, 200])
def test_lemke_keeps_a_steady_columbia_flow(cells):
    """A steady flow over the fragile bed at 25.8 deg: every step is (almost) a bypass and the
    QP data are round-off-sized. The old verdict rejected Lemke at 1.6e-9-2.2e-9 > 1e-9; posed
    in m/s the new one passed it at 9e-10 (Lemke's lexicographic ties are 1e-9 wide); posed
    dimensionless (shear-rate rows relative to the step's scale) it is solved to round-off."""
    columbia = lcp_basal.builtin_scene("columbia-decelerating")
    steady = columbia.replace(initial=InitialState("steady", theta_deg=25.8))
    res = run(steady, solver="lemke", cells=cells, t_end=0.25)
    assert res.success and np.all(res.status == "solved")
    assert np.max(res.residual) <= 1e-12
    h0 = res.h[0]
    assert np.max(np.abs(res.h - h0)) <= 1e-3 * h0  # it stays (nearly) steady


# ------------------------------------------------------------------------------------------
# a lagged step that is not a convex QP (k < 0) is taken fully implicitly

#: found by the stress suite's property test: a fragile bed with walls, tilted 20 -> 27 -> 35
#: deg; at t = 0.53 s the old profile makes thickening raise the lagged basal shear (k < 0)
NONCONVEX = lcp_basal.Scene(
    grains=Grains(0.5625, 1.0, 0.0625), bed=lcp_basal.Bed("fragile"),
    protocol=lcp_basal.Protocol(((0.0, 20.0, 0.0), (0.25, 27.0, 0.0), (0.5, 35.0, 0.03125))),
    initial=InitialState("rest"), walls=Walls(0.5, 0.5),
    run=lcp_basal.RunSettings(t_end=1.0, dt=0.01, cells=32, save_times=(0.3, 0.6)))


class _Recording(MovingGridLinear):
    """Keeps what every step posed (in class-level lists: the loop may copy the instance), and
    the time of the step being posed."""

    posed = []
    t_new = [None]

    def pose(self, scene, state, t_new, dt):
        _Recording.t_new[0] = t_new
        posed = super().pose(scene, state, t_new, dt)
        _Recording.posed.append((t_new, posed))
        return posed


def test_a_nonconvex_lagged_step_is_taken_fully_implicitly_by_every_solver(monkeypatch):
    """k < 0 (thickening would raise the lagged basal shear): OSQP failed such a step
    ("problem non convex"), Lemke ended on a secondary ray, and enumeration returned one of the
    two solutions of the lagged LCP. The stress suite's scene that reached it (NONCONVEX) got
    there through a lagged step whose profile reversed, which is now itself taken fully
    implicitly (below), so the sign is forced here on the steps to 0.53 and 0.53125 s: they are
    posed for the start solver, reported, and the three solvers give the same run."""
    original = MovingGridLinearStep.__init__

    def forced(self, nonlinear):
        original(self, nonlinear)
        if 0.515 < _Recording.t_new[0] <= 0.535:
            self.convex = False

    monkeypatch.setattr(MovingGridLinearStep, "__init__", forced)
    runs = {}
    for solver in ("osqp", "lemke", "enumeration"):
        _Recording.posed = []
        with warnings.catch_warnings(record=True) as record:
            warnings.simplefilter("always")
            res = lcp_basal.simulate(NONCONVEX, formulation=_Recording, solver=solver,
                                     cells=32, progress=False)
        assert res.success, res.message
        requests = [(t, p) for t, p in _Recording.posed
                    if isinstance(p, Request) and "not convex" in p.reason]
        assert [t for t, _ in requests] == pytest.approx([0.53, 0.53125])  # a breakpoint at 0.53125
        assert all(isinstance(p.problem, MovingGridStep) and p.solver == "enumeration"
                   for _, p in requests)
        msgs = [str(w.message) for w in validity_warnings(record)]
        assert any("not a convex QP" in m and "fully implicitly" in m for m in msgs)
        runs[solver] = res
    for solver in ("osqp", "lemke"):
        np.testing.assert_allclose(runs[solver].h, runs["enumeration"].h, rtol=1e-9, atol=0)


def test_adaptive_steps_keep_to_the_viscous_time_of_the_lag():
    """Step doubling sees only the difference of two lagged solutions; without the bound of
    ``largest_step`` it grew the steps to 7.7 t_v here (many ValidityWarnings) and ended 1e-5
    above h_e (osqp), 2.2e-6 (enumeration): beyond the locus a brittle bed cannot give back."""
    scene = TRENTO.replace(walls=Walls(1e-2, 0.3))
    h_e = scene.h_e(0.0)
    chi_D = scene.grains.chi * scene.grains.D
    for solver in ("osqp", "enumeration"):
        with warnings.catch_warnings():
            warnings.simplefilter("error", ValidityWarning)
            res = run(scene, solver=solver, t_end=5.0, rtol=1e-4)
        assert res.success
        dt = np.diff(res.t)
        t_v = res.h[:-1] ** 1.5 / (chi_D * np.sqrt(scene.g_perp(0.0)))
        flowing = res.h[:-1] > 0
        assert np.all(dt[flowing] <= t_v[flowing] * (1 + 1e-9))
        assert res.h[-1] <= h_e * (1 + 1e-6)
        assert res.h[-1] == pytest.approx(h_e, rel=1e-6)


def test_the_largest_step_is_the_viscous_time_and_none_at_rest():
    form = MovingGridLinear(cells=16)
    state = form.initial_state(TRENTO)
    assert state.h == 0.0 and form.largest_step(TRENTO, state) == float("inf")
    moving = lcp_basal.simulate(TRENTO, "moving_grid_linear", t_end=0.1, dt=0.01, cells=16,
                                progress=False, save_times=[])
    h = moving.h[-1]
    t_v = h ** 1.5 / (TRENTO.grains.chi * TRENTO.grains.D * np.sqrt(TRENTO.g_perp(0.1)))
    from dataclasses import replace
    assert form.largest_step(TRENTO, replace(state, h=h, t=0.1)) == pytest.approx(t_v,
                                                                                  rel=1e-8)


def test_a_polished_osqp_answer_is_not_snapped_to_its_tolerance():
    """The two-variable QP's answer is exact once OSQP's polish succeeds: its sub-tol changes
    of h are kept (formulations.moving_grid_linear._resolved), so the approach to h_e does not
    freeze 5.7e-6 short of it at tol = 1e-6, as it did when every change below tol was
    snapped; enumeration's answer (tol 1e-9) reaches the same thickness."""
    scene = TRENTO.replace(walls=Walls(1e-2, 0.3))
    h_e = scene.h_e(0.0)
    h = {s: run(scene, solver=s, t_end=5.0, dt=0.01).h[-1] for s in ("osqp", "enumeration")}
    assert h["osqp"] == pytest.approx(h_e, rel=1e-9)
    assert h["osqp"] == pytest.approx(h["enumeration"], rel=1e-10)


def test_a_lagged_profile_that_reverses_the_flow_is_taken_fully_implicitly():
    """Found by the stress suite's property test: a floor-bound fragile layer lowered from 25
    to 6 deg detrains to rest; the lagged profile of its arrest step overshot through zero
    (the whole layer at -7 mm/s, h = 0.29 m where moving_grid arrests); that step is now the
    fully implicit one, reported once, and the run ends at rest as moving_grid's does."""
    scene = lcp_basal.Scene(
        grains=Grains(0.25, 0.25, 0.0625), bed=lcp_basal.Bed("fragile"),
        protocol=lcp_basal.Protocol(((0.0, 5.0, 0.0), (0.0546875, 25.0, 0.0),
                                     (0.453125, 6.0, 0.0))),
        initial=InitialState("rest"), floor=lcp_basal.Floor(1.0),
        run=lcp_basal.RunSettings(t_end=1.0, dt=0.01, cells=32, save_times=(0.3, 0.6)))
    ref = lcp_basal.simulate(scene, progress=False)
    for solver in ("osqp", "enumeration"):
        with warnings.catch_warnings(record=True) as record:
            warnings.simplefilter("always")
            res = lcp_basal.simulate(scene, "moving_grid_linear", solver, progress=False)
        (w,) = validity_warnings(record)
        assert "reverses the flow" in str(w.message) and "fully implicitly" in str(w.message)
        assert all(float(p.u.min()) >= 0.0 for p in res.profiles)
        assert res.h[-1] == ref.h[-1] == 0.0 and res.mode[-1] == "rest"
        # both arrest in the last step; before it the lag's first-order error while
        # detraining (it detrains later: 0.43 m against 0.30 m a step before the arrest)
        assert res.h[-2] > 0.0 and ref.h[-2] > 0.0
        on_floor = res.t < 0.45
        np.testing.assert_allclose(res.h[on_floor], ref.h[on_floor], rtol=1e-12, atol=0)
