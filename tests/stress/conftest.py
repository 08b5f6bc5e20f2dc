"""Shared helpers of the stress suite: every registered (formulation, solver) pair."""

import numpy as np
import pytest

from lcp_basal import capabilities, registry


#: Pairs whose quick cases take 20-100 s each (a QP of ~2N variables per step through a conic,
#: pivoting or dense-Newton backend): they run with ``-m stress`` only.
SLOW_PAIRS = {("fixed_grid", "lemke"), ("fixed_grid", "cvxpy"), ("fixed_grid", "casadi_newton")}

PAIRS = capabilities.expected_pairs()
PAIR_IDS = [f"{f}/{s}" for f, s in PAIRS]
PAIR_PARAMS = [pytest.param(p, id=i, marks=[pytest.mark.stress] if p in SLOW_PAIRS else [])
               for p, i in zip(PAIRS, PAIR_IDS)]


def residual_tolerance(solver_name: str) -> float:
    """Natural-map residual a pair must reach, relative to max(1 m/s, peak surface velocity):
    ten times the tolerance the solver's settings promise."""
    solver = registry.solver(solver_name)
    tol = getattr(solver, "tol", None) or getattr(solver, "eps_abs", None) or 1e-8
    return max(10.0 * float(tol), 1e-9)


def lagging_gap(request, pair, why: str):
    """Mark the case a known gap of ``moving_grid_linear`` (strict xfail, with the reason)."""
    if pair[0] == "moving_grid_linear":
        request.applymarker(pytest.mark.xfail(strict=True, reason=(
            "moving_grid_linear lags c(h), the wall source and gamma_max at h^n (DESIGN 3A): "
            "its error is O(1) when the viscous time h^1.5/(chi D g^0.5) is much shorter than "
            f"dt, the quasi-steady regime ({why}); moving_grid is exact there")))


def check_invariants(res, scene, tol, require_success=True, reverse_flow_ok=False):
    """The invariants every run must keep (DESIGN.md section 1). ``reverse_flow_ok``: a run
    its formulation warned to be outside its validity range (a ValidityWarning:
    moving_grid_linear's lag beyond the viscous time), whose profiles may then overshoot
    through zero; every other invariant still holds."""
    if require_success:
        assert res.success, res.message
    for name in ("h", "surface_velocity", "discharge", "basal_shear_rate", "e", "d"):
        assert np.all(np.isfinite(getattr(res, name))), f"{name} has NaN/inf"
    assert np.all(res.h >= 0.0)
    if scene.H is not None:
        assert np.all(res.h <= scene.H * (1 + 1e-12))
        at_floor = np.flatnonzero(res.h[:-1] >= scene.H)  # steps that start on the floor
        assert np.all(res.e[at_floor + 1] == 0.0), "entrainment through the floor"
    assert np.all(res.e >= 0.0) and np.all(res.d >= 0.0)
    assert np.all(res.e * res.d == 0.0)
    assert np.all(res.steps_ok) or not require_success
    # residuals are velocities; their round-off floor grows with the problem's velocity scales
    gmax = scene.gamma_max(res.h, 0.0) if not scene.bed.fragile else 0.0 * res.h
    scale = max(1.0, float(np.max(np.abs(res.surface_velocity))), float(np.max(res.h * gmax)))
    assert np.max(res.residual, initial=0.0) <= tol * scale
    if reverse_flow_ok:
        return
    for p in res.profiles:
        assert np.min(p.u, initial=0.0) >= -1e-9 * max(np.max(np.abs(p.u), initial=0.0), 1e-300)


@pytest.fixture(params=PAIR_PARAMS)
def pair(request):
    return request.param
