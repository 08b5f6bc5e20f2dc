"""Tests of lcp_basal.analytic against the governing equations themselves.

Every solution is checked by evaluating the residual of

    du/dt|_y = g_perp (tan_theta - tan_phi_c) - 2 mu_w g_perp y / W
               + chi D g_perp^0.5 d/dy(y^0.5 du/dy)

with independent finite differences (flux form in y, central in t) at interior points, plus the
boundary conditions. Residuals are reported relative to ``g_perp`` (the acceleration scale: in the
scaling (5.1) every term of (5.2) is O(1) times ``g_perp |S|``, and ``U/T = g_perp`` internally).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate, special

from lcp_basal import physics
from lcp_basal.analytic import (SeriesSolution, SimilaritySolution, StoppingApproximation,
                                eigenfunction, eigenfunction_mean, eigenfunction_norm,
                                eigenfunction_slope_at_base, eigenvalues, loci,
                                particular_solution, stationary_profile, stationary_state)

# Parez et al. (2016) conditions used in figure 2 of the paper
H = 9.6
D = 0.1
CHI = 1.51
TAN_PHI_C = 0.26
TAN_PHI_E_BRITTLE = 0.28
THETA17 = math.radians(17.0)
TAN17 = math.tan(THETA17)
G17 = physics.g_perp(THETA17)
G0 = physics.g_perp(0.0)

# a laboratory channel with walls, used where mu_w matters
LAB = dict(tan_theta=math.tan(math.radians(30.0)), tan_phi_c=0.26, chi=1.51, D=1e-3, W=0.1,
           mu_w=0.3)
LAB_G = physics.g_perp(math.radians(30.0))


def flux_divergence(u_of_y, y, dy):
    """d/dy(y^0.5 du/dy) by a conservative 3-point stencil, O(dy^2)."""
    yp, ym = y + 0.5 * dy, y - 0.5 * dy
    fp = np.sqrt(yp) * (u_of_y(y + dy) - u_of_y(y)) / dy
    fm = np.sqrt(ym) * (u_of_y(y) - u_of_y(y - dy)) / dy
    return (fp - fm) / dy


def pde_residual(u, y, t, h, tan_theta, g_perp, tan_phi_c, chi, D, W=None, mu_w=0.0,
                 dy=None, dt=None):
    """Residual of (2.1)-(2.2) for a field ``u(y, t)`` [m s^-2], by finite differences."""
    dy = 2e-4 * h if dy is None else dy
    dudt = (u(y, t + dt) - u(y, t - dt)) / (2.0 * dt)
    wall = 0.0 if W is None else 2.0 * mu_w * g_perp * y / W
    diff = chi * D * math.sqrt(g_perp) * flux_divergence(lambda yy: u(yy, t), y, dy)
    return dudt - (g_perp * (tan_theta - tan_phi_c) - wall + diff)


# ==============================================================================================
# stationary family (4.1)-(4.2)
# ==============================================================================================

def test_stationary_profile_solves_steady_equation_and_bcs():
    he, hc = loci(LAB["tan_theta"], 0.35, LAB["tan_phi_c"], LAB["W"], LAB["mu_w"])
    h = 0.5 * (he + hc)
    st = stationary_state(h, LAB["tan_theta"], LAB_G, LAB["tan_phi_c"], LAB["chi"], LAB["D"],
                          W=LAB["W"], mu_w=LAB["mu_w"])
    assert st.Gamma > 0 and st.gamma_b > 0
    y = h * np.linspace(0.05, 0.95, 19)
    res = pde_residual(lambda yy, tt: st.u(yy), y, 0.0, h, LAB["tan_theta"], LAB_G,
                       LAB["tan_phi_c"], LAB["chi"], LAB["D"], LAB["W"], LAB["mu_w"], dt=1.0)
    assert np.max(np.abs(res)) / LAB_G < 5e-7   # observed 5e-8: the O(dy^2) stencil error
    # no slip at the base, zero flux at the surface, basal shear rate = gamma_b
    assert st.u(h) == pytest.approx(0.0, abs=1e-14)
    eps = 1e-6 * h
    # the flux y^0.5 du/dy vanishes like y: relative to u_s / h^0.5 it is ~1e-6 at y = 1e-6 h
    flux = math.sqrt(eps) * (st.u(2 * eps) - st.u(eps)) / eps
    assert abs(flux) < 1e-5 * st.surface_velocity / math.sqrt(h)
    dy = 1e-4 * h
    gb_fd = -(3 * st.u(h) - 4 * st.u(h - dy) + st.u(h - 2 * dy)) / (2 * dy)
    assert gb_fd == pytest.approx(st.gamma_b, rel=1e-6)
    # static bed below h
    assert st.u(1.5 * h) == 0.0


def test_stationary_closed_forms():
    st = stationary_state(0.08, LAB["tan_theta"], LAB_G, LAB["tan_phi_c"], LAB["chi"], LAB["D"],
                          W=LAB["W"], mu_w=LAB["mu_w"])
    q = integrate.quad(st.u, 0.0, st.h, epsabs=0, epsrel=1e-12)[0]
    assert st.q == pytest.approx(q, rel=1e-10)
    assert st.surface_velocity == pytest.approx(float(st.u(0.0)), rel=1e-14)
    assert st.mean_velocity == pytest.approx(q / st.h, rel=1e-10)
    # (4.2) against physics.py
    assert st.gamma_b == pytest.approx(physics.steady_basal_shear_rate(
        0.08, LAB["tan_theta"], LAB_G, LAB["tan_phi_c"], LAB["chi"], LAB["D"], LAB["W"],
        LAB["mu_w"]), rel=1e-13)
    u = stationary_profile(np.array([0.0, 1.0]), st.h, st.Gamma, st.gamma_b)
    assert u[0] == pytest.approx(st.surface_velocity, rel=1e-14) and u[1] == 0.0


def test_stationary_loci():
    tan_phi_e = 0.35
    he, hc = loci(LAB["tan_theta"], tan_phi_e, LAB["tan_phi_c"], LAB["W"], LAB["mu_w"])
    args = (LAB["tan_theta"], LAB_G, LAB["tan_phi_c"], LAB["chi"], LAB["D"])
    at_c = stationary_state(hc, *args, W=LAB["W"], mu_w=LAB["mu_w"])
    assert at_c.gamma_b == pytest.approx(0.0, abs=1e-9)
    at_e = stationary_state(he, *args, W=LAB["W"], mu_w=LAB["mu_w"])
    g_max = physics.gamma_max(he, LAB_G, tan_phi_e, LAB["tan_phi_c"], LAB["chi"], LAB["D"])
    assert at_e.gamma_b == pytest.approx(g_max, rel=1e-12)
    assert 0 < he < hc


def test_stationary_bad_input():
    with pytest.raises(ValueError, match=r"h=-1.0 m is out of range: it must be > 0"):
        stationary_state(-1.0, TAN17, G17, TAN_PHI_C, CHI, D)
    with pytest.raises(ValueError, match=r"h <= h_c"):
        stationary_state(1.0, LAB["tan_theta"], LAB_G, LAB["tan_phi_c"], LAB["chi"], LAB["D"],
                         W=LAB["W"], mu_w=LAB["mu_w"])
    with pytest.raises(ValueError, match=r"needs the channel width W"):
        stationary_state(0.05, TAN17, G17, TAN_PHI_C, CHI, D, mu_w=0.3)
    with pytest.raises(ValueError, match=r"must be finite"):
        stationary_state(float("nan"), TAN17, G17, TAN_PHI_C, CHI, D)
    with pytest.raises(ValueError, match=r"tan_phi_e=0.2 < tan_phi_c=0.26"):
        loci(0.5, 0.2, 0.26, 0.1, 0.3)
    with pytest.raises(ValueError, match=r"eta=1.5 is out of range: it must be <= 1.0"):
        stationary_profile(1.5, 1.0, 0.0, 1.0)


# ==============================================================================================
# eigenfunctions of the series solution
# ==============================================================================================

@pytest.fixture(scope="module")
def kappa():
    return eigenvalues(200)


def test_eigenvalues_are_the_zeros_of_J_minus_third(kappa):
    assert np.all(np.diff(kappa) > 0)
    # zeros to round-off, relative to the local amplitude ~ sqrt(2/(pi kappa))
    amp = np.sqrt(2.0 / (math.pi * kappa))
    assert np.max(np.abs(special.jv(-1.0 / 3.0, kappa)) / amp) < 1e-13
    # none missed: as many sign changes on a fine grid below kappa_200 + 1
    x = np.linspace(1e-3, kappa[-1] + 1.0, 400_001)
    assert np.count_nonzero(np.diff(np.sign(special.jv(-1.0 / 3.0, x)))) == 200
    # McMahon's estimate is close (0.034 for n = 1) and improves like 1/n
    n = np.arange(1, 201)
    err = np.abs(kappa - (n - 5.0 / 12.0) * math.pi)
    assert err[0] < 0.04 and np.all(np.diff(err) < 0) and err[-1] < 2e-4


def test_eigenfunction_surface_value_and_continuity(kappa):
    k = kappa[:5, None]
    assert np.all(eigenfunction(0.0, k) == 1.0)
    # the small-x power series, against the leading terms 1 - (3/8) kappa^2 eta^1.5
    eta = np.array([1e-12, 1e-8, 1e-5])
    f = eigenfunction(eta, k)
    approx = 1.0 - 0.375 * k ** 2 * eta ** 1.5
    assert np.max(np.abs(f - approx)) < 1e-9
    # across the switch x = 2 between series and Bessel: continuous, and equal to 0F1(;2/3;-x^2/4)
    x = np.array([2.0 - 1e-9, 2.0, 2.0 + 1e-9, 0.5, 1.9, 3.0, 40.0])
    eta_x = (x / kappa[0]) ** (4.0 / 3.0)
    eta_x = eta_x[eta_x <= 1.0]
    f = eigenfunction(eta_x, kappa[0])
    ref = special.hyp0f1(2.0 / 3.0, -0.25 * (kappa[0] * eta_x ** 0.75) ** 2)
    assert np.max(np.abs(f - ref)) < 1e-13
    # and the paper's form (5.5) at eta > 0
    e = np.linspace(0.01, 1.0, 50)
    paper = (special.gamma(2 / 3) * (0.5 * kappa[3]) ** (1 / 3) * e ** 0.25
             * special.jv(-1 / 3, kappa[3] * e ** 0.75))
    assert np.max(np.abs(eigenfunction(e, kappa[3]) - paper)) < 1e-13
    assert np.max(np.abs(eigenfunction(1.0, kappa))) < 1e-12


def test_eigenfunctions_solve_the_eigenproblem(kappa):
    eta = np.linspace(0.05, 0.95, 10)
    for k in kappa[[0, 3, 9]]:
        lhs = flux_divergence(lambda e: eigenfunction(np.clip(e, 0, 1), k), eta, 1e-4)
        assert np.max(np.abs(lhs + 0.5625 * k ** 2 * eigenfunction(eta, k))) < 1e-5 * k ** 2


def test_eigenfunction_norms_orthogonality_slope_mean(kappa):
    def q(fun):
        return integrate.quad(fun, 0.0, 1.0, limit=400, epsabs=1e-13, epsrel=1e-12)[0]

    for n in (0, 1, 4, 19):
        k = kappa[n]
        assert eigenfunction_norm(k) == pytest.approx(q(lambda e: eigenfunction(e, k) ** 2),
                                                      rel=1e-9)
        assert eigenfunction_mean(k) == pytest.approx(q(lambda e: eigenfunction(e, k)),
                                                      rel=1e-8, abs=1e-12)
        d = 1e-5
        fd = (3 * eigenfunction(1.0, k) - 4 * eigenfunction(1 - d, k)
              + eigenfunction(1 - 2 * d, k)) / (2 * d)
        assert eigenfunction_slope_at_base(k) == pytest.approx(fd, rel=1e-6)
    for m, n in ((0, 1), (0, 7), (2, 5), (10, 11)):
        km, kn = kappa[m], kappa[n]
        inner = q(lambda e: eigenfunction(e, km) * eigenfunction(e, kn))
        assert abs(inner) < 1e-10 * math.sqrt(eigenfunction_norm(km) * eigenfunction_norm(kn))


def test_particular_solution_erratum_two_fifths():
    """(5.3) with 2/5 solves (5.2); the printed 2/3 leaves the residual (4/3) mu_hat_w eta."""
    mu_hat = 0.7
    eta = np.linspace(0.05, 0.95, 19)

    def residual(v):
        return -1.0 - 2.0 * mu_hat * eta + flux_divergence(v, eta, 1e-4)

    good = residual(lambda e: particular_solution(np.clip(e, 0, 1), -1.0, mu_hat))
    assert np.max(np.abs(good)) < 1e-7

    def printed(e):  # the text of the paper, with 2/3 in front of mu_hat_w
        return -(2 / 3) * (1 - e ** 1.5) - (2 / 3) * mu_hat * (1 - e ** 2.5)

    bad = residual(printed)
    assert np.max(np.abs(bad - (4.0 / 3.0) * mu_hat * eta)) < 1e-7
    # both satisfy the boundary conditions, so only the equation tells them apart
    assert particular_solution(1.0, -1.0, mu_hat) == 0.0 and printed(1.0) == 0.0


# ==============================================================================================
# series solution (5.1)-(5.6)
# ==============================================================================================

@pytest.fixture(scope="module")
def lab_series():
    """Walls, S > 0, start from rest at h = 0.6 h_c."""
    hc = physics.h_c(LAB["tan_theta"], LAB["tan_phi_c"], LAB["W"], LAB["mu_w"])
    return SeriesSolution(0.6 * hc, LAB["tan_theta"], LAB_G, LAB["tan_phi_c"], LAB["chi"],
                          LAB["D"], W=LAB["W"], mu_w=LAB["mu_w"])


@pytest.fixture(scope="module")
def parez_start():
    """Fragile bed, floor at H, 17 degrees, from rest: h jumps to H (figure 2a,b)."""
    return SeriesSolution(H, TAN17, G17, TAN_PHI_C, CHI, D)


def test_series_solves_the_pde(lab_series):
    s = lab_series
    T = s.time_scale
    eta = np.linspace(0.05, 0.95, 7)[:, None]
    t = T * np.array([0.02, 0.1, 0.5, 2.0])[None, :]
    res = pde_residual(lambda y, tt: s.u(y / s.h, tt), eta * s.h, t, s.h, LAB["tan_theta"],
                       LAB_G, LAB["tan_phi_c"], LAB["chi"], LAB["D"], LAB["W"], LAB["mu_w"],
                       dy=2e-4 * s.h, dt=1e-4 * T)
    assert np.max(np.abs(res)) / LAB_G < 1e-6   # observed 2e-8..6e-8 (stencil error)


def test_series_boundary_conditions_and_closed_forms(lab_series):
    s = lab_series
    T = s.time_scale
    t = T * np.array([0.01, 0.1, 1.0])
    assert np.max(np.abs(s.u(1.0, t))) < 1e-12 * s.u_scale
    e = 1e-8
    flux = math.sqrt(e) * (s.u(2 * e, t) - s.u(e, t)) / e
    assert np.max(np.abs(flux)) < 1e-5 * s.u_scale
    d = 1e-5
    gb_fd = -(3 * s.u(1.0, t) - 4 * s.u(1 - d, t) + s.u(1 - 2 * d, t)) / (2 * d * s.h)
    np.testing.assert_allclose(s.basal_shear_rate(t), gb_fd, rtol=1e-6)
    np.testing.assert_allclose(s.surface_velocity(t), s.u(0.0, t), rtol=1e-13)
    for ti in t:
        q = integrate.quad(lambda z: s.u(z, ti), 0.0, 1.0, epsabs=0, epsrel=1e-11)[0]
        assert s.mean_velocity(ti) == pytest.approx(q, rel=1e-9)
        assert s.discharge(ti) == pytest.approx(s.h * q, rel=1e-9)
    dt = 1e-5 * T
    acc_fd = (s.surface_velocity(t + dt) - s.surface_velocity(t - dt)) / (2 * dt)
    np.testing.assert_allclose(s.surface_acceleration(t), acc_fd, rtol=1e-6)


def test_series_rest_start_reproduces_initial_condition(lab_series, parez_start):
    for s in (lab_series, parez_start):
        eta = np.linspace(0.02, 0.98, 97)
        u_init = s.u(eta, 0.0)
        scale = abs(s.steady_profile(0.0))
        rms = math.sqrt(np.mean(u_init ** 2)) / scale
        assert rms < 1e-6, rms   # observed 2e-8 (walls) and 6e-8 (Parez) with 200 modes
        assert np.max(np.abs(u_init)) / scale < 3e-6


def test_series_smooth_initial_profile_reproduced():
    # a Bagnold profile at another inclination: the series has to carry the difference
    u0 = lambda e: 3.0 * (1 - e ** 1.5)  # noqa: E731
    s = SeriesSolution(H, 0.1, G0, TAN_PHI_C, CHI, D, u0=u0)
    eta = np.linspace(0.0, 1.0, 101)
    assert np.max(np.abs(s.u(eta, 0.0) - u0(eta))) < 1e-5 * 3.0


def test_series_rest_coefficients_closed_form(parez_start):
    # u0 = 0, mu_w = 0: w_n = -int v f_n / N_n = f_n'(1) / (lambda_n^2 N_n), from the eigen-relation
    s = parez_start
    lam = 0.5625 * s.kappa ** 2
    expected = eigenfunction_slope_at_base(s.kappa) / (lam ** 2 * eigenfunction_norm(s.kappa))
    # atol: round-off of the quadrature sums, whose terms are O(1)
    np.testing.assert_allclose(s.w_tilde, expected, rtol=1e-9, atol=1e-13)


def test_series_short_time_and_steady_limits(parez_start, lab_series):
    s = parez_start
    # from rest the surface moves with the uniform acceleration g_perp S until the base is felt
    t = np.array([0.5, 1.0, 2.0])
    np.testing.assert_allclose(s.surface_velocity(t), G17 * (TAN17 - TAN_PHI_C) * t, rtol=1e-6)
    # t -> inf: the particular solution, which is the stationary profile (4.1)-(4.2)
    for sol, walls in ((s, {}), (lab_series, dict(W=LAB["W"], mu_w=LAB["mu_w"]))):
        st = stationary_state(sol.h, sol.tan_theta, sol.g_perp, sol.tan_phi_c, sol.chi, sol.D,
                              **walls)
        eta = np.linspace(0, 1, 11)
        late = 40.0 * sol.time_scale
        np.testing.assert_allclose(sol.u(eta, late), st.u(eta * sol.h), rtol=1e-12, atol=1e-12)
        assert sol.basal_shear_rate(late) == pytest.approx(st.gamma_b, rel=1e-12)
        assert sol.discharge(late) == pytest.approx(st.q, rel=1e-12)


def test_series_degenerate_slope_tan_theta_equals_tan_phi_c():
    # (5.1) divides by |tan_theta - tan_phi_c|; the implementation must not
    u0 = lambda e: 2.0 * (1 - e ** 1.5)  # noqa: E731
    s = SeriesSolution(0.05, 0.26, 9.81, 0.26, 1.51, 1e-3, W=0.1, mu_w=0.3, u0=u0, n_modes=80)
    T = s.time_scale
    y = s.h * np.linspace(0.1, 0.9, 5)
    res = pde_residual(lambda yy, tt: s.u(yy / s.h, tt), y, 0.3 * T, s.h, 0.26, 9.81, 0.26, 1.51,
                       1e-3, 0.1, 0.3, dt=1e-4 * T)
    assert np.max(np.abs(res)) / 9.81 < 1e-5
    assert np.max(np.abs(s.u(np.linspace(0.05, 0.95, 19), 0.0) - u0(np.linspace(0.05, 0.95, 19))
                      )) < 1e-4
    with pytest.raises(ValueError, match="degenerates at tan_theta == tan_phi_c"):
        s.w_tilde


def test_series_bad_input():
    with pytest.raises(ValueError, match=r"t=-1.0 s is out of range: it must be >= 0"):
        SeriesSolution(H, TAN17, G17, TAN_PHI_C, CHI, D, n_modes=5).u(0.5, -1.0)
    with pytest.raises(ValueError, match=r"n_modes=0 must be an integer >= 1"):
        SeriesSolution(H, TAN17, G17, TAN_PHI_C, CHI, D, n_modes=0)
    with pytest.raises(ValueError, match=r"h=0.0 m is out of range"):
        SeriesSolution(0.0, TAN17, G17, TAN_PHI_C, CHI, D)
    with pytest.raises(ValueError, match=r"u0=3.0 must be a callable"):
        SeriesSolution(H, TAN17, G17, TAN_PHI_C, CHI, D, u0=3.0)
    with pytest.raises(ValueError, match=r"NaN or infinite"):
        SeriesSolution(H, TAN17, G17, TAN_PHI_C, CHI, D, u0=lambda e: np.nan * e, n_modes=5)
    with pytest.raises(ValueError, match=r"t contains NaN"):
        SeriesSolution(H, TAN17, G17, TAN_PHI_C, CHI, D, n_modes=5).surface_velocity(np.nan)
    with pytest.raises(AttributeError, match="read-only"):
        SeriesSolution(H, TAN17, G17, TAN_PHI_C, CHI, D, n_modes=5).h = 1.0


# ==============================================================================================
# similarity solution (5.16)-(5.18)
# ==============================================================================================

@pytest.fixture(scope="module")
def parez_brittle():
    return SimilaritySolution(TAN17, G17, TAN_PHI_C, TAN_PHI_E_BRITTLE, CHI, D)


def test_similarity_reaches_the_floor_at_33_s(parez_brittle):
    assert parez_brittle.h(33.33) == pytest.approx(H, rel=1e-3)
    assert parez_brittle.time_to_reach(H) == pytest.approx(33.33, rel=1e-3)
    assert parez_brittle.h(parez_brittle.time_to_reach(2.5)) == pytest.approx(2.5, rel=1e-14)


def test_similarity_solves_the_pde(parez_brittle):
    s = parez_brittle
    for t in (0.5, 5.0, 30.0):
        h = s.h(t)
        y = h * np.linspace(0.1, 0.9, 9)
        res = pde_residual(s.u, y, t, h, TAN17, G17, TAN_PHI_C, CHI, D, dy=1e-4 * h,
                           dt=1e-4 * t)
        assert np.max(np.abs(res)) / G17 < 1e-8   # observed 3e-10


def test_similarity_boundary_conditions(parez_brittle):
    s = parez_brittle
    t = np.array([0.1, 3.0, 30.0])
    h = s.h(t)
    assert np.all(s.u(h, t) == 0.0)
    assert np.all(s.u(2 * h, t) == 0.0)
    e = 1e-8 * h
    flux = np.sqrt(e) * (s.u(2 * e, t) - s.u(e, t)) / e
    assert np.max(np.abs(flux) / (s.surface_velocity(t) / np.sqrt(h))) < 1e-6
    # basal shear rate (one-sided difference at the base) = gamma_max(h) of (3.4)
    d = 1e-5 * h
    gb = -(0.0 - 4 * s.u(h - d, t) + s.u(h - 2 * d, t)) / (2 * d)
    g_max = physics.gamma_max(h, G17, TAN_PHI_E_BRITTLE, TAN_PHI_C, CHI, D)
    np.testing.assert_allclose(gb, g_max, rtol=1e-6)
    np.testing.assert_allclose(s.max_shear_rate(t), g_max, rtol=1e-12)
    # the front advances: dh/dt > 0, and the closed form agrees with a difference quotient
    dh_fd = (s.h(t * (1 + 1e-6)) - s.h(t * (1 - 1e-6))) / (2e-6 * t)
    assert np.all(dh_fd > 0)
    np.testing.assert_allclose(s.dh_dt(t), dh_fd, rtol=1e-8)
    for ti, hi in zip(t, h):
        q = integrate.quad(lambda y: s.u(y, ti), 0.0, hi, epsabs=0, epsrel=1e-12)[0]
        assert s.discharge(ti) == pytest.approx(q, rel=1e-10)
    assert s.h(0.0) == 0.0 and s.u(0.0, 0.0) == 0.0 and s.max_shear_rate(0.0) == 0.0


def test_similarity_refuses_bad_input():
    with pytest.raises(ValueError, match=r"tan_theta=0.27 <= tan_phi_e=0.28.*stays at rest"):
        SimilaritySolution(0.27, G17, TAN_PHI_C, 0.28, CHI, D)
    with pytest.raises(ValueError, match=r"tan_phi_e=0.26 <= tan_phi_c=0.26.*brittle bed"):
        SimilaritySolution(TAN17, G17, TAN_PHI_C, 0.26, CHI, D)
    s = SimilaritySolution(TAN17, G17, TAN_PHI_C, 0.28, CHI, D)
    with pytest.raises(ValueError, match=r"t=-2.0 s is out of range"):
        s.h(-2.0)
    with pytest.raises(ValueError, match=r"must be finite"):
        SimilaritySolution(float("nan"), G17, TAN_PHI_C, 0.28, CHI, D)


# ==============================================================================================
# stopping approximation (section 5.3, (5.22))
# ==============================================================================================

@pytest.fixture(scope="module")
def parez_stop():
    """Steady floor-bound flow at 17 degrees over H = 9.6 m, then theta = 0 (figure 2e,f)."""
    return StoppingApproximation.from_steady_flow(H, TAN17, G17, 0.0, G0, TAN_PHI_C, CHI, D)


def test_stopping_times_and_constants(parez_stop):
    s = parez_stop
    assert 0.0 < s.t_d < s.t_a
    series = s.series
    eps = 1e-6 * s.t_a
    assert series.basal_shear_rate(s.t_d - eps) > 0 > series.basal_shear_rate(s.t_d + eps)
    assert abs(series.basal_shear_rate(s.t_d)) < 1e-9
    assert series.surface_velocity(s.t_a - eps) > 0 > series.surface_velocity(s.t_a + eps)
    assert abs(series.surface_velocity(s.t_a)) < 1e-9
    assert 0.0 < s.Lambda < 1.0
    assert s.beta > 0.0
    # the initial state is the steady Bagnold flow at 17 degrees
    st = stationary_state(H, TAN17, G17, TAN_PHI_C, CHI, D)
    assert s.gamma_b0 == pytest.approx(st.gamma_b, rel=1e-7)
    assert series.surface_velocity(0.0) == pytest.approx(st.surface_velocity, rel=1e-6)


def test_stopping_thickness(parez_stop):
    s = parez_stop
    t = np.linspace(0.0, s.t_a, 41)
    h = s.h(t)
    assert np.all(h[t < s.t_d] == H)
    after = h[(t >= s.t_d) & (t < s.t_a)]
    assert np.all(np.diff(after) < 0)
    assert s.h(s.t_a) == 0.0
    assert s.h(s.t_a * (1 - 1e-8)) < 1e-3 * H
    # the depth-integrated balance d(h Lambda u_s)/dt = g_perp h S behind (5.22)
    S = 0.0 - TAN_PHI_C
    for ti in s.t_d + (s.t_a - s.t_d) * np.array([0.2, 0.5, 0.8]):
        dt = 1e-4
        hU = lambda tt: s.h(tt) * s.Lambda * s.series.surface_velocity(tt)  # noqa: E731
        lhs = (hU(ti + dt) - hU(ti - dt)) / (2 * dt)
        assert lhs == pytest.approx(G0 * s.h(ti) * S, rel=1e-6)
    # approach to arrest: log-log slope of h against (t_a - t) tends to beta
    gap = s.t_a * np.array([1e-7, 1e-6])
    slope = np.diff(np.log(s.h(s.t_a - gap))) / np.diff(np.log(gap))
    assert slope[0] == pytest.approx(s.beta, rel=1e-3)


def test_stopping_from_zero_basal_shear_detrains_at_once():
    # Takahashi's shape has zero basal shear: no bypass stage
    u0 = lambda e: 5.0 * (2 / 3 - (5 / 3) * e ** 1.5 + e ** 2.5)  # noqa: E731
    s = StoppingApproximation(H, 0.0, G0, TAN_PHI_C, CHI, D, u0=u0, n_modes=100)
    assert s.t_d == 0.0 and s.t_a > 0.0
    assert s.h(0.0) == H and s.h(0.5 * s.t_a) < H


def test_stopping_refuses_bad_input():
    u0 = lambda e: 1 - e ** 1.5  # noqa: E731
    with pytest.raises(ValueError, match=r"mu_w=0.3: the stopping approximation.*assumes no wall"):
        StoppingApproximation(H, 0.0, G0, TAN_PHI_C, CHI, D, u0=u0, W=0.1, mu_w=0.3)
    with pytest.raises(ValueError, match=r"tan_theta=0.3 >= tan_phi_c=0.26: the flow does not"):
        StoppingApproximation(H, 0.3, G0, TAN_PHI_C, CHI, D, u0=u0)
    with pytest.raises(ValueError, match=r"u0=None is a bed at rest"):
        StoppingApproximation(H, 0.0, G0, TAN_PHI_C, CHI, D, u0=None)
    with pytest.raises(ValueError, match=r"not > 0"):
        StoppingApproximation(H, 0.0, G0, TAN_PHI_C, CHI, D, u0=lambda e: -u0(e), n_modes=20)
