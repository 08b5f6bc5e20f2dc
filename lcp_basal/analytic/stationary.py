"""Stationary solutions of Capart (2023), section 4: the profile family (4.1)-(4.2) and its loci.

A steady flow of thickness ``h`` at inclination ``tan_theta`` has, with ``eta = y/h``,

    u(eta) = (2/5) (2/3 - (5/3) eta^(3/2) + eta^(5/2)) h Gamma
             + (2/3) (1 - eta^(3/2)) h gamma_b                                          (4.1)

    Gamma   = mu_w g_perp^(1/2) h^(3/2) / (W chi D)                                           (4.2a)
    gamma_b = (g_perp h)^(1/2) / (chi D) (tan_theta - tan_phi_c - mu_w h / W)                 (4.2b)

The first component (Takahashi's shape) balances wall friction, the second (Bagnold's) the excess
slope left over; together they solve the steady form of (2.1)-(2.2),

    0 = g_perp (tan_theta - tan_phi_c) - 2 mu_w g_perp y / W
        + chi D g_perp^(1/2) d/dy(y^(1/2) du/dy),

with ``u(h) = 0`` and ``y^(1/2) du/dy -> 0`` at the surface. Written as a deviation from the no-wall
Bagnold profile, the wall term is ``-(2/5) (mu_w h / W) (1 - eta^(5/2))`` times the velocity scale
``g_perp^(1/2) h^(3/2) / (chi D)``: this is why the printed (5.3), with 2/3 there, is wrong (see
:mod:`lcp_basal.analytic.series`).

The discharge has the closed form ``q = h^2 ((4/35) Gamma + (2/5) gamma_b)`` (integrate (4.1)).

The loci of section 4 are ``h_e = (tan_theta - tan_phi_e) W / mu_w`` (``gamma_b = gamma_max``,
reached by entraining) and ``h_c = (tan_theta - tan_phi_c) W / mu_w`` (``gamma_b = 0``, reached by
detraining); see :func:`lcp_basal.physics.h_e` and :func:`lcp_basal.physics.h_c`.

This module also holds the small argument checks shared by the other analytic modules, so that
every one of them words its errors the same way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lcp_basal import physics
from lcp_basal.errors import SceneError

__all__ = ["stationary_profile", "stationary_state", "StationaryState", "loci"]


# ----------------------------------------------------------------------------------------------
# argument checks (shared by the analytic modules; SceneError is a ValueError)
# ----------------------------------------------------------------------------------------------

def _finite(name: str, value, fix: str = "") -> float:
    """Return ``value`` as a float, refusing NaN, infinities and non-numbers."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise SceneError(f"{name}={value!r} is not a number; pass a finite float. {fix}".strip())
    if not math.isfinite(x):
        raise SceneError(f"{name}={value!r} must be finite; pass a finite float. {fix}".strip())
    return x


def _positive(name: str, value, unit: str = "", fix: str = "") -> float:
    """Return ``value`` as a float, refusing anything that is not finite and > 0."""
    x = _finite(name, value, fix)
    if x <= 0.0:
        raise SceneError(f"{name}={value!r}{unit} is out of range: it must be > 0. {fix}".strip())
    return x


def _nonnegative(name: str, value, unit: str = "", fix: str = "") -> float:
    """Return ``value`` as a float, refusing anything that is not finite and >= 0."""
    x = _finite(name, value, fix)
    if x < 0.0:
        raise SceneError(f"{name}={value!r}{unit} is out of range: it must be >= 0. {fix}".strip())
    return x


def _walls(W, mu_w) -> tuple[float | None, float]:
    """Validate the optional channel walls; ``mu_w > 0`` needs a width ``W``."""
    mu_w = _nonnegative("mu_w", mu_w, "", "mu_w is the grain-wall friction coefficient; use 0 "
                        "for no walls.")
    if W is None:
        if mu_w > 0.0:
            raise SceneError(f"mu_w={mu_w!r} > 0 needs the channel width W [m], got W=None; pass "
                             "W > 0, or mu_w=0.0 for a channel without wall friction.")
        return None, 0.0
    W = _positive("W", W, " m", "W is the channel width; pass W=None for no walls.")
    return W, mu_w


def _wall_ratio(h, W, mu_w):
    """``mu_w h / W`` [-], zero without walls."""
    return 0.0 * np.asarray(h, dtype=float) if W is None else mu_w * np.asarray(h, float) / W


