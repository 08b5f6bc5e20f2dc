"""Stress suite, adaptive steps (``simulate(..., rtol=...)``): the extremes of
``test_extremes.py`` run with error-controlled steps, for every expected-working pair.

Each case keeps the invariants of :func:`check_invariants` and its physical expectation, and the
cost of a run is bounded: at most :data:`MAX_STEPS` accepted steps (a step-size collapse would
exceed it or stop with a typed :class:`~lcp_basal.errors.ConvergenceError` saying why, which is
accepted only where a case says so). Analytic values are checked to the suite's 5 %; the
accuracy itself is the subject of ``tests/test_adaptive.py`` and the benchmark.
"""

import math

import numpy as np
import pytest

import lcp_basal
from lcp_basal import Bed, ConvergenceError, Floor, Grains, Protocol, Walls

from .conftest import check_invariants, lagging_gap, residual_tolerance
from .test_extremes import PAREZ, RTOL, TRENTO, similarity

# moving_grid_linear warns (ValidityWarning) where its lagged coefficients misplace a step: near
# an arrest the layer is thin enough for that at any step the error control allows; the cases
# below check its invariants and physics regardless, and the warning itself is tested elsewhere
pytestmark = pytest.mark.filterwarnings("ignore::lcp_basal.ValidityWarning")

#: Accepted steps any case may take (a collapse would take far more).
MAX_STEPS = 20_000
RT = 1e-4


def run(pair, scene, accept_failure=False, rtol=RT, **kw):
    f, s = pair
    kw.setdefault("save_times", [])
    try:
        res = lcp_basal.simulate(scene, formulation=f, solver=s, progress=False, rtol=rtol,
                                 max_steps=MAX_STEPS, **kw)
    except ConvergenceError as exc:
        if not accept_failure:
            raise
        assert "failed" in str(exc) or "collapsed" in str(exc)
        assert exc.partial is not None
        check_invariants(exc.partial, scene, residual_tolerance(s), require_success=False)
        return None
    check_invariants(res, scene, residual_tolerance(s))
    assert res.adaptive and len(res.t) - 1 <= MAX_STEPS
    return res


@pytest.mark.parametrize("scene,tan_theta", [
    (PAREZ, PAREZ.tan_phi_e), (TRENTO, 0.5 * (TRENTO.tan_phi_c + TRENTO.tan_phi_e)),
    (lcp_basal.builtin_scene("columbia-fragile-start"), 0.352 * (1 - 1e-9)),
], ids=["at-phi_e", "between", "fragile-below-phi_c"])
def test_bed_below_threshold_stays_at_rest(pair, scene, tan_theta):
    scene = scene.replace(protocol=Protocol.constant(math.degrees(math.atan(tan_theta))))
    res = run(pair, scene, t_end=1.0)
    assert np.all(res.h == 0.0) and res.events == ()
    assert len(res.t) < 20  # a column at rest takes steps growing 4x each


def test_start_from_zero_thickness_and_arrest(pair):
    """Start, erosion, theta = 0 at 2 s, arrest: each one an event, at rest after it."""
    scene = TRENTO.replace(protocol=Protocol.steps([(0.0, 41.4), (2.0, 0.0)]))
    res = run(pair, scene, t_end=4.0)
    kinds = [(e.kind, e.before, e.after) for e in res.events]
    assert kinds[0] == ("start", "rest", "entrain")
    assert ("inclination", "entrain", "entrain") in kinds or any(
        k == "inclination" for k, _, _ in kinds)
    arrest = [e for e in res.events if e.after == "rest"]
    assert len(arrest) == 1 and 2.0 < arrest[0].t < 4.0
    after = res.t > arrest[0].t + arrest[0].uncertainty
    assert np.all(res.h[after] == 0.0) and np.all(res.surface_velocity[after] == 0.0)


@pytest.mark.parametrize("cells", [8, 64])
def test_grid_range(pair, cells):
    res = run(pair, PAREZ, t_end=10.0, cells=cells)
    assert res.h[-1] == pytest.approx(similarity(PAREZ).h(10.0), rel=RTOL)


