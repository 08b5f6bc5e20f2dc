"""Similarity solution for a brittle bed started from rest, Capart (2023) eqs (5.16)-(5.18).

With ``tan_theta > tan_phi_e > tan_phi_c``, no wall friction and ``u(y, 0) = h(0) = 0``, the flow
entrains with ``gamma_b = gamma_max(h)`` (3.4) at all times and

    u(y, t) = (1 - eta^(3/2)) (tan_theta - tan_phi_e) g_perp t,        eta = y / h(t),   (5.17)

    h(t) = ( (3/2) (tan_theta - tan_phi_e)/(tan_phi_e - tan_phi_c) g_perp^(1/2) chi D t )^(2/3).
                                                                                       (5.18)

**Erratum.** The extracted text of (5.18) reads ``(3 tan_theta - tan_phi_e)/(2 tan_phi_e -
tan_phi_c)``: the fraction ``3/2`` and the ratio of differences were flattened into one. The form
above follows from (5.16) ``h' = ((3/2)(S' - 1) t')^(2/3)`` with the scalings (5.7) and ``S' - 1 =
(tan_theta - tan_phi_e)/(tan_phi_e - tan_phi_c)``.

Consequences used here: the surface velocity is ``(tan_theta - tan_phi_e) g_perp t``, the
discharge ``h int_0^1 u deta = (3/5) h u_surface``, the shear rate ``(3/2) u_surface eta^(1/2) / h``
is largest at the base, ``(3/2) u_surface / h = gamma_max(h)``, and ``dh/dt = (2/3) h / t > 0``.

The solution is exact without wall friction, until the front meets a floor. With wall friction it
is the short-time asymptote (the wall term ``2 mu_w g_perp y / W`` is negligible while ``h`` is
small); it is not exact then, and this class does not take ``mu_w``.
"""

from __future__ import annotations

import math

import numpy as np

from lcp_basal.analytic.stationary import _array, _finite, _nonnegative, _positive, _times
from lcp_basal.errors import SceneError

__all__ = ["SimilaritySolution"]