def _array(name: str, value, lo: float | None = None, hi: float | None = None,
           unit: str = "", fix: str = "") -> np.ndarray:
    """Return ``value`` as a float array, refusing NaN and values outside ``[lo, hi]``."""
    a = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(a)):
        raise SceneError(f"{name} contains NaN or infinite values; pass finite numbers. {fix}"
                         .strip())
    if lo is not None and np.any(a < lo):
        raise SceneError(f"{name}={float(np.min(a))!r}{unit} is out of range: it must be "
                         f">= {lo}. {fix}".strip())
    if hi is not None and np.any(a > hi):
        raise SceneError(f"{name}={float(np.max(a))!r}{unit} is out of range: it must be "
                         f"<= {hi}. {fix}".strip())
    return a


def _eta(eta) -> np.ndarray:
    return _array("eta", eta, 0.0, 1.0, "", "eta = y/h is the dimensionless depth in [0, 1].")


def _times(t) -> np.ndarray:
    return _array("t", t, 0.0, None, " s", "t is measured in seconds from the start of the "
                  "solution's stage; negative times are before it.")


# ----------------------------------------------------------------------------------------------
# the stationary family
# ----------------------------------------------------------------------------------------------

def stationary_profile(eta, h, Gamma, gamma_b):
    """Velocity of the stationary family, eq. (4.1) [m s^-1].

    Parameters
    ----------
    eta : float or array
        Dimensionless depth ``y/h`` in ``[0, 1]`` [-].
    h : float
        Flow thickness [m], ``h > 0``.
    Gamma : float
        Wall-friction shear-rate scale (4.2a) [s^-1], ``>= 0``.
    gamma_b : float
        Basal shear rate (4.2b) [s^-1].

    Returns
    -------
    u : float or array
        ``(2/5)(2/3 - (5/3) eta^1.5 + eta^2.5) h Gamma + (2/3)(1 - eta^1.5) h gamma_b``.
    """
    eta = _eta(eta)
    h = _positive("h", h, " m", "h is the flow thickness.")
    Gamma = _nonnegative("Gamma", Gamma, " s^-1", "Gamma = mu_w g_perp^0.5 h^1.5/(W chi D).")
    gamma_b = _finite("gamma_b", gamma_b)
    e15 = eta ** 1.5
    u = (0.4 * (2.0 / 3.0 - (5.0 / 3.0) * e15 + eta * e15) * h * Gamma
         + (2.0 / 3.0) * (1.0 - e15) * h * gamma_b)
    return u[()] if u.ndim == 0 else u


@dataclass(frozen=True)
class StationaryState:
    """One member of the stationary family (4.1)-(4.2).

    Attributes
    ----------
    h : float
        Flow thickness [m].
    Gamma : float
        Wall-friction shear-rate scale (4.2a) [s^-1] (0 without walls).
    gamma_b : float
        Basal shear rate (4.2b) [s^-1], ``>= 0``.
    surface_velocity : float
        ``u(0) = (4/15) h Gamma + (2/3) h gamma_b`` [m s^-1].
    q : float
        Discharge per unit width ``h^2 ((4/35) Gamma + (2/5) gamma_b)`` [m^2 s^-1].
    """

    h: float
    Gamma: float
    gamma_b: float
    surface_velocity: float
    q: float

    @property
    def mean_velocity(self) -> float:
        """Depth-averaged velocity ``q/h`` [m s^-1]."""
        return self.q / self.h

    def u(self, y):
        """Velocity at depth ``y`` [m s^-1]; zero in the static bed ``y > h``.

        Parameters
        ----------
        y : float or array
            Depth below the free surface [m], ``y >= 0``.
        """
        y = _array("y", y, 0.0, None, " m", "y is the depth below the free surface.")
        eta = np.minimum(y / self.h, 1.0)
        u = np.where(y <= self.h, stationary_profile(eta, self.h, self.Gamma, self.gamma_b), 0.0)
        return u[()] if u.ndim == 0 else u


