"""Stress suite: every (formulation, solver) pair at the physical and numerical extremes.

Each case states its physical expectation (from the analytic ladder of DESIGN.md section 2 or an
invariant) and asserts it, together with the invariants of :func:`check_invariants`; where a
pair may legitimately give up (``accept_failure``), the outcome must then be a
:class:`~lcp_basal.errors.ConvergenceError` that explains itself and carries the partial result. Analytic
values are checked to ``RTOL = 5 %``: these cases test robustness, not accuracy (the lagged
``moving_grid_linear`` is 3-4 % off the similarity solution at dt = 0.05 s early on; accuracy
against cost is the benchmark's subject). Cases marked
``stress`` are long (``pytest -m stress``); the others run by default. Results are tabulated in
``tests/stress/README.md``.
"""

import math

import numpy as np
import pytest

import lcp_basal
from lcp_basal import Bed, ConvergenceError, Floor, Grains, Protocol, Walls
from lcp_basal.analytic.similarity import SimilaritySolution

from .conftest import check_invariants, lagging_gap, residual_tolerance

PAREZ = lcp_basal.builtin_scene("parez-brittle-start")
TRENTO = lcp_basal.builtin_scene("trento-brittle-start")
T_C_PAREZ = PAREZ.t_c()
RTOL = 0.05


def similarity(scene):
    return SimilaritySolution(scene.tan_theta(0), scene.g_perp(0), scene.tan_phi_c,
                              scene.tan_phi_e, scene.grains.chi, scene.grains.D)


def run(pair, scene, accept_failure=False, **kw):
    """Simulate and check the invariants; with ``accept_failure`` a typed, explained failure
    (ConvergenceError with a partial result) is an accepted outcome and returns None."""
    f, s = pair
    kw.setdefault("save_times", [])
    try:
        res = lcp_basal.simulate(scene, formulation=f, solver=s, progress=False, **kw)
    except ConvergenceError as exc:
        if not accept_failure:
            raise
        assert "failed" in str(exc) and "Try a smaller dt" in str(exc)
        assert exc.partial is not None and exc.partial.t.size >= 1
        check_invariants(exc.partial, scene, residual_tolerance(s), require_success=False)
        return None
    check_invariants(res, scene, residual_tolerance(s))
    return res


# ------------------------------------------------------------------------------------------
# brittle tends to fragile: tan_phi_e - tan_phi_c -> 0+


@pytest.mark.stress
@pytest.mark.parametrize("gap", [1e-2, 1e-4, 1e-6, 1e-8])
def test_brittle_tends_to_fragile(pair, gap):
    """The similarity growth rate ~ 1/gap blows up: h follows (5.18) until the floor, which
    a vanishing gap reaches within the first step (the fragile jump to H)."""
    scene = PAREZ.replace(bed=Bed("brittle", tan_phi_e=PAREZ.tan_phi_c + gap))
    res = run(pair, scene, t_end=5.0, dt=0.05)
    expected = min(similarity(scene).h(5.0), scene.H)
    assert res.h[-1] == pytest.approx(expected, rel=RTOL)
    if similarity(scene).time_to_reach(scene.H) < 0.05:
        assert res.h[1] == scene.H


@pytest.mark.stress
@pytest.mark.parametrize("eps", [1e-2, 1e-4, 1e-6])
def test_excess_inclination_tends_to_one(request, pair, eps):
    """S' -> 1+: the similarity solution (exact without walls) still holds, h ~ (S'-1)^(2/3)."""
    if eps < 1e-2:
        lagging_gap(request, pair, f"S' - 1 = {eps}: h stays a few mm")
    scene = PAREZ.replace(bed=Bed("brittle", tan_phi_e=PAREZ.tan_theta(0) - eps * 0.0457))
    res = run(pair, scene, t_end=10.0, dt=0.05)
    sim = similarity(scene)
    assert res.h[-1] == pytest.approx(sim.h(10.0), rel=RTOL)
    assert res.surface_velocity[-1] == pytest.approx(sim.surface_velocity(10.0), rel=RTOL)


@pytest.mark.parametrize("scene,tan_theta,why", [
    (PAREZ, PAREZ.tan_phi_e, "brittle bed exactly at the erosion threshold"),
    (PAREZ, PAREZ.tan_phi_e * (1 - 1e-9), "brittle bed just below tan_phi_e"),
    (TRENTO, 0.5 * (TRENTO.tan_phi_c + TRENTO.tan_phi_e), "brittle, between phi_c and phi_e"),
    (lcp_basal.builtin_scene("columbia-fragile-start"), 0.352 * (1 - 1e-9),
     "fragile bed just below tan_phi_c"),
], ids=["at-phi_e", "below-phi_e", "between", "fragile-below-phi_c"])
def test_bed_below_threshold_stays_at_rest(pair, scene, tan_theta, why):
    scene = scene.replace(protocol=Protocol.constant(math.degrees(math.atan(tan_theta))))
    res = run(pair, scene, t_end=1.0, dt=0.01)
    assert np.all(res.h == 0.0) and np.all(res.surface_velocity == 0.0), why


# ------------------------------------------------------------------------------------------
# singular start, arrest, time steps, grids


def test_start_from_zero_thickness_and_arrest(pair):
    """From h = 0 (no NaN from h^(-3/2)) through erosion, then theta = 0 to arrest."""
    scene = TRENTO.replace(protocol=Protocol.steps([(0.0, 41.4), (2.0, 0.0)]))
    res = run(pair, scene, t_end=4.0, dt=0.005)
    k = 1 + int(np.argmax(res.mode[1:] == "rest"))  # mode[0] is the initial rest state
    assert k > 1 and res.t[k] > 2.0 and np.all(res.h[k:] == 0.0) and np.all(res.surface_velocity[k:] == 0.0)
    assert res.t[k] < 4.0


