"""Property-based tests over random valid scenes (hypothesis).

Properties (DESIGN.md section 1): no reverse flow (u >= 0), e d = 0, 0 <= h <= H, e = 0 on the
floor, the core's residual within tolerance at every step, discharge consistent with the saved
profiles, bit-identical reruns. The default run draws a few scenes for moving_grid/enumeration;
``-m stress`` draws more, for every pair that is quick enough.
"""

import math
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import lcp_basal
from lcp_basal import (Bed, Floor, Grains, InitialState, Protocol, RunSettings, Scene,
                       SceneError, Walls)
from lcp_basal.errors import ConvergenceError, ValidityWarning

from .conftest import PAIRS, SLOW_PAIRS, check_invariants, residual_tolerance


@st.composite
def scenes(draw):
    tan_phi_c = draw(st.floats(0.2, 0.6))
    gap = draw(st.sampled_from([0.0, 0.01, 0.05, 0.15]))
    chi = draw(st.floats(0.2, 2.0))
    D = draw(st.floats(1e-3, 0.1))
    walls = draw(st.booleans())
    floor = draw(st.booleans())
    bed = Bed("fragile") if gap == 0.0 else Bed("brittle", tan_phi_e=tan_phi_c + gap)
    W = Walls(draw(st.floats(0.03, 0.5)), draw(st.floats(0.1, 0.5))) if walls else None
    H = Floor(draw(st.floats(0.005, 0.2)) if walls else draw(st.floats(0.01, 2.0))) \
        if floor else None
    phi_c = math.degrees(math.atan(tan_phi_c))
    th = [draw(st.floats(max(phi_c - 10, 0), min(phi_c + 20, 80))) for _ in range(3)]
    t1, t2 = draw(st.floats(0.05, 0.4)), draw(st.floats(0.45, 0.9))
    protocol = Protocol.steps([(0.0, th[0]), (t1, th[1]), (t2, th[2], draw(st.floats(0, 0.1)))])
    try:
        scene = Scene(grains=Grains(tan_phi_c, chi, D), bed=bed, walls=W, floor=H,
                      protocol=protocol, initial=InitialState("rest"),
                      run=RunSettings(t_end=1.0, dt=0.01, cells=32, save_times=(0.3, 0.6)))
    except SceneError:
        assume(False)  # an ill-posed draw: refused, as it should be (tested elsewhere)
    return scene


def check_properties(pair, scene):
    """The properties of the module docstring. A random scene may be outside a formulation's
    validity range (moving_grid_linear's lag in the quasi-steady regime, dt >> h^1.5/(chi D
    g^0.5)); the formulation must then say so (a ValidityWarning), and its run, still held to
    the structural invariants, may reverse the flow or end in a clean ConvergenceError (the
    core refusing an answer) instead of completing."""
    f, s = pair
    tol = residual_tolerance(s)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            a = lcp_basal.simulate(scene, formulation=f, solver=s, progress=False)
        except ConvergenceError as exc:
            if not any(issubclass(w.category, ValidityWarning) for w in caught):
                raise
            check_invariants(exc.partial, scene, tol, require_success=False,
                             reverse_flow_ok=True)
            return
    invalid = any(issubclass(w.category, ValidityWarning) for w in caught)
    check_invariants(a, scene, tol, reverse_flow_ok=invalid)
    for p in a.profiles:
        if p.h > 0:
            q = float(np.trapezoid(p.u, p.y)) if hasattr(np, "trapezoid") else float(
                np.trapz(p.u, p.y))
            assert a.at("discharge", p.t) == pytest.approx(q, rel=1e-9, abs=1e-15)
    b = lcp_basal.simulate(scene, formulation=f, solver=s, progress=False)
    for k in ("h", "surface_velocity", "discharge", "e", "d"):
        assert np.array_equal(getattr(a, k), getattr(b, k)), f"{k} differs between reruns"


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenes())
def test_properties_moving_grid(scene):
    check_properties(("moving_grid", "enumeration"), scene)


QUICK_PAIRS = [p for p in PAIRS if p not in SLOW_PAIRS and p != ("moving_grid", "enumeration")]


@pytest.mark.stress
@pytest.mark.parametrize("pair", QUICK_PAIRS, ids=[f"{f}/{s}" for f, s in QUICK_PAIRS])
@settings(max_examples=25, deadline=None, suppress_health_check=[
    HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(scene=scenes())
def test_properties_every_pair(pair, scene):
    check_properties(pair, scene)
