"""Series solution at constant thickness, Capart (2023) eqs (5.1)-(5.6), with the (5.3) erratum.

While ``h`` stays constant (a floor-bound flow, or a bypass stage ``0 < gamma_b < gamma_max``) the
momentum equation (2.1)-(2.2) is linear. With the paper's scaling (5.1)

    t_hat = chi D g_perp^(1/2) t / h^(3/2),
    u_hat = chi D u / (|tan_theta - tan_phi_c| g_perp^(1/2) h^(3/2)),
    mu_hat_w = mu_w h / (|tan_theta - tan_phi_c| W),

it reads, with ``eta = y/h``,

    du_hat/dt_hat = +-1 - 2 mu_hat_w eta + d/deta( eta^(1/2) du_hat/deta )              (5.2)

(``+`` for ``tan_theta > tan_phi_c``), ``u_hat(1) = 0`` and ``eta^(1/2) du_hat/deta -> 0`` at the
surface. Its solution is ``u_hat = v_hat(eta) + w_hat(eta, t_hat)`` with the particular solution

    v_hat(eta) = +-(2/3) (1 - eta^(3/2)) - (2/5) mu_hat_w (1 - eta^(5/2))                  (5.3)

**Erratum.** The paper prints ``(2/3) mu_hat_w`` in (5.3). That is wrong: ``d/deta(eta^(1/2)
d/deta (1 - eta^(5/2))) = -5 eta``, so only the factor 2/5 cancels the ``-2 mu_hat_w eta`` of
(5.2); with 2/3 the profile leaves the residual ``(4/3) mu_hat_w eta``. The factor 2/5 is also
what (4.1)-(4.2) give. The tests check both statements against (5.2) itself.

The homogeneous part is the series (5.4)-(5.5)

    w_hat = sum_n w_n f_n(eta) exp(-(9/16) kappa_n^2 t_hat),
    f_n(eta) = Gamma(2/3) (x/2)^(1/3) J_{-1/3}(x),   x = kappa_n eta^(3/4),

where ``kappa_n`` are the positive zeros of ``J_{-1/3}`` and ``f_n(0) = 1``. Since
``(x/2)^(1/3) J_{-1/3}(x) = sum_k (-1)^k (x/2)^(2k) / (k! Gamma(k + 2/3))`` is an entire function
of ``x^2``, ``f_n`` is evaluated from that power series for small ``x`` (never as
``eta^(1/4) J_{-1/3}(...)`` at ``eta = 0``, which is ``0 * inf``). The coefficients (5.6) are
``w_n = int (u_hat_0 - v_hat) f_n deta / N_n`` with the closed-form norms

    N_n = int_0^1 f_n^2 deta = (2/3) Gamma(2/3)^2 (kappa_n/2)^(2/3) J_{2/3}(kappa_n)^2,

obtained by substituting ``x = kappa_n eta^(3/4)`` (``f_n^2 deta = (4/3) Gamma(2/3)^2
(kappa_n/2)^(2/3) kappa_n^-2 x J_{-1/3}(x)^2 dx``) and using ``int_0^a x J_nu^2 dx =
(a^2/2) J_nu'(a)^2`` at a zero ``a`` of ``J_nu`` with ``J_{-1/3}'(kappa_n) = -J_{2/3}(kappa_n)``.
Likewise ``f_n'(1) = -(3/4) kappa_n Gamma(2/3) (kappa_n/2)^(1/3) J_{2/3}(kappa_n)`` and, from the
eigen-relation, ``int_0^1 f_n deta = -f_n'(1) / ((9/16) kappa_n^2)``.

Implementation notes
--------------------
* Internally the velocity is scaled by ``g_perp^(1/2) h^(3/2) / (chi D)``, *without* the factor
  ``|tan_theta - tan_phi_c|`` of (5.1b), so that ``tan_theta == tan_phi_c`` (where (5.1)
  degenerates) needs no special case: the forcing of (5.2) becomes ``S = tan_theta -
  tan_phi_c`` and the wall term ``mu_w h / W``. The paper's ``w_n`` are available as
  :attr:`SeriesSolution.w_tilde`.
* Convergence: at ``t > 0`` mode ``n`` is damped by ``exp(-(9/16) kappa_n^2 t_hat)`` and the
  series converges geometrically. At ``t -> 0`` it converges only as fast as the coefficients
  decay; for an initial profile that violates ``u(h) = 0`` or has kinks, the truncated series
  oscillates (Gibbs) near those points. ``n_modes`` sets the truncation. At ``t = 0`` the
  velocity itself converges fast for profiles of the (4.1) family (rest start: 4e-7 of the
  steady surface velocity with 200 modes), but the basal shear rate only like ``1/n_modes``
  (terms ``~ kappa_n^-2`` of one sign: 1% low with 200 modes) and the surface acceleration like
  ``n_modes^(-5/6)`` (0.5% off with 200 modes). Any ``t_hat`` of a few ``1/kappa_N^2`` removes
  the problem.
* The series is exact only while ``h`` is constant. After ``gamma_b`` reaches 0 in a stopping
  transient it still describes the surface region approximately (section 5.3); the ``t -> inf``
  limit (the particular solution) is then not a physical state when it has negative velocities.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from scipy import optimize, special

from lcp_basal.analytic.stationary import (_eta, _finite, _nonnegative, _positive, _times,
                                           _wall_ratio, _walls)
from lcp_basal.errors import SceneError

__all__ = ["eigenvalues", "eigenfunction", "eigenfunction_norm", "eigenfunction_slope_at_base",
           "eigenfunction_mean", "particular_solution", "SeriesSolution"]

_NU = -1.0 / 3.0
_GAMMA_23 = special.gamma(2.0 / 3.0)
# Below this x the power series is used: its terms (x^2/4)^k / (k! (k-1/3)...) are all <= 1 in
# magnitude there, so there is no cancellation, and 26 terms reach round-off.
_X_SERIES = 2.0
_N_TERMS = 26


def eigenvalues(n_modes: int) -> np.ndarray:
    """First ``n_modes`` positive zeros ``kappa_n`` of ``J_{-1/3}`` [-], increasing.

    scipy's ``jn_zeros`` covers integer orders only, so each zero is bracketed around McMahon's
    asymptotic estimate ``(n - 5/12) pi`` (``(n + nu/2 - 1/4) pi`` with ``nu = -1/3``; off by
    0.034 for ``n = 1``, the error falling like ``1/n``) and polished with ``brentq``.

    Parameters
    ----------
    n_modes : int
        Number of zeros, ``>= 1``.
    """
    n_modes = _count("n_modes", n_modes)
    kappa = np.empty(n_modes)
    for n in range(1, n_modes + 1):
        guess = (n - 5.0 / 12.0) * math.pi
        # the zeros are ~pi apart, so +-0.3 pi around McMahon's guess brackets exactly one
        a, b = guess - 0.3 * math.pi, guess + 0.3 * math.pi
        kappa[n - 1] = optimize.brentq(lambda x: special.jv(_NU, x), a, b, xtol=1e-15,
                                       rtol=4 * np.finfo(float).eps, maxiter=200)
    return kappa


def _bessel_profile(x) -> np.ndarray:
    """``Gamma(2/3) (x/2)^(1/3) J_{-1/3}(x)`` for ``x >= 0``, equal to 1 at ``x = 0``."""
    x = np.asarray(x, dtype=float)
    out = np.empty_like(x)
    small = x < _X_SERIES
    if np.any(small):
        z = -0.25 * x[small] ** 2
        term = np.ones_like(z)
        total = np.ones_like(z)
        for k in range(1, _N_TERMS):
            # Gamma(k + 2/3) = (k - 1/3) Gamma(k - 1/3): the ratio of successive terms
            term = term * z / (k * (k - 1.0 / 3.0))
            total = total + term
        out[small] = total
    big = ~small
    if np.any(big):
        xb = x[big]
        out[big] = _GAMMA_23 * (0.5 * xb) ** (1.0 / 3.0) * special.jv(_NU, xb)
    return out


def eigenfunction(eta, kappa):
    """Eigenfunction (5.5) ``f(eta) = Gamma(2/3) (x/2)^(1/3) J_{-1/3}(x)``, ``x = kappa eta^(3/4)``.

    Normalised so that ``f(0) = 1``; ``d/deta(eta^(1/2) df/deta) = -(9/16) kappa^2 f``.

    Parameters
    ----------
    eta : float or array
        Dimensionless depth in ``[0, 1]`` [-].
    kappa : float or array
        Eigenvalue(s), broadcast against ``eta`` [-].
    """
    eta = _eta(eta)
    x = np.asarray(kappa, dtype=float) * eta ** 0.75
    f = _bessel_profile(x)
    return f[()] if f.ndim == 0 else f


def eigenfunction_norm(kappa):
    """Closed-form ``int_0^1 f^2 deta = (2/3) Gamma(2/3)^2 (kappa/2)^(2/3) J_{2/3}(kappa)^2`` [-].

    Valid at zeros ``kappa`` of ``J_{-1/3}`` only (the derivation uses ``J_{-1/3}(kappa) = 0``).
    """
    kappa = np.asarray(kappa, dtype=float)
    return (2.0 / 3.0) * _GAMMA_23 ** 2 * (0.5 * kappa) ** (2.0 / 3.0) * special.jv(2.0 / 3.0,
                                                                                  kappa) ** 2


def eigenfunction_slope_at_base(kappa):
    """Closed-form ``df/deta`` at ``eta = 1`` [-].

    ``f'(1) = (3/4) kappa Gamma(2/3) (kappa/2)^(1/3) J_{-1/3}'(kappa)``, from
    ``d/dx[x^(1/3) J_{-1/3}(x)] = -x^(1/3) J_{2/3}(x)`` and ``dx/deta = (3/4) kappa`` at
    ``eta = 1``; ``J_{-1/3}'(kappa) = -J_{2/3}(kappa)`` at a zero.
    """
    kappa = np.asarray(kappa, dtype=float)
    return 0.75 * kappa * _GAMMA_23 * (0.5 * kappa) ** (1.0 / 3.0) * special.jvp(_NU, kappa)


def eigenfunction_mean(kappa):
    """Closed-form ``int_0^1 f deta = -f'(1) / ((9/16) kappa^2)`` [-].

    Integrate ``d/deta(eta^(1/2) f') = -(9/16) kappa^2 f`` over ``[0, 1]``; the surface flux
    ``eta^(1/2) f'`` vanishes at ``eta = 0``.
    """
    kappa = np.asarray(kappa, dtype=float)
    return -eigenfunction_slope_at_base(kappa) / (0.5625 * kappa ** 2)


def particular_solution(eta, forcing, mu_hat_w):
    """Particular (steady) solution of (5.2) with the erratum: ``forcing (2/3)(1 - eta^1.5) -
    (2/5) mu_hat_w (1 - eta^2.5)`` [-].

    Parameters
    ----------
    eta : float or array
        Dimensionless depth in ``[0, 1]``.
    forcing : float
        Constant term of (5.2): ``+1`` or ``-1`` in the paper's scaling (5.1); any real number in
        the scaling without ``|tan_theta - tan_phi_c|`` used by :class:`SeriesSolution`.
    mu_hat_w : float
        Dimensionless wall friction, ``>= 0``.
    """
    eta = _eta(eta)
    forcing = _finite("forcing", forcing)
    mu_hat_w = _nonnegative("mu_hat_w", mu_hat_w)
    e15 = eta ** 1.5
    v = forcing * (2.0 / 3.0) * (1.0 - e15) - 0.4 * mu_hat_w * (1.0 - eta * e15)
    return v[()] if v.ndim == 0 else v


def _count(name: str, value, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise SceneError(f"{name}={value!r} must be an integer >= {minimum}.")
    return int(value)


def _gauss_nodes(n_panels: int, order: int = 16):
    """Composite Gauss-Legendre nodes in ``eta`` over ``[0, 1]`` and their weights.

    The rule runs in ``s = eta^(1/2)``: the eigenfunctions (functions of ``x^2 = kappa^2 s^3``)
    and the profiles of (4.1) (powers ``eta^1.5 = s^3``, ``eta^2.5 = s^5``) are then polynomials
    in ``s``, which Gauss rules integrate to round-off.
    """
    xg, wg = np.polynomial.legendre.leggauss(order)
    edges = np.linspace(0.0, 1.0, n_panels + 1)
    mid = 0.5 * (edges[1:] + edges[:-1])
    half = 0.5 * (edges[1:] - edges[:-1])
    s = (mid[:, None] + half[:, None] * xg[None, :]).ravel()
    ws = (half[:, None] * wg[None, :]).ravel()
    return s * s, 2.0 * s * ws   # eta, weights (d eta = 2 s ds)


@lru_cache(maxsize=8)
def _basis(n_modes: int, n_panels: int):
    """Eigenvalues, quadrature nodes/weights and the eigenfunctions on the nodes (read-only).

    They depend on neither the material nor the thickness, so every SeriesSolution with the same
    settings shares them (the Bessel evaluations are the bulk of the set-up cost).
    """
    kappa = eigenvalues(n_modes)
    eta_q, w_q = _gauss_nodes(n_panels)
    f_q = _bessel_profile(kappa[:, None] * eta_q[None, :] ** 0.75)
    for arr in (kappa, eta_q, w_q, f_q):
        arr.setflags(write=False)
    return kappa, eta_q, w_q, f_q


class SeriesSolution:
    """Constant-thickness transient (5.1)-(5.6) from an arbitrary initial profile, in SI units.

    Parameters
    ----------
    h : float
        Flow thickness, constant during this stage [m].
    tan_theta : float
        Tangent of the (new) channel inclination [-].
    g_perp : float
        Normal gravity ``g cos(theta)`` at the new inclination [m s^-2].
    tan_phi_c : float
        Critical friction coefficient [-].
    chi : float
        Rheological coefficient [-].
    D : float
        Grain diameter [m].
    W : float or None
        Channel width [m]; ``None`` for no walls.
    mu_w : float
        Grain-wall friction coefficient [-].
    u0 : callable or None
        Initial velocity ``u0(eta)`` [m s^-1] as a function of ``eta = y/h`` (vectorised or not);
        ``None`` means a start from rest.
    n_modes : int
        Number of eigenmodes kept. The error at ``t > 0`` falls like ``exp(-(9/16) kappa_N^2
        t_hat)``; at ``t = 0`` it falls only algebraically (see the module notes).
    n_panels : int or None
        Panels of the 16-point Gauss rule (in ``s = eta^(1/2)``) used for the coefficients
        (5.6); default ``max(32, ceil(n_modes/2))``, which keeps about 1.5 oscillations of the
        highest mode per panel and integrates ``f_m f_n`` to ~1e-13. Raise it for an initial
        profile with kinks.

    Notes
    -----
    Time ``t`` [s] is measured from the start of the constant-``h`` stage. All methods broadcast
    over arrays. Instances are read-only.
    """

    def __init__(self, h, tan_theta, g_perp, tan_phi_c, chi, D, W=None, mu_w=0.0, u0=None,
                 n_modes: int = 200, n_panels: int | None = None):
        set_ = object.__setattr__
        set_(self, "h", _positive("h", h, " m", "h is the (constant) flow thickness."))
        set_(self, "tan_theta", _finite("tan_theta", tan_theta))
        set_(self, "g_perp", _positive("g_perp", g_perp, " m s^-2", "g_perp = g cos(theta)."))
        set_(self, "tan_phi_c", _nonnegative("tan_phi_c", tan_phi_c))
        set_(self, "chi", _positive("chi", chi))
        set_(self, "D", _positive("D", D, " m", "D is the grain diameter."))
        W, mu_w = _walls(W, mu_w)
        set_(self, "W", W)
        set_(self, "mu_w", mu_w)
        n_modes = _count("n_modes", n_modes)
        n_panels = max(32, -(-n_modes // 2)) if n_panels is None else _count("n_panels", n_panels)
        set_(self, "n_modes", n_modes)
        set_(self, "n_panels", n_panels)

        #: excess slope S = tan_theta - tan_phi_c [-] and wall ratio m = mu_w h / W [-]
        set_(self, "S", self.tan_theta - self.tan_phi_c)
        set_(self, "_m", float(_wall_ratio(self.h, W, mu_w)))
        #: viscous time h^1.5 / (chi D g_perp^0.5) [s]: t_hat = t / time_scale
        set_(self, "time_scale", self.h ** 1.5 / (self.chi * self.D * math.sqrt(self.g_perp)))
        # velocity scale without |S|, so that S = 0 is not special
        set_(self, "_U", math.sqrt(self.g_perp) * self.h ** 1.5 / (self.chi * self.D))

        kappa, eta_q, w_q, f_q = _basis(n_modes, n_panels)
        lam = 0.5625 * kappa ** 2
        slope = eigenfunction_slope_at_base(kappa)
        norm = eigenfunction_norm(kappa)
        mean = eigenfunction_mean(kappa)

        u0_q = self._sample_u0(u0, eta_q)
        v_q = self._U * particular_solution(eta_q, self.S, self._m)
        amp = f_q @ (w_q * (u0_q - v_q)) / norm

        set_(self, "kappa", kappa)
        for name, arr in (("_lam", lam), ("_slope", slope), ("_norm", norm),
                          ("_mean", mean), ("amplitudes", amp)):
            arr.setflags(write=False)
            set_(self, name, arr)
        set_(self, "_u0", u0)

    def __setattr__(self, name, value):
        raise AttributeError(f"SeriesSolution is read-only; build a new one instead of setting "
                             f"{name!r}.")

    # ------------------------------------------------------------------ set-up helpers
    @staticmethod
    def _sample_u0(u0, eta):
        if u0 is None:
            return np.zeros_like(eta)
        if not callable(u0):
            raise SceneError(f"u0={u0!r} must be a callable u0(eta) returning the initial velocity "
                             "[m/s], or None for a start from rest.")
        try:
            vals = np.asarray(u0(eta), dtype=float)
            if vals.shape != eta.shape:
                vals = np.broadcast_to(vals, eta.shape).astype(float)
        except (TypeError, ValueError):
            # a scalar-only callable: evaluate node by node
            vals = np.array([float(u0(float(e))) for e in eta])
        if not np.all(np.isfinite(vals)):
            raise SceneError("u0(eta) returned NaN or infinite velocities on [0, 1]; pass an "
                             "initial profile that is finite over the whole layer.")
        return vals

    # ------------------------------------------------------------------ scalings
    @property
    def u_scale(self) -> float:
        """The paper's velocity scale (5.1b) ``|S| g_perp^0.5 h^1.5 / (chi D)`` [m s^-1]."""
        if self.S == 0.0:
            raise SceneError("the scaling (5.1b) degenerates at tan_theta == tan_phi_c "
                             f"(= {self.tan_phi_c!r}); use the dimensional amplitudes instead.")
        return abs(self.S) * self._U

    @property
    def mu_hat_w(self) -> float:
        """The paper's dimensionless wall friction ``mu_w h / (|S| W)`` [-]."""
        return self._m * self._U / self.u_scale

    @property
    def w_tilde(self) -> np.ndarray:
        """The paper's coefficients (5.6), ``amplitudes / u_scale`` [-]."""
        return self.amplitudes / self.u_scale

    def t_hat(self, t):
        """Dimensionless time (5.1a) ``chi D g_perp^0.5 t / h^1.5`` [-]."""
        return _times(t) / self.time_scale

    # ------------------------------------------------------------------ fields
    def _decay(self, t):
        """``exp(-(9/16) kappa_n^2 t_hat)`` with the modes along the last axis."""
        t = _times(t)
        return t, np.exp(-self._lam * (t[..., None] / self.time_scale))

    def steady_profile(self, eta):
        """The ``t -> inf`` limit (particular solution) at ``eta`` [m s^-1]."""
        return self._U * particular_solution(eta, self.S, self._m)

    def u(self, eta, t):
        """Velocity ``u(eta, t)`` [m s^-1].

        Parameters
        ----------
        eta : float or array
            ``y/h`` in ``[0, 1]``.
        t : float or array
            Time since the start of the stage [s], ``>= 0``; broadcast against ``eta``.
        """
        eta, t = np.broadcast_arrays(_eta(eta), _times(t))
        _, decay = self._decay(t)
        f = _bessel_profile(self.kappa * eta[..., None] ** 0.75)
        u = self.steady_profile(eta) + np.sum(self.amplitudes * f * decay, axis=-1)
        return u[()] if u.ndim == 0 else u

    def surface_velocity(self, t):
        """``u(0, t)`` [m s^-1] (``f_n(0) = 1``)."""
        _, decay = self._decay(t)
        us = self._U * (2.0 / 3.0 * self.S - 0.4 * self._m) + decay @ self.amplitudes
        return us[()] if np.ndim(us) == 0 else us

    def surface_acceleration(self, t):
        """``du/dt`` at the surface [m s^-2]; at ``t = 0`` it depends on ``n_modes``."""
        _, decay = self._decay(t)
        a = -(decay * self._lam) @ self.amplitudes / self.time_scale
        return a[()] if np.ndim(a) == 0 else a

    def basal_shear_rate(self, t):
        """``gamma_b = -du/dy`` at ``y = h`` [s^-1], from the closed-form ``f_n'(1)``."""
        _, decay = self._decay(t)
        dudeta = self._U * (self._m - self.S) + decay @ (self.amplitudes * self._slope)
        g = -dudeta / self.h
        return g[()] if np.ndim(g) == 0 else g

    def mean_velocity(self, t):
        """Depth-averaged velocity ``U = int_0^1 u deta`` [m s^-1] (closed form)."""
        _, decay = self._decay(t)
        steady = self._U * (0.4 * self.S - (2.0 / 7.0) * self._m)   # int_0^1 v deta
        U = steady + decay @ (self.amplitudes * self._mean)
        return U[()] if np.ndim(U) == 0 else U

    def discharge(self, t):
        """Discharge per unit width ``q = h int_0^1 u deta`` [m^2 s^-1]."""
        return self.h * self.mean_velocity(t)

    def __repr__(self):
        return (f"SeriesSolution(h={self.h!r}, tan_theta={self.tan_theta!r}, g_perp={self.g_perp!r}"
                f", tan_phi_c={self.tan_phi_c!r}, chi={self.chi!r}, D={self.D!r}, W={self.W!r}, "
                f"mu_w={self.mu_w!r}, u0={self._u0!r}, n_modes={self.n_modes!r})")
