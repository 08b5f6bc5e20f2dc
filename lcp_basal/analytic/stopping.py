"""Stopping approximation of Capart (2023), section 5.3 and eq. (5.22), with its erratum.

A flow of thickness ``h0`` with a finite basal shear rate (floor-bound, or grown by eroding a
brittle bed) is suddenly tilted to ``tan_theta < tan_phi_c``. Without wall friction:

1. *bypass*, ``0 <= t <= t_d``: ``h = h0`` and the series solution
   (:class:`~lcp_basal.analytic.series.SeriesSolution`) is exact; ``t_d`` is the first time its
   basal shear rate reaches 0;
2. *detrainment*, ``t_d < t < t_a``: the surface velocity ``u_s(t)`` is still approximated by the
   same series (the base's new condition takes time to reach the surface), ``t_a`` is the time
   the series' ``u_s`` reaches 0, and the profile is assumed to keep the shape it had at ``t_d``,
   so ``U = Lambda u_s`` with ``Lambda = U(t_d) / u_s(t_d)`` (``U = int_0^1 u deta``). The
   depth-integrated balance ``d(h U)/dt = g_perp h S``, ``S = tan_theta - tan_phi_c < 0``, then
   gives

       h(t) = h(t_d) exp( int_{t_d}^t (1/u_s) (g_perp S / Lambda - du_s/dt) dt' ).        (5.22)

   **Erratum.** The paper writes ``h(0)`` for the prefactor; the integral starts at ``t_d``, so it
   is ``h(t_d)`` (which equals ``h(0) = h0`` here, because ``h`` is constant before ``t_d``).

   The ``du_s/dt`` part integrates exactly to ``-ln(u_s(t)/u_s(t_d))``, so only
   ``int dt'/u_s`` is evaluated numerically:
   ``h = h0 (u_s(t_d)/u_s(t)) exp((g_perp S/Lambda) int_{t_d}^t dt'/u_s)``; the simple pole of
   ``1/u_s`` at ``t_a`` is subtracted and integrated in closed form, the rest by
   ``scipy.integrate.quad``.
3. near arrest ``u_s ~ (t_a - t)`` and ``h ~ (t_a - t)^beta`` with
   ``beta = g_perp S / (Lambda du_s/dt(t_a)) - 1``.

It is an approximation (self-similarity is not exact; the paper shows small deviations from the
numerical solution), valid only without wall friction: the momentum balance above has no wall
term, so ``mu_w > 0`` is refused. A flow that starts with ``gamma_b = 0`` (e.g. eroded from a
fragile bed) has ``t_d = 0``.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import integrate, optimize

from lcp_basal.analytic.series import SeriesSolution
from lcp_basal.analytic.stationary import (_finite, _nonnegative, _times,
                                           stationary_state)
from lcp_basal.errors import SceneError

__all__ = ["StoppingApproximation"]


def _first_root(fun, t_scale: float, what: str) -> float:
    """First sign change of ``fun`` (positive at 0) on a geometric scan, polished by brentq."""
    ts = np.concatenate([[0.0], t_scale * np.geomspace(1e-5, 50.0, 800)])
    vals = np.asarray(fun(ts), dtype=float)
    below = np.nonzero(vals <= 0.0)[0]
    if below.size == 0:
        raise SceneError(f"the {what} never reaches 0 within 50 viscous times ({50 * t_scale!r} "
                         "s); the stopping approximation needs tan_theta < tan_phi_c.")
    i = below[0]
    if i == 0 or vals[i] == 0.0:
        return float(ts[i])
    return optimize.brentq(lambda t: float(fun(t)), ts[i - 1], ts[i], xtol=1e-13 * t_scale,
                           rtol=4 * np.finfo(float).eps)


class StoppingApproximation:
    """Bypass then detrainment of a flow tilted below ``tan_phi_c`` (section 5.3), SI units.

    Parameters
    ----------
    h0 : float
        Thickness of the flow when the inclination drops [m].
    tan_theta : float
        Tangent of the new inclination [-], ``< tan_phi_c``.
    g_perp : float
        Normal gravity at the new inclination [m s^-2].
    tan_phi_c : float
        Critical friction coefficient [-].
    chi : float
        Rheological coefficient [-].
    D : float
        Grain diameter [m].
    u0 : callable
        Initial profile ``u0(eta)`` [m s^-1], ``eta = y/h0``; its surface velocity must be > 0.
    W : float or None
        Channel width [m]; accepted for a uniform signature, irrelevant since ``mu_w = 0``.
    mu_w : float
        Must be 0: the approximation assumes no wall friction.
    n_modes : int
        Modes of the underlying :class:`SeriesSolution`.

    Attributes
    ----------
    series : SeriesSolution
        Constant-``h0`` series at the new inclination.
    t_d : float
        Start of detrainment, first zero of the series basal shear rate [s].
    t_a : float
        Arrest time, first zero of the series surface velocity [s].
    gamma_b0 : float
        Initial basal shear rate read off ``u0`` (one-sided difference) [s^-1]; ``t_d = 0`` when
        it is not positive.
    Lambda : float
        Shape factor ``U/u_s`` at ``t_d`` [-].
    beta : float
        Exponent of ``h ~ (t_a - t)^beta`` near arrest [-].
    """

    def __init__(self, h0, tan_theta, g_perp, tan_phi_c, chi, D, u0, W=None, mu_w=0.0,
                 n_modes: int = 200):
        set_ = object.__setattr__
        mu_w = _nonnegative("mu_w", mu_w)
        if mu_w > 0.0:
            raise SceneError(
                f"mu_w={mu_w!r}: the stopping approximation of section 5.3 assumes no wall "
                "friction (its depth-integrated balance d(hU)/dt = g_perp h S has no wall term); "
                "pass mu_w=0.0, or use a numerical formulation for channels with walls.")
        tan_theta = _finite("tan_theta", tan_theta)
        tan_phi_c = _nonnegative("tan_phi_c", tan_phi_c)
        if not tan_theta < tan_phi_c:
            raise SceneError(
                f"tan_theta={tan_theta!r} >= tan_phi_c={tan_phi_c!r}: the flow does not stop; it "
                "relaxes towards the steady state of the new inclination (use SeriesSolution). "
                "The stopping approximation needs tan_theta < tan_phi_c.")
        if u0 is None:
            raise SceneError("u0=None is a bed at rest, which stays at rest below tan_phi_c; pass "
                             "the flowing initial profile u0(eta) [m/s].")
        series = SeriesSolution(h0, tan_theta, g_perp, tan_phi_c, chi, D, u0=u0, n_modes=n_modes)
        set_(self, "series", series)
        set_(self, "h0", series.h)
        set_(self, "g_perp", series.g_perp)
        set_(self, "S", series.S)
        T = series.time_scale

        us0 = float(series.surface_velocity(0.0))
        if not us0 > 0.0:
            raise SceneError(f"the initial surface velocity u0(0)={us0!r} m/s is not > 0: the "
                             "stopping approximation needs a flowing initial state.")
        # gamma_b(0) is read off u0 itself: the truncated series converges there only like
        # 1/n_modes (its terms a_n f_n'(1) decay like kappa_n^-2, all of one sign), so it cannot
        # decide whether a flow starts at gamma_b = 0. A one-sided 3-point difference is
        # second-order accurate for the smooth profiles of (4.1).
        d = 1e-4
        u_base = series._sample_u0(u0, np.array([1.0, 1.0 - d, 1.0 - 2.0 * d]))
        gamma_b0 = -(3.0 * u_base[0] - 4.0 * u_base[1] + u_base[2]) / (2.0 * d * series.h)
        set_(self, "gamma_b0", float(gamma_b0))
        gamma_ref = math.sqrt(series.g_perp * series.h) / (series.chi * series.D) * abs(series.S)
        if gamma_b0 <= 1e-6 * gamma_ref:
            t_d = 0.0   # already at gamma_b = 0: detrains at once
        else:
            t_d = _first_root(series.basal_shear_rate, T, "basal shear rate")
        t_a = _first_root(series.surface_velocity, T, "surface velocity")
        if not t_a > t_d:
            raise SceneError(f"the series surface velocity stops (t_a={t_a!r} s) before the basal "
                             f"shear rate vanishes (t_d={t_d!r} s); the stopping approximation "
                             "does not apply to this initial profile.")
        us_d = float(series.surface_velocity(t_d))
        Lambda = float(series.mean_velocity(t_d)) / us_d
        set_(self, "t_d", t_d)
        set_(self, "t_a", t_a)
        set_(self, "Lambda", Lambda)
        set_(self, "_us_d", us_d)
        set_(self, "beta", self.g_perp * self.S / (Lambda * float(series.surface_acceleration(t_a)))
             - 1.0)

    @classmethod
    def from_steady_flow(cls, h0, tan_theta_initial, g_perp_initial, tan_theta, g_perp,
                         tan_phi_c, chi, D, n_modes: int = 200):
        """Stop a steady floor-bound flow (no walls), as in figure 2(e,f).

        The initial profile is the stationary state (4.1)-(4.2) of thickness ``h0`` at
        ``tan_theta_initial`` and ``g_perp_initial``: the Bagnold profile
        ``(2/3)(1 - eta^1.5) h0 gamma_b``.
        """
        state = stationary_state(h0, tan_theta_initial, g_perp_initial, tan_phi_c, chi, D)
        k = (2.0 / 3.0) * state.h * state.gamma_b

        def u0(eta):
            return k * (1.0 - np.asarray(eta, dtype=float) ** 1.5)

        return cls(h0, tan_theta, g_perp, tan_phi_c, chi, D, u0=u0, n_modes=n_modes)

    def __setattr__(self, name, value):
        raise AttributeError(f"StoppingApproximation is read-only; build a new one instead of "
                             f"setting {name!r}.")

    def surface_velocity(self, t):
        """Surface velocity [m s^-1]: the series for ``t < t_a``, 0 afterwards."""
        t = _times(t)
        us = np.where(t < self.t_a, self.series.surface_velocity(np.minimum(t, self.t_a)), 0.0)
        return us[()] if us.ndim == 0 else us

    def h(self, t):
        """Thickness [m]: ``h0`` before ``t_d``, eq. (5.22) until ``t_a``, 0 afterwards.

        Parameters
        ----------
        t : float or array
            Time since the inclination drop [s], ``>= 0``.
        """
        t = _times(t)
        flat = t.ravel()
        out = np.where(flat < self.t_d, self.h0, 0.0)
        mid = np.nonzero((flat >= self.t_d) & (flat < self.t_a))[0]
        if mid.size:
            order = mid[np.argsort(flat[mid])]
            # 1/u_s has a simple pole at t_a; its singular part 1/(a (t_a - t)), a = -u_s'(t_a),
            # integrates in closed form, leaving quad a bounded integrand
            a = -float(self.series.surface_acceleration(self.t_a))

            # closer to t_a than delta the difference of two ~1/(t_a - t) terms is round-off
            # noise; the regular part is smooth, so it is frozen at its value at t_a - delta
            # (an error ~ delta^2 |r'| / 2 in the integral, only for t within delta of t_a)
            delta = 1e-3 * (self.t_a - self.t_d)

            def regular(s):
                s = min(s, self.t_a - delta)
                return 1.0 / float(self.series.surface_velocity(s)) - 1.0 / (a * (self.t_a - s))

            acc, prev = 0.0, self.t_d   # cumulative int of the regular part, sorted times
            coef = self.g_perp * self.S / self.Lambda
            for i in order:
                ti = flat[i]
                if ti > prev:
                    kink = self.t_a - delta
                    pts = [kink] if prev < kink < ti else None
                    acc += integrate.quad(regular, prev, ti, points=pts, limit=200,
                                          epsabs=1e-12 / a, epsrel=1e-10)[0]
                    prev = ti
                integral = acc + math.log((self.t_a - self.t_d) / (self.t_a - ti)) / a
                ratio = self._us_d / float(self.series.surface_velocity(ti))
                out[i] = self.h0 * ratio * math.exp(coef * integral)
        out = out.reshape(t.shape)
        return out[()] if out.ndim == 0 else out

    def __repr__(self):
        return (f"StoppingApproximation(h0={self.h0!r}, t_d={self.t_d!r}, t_a={self.t_a!r}, "
                f"Lambda={self.Lambda!r}, beta={self.beta!r})")
