"""Closed forms of physics.py against computations written here from the paper (Capart 2023).

Each expected value is derived in the test (from the equations quoted in its docstring), not copied
from the implementation.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from lcp_basal import physics

G = 9.81

# Parez et al. (2016) conditions, section 5.2 (figure 2c,d)
PAREZ = dict(H=9.6, D=9.6 / 96, theta=math.radians(17.0), tan_phi_c=0.26, tan_phi_e=0.28,
             chi=1.51)
# Trento (Larcher et al. 2018), section 6
TRENTO = dict(W=0.05, D=3.5e-3, mu_w=0.30, tan_phi_c=0.55, chi=0.34, tan_phi_e=0.70,
              theta=math.radians(41.4))
# Columbia (Capart et al. 2015), section 6
COLUMBIA = dict(W=0.04, D=2.32e-3, mu_w=0.212, tan_phi_c=0.352, chi=0.517,
                theta=math.radians(27.4))


# ----------------------------------------------------------------------------------------------
# g_perp


def test_g_perp_default_gravity():
    assert physics.G_DEFAULT == 9.81
    assert physics.g_perp(0.0) == pytest.approx(9.81)
    assert physics.g_perp(math.pi / 3) == pytest.approx(9.81 / 2)
    # 17 deg: g cos theta from the series of cos, independently of numpy
    th = math.radians(17.0)
    cos_series = sum((-1) ** k * th ** (2 * k) / math.factorial(2 * k) for k in range(12))
    assert physics.g_perp(th) == pytest.approx(9.81 * cos_series, rel=1e-14)


def test_g_perp_other_gravity_and_arrays():
    th = np.radians([0.0, 30.0, 60.0, 90.0])
    expected = 1.62 * np.array([1.0, math.sqrt(3) / 2, 0.5, 0.0])
    np.testing.assert_allclose(physics.g_perp(th, g=1.62), expected, atol=1e-15)
    assert physics.g_perp(th).shape == (4,)


# ----------------------------------------------------------------------------------------------
# gamma_max (3.4)


def test_gamma_max_trento_value():
    gp = G * math.cos(TRENTO["theta"])
    h = 0.02
    expected = (0.70 - 0.55) * math.sqrt(gp * h) / (0.34 * 3.5e-3)
    got = physics.gamma_max(h, gp, TRENTO["tan_phi_e"], TRENTO["tan_phi_c"], TRENTO["chi"],
                            TRENTO["D"])
    assert got == pytest.approx(expected, rel=1e-13)
    assert got == pytest.approx(48.36, abs=0.01)  # tens of 1/s over 2 cm of 3.5 mm grains


def test_gamma_max_scales_with_sqrt_h():
    gp = G * math.cos(TRENTO["theta"])
    h = np.array([1e-3, 4e-3, 9e-3, 16e-3, 0.1])
    g = physics.gamma_max(h, gp, 0.70, 0.55, 0.34, 3.5e-3)
    np.testing.assert_allclose(g / g[0], np.sqrt(h / h[0]), rtol=1e-13)
    # fitted log-log slope 1/2
    slope = np.polyfit(np.log(h), np.log(g), 1)[0]
    assert slope == pytest.approx(0.5, abs=1e-12)
    # and linearly with the excess resistance, inversely with chi D
    base = physics.gamma_max(0.01, gp, 0.70, 0.55, 0.34, 3.5e-3)
    assert physics.gamma_max(0.01, gp, 0.85, 0.55, 0.34, 3.5e-3) == pytest.approx(2 * base)
    assert physics.gamma_max(0.01, gp, 0.70, 0.55, 0.68, 3.5e-3) == pytest.approx(base / 2)
    assert physics.gamma_max(0.01, 4 * gp, 0.70, 0.55, 0.34, 3.5e-3) == pytest.approx(2 * base)


def test_gamma_max_is_zero_for_a_fragile_bed_and_at_zero_thickness():
    gp = G * math.cos(COLUMBIA["theta"])
    h = np.array([0.0, 1e-3, 0.03, 1.0])
    np.testing.assert_array_equal(physics.gamma_max(h, gp, 0.352, 0.352, 0.517, 2.32e-3), 0.0)
    assert physics.gamma_max(0.0, gp, 0.70, 0.55, 0.34, 3.5e-3) == 0.0
    # negative thickness is clipped to zero instead of producing nan
    assert physics.gamma_max(-1e-3, gp, 0.70, 0.55, 0.34, 3.5e-3) == 0.0


# ----------------------------------------------------------------------------------------------
# loci h_e, h_c (section 4) and the stationary basal shear rate (4.2b)


def test_loci_closed_forms():
    tt = math.tan(TRENTO["theta"])
    assert physics.h_e(tt, 0.70, 0.05, 0.30) == pytest.approx((tt - 0.70) * 0.05 / 0.30)
    assert physics.h_c(tt, 0.55, 0.05, 0.30) == pytest.approx((tt - 0.55) * 0.05 / 0.30)
    # numbers: tan 41.4 deg = 0.88162..., so h_c = 55.3 mm and h_e = 30.3 mm
    assert physics.h_c(tt, 0.55, 0.05, 0.30) == pytest.approx(0.05527, abs=1e-5)
    assert physics.h_e(tt, 0.70, 0.05, 0.30) == pytest.approx(0.03027, abs=1e-5)
    # the two loci differ by (tan_phi_e - tan_phi_c) W / mu_w whatever the inclination
    for deg in (36.0, 41.4, 50.0):
        t = math.tan(math.radians(deg))
        diff = physics.h_c(t, 0.55, 0.05, 0.30) - physics.h_e(t, 0.70, 0.05, 0.30)
        assert diff == pytest.approx(0.15 * 0.05 / 0.30)
    # below the threshold the locus is negative: no such steady state
    assert physics.h_e(math.tan(math.radians(30.0)), 0.70, 0.05, 0.30) < 0.0
    # arrays
    tts = np.tan(np.radians([40.0, 45.0]))
    np.testing.assert_allclose(physics.h_c(tts, 0.55, 0.05, 0.30), (tts - 0.55) / 6.0)


def _stationary_shear_rate_by_quadrature(h, tan_theta, gp, tan_phi_c, chi, D, W=None, mu_w=0.0):
    """gamma_b from the depth-integrated steady momentum balance (2.1 + 2.2 with du/dt = 0):

    0 = g_perp (tan theta - tan phi_c) - 2 mu_w g_perp y / W + chi D g_perp^(1/2) d/dy(y^(1/2) du/dy)

    integrated from the stress-free surface to the base gives
    chi D g_perp^(1/2) h^(1/2) gamma_b = int_0^h [g_perp (tan theta - tan phi_c) - 2 mu_w g_perp y/W] dy.
    """
    y = np.linspace(0.0, h, 2001)
    wall = 0.0 * y if W is None else 2.0 * mu_w * gp * y / W
    source = gp * (tan_theta - tan_phi_c) - wall
    integral = float(np.sum(0.5 * (source[1:] + source[:-1]) * np.diff(y)))  # exact: linear
    return integral / (chi * D * math.sqrt(gp) * math.sqrt(h))


@pytest.mark.parametrize("h", [0.005, 0.02, 0.04, 0.06])
def test_steady_basal_shear_rate_is_the_integrated_momentum_balance(h):
    c = COLUMBIA
    tt, gp = math.tan(c["theta"]), G * math.cos(c["theta"])
    expected = _stationary_shear_rate_by_quadrature(h, tt, gp, c["tan_phi_c"], c["chi"], c["D"],
                                                    c["W"], c["mu_w"])
    got = physics.steady_basal_shear_rate(h, tt, gp, c["tan_phi_c"], c["chi"], c["D"], c["W"],
                                          c["mu_w"])
    assert got == pytest.approx(expected, rel=1e-10, abs=1e-10)


def test_steady_basal_shear_rate_without_walls():
    p = PAREZ
    tt, gp = math.tan(p["theta"]), G * math.cos(p["theta"])
    expected = _stationary_shear_rate_by_quadrature(p["H"], tt, gp, p["tan_phi_c"], p["chi"],
                                                    p["D"])
    got = physics.steady_basal_shear_rate(p["H"], tt, gp, p["tan_phi_c"], p["chi"], p["D"])
    assert got == pytest.approx(expected, rel=1e-12)
    # mu_w without W means no walls
    assert physics.steady_basal_shear_rate(p["H"], tt, gp, p["tan_phi_c"], p["chi"], p["D"],
                                           None, 0.3) == pytest.approx(expected, rel=1e-12)
    # the Bagnold profile u = (2/3)(tan theta - tan phi_c) g^(1/2) h^(3/2)/(chi D) (1 - eta^(3/2))
    # has the basal shear rate (3/2) u(0)/h
    u0 = 2 / 3 * (tt - p["tan_phi_c"]) * math.sqrt(gp) * p["H"] ** 1.5 / (p["chi"] * p["D"])
    assert got == pytest.approx(1.5 * u0 / p["H"], rel=1e-12)


def test_steady_basal_shear_rate_vanishes_on_the_detrainment_locus():
    for c, tan_phi_e in ((COLUMBIA, COLUMBIA["tan_phi_c"]), (TRENTO, TRENTO["tan_phi_e"])):
        tt, gp = math.tan(c["theta"]), G * math.cos(c["theta"])
        hc = physics.h_c(tt, c["tan_phi_c"], c["W"], c["mu_w"])
        gb = physics.steady_basal_shear_rate(hc, tt, gp, c["tan_phi_c"], c["chi"], c["D"],
                                             c["W"], c["mu_w"])
        scale = math.sqrt(gp * hc) / (c["chi"] * c["D"]) * tt  # size of the cancelling terms
        assert abs(gb) < 1e-12 * scale
        # thicker than h_c: negative (would detrain); thinner: positive
        assert physics.steady_basal_shear_rate(1.1 * hc, tt, gp, c["tan_phi_c"], c["chi"], c["D"],
                                               c["W"], c["mu_w"]) < 0.0
        assert physics.steady_basal_shear_rate(0.9 * hc, tt, gp, c["tan_phi_c"], c["chi"], c["D"],
                                               c["W"], c["mu_w"]) > 0.0


def test_steady_basal_shear_rate_equals_gamma_max_on_the_entrainment_locus():
    c = TRENTO
    tt, gp = math.tan(c["theta"]), G * math.cos(c["theta"])
    he = physics.h_e(tt, c["tan_phi_e"], c["W"], c["mu_w"])
    hc = physics.h_c(tt, c["tan_phi_c"], c["W"], c["mu_w"])
    args = (tt, gp, c["tan_phi_c"], c["chi"], c["D"], c["W"], c["mu_w"])
    gmax = lambda h: physics.gamma_max(h, gp, c["tan_phi_e"], c["tan_phi_c"], c["chi"], c["D"])  # noqa
    assert physics.steady_basal_shear_rate(he, *args) == pytest.approx(gmax(he), rel=1e-12)
    # between the loci 0 < gamma_b < gamma_max(h): every h in [h_e, h_c] is a valid steady state
    for h in np.linspace(he, hc, 7)[1:-1]:
        gb = physics.steady_basal_shear_rate(h, *args)
        assert 0.0 < gb < gmax(h)
    # thinner than h_e the steady state would need more than the bed can take (it erodes)
    assert physics.steady_basal_shear_rate(0.9 * he, *args) > gmax(0.9 * he)


def test_steady_wall_shear_scale():
    """(4.2a): Gamma = mu_w g^(1/2) h^(3/2) / (W chi D), the wall part of (4.2b)."""
    c = COLUMBIA
    tt, gp = math.tan(c["theta"]), G * math.cos(c["theta"])
    h = 0.025
    expected = c["mu_w"] * math.sqrt(gp) * h ** 1.5 / (c["W"] * c["chi"] * c["D"])
    got = physics.steady_wall_shear_scale(h, gp, c["chi"], c["D"], c["W"], c["mu_w"])
    assert got == pytest.approx(expected, rel=1e-13)
    with_walls = physics.steady_basal_shear_rate(h, tt, gp, c["tan_phi_c"], c["chi"], c["D"],
                                                 c["W"], c["mu_w"])
    without = physics.steady_basal_shear_rate(h, tt, gp, c["tan_phi_c"], c["chi"], c["D"])
    assert without - with_walls == pytest.approx(got, rel=1e-12)
    hs = np.array([0.01, 0.04])
    np.testing.assert_allclose(
        physics.steady_wall_shear_scale(hs, gp, c["chi"], c["D"], c["W"], c["mu_w"]),
        c["mu_w"] * math.sqrt(gp) * hs ** 1.5 / (c["W"] * c["chi"] * c["D"]))
    np.testing.assert_array_equal(physics.steady_wall_shear_scale(hs, gp, c["chi"], c["D"]),
                                  [0.0, 0.0])


# ----------------------------------------------------------------------------------------------
# t_c (6.1)


def test_t_c_columbia():
    c = COLUMBIA
    tt, gp = math.tan(c["theta"]), G * math.cos(c["theta"])
    hc = (tt - c["tan_phi_c"]) * c["W"] / c["mu_w"]
    expected = math.sqrt(hc ** 3 / gp) / (c["chi"] * c["D"])
    assert physics.t_c(hc, gp, c["chi"], c["D"]) == pytest.approx(expected, rel=1e-13)
    assert physics.t_c(hc, gp, c["chi"], c["D"]) == pytest.approx(1.571, abs=1e-3)


def test_t_c_scaling():
    t1 = physics.t_c(0.01, 9.0, 0.5, 1e-3)
    assert t1 == pytest.approx(0.01 ** 1.5 / (3.0 * 0.5e-3))
    assert physics.t_c(0.04, 9.0, 0.5, 1e-3) == pytest.approx(8 * t1)    # h^(3/2)
    assert physics.t_c(0.01, 36.0, 0.5, 1e-3) == pytest.approx(t1 / 2)   # g^(-1/2)
    assert physics.t_c(0.01, 9.0, 1.0, 2e-3) == pytest.approx(t1 / 4)    # (chi D)^-1


# ----------------------------------------------------------------------------------------------
# fragile_jump = min(h_c/2, H) (section 5.2)


def test_fragile_jump_with_walls():
    c = COLUMBIA
    tt = math.tan(c["theta"])
    half = 0.5 * (tt - c["tan_phi_c"]) * c["W"] / c["mu_w"]
    assert physics.fragile_jump(tt, c["tan_phi_c"], c["W"], c["mu_w"]) == pytest.approx(half)
    assert physics.fragile_jump(tt, c["tan_phi_c"], c["W"], c["mu_w"], H=1.0) == pytest.approx(half)
    assert physics.fragile_jump(tt, c["tan_phi_c"], c["W"], c["mu_w"], H=0.01) == 0.01
    assert physics.fragile_jump(tt, c["tan_phi_c"], c["W"], c["mu_w"], H=half) == pytest.approx(half)


def test_fragile_jump_without_walls():
    tt = math.tan(PAREZ["theta"])
    assert physics.fragile_jump(tt, 0.26, H=9.6) == 9.6                    # whole layer at once
    assert physics.fragile_jump(tt, 0.26, W=0.04, mu_w=0.0, H=9.6) == 9.6  # frictionless walls
    assert physics.fragile_jump(tt, 0.26) == math.inf                      # ill-posed
    assert physics.fragile_jump(tt, 0.26, W=0.04, mu_w=0.0) == math.inf


def test_fragile_jump_below_threshold():
    tt = math.tan(math.radians(10.0))
    assert physics.fragile_jump(tt, 0.26) == 0.0
    assert physics.fragile_jump(tt, 0.26, 0.04, 0.212, 9.6) == 0.0
    assert physics.fragile_jump(0.26, 0.26) == 0.0                         # at threshold


# ----------------------------------------------------------------------------------------------
# excess inclination S' and deposit stability (5.21)


def test_excess_inclination():
    tt = math.tan(PAREZ["theta"])
    s = physics.excess_inclination(tt, 0.28, 0.26)
    assert s == pytest.approx((tt - 0.26) / 0.02)
    assert s == pytest.approx(2.2865, abs=1e-3)  # tan 17 deg = 0.30573
    assert physics.excess_inclination(0.28, 0.28, 0.26) == pytest.approx(1.0)  # erosion threshold
    assert physics.excess_inclination(0.26, 0.28, 0.26) == 0.0                # critical
    np.testing.assert_allclose(physics.excess_inclination(np.array([0.27, 0.30]), 0.28, 0.26),
                               [0.5, 2.0])


def test_deposit_is_stable():
    assert physics.deposit_is_stable(0.5, None)
    assert physics.deposit_is_stable(10.0, None)
    assert physics.deposit_is_stable(0.5, 0.6)
    assert not physics.deposit_is_stable(0.6, 0.6)   # strict: tan theta < tan phi_p
    assert not physics.deposit_is_stable(0.7, 0.6)


def test_deposit_condition_5_20_holds_at_all_depths_under_5_21():
    """(5.21) tan phi_e < tan theta < tan phi_p implies (5.20) for every H > h."""
    tan_phi_e, tan_phi_p = 0.28, 0.40
    for tt in (0.29, 0.35, 0.399):
        assert physics.deposit_is_stable(tt, tan_phi_p)
        h = 1.0
        for H in np.linspace(1.001, 100.0, 50):
            assert tan_phi_e * h + (H - h) * tt < tan_phi_p * H
    # and when tan theta > tan phi_p, a deep enough H violates (5.20)
    tt, h, H = 0.45, 1.0, 100.0
    assert not physics.deposit_is_stable(tt, tan_phi_p)
    assert tan_phi_e * h + (H - h) * tt > tan_phi_p * H


# ----------------------------------------------------------------------------------------------
# Parez brittle start: the similarity solution (5.16)-(5.18) reaches the floor at t = 33.33 s


def _similarity_h(t, tan_theta, tan_phi_e, tan_phi_c, gp, chi, D):
    """(5.18) as corrected in DESIGN.md: ((3/2)(tt - te)/(te - tc) g^(1/2) chi D t)^(2/3)."""
    return (1.5 * (tan_theta - tan_phi_e) / (tan_phi_e - tan_phi_c) * math.sqrt(gp) * chi * D
            * t) ** (2.0 / 3.0)


def test_parez_similarity_thickness_reaches_the_floor_at_33_33_s():
    p = PAREZ
    tt = math.tan(p["theta"])
    gp = physics.g_perp(p["theta"])
    assert gp == pytest.approx(9.81 * math.cos(math.radians(17.0)))
    args = (tt, p["tan_phi_e"], p["tan_phi_c"], gp, p["chi"], p["D"])
    assert _similarity_h(33.33, *args) == pytest.approx(p["H"], rel=1e-3)
    # invert for the floor-contact time
    t_floor = p["H"] ** 1.5 / (1.5 * (tt - 0.28) / 0.02 * math.sqrt(gp) * p["chi"] * p["D"])
    assert t_floor == pytest.approx(33.33, rel=1e-3)
    assert _similarity_h(t_floor, *args) == pytest.approx(p["H"], rel=1e-12)
    # the same through the dimensionless form (5.7), (5.16): h' = ((3/2)(S' - 1) t')^(2/3)
    s = physics.excess_inclination(tt, p["tan_phi_e"], p["tan_phi_c"])
    chi_d = p["chi"] * p["D"]
    t_prime = math.sqrt(gp / chi_d) * 33.33
    h_prime = (1.5 * (s - 1.0) * t_prime) ** (2.0 / 3.0)
    assert h_prime * chi_d == pytest.approx(_similarity_h(33.33, *args), rel=1e-12)


def test_similarity_solution_shears_its_base_at_gamma_max():
    """(5.17): u = (1 - eta^(3/2)) (tt - te) g t has basal shear (3/2) u(0)/h, which on (5.18)
    equals gamma_max(h) (3.4) at every time: the similarity solution sits on the entrainment bound.
    """
    p = PAREZ
    tt = math.tan(p["theta"])
    gp = G * math.cos(p["theta"])
    for t in (0.5, 5.0, 20.0, 33.0):
        h = _similarity_h(t, tt, p["tan_phi_e"], p["tan_phi_c"], gp, p["chi"], p["D"])
        u_surface = (tt - p["tan_phi_e"]) * gp * t
        gamma_b = 1.5 * u_surface / h
        gmax = physics.gamma_max(h, gp, p["tan_phi_e"], p["tan_phi_c"], p["chi"], p["D"])
        assert gamma_b == pytest.approx(gmax, rel=1e-12)
