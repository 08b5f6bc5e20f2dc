"""Closed-form physics of Capart (2023): thresholds, bounds, steady loci and time scales.

All quantities are SI and per unit mass (the bulk density cancels). Angles are in radians unless a
name says ``deg``. The functions take plain floats or numpy arrays; the scene-level wrappers live on
:class:`lcp_basal.scene.Scene`.
"""

from __future__ import annotations

import math

import numpy as np

#: Default gravitational acceleration [m s^-2].
G_DEFAULT = 9.81


def g_perp(theta, g: float = G_DEFAULT):
    """Normal component of gravity ``g cos(theta)`` [m s^-2].

    Parameters
    ----------
    theta : float or array
        Channel inclination [rad].
    g : float
        Gravitational acceleration [m s^-2].
    """
    return g * np.cos(theta)


def gamma_max(h, g_perp, tan_phi_e: float, tan_phi_c: float, chi: float, D: float):
    """Maximum basal shear rate (3.4): ``(tan_phi_e - tan_phi_c)/(chi D) * sqrt(g_perp h)`` [s^-1].

    Above it the flow entrains instead of shearing its base harder. It is zero for a fragile bed.

    Parameters
    ----------
    h : float or array
        Flow thickness [m], ``h >= 0``.
    g_perp : float
        Normal gravity [m s^-2].
    tan_phi_e, tan_phi_c : float
        Erosion-resistance and critical friction coefficients [-].
    chi : float
        Rheological coefficient of the linearised mu(I) law [-].
    D : float
        Grain diameter [m].
    """
    return (tan_phi_e - tan_phi_c) / (chi * D) * np.sqrt(g_perp * np.maximum(h, 0.0))


def h_e(tan_theta, tan_phi_e: float, W: float, mu_w: float):
    """Entrainment-locus thickness ``(tan theta - tan_phi_e) W / mu_w`` [m] (section 4).

    The steady thickness reached by a flow that grew by eroding a brittle bed (basal shear rate at
    its maximum). Negative values mean no such steady state exists (the bed does not erode).
    """
    return (tan_theta - tan_phi_e) * W / mu_w


def h_c(tan_theta, tan_phi_c: float, W: float, mu_w: float):
    """Detrainment-locus (critical) thickness ``(tan theta - tan_phi_c) W / mu_w`` [m] (section 4).

    The steady thickness of a flow with zero basal shear rate, reached by detraining (and, over a
    fragile bed, by entraining).
    """
    return (tan_theta - tan_phi_c) * W / mu_w


def steady_basal_shear_rate(h, tan_theta, g_perp, tan_phi_c: float, chi: float, D: float,
                            W: float | None = None, mu_w: float = 0.0):
    """Basal shear rate of the stationary profile of thickness ``h``, eq. (4.2b) [s^-1].

    ``sqrt(g_perp h)/(chi D) * (tan theta - tan_phi_c - mu_w h / W)``; without walls the wall
    term is absent.
    """
    wall = 0.0 if W is None else mu_w * h / W
    return np.sqrt(g_perp * h) / (chi * D) * (tan_theta - tan_phi_c - wall)


def steady_wall_shear_scale(h, g_perp, chi: float, D: float, W: float | None = None,
                            mu_w: float = 0.0):
    """Wall-friction shear-rate scale Gamma of the stationary family, eq. (4.2a) [s^-1]."""
    if W is None:
        return 0.0 * np.asarray(h, dtype=float)
    return mu_w * np.sqrt(g_perp) * np.asarray(h, dtype=float) ** 1.5 / (W * chi * D)


def t_c(h_c: float, g_perp: float, chi: float, D: float) -> float:
    """Characteristic time (6.1): ``h_c^(3/2) / (sqrt(g_perp) chi D)`` [s].

    Also the viscous time of any layer of thickness ``h`` when ``h`` is passed for ``h_c``.
    """
    return h_c ** 1.5 / (math.sqrt(g_perp) * chi * D)


def fragile_jump(tan_theta: float, tan_phi_c: float, W: float | None = None, mu_w: float = 0.0,
                 H: float | None = None) -> float:
    """Thickness ``h(0+)`` to which a fragile bed at rest jumps when tilted above ``tan_phi_c`` [m].

    The jump is to ``min(h_c/2, H)`` (section 5.2): every grain above ``h_c/2`` is driven harder by
    gravity than it is held by the walls, so with a zero-shear base it starts at once. Without walls
    the jump is to the floor ``H``; with neither walls nor floor it is infinite and the scene is
    ill-posed (``math.inf`` is returned; :class:`~lcp_basal.scene.Scene` refuses such scenes).
    """
    if tan_theta <= tan_phi_c:
        return 0.0
    half = math.inf if (W is None or mu_w == 0.0) else 0.5 * h_c(tan_theta, tan_phi_c, W, mu_w)
    return min(half, math.inf if H is None else H)


def excess_inclination(tan_theta, tan_phi_e: float, tan_phi_c: float):
    """Dimensionless excess inclination ``S' = (tan theta - tan_phi_c)/(tan_phi_e - tan_phi_c)``."""
    return (tan_theta - tan_phi_c) / (tan_phi_e - tan_phi_c)


def deposit_is_stable(tan_theta: float, tan_phi_p: float | None) -> bool:
    """Criterion (5.21): the bed below an eroding front stays put when ``tan theta < tan_phi_p``.

    ``tan_phi_p=None`` means an infinitely strong bed interior (always stable).
    """
    return tan_phi_p is None or tan_theta < tan_phi_p