def stationary_state(h, tan_theta, g_perp, tan_phi_c, chi, D, W=None, mu_w=0.0) -> StationaryState:
    """Stationary state of thickness ``h`` at inclination ``tan_theta``, eqs (4.1)-(4.2).

    Parameters
    ----------
    h : float
        Flow thickness [m], ``h > 0``.
    tan_theta : float
        Tangent of the channel inclination [-].
    g_perp : float
        Normal gravity ``g cos(theta)`` [m s^-2].
    tan_phi_c : float
        Critical friction coefficient [-].
    chi : float
        Rheological coefficient of the linearised mu(I) law [-].
    D : float
        Grain diameter [m].
    W : float or None
        Channel width [m]; ``None`` for no walls.
    mu_w : float
        Grain-wall friction coefficient [-].

    Returns
    -------
    StationaryState

    Raises
    ------
    SceneError (a ValueError)
        For non-physical arguments, or when ``gamma_b < 0`` (``h > h_c``, or ``tan_theta <
        tan_phi_c`` without walls): such a profile would need negative velocities near the base,
        which the detrainment condition (3.6) forbids.
    """
    h = _positive("h", h, " m", "h is the flow thickness.")
    tan_theta = _finite("tan_theta", tan_theta)
    g_perp = _positive("g_perp", g_perp, " m s^-2", "g_perp = g cos(theta).")
    tan_phi_c = _nonnegative("tan_phi_c", tan_phi_c)
    chi = _positive("chi", chi)
    D = _positive("D", D, " m", "D is the grain diameter.")
    W, mu_w = _walls(W, mu_w)
    excess = tan_theta - tan_phi_c - float(_wall_ratio(h, W, mu_w))
    # a relative tolerance lets h = h_c computed in floating point through
    if excess < -1e-12 * max(abs(tan_theta), abs(tan_phi_c), 1.0):
        hc = "" if W is None else f" (h_c = {physics.h_c(tan_theta, tan_phi_c, W, mu_w)!r} m)"
        raise SceneError(
            f"no stationary state of thickness h={h!r} m at tan_theta={tan_theta!r}: the basal "
            f"shear rate (4.2b) would be negative (tan_theta - tan_phi_c - mu_w h/W = {excess!r}); "
            f"valid thicknesses satisfy h <= h_c{hc}. Lower h or steepen the channel.")
    excess = max(excess, 0.0)
    Gamma = float(physics.steady_wall_shear_scale(h, g_perp, chi, D, W, mu_w))
    gamma_b = math.sqrt(g_perp * h) / (chi * D) * excess
    return StationaryState(h=h, Gamma=Gamma, gamma_b=gamma_b,
                           surface_velocity=(4.0 / 15.0) * h * Gamma + (2.0 / 3.0) * h * gamma_b,
                           q=h * h * ((4.0 / 35.0) * Gamma + 0.4 * gamma_b))


def loci(tan_theta, tan_phi_e, tan_phi_c, W, mu_w):
    """Entrainment and detrainment loci ``(h_e, h_c)`` of section 4 [m].

    ``h_e = (tan_theta - tan_phi_e) W / mu_w`` is the steady thickness with ``gamma_b = gamma_max``
    and ``h_c = (tan_theta - tan_phi_c) W / mu_w`` the one with ``gamma_b = 0``; any
    ``h_e <= h <= h_c`` is a valid stationary thickness. A negative value means that locus does
    not exist at this inclination (the bed does not erode, or the flow stops).

    Parameters
    ----------
    tan_theta : float or array
        Tangent of the inclination [-].
    tan_phi_e, tan_phi_c : float
        Erosion-resistance and critical friction coefficients [-], ``tan_phi_e >= tan_phi_c``.
    W : float
        Channel width [m], ``> 0``.
    mu_w : float
        Grain-wall friction coefficient [-], ``> 0`` (without walls both loci are infinite).
    """
    tan_theta = _array("tan_theta", tan_theta)
    tan_phi_c = _nonnegative("tan_phi_c", tan_phi_c)
    tan_phi_e = _finite("tan_phi_e", tan_phi_e)
    if tan_phi_e < tan_phi_c:
        raise SceneError(f"tan_phi_e={tan_phi_e!r} < tan_phi_c={tan_phi_c!r}: the erosion "
                         "resistance cannot be below the critical friction; pass tan_phi_e >= "
                         "tan_phi_c (equal for a fragile bed).")
    W = _positive("W", W, " m", "the loci need channel walls; without them they are infinite.")
    mu_w = _positive("mu_w", mu_w, "", "the loci need wall friction; without it they are "
                     "infinite.")
    he = physics.h_e(tan_theta, tan_phi_e, W, mu_w)
    hc = physics.h_c(tan_theta, tan_phi_c, W, mu_w)
    if np.ndim(he) == 0:
        return float(he), float(hc)
    return he, hc