def test_floor_contact_is_located(pair):
    """Floor contact is an event; h < H before it and h = H after it, never above."""
    sim = similarity(PAREZ)
    H = float(sim.h(0.6))
    scene = PAREZ.replace(floor=Floor(H))
    res = run(pair, scene, t_end=1.0)
    contact = [e for e in res.events if e.after == "floor"]
    assert len(contact) == 1
    tol = 0.2 if pair[0] == "fixed_grid" else 0.01  # the fixed grid's front is a staircase
    assert contact[0].t == pytest.approx(0.6, rel=tol)
    before = res.t < contact[0].t - contact[0].uncertainty
    assert np.all(res.h[before] < H) and np.all(res.h[~before][1:] == H)


@pytest.mark.stress
@pytest.mark.parametrize("gap", [1e-2, 1e-4, 1e-6, 1e-8])
def test_brittle_tends_to_fragile(pair, gap):
    scene = PAREZ.replace(bed=Bed("brittle", tan_phi_e=PAREZ.tan_phi_c + gap))
    res = run(pair, scene, t_end=5.0)
    expected = min(similarity(scene).h(5.0), scene.H)
    assert res.h[-1] == pytest.approx(expected, rel=RTOL)


@pytest.mark.stress
@pytest.mark.parametrize("eps", [1e-2, 1e-4, 1e-6])
def test_excess_inclination_tends_to_one(request, pair, eps):
    # at S' - 1 = 1e-2 the similarity growth keeps t / t_v = 39.5: the second half of the
    # step from rest is 39.5 viscous times long (warned), and its error stays (12 % at 10 s);
    # later steps keep to t_v (largest_step). Fixed steps of 0.05 s start at 0.1 s, 2.7 %.
    if eps <= 1e-2:
        lagging_gap(request, pair, f"S' - 1 = {eps}: h stays a few mm")
    scene = PAREZ.replace(bed=Bed("brittle", tan_phi_e=PAREZ.tan_theta(0) - eps * 0.0457))
    res = run(pair, scene, t_end=10.0)
    sim = similarity(scene)
    assert res.h[-1] == pytest.approx(sim.h(10.0), rel=RTOL)


@pytest.mark.stress
@pytest.mark.parametrize("chi", [1e-6, 1e-3, 1e2, 1e4])
def test_viscous_time_scale_range(request, pair, chi):
    if chi >= 1e2:
        lagging_gap(request, pair, f"chi = {chi}")
    scene = TRENTO.replace(grains=Grains(TRENTO.tan_phi_c, chi, TRENTO.grains.D))
    res = run(pair, scene, t_end=5.0, accept_failure=chi < 1e-3)
    if res is None:
        return
    assert 0.0 < res.h[-1] <= scene.h_e(0.0) * (1 + 1e-6)


@pytest.mark.stress
@pytest.mark.parametrize("W", [1e-4, 1e-2, 1e3])
def test_wall_friction_range(request, pair, W):
    if W <= 1e-4:
        lagging_gap(request, pair, f"W = {W} m, h_e = 0.06 mm")
    scene = TRENTO.replace(walls=Walls(W, 0.3))
    res = run(pair, scene, t_end=5.0)
    assert res.h[-1] <= scene.h_e(0.0) * (1 + 1e-6)


@pytest.mark.stress
@pytest.mark.parametrize("theta", [0.0, 60.0, 89.9])
def test_inclination_range(pair, theta):
    scene = TRENTO.replace(protocol=Protocol.constant(theta))
    res = run(pair, scene, t_end=1.0)
    if theta == 0.0:
        assert np.all(res.h == 0.0)
    else:
        assert np.all(np.diff(res.h) >= 0.0) and res.h[-1] < scene.h_e(0.0)


@pytest.mark.stress
def test_seesaw_protocol(pair):
    pts = [(0.0, 41.4)] + [(0.05 * k, 30.0 if k % 2 else 41.4) for k in range(1, 40)]
    scene = TRENTO.replace(protocol=Protocol.steps(pts))
    res = run(pair, scene, t_end=2.0)
    assert sum(e.kind == "inclination" for e in res.events) == 39


@pytest.mark.stress
def test_long_run_without_drift(pair):
    """1000 s at steady state: the adaptive steps grow (no 1e5 steps), h stays on h_e."""
    res = run(pair, TRENTO, t_end=1000.0)
    tail = res.h[res.t > 100.0]
    assert np.max(np.abs(tail / TRENTO.h_e(0.0) - 1)) < 1e-6
    assert len(res.t) < 5_000