class SimilaritySolution:
    """Brittle start from rest (5.16)-(5.18), SI units, ``t`` in seconds since the tilt.

    Parameters
    ----------
    tan_theta : float
        Tangent of the inclination [-]; must exceed ``tan_phi_e``.
    g_perp : float
        Normal gravity ``g cos(theta)`` [m s^-2].
    tan_phi_c : float
        Critical friction coefficient [-].
    tan_phi_e : float
        Erosion-resistance coefficient [-]; must exceed ``tan_phi_c`` (brittle bed).
    chi : float
        Rheological coefficient [-].
    D : float
        Grain diameter [m].
    """

    def __init__(self, tan_theta, g_perp, tan_phi_c, tan_phi_e, chi, D):
        set_ = object.__setattr__
        tan_theta = _finite("tan_theta", tan_theta)
        tan_phi_c = _nonnegative("tan_phi_c", tan_phi_c)
        tan_phi_e = _finite("tan_phi_e", tan_phi_e)
        if tan_phi_e <= tan_phi_c:
            raise SceneError(
                f"tan_phi_e={tan_phi_e!r} <= tan_phi_c={tan_phi_c!r}: the similarity solution "
                "(5.16)-(5.18) needs a brittle bed, tan_phi_e > tan_phi_c. A fragile bed "
                "(tan_phi_e == tan_phi_c) started from rest jumps to h(0+) = min(h_c/2, H) "
                "instead; use SeriesSolution at that thickness.")
        if tan_theta <= tan_phi_e:
            raise SceneError(
                f"tan_theta={tan_theta!r} <= tan_phi_e={tan_phi_e!r}: a brittle bed at rest only "
                "starts to erode when tan_theta > tan_phi_e (below it, it stays at rest). Steepen "
                "the channel above tan_phi_e.")
        set_(self, "tan_theta", tan_theta)
        set_(self, "g_perp", _positive("g_perp", g_perp, " m s^-2", "g_perp = g cos(theta)."))
        set_(self, "tan_phi_c", tan_phi_c)
        set_(self, "tan_phi_e", tan_phi_e)
        set_(self, "chi", _positive("chi", chi))
        set_(self, "D", _positive("D", D, " m", "D is the grain diameter."))
        #: h^(3/2) grows linearly: h^(3/2) = rate * t [m^1.5 s^-1]
        set_(self, "_rate", 1.5 * (tan_theta - tan_phi_e) / (tan_phi_e - tan_phi_c)
             * math.sqrt(self.g_perp) * self.chi * self.D)
        #: surface acceleration (tan_theta - tan_phi_e) g_perp [m s^-2]
        set_(self, "surface_acceleration", (tan_theta - tan_phi_e) * self.g_perp)

    def __setattr__(self, name, value):
        raise AttributeError(f"SimilaritySolution is read-only; build a new one instead of "
                             f"setting {name!r}.")

    def h(self, t):
        """Flow thickness (5.18) [m]."""
        t = _times(t)
        h = (self._rate * t) ** (2.0 / 3.0)
        return h[()] if h.ndim == 0 else h

    def dh_dt(self, t):
        """Entrainment rate ``dh/dt = (2/3) h / t`` [m s^-1] (infinite at ``t = 0``)."""
        t = _times(t)
        if np.any(t == 0.0):
            raise SceneError("dh/dt is infinite at t=0 (h ~ t^(2/3)); pass t > 0.")
        r = (2.0 / 3.0) * self._rate ** (2.0 / 3.0) * t ** (-1.0 / 3.0)
        return r[()] if r.ndim == 0 else r

    def time_to_reach(self, h):
        """Time at which the front reaches depth ``h`` [s], e.g. a floor ``H`` (inverse of (5.18)).

        Parameters
        ----------
        h : float or array
            Depth [m], ``>= 0``.
        """
        h = _array("h", h, 0.0, None, " m", "h is a depth below the free surface.")
        t = h ** 1.5 / self._rate
        return t[()] if t.ndim == 0 else t

    def surface_velocity(self, t):
        """``(tan_theta - tan_phi_e) g_perp t`` [m s^-1]."""
        us = self.surface_acceleration * _times(t)
        return us[()] if us.ndim == 0 else us

    def u(self, y, t):
        """Velocity (5.17) at depth ``y`` [m] and time ``t`` [s], zero in the static bed ``y >= h``.

        ``y`` and ``t`` broadcast against each other.
        """
        y = _array("y", y, 0.0, None, " m", "y is the depth below the free surface.")
        y, t = np.broadcast_arrays(y, _times(t))
        h = (self._rate * t) ** (2.0 / 3.0)
        inside = y < h
        # eta is only formed inside the layer (h > 0 there), so t = 0 never divides by zero
        eta = np.divide(y, h, out=np.ones_like(y), where=inside)
        u = np.where(inside, (1.0 - eta ** 1.5) * self.surface_acceleration * t, 0.0)
        return u[()] if u.ndim == 0 else u

    def discharge(self, t):
        """``q = (3/5) h u_surface`` [m^2 s^-1]."""
        return 0.6 * self.h(t) * self.surface_velocity(t)

    def mean_velocity(self, t):
        """``U = (3/5) u_surface`` [m s^-1]."""
        return 0.6 * self.surface_velocity(t)

    def max_shear_rate(self, t):
        """Basal (= maximum) shear rate ``(3/2) u_surface / h`` [s^-1], zero at ``t = 0``.

        It equals ``gamma_max(h)`` of (3.4) (the tests check this rather than assume it).
        """
        h = np.asarray(self.h(t), dtype=float)
        us = np.asarray(self.surface_velocity(t), dtype=float)
        # at t = 0 both vanish; the limit of the ratio (u_s ~ t, h ~ t^(2/3)) is 0
        g = np.divide(1.5 * us, h, out=np.zeros_like(h), where=h > 0.0)
        return g[()] if g.ndim == 0 else g

    def __repr__(self):
        return (f"SimilaritySolution(tan_theta={self.tan_theta!r}, g_perp={self.g_perp!r}, "
                f"tan_phi_c={self.tan_phi_c!r}, tan_phi_e={self.tan_phi_e!r}, chi={self.chi!r}, "
                f"D={self.D!r})")