@pytest.mark.stress
@pytest.mark.parametrize("dt_over_tc", [1e-6, 1e-3, 0.1, 1.0, 10.0])
def test_time_step_range(pair, dt_over_tc):
    """dt from 1e-6 t_c to 10 t_c: stable, and the floor is reached once the similarity
    solution says so (t = 33.3 s)."""
    dt = dt_over_tc * T_C_PAREZ
    t_end = max(20 * dt, 40.0) if dt_over_tc >= 1e-3 else 200 * dt
    res = run(pair, PAREZ, t_end=t_end, dt=dt)
    if t_end > 34.0 + dt:
        assert res.h[-1] == PAREZ.H
    else:
        assert res.h[-1] == pytest.approx(similarity(PAREZ).h(t_end), rel=0.8)


@pytest.mark.parametrize("cells", [8, 64, pytest.param(10_000, marks=pytest.mark.stress),
                                   pytest.param(100_000, marks=pytest.mark.stress)])
def test_grid_range(pair, cells):
    """N from 8 to 1e5: the similarity thickness at 10 s."""
    res = run(pair, PAREZ, t_end=10.0, dt=0.05, cells=cells)
    assert res.h[-1] == pytest.approx(similarity(PAREZ).h(10.0), rel=RTOL)


@pytest.mark.stress
@pytest.mark.parametrize("chi", [1e-6, 1e-3, 1e2, 1e4])
def test_viscous_time_scale_range(request, pair, chi):
    """Very large chi D (viscous time << dt, quasi-steady) and very small (almost inviscid):
    h grows towards the entrainment locus h_e (which does not depend on chi), never beyond."""
    if chi >= 1e2:
        lagging_gap(request, pair, f"chi = {chi}")
    scene = TRENTO.replace(grains=Grains(TRENTO.tan_phi_c, chi, TRENTO.grains.D))
    # chi = 1e-6: the basal boundary layer (thickness sqrt(c dt) in eta) is far thinner than a
    # cell, so iterative and pivoting solvers may give up; they must say so
    res = run(pair, scene, t_end=5.0, dt=0.01, accept_failure=chi < 1e-3)
    if res is None:
        return
    assert 0.0 < res.h[-1] <= scene.h_e(0.0) * (1 + 1e-6)
    if chi >= 1e2:
        assert res.h[-1] == pytest.approx(scene.h_e(0.0), rel=1e-6)


@pytest.mark.stress
@pytest.mark.parametrize("W", [1e-4, 1e-2, 1e3])
def test_wall_friction_range(request, pair, W):
    """mu_w/W from 3e3 to 3e-4 per metre: h tends to h_e, never beyond it."""
    if W <= 1e-4:
        lagging_gap(request, pair, f"W = {W} m, h_e = 0.06 mm")
    scene = TRENTO.replace(walls=Walls(W, 0.3))
    res = run(pair, scene, t_end=5.0, dt=0.01)
    assert res.h[-1] <= scene.h_e(0.0) * (1 + 1e-6)
    if W <= 1e-2:
        assert res.h[-1] == pytest.approx(scene.h_e(0.0), rel=1e-6)


@pytest.mark.stress
@pytest.mark.parametrize("theta", [0.0, 60.0, 89.9])
def test_inclination_range(pair, theta):
    """theta = 0 keeps a bed at rest; near 90 deg g_perp -> 0 and h_e grows without bound."""
    scene = TRENTO.replace(protocol=Protocol.constant(theta))
    res = run(pair, scene, t_end=1.0, dt=0.01)
    if theta == 0.0:
        assert np.all(res.h == 0.0)
    else:
        assert np.all(np.diff(res.h) > 0.0) and res.h[-1] < scene.h_e(0.0)


# ------------------------------------------------------------------------------------------
# floor, protocols, long runs


def test_floor_reached_exactly(pair):
    """A floor placed exactly where a step lands: h = H from there on, never above."""
    free = PAREZ.replace(floor=None)
    probe = lcp_basal.simulate(free, formulation=pair[0], solver=pair[1], t_end=1.0, dt=0.1,
                               save_times=[], progress=False)
    H = float(probe.h[5])
    scene = PAREZ.replace(floor=Floor(H))
    res = run(pair, scene, t_end=1.0, dt=0.1)
    assert np.all(res.h[:5] < H) and np.all(res.h[5:] == H)


@pytest.mark.stress
def test_seesaw_protocol(pair):
    """theta switched between 41.4 and 30 deg every 5 steps: invariants hold at every step."""
    pts = [(0.0, 41.4)] + [(0.05 * k, 30.0 if k % 2 else 41.4) for k in range(1, 40)]
    scene = TRENTO.replace(protocol=Protocol.steps(pts))
    res = run(pair, scene, t_end=2.0, dt=0.01)
    assert {"entrain", "bypass"} <= set(res.mode)


@pytest.mark.stress
def test_entrain_then_detrain(pair):
    scene = TRENTO.replace(protocol=Protocol.steps([(0.0, 41.4), (3.0, 28.0)]))
    res = run(pair, scene, t_end=6.0, dt=0.005)
    seq = [m for k, m in enumerate(res.mode[1:]) if k == 0 or m != res.mode[k]]
    assert seq[0] == "entrain" and "detrain" in seq and seq[-1] == "rest"


@pytest.mark.stress
def test_long_run_without_drift(pair):
    """1e5 steps at steady state on h_e: no drift in h, residual bounded."""
    scene = TRENTO
    res = run(pair, scene, t_end=1000.0, dt=0.01)
    tail = res.h[res.t > 100.0]
    assert np.max(np.abs(tail / scene.h_e(0.0) - 1)) < 1e-9
    assert res.residual.size == 100_000
