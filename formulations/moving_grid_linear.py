r"""Moving grid, linearly implicit: each step is an exact convex QP in (e, d) -- DESIGN.md 3A.

The same control volumes as :mod:`lcp_basal_formulations.moving_grid` (read its docstring for the
stencils), but every coefficient that depends on the new thickness is lagged at ``h^n``:
``c = c(h^n)``, the wall source at ``h^n``, the grid-stretch term
``a eta dv/deta ~= (sigma/h^n) eta dv^n/deta`` with the *old* gradient and the implicit rate
``sigma = e - d``, ``gamma_max`` at ``h^n``. The momentum rows are then linear in ``(v, sigma)``::

    A v = b0 + sigma b1,   A = A(h^n; a = 0),   b0 = v^n + dt s(h^n),
    b1_i = dt eta_i (v^n_{i+1} - v^n_{i-1}) / (2 deta h^n),   b1_0 = dt (v^n_1 - v^n_0)/(4 h^n),

so ``v = v0 + sigma v1`` with one tridiagonal factorisation and two right-hand sides (one
``gtsv`` call), and the basal shear rate is affine in ``sigma``:
``gamma_b = g0 + g1 sigma`` (the basal half-cell flux of ``moving_grid`` with ``a v_{N-1}``
lagged as ``(sigma/h^n) v^n_{N-1}``). The complementarity pairs, scaled by a length ``ell`` so
both sides are velocities, become the LCP in ``(e, d)``::

    w_e = ell (gmax^n - g0) + k (e - d) >= 0 ⊥ e >= 0,
    w_d = ell g0            - k (e - d) >= 0 ⊥ d >= 0,        k = -ell g1,

whose matrix ``k [[1, -1], [-1, 1]]`` is symmetric and positive semidefinite exactly when
``k >= 0``, i.e. when thickening relieves the basal shear (``g1 <= 0``). Working the sign out:
``b1`` is ``dt eta dv^n/deta / h^n``, negative for a profile that decreases with depth, so
thickening slows the layer near its base and lowers ``gamma_b``; the lagged basal term adds
``-w v^n_{N-1}/(2 c h^n^2) <= 0`` to ``g1`` as well. ``k < 0`` needs an old profile that
*increases* towards the base; the sign is checked every step, and a step with ``k < 0``
counts as outside the validity range (setting ``on_invalid``, below). Such a step is not
defined by the lag: its LCP then has two solutions (``e = d = 0``, and ``e - d = -w_e(0)/k``,
an entrainment that thickening feeds) and no convex QP, so a QP solver cannot take it and two
LCP solvers may pick different ones. It is posed instead as the fully implicit ``moving_grid``
step for ``start_solver`` (a :class:`~lcp_basal.formulation.Request`, as the step from rest),
which every solver of the run then shares.

For ``k >= 0`` the LCP is exactly the QP::

    min  1/2 k (e - d)^2 + ell (gmax^n - g0) e + ell g0 d
    s.t. e >= 0,  d >= 0,  -h^n/dt <= e - d [<= (H - h^n)/dt with a floor],

the floor row carrying the multiplier ``f`` of the third pair (its KKT rows reproduce
``w_e + f`` and leave ``w_d`` unchanged whenever the floor is active, see DESIGN.md 1), the lower
row keeping ``h^{n+1} >= 0`` (a step that hits it is an arrest, read back as ``rest``).

The QP is posed in dimensionless form. With the step's shear-rate scale
``Gamma = max(gmax^n, U/h^n)`` (``U`` the step's velocity scale, see ``moving_grid``) and the
rate scale ``R = (ell/dt) / max(1, k/(dt Gamma))`` -- the smaller of the rate that changes ``h``
by ``ell`` in one step and the rate that changes the lagged ``gamma_b`` by ``Gamma`` -- the
variables are ``x = (e, d)/R`` and the objective is divided by ``R ell Gamma``::

    P = min(1, k/(dt Gamma)) [[1, -1], [-1, 1]],   q = (gmax^n - g0, g0) / Gamma,
    -h^n/(dt R) <= x_e - x_d [<= (H - h^n)/(dt R)],

so the rows of the LCP are the shear-rate conditions relative to ``Gamma`` and ``P`` is the
pattern itself whenever thickening relieves the shear by more than ``Gamma`` in a step. The
core's generic QP verdict (each row against ``max(1, |q_i|, its terms)``) then judges the step
in physical units, as ``moving_grid``'s verdict does; posed in m/s, its absolute floor of 1 made
the verdict depend on the size of the scene, and near a steady state (``|q| ~ 1e-9`` m/s)
Lemke's lexicographic ties, of absolute width ``1e-9``, returned an answer ``1e-9`` off (a
residual of 0.9-2e-9 on a steady Columbia flow, against ``tol = 1e-9``); posed dimensionless it
is solved to round-off (2e-26).

A step from rest (``h^n = 0``) has no linearisation point (``c`` is infinite): ``pose`` returns
that step as the fully implicit :class:`~lcp_basal_formulations.moving_grid.MovingGridStep` in a
:class:`~lcp_basal.formulation.Request` for the solver named by the setting ``start_solver``
(``enumeration``: the exact scalar root), which the time loop solves, times and counts like any
other step, and ``read`` reads back with ``moving_grid``'s rules.

Where the lag holds
-------------------
The lag replaces the response of the basal shear rate to the new thickness (through ``c(h)``,
the wall source and ``gamma_max(h)``) by the grid-stretch term alone. The profile responds to a
change of ``c`` over the viscous time ``t_v = h^{3/2}/(chi D g_perp^{1/2}) = 1/c`` of the layer:

* ``dt << t_v``: within a step the profile feels only a fraction ``dt/t_v`` of the change of
  ``c``, ``(3/2)|Δh|/h``; the lag error of ``h^{n+1}`` is about ``(3/2)(|Δh|/h) dt/t_v`` of
  the layer, the usual first-order approximation;
* ``dt >> t_v``: the profile relaxes within the step to the quasi-steady profile of the *lagged*
  coefficients, whose basal shear does not feel ``h^{n+1}`` at all; thickening then hardly
  relieves the shear (``k`` small), so the step entrains or detrains far past the point where the
  fully implicit step stops. A brittle bed cannot give the excess back: Trento with
  ``chi = 1e2, 1e4`` or ``W = 1e-4 m`` ends at 1.6-2 ``h_e``, beyond the entrainment locus.

Every step that changes the thickness is checked twice (not a step that ends in an arrest: its
error is a shift of the arrest time by less than the step):

1. **a priori**, ``dt / t_v(h^n) >`` :data:`VISCOUS_RATIO_MAX` ``= 1``: the step is longer than
   the time in which the profile responds to its coefficients, the boundary between the two
   regimes above;
2. **a posteriori**, one extra tridiagonal solve: the fully implicit basal shear rate at the new
   thickness, ``gamma_b(v(h^{n+1}), h^{n+1})``, replaces the lagged ``g0 + g1 sigma`` in the
   implicit condition of the step's mode (entrainment: ``R(h) = gamma_max(h) - gamma_b(h)``,
   detrainment: ``R(h) = gamma_b(h)``), which is known without a solve at ``h^n``, where the
   lagged and the implicit steps coincide (``R(h^n) = gamma_max(h^n) - g0``, resp. ``g0``). One
   secant step on ``R`` gives an estimate ``h*`` of the fully implicit thickness, and
   ``|h^{n+1} - h*| / h_ref`` (``h_ref`` the thickest layer of the run so far, so that the last
   thin steps before an arrest are judged against the flow, not against their own vanishing
   thickness) estimates the lag error of the step. It must not exceed :data:`LAG_ERROR_MAX`
   ``= 1/4``: the error of a step once the profile feels all of the change of ``c``
   (``dt >= t_v``) when that change is a quarter (``|Δh|/h = 1/6``). This test sees what the
   a-priori one cannot: the lagged wall source of a fragile layer, whose steps can overshoot the
   moving condition ``gamma_b = 0`` at ``dt < t_v`` and start an entrain/detrain sawtooth
   (Columbia decelerating with ``chi = 10``: ``dt/t_v = 0.08``, flagged at 0.23 s with an
   estimate of 0.26, when ``h`` is 30 % off; it reaches rest and restarts later).

Measured (``enumeration``) at the built-in scenes' own ``dt`` and cells, the largest ``dt/t_v``
is 0.28 and the largest estimate 0.19, both at the first lagged step of a brittle start (``h``
grows by ``2^{2/3}`` in it, and the start recovers), so neither test fires on a built-in scene;
the item-8 cases give ``dt/t_v`` = 2.4, 181, 69 and estimates 0.42, 0.50, 0.50 at their first
lagged step. The setting ``on_invalid`` decides what a violation does: ``"warn"`` (one
:class:`~lcp_basal.errors.ValidityWarning` per run, at the first violation; the run goes on),
``"raise"`` (:class:`~lcp_basal.errors.ConvergenceError` at the first violation) or
``"ignore"`` (no check, no cost). The run's record (warned, violations counted) travels in
``State.data`` (:class:`LagRecord`), so "once per run" holds however many runs share a
formulation instance. The check costs one momentum solve and a basal shear rate per step that
changes ``h``: about 3 gtsv floors with numpy (13 us at N = 200, 100 us at N = 2000), 0.8 on
moving_grid's compiled route (the forward sweep alone gives ``v_{N-1}``, all ``gamma_b``
needs).

Cost of a step
--------------
On moving_grid's compiled route (numba installed) a step is posed in about 5 gtsv floors at
N = 200: moving_grid's step data, the condensation in one compiled pass
(:mod:`lcp_basal_formulations._lagged_kernel`; the numpy/LAPACK path is the reference), and
the QP as dense 2 x 2 data valid by construction (no scipy.sparse, no re-checks), with its
fixed OSQP pattern and its KKT residuals in closed form, compiled
(:class:`MovingGridLinearStep`); ``read`` makes the state in one compiled pass
(:func:`~lcp_basal_formulations._lagged_kernel.profile`). With the lean OSQP route
(:mod:`lcp_basal.solvers.osqp_`) a step taken this way is 19.5-25 wall-clock floors under a
shared machine's load. With fixed steps the time loop takes runs of consecutive steps in chunks
(``chunked = True``, the default, with ``osqp``: :meth:`fixed_chunks`,
:mod:`lcp_basal_formulations._lagged_chunks`): OSQP's update and solve per step on the run's
workspace, and the rest of the step in one compiled call, the same numbers to the bit; a step
then costs about 4-8 floors through ``simulate`` (``benchmarks/README.md``, issue 15).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, replace

import numpy as np
import scipy.sparse as sp
from scipy.linalg import lapack

from lcp_basal.errors import ConvergenceError, ProblemDataError, SettingError, ValidityWarning
from lcp_basal.formulation import Request, State
from lcp_basal.problems import QP, Residuals
from lcp_basal.solution import new_residuals
from lcp_basal_formulations import _lagged_kernel
from lcp_basal_formulations.moving_grid import (MovingGrid, MovingGridStep, _classify, _nodes,
                                                 settle)

__all__ = ["MovingGridLinear", "MovingGridLinearStep", "LagRecord", "LAG_ERROR_MAX",
           "VISCOUS_RATIO_MAX"]

#: Largest estimated lag error of one step, relative to the thickest layer of the run so far
#: (module docstring, "Where the lag holds").
LAG_ERROR_MAX = 0.25

#: Largest ratio ``dt / t_v`` of the step to the viscous time of the layer at ``h^n``.
VISCOUS_RATIO_MAX = 1.0
#: A lagged profile whose smallest velocity is below ``-REVERSE_FLOW`` times its largest speed
#: reverses the flow (beyond round-off): the step is taken fully implicitly (``read``).
REVERSE_FLOW = 1e-9

_ON_INVALID = ("warn", "raise", "ignore")


@dataclass(frozen=True)
class LagRecord:
    """What a run of ``moving_grid_linear`` carries from step to step in ``State.data``.

    Attributes
    ----------
    h_ref : float
        The thickest layer of the run so far [m] (the scale of the lag error estimate).
    warned : bool
        A :class:`~lcp_basal.errors.ValidityWarning` was issued in this run.
    violations : int
        Steps found outside the validity range (counted until the warning: after it the check
        is skipped, it has nothing left to report).
    """

    h_ref: float = 0.0
    warned: bool = False
    violations: int = 0


#: ``A`` of the lagged QP (rows ``e >= 0``, ``d >= 0``, ``l <= e - d <= u``), dense and read-only
_A = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, -1.0]])
_A.flags.writeable = False
#: The same in OSQP's CSC order (columns e, d: rows 0, 2 and 1, 2)
_A_CSC_DATA = np.array([1.0, 1.0, 1.0, -1.0])
_A_CSC_DATA.flags.writeable = False
#: ``u`` of the lagged QP without a floor (read-only, shared by every step)
_U_NO_FLOOR = np.array([math.inf, math.inf, math.inf])
_U_NO_FLOOR.flags.writeable = False


def _gamma_max(nl, h: float) -> float:
    """``gamma_max(h)`` [1/s] of the step ``nl``, (3.4): ``_Equations.gamma_max`` in Python
    floats (the same operations; numpy's ``fmax`` and ``sqrt`` on scalars cost 1 us)."""
    return (nl.tan_phi_e - nl.tan_phi_c) / (nl.chi * nl.D) * math.sqrt(nl.g_perp * max(h, 0.0))


class MovingGridLinearStep(QP):
    """One linearly implicit step as the dimensionless QP in ``x = (e, d)/R`` of the module
    docstring.

    Its data are posed directly (dense 2 x 2 ``P``, 3 x 2 ``A``: they are valid by
    construction, so the generic QP checks are skipped; a non-finite number raises
    :class:`~lcp_basal.errors.ProblemDataError` as they would). For OSQP it offers its fixed
    sparsity pattern (``osqp_pattern``, ``osqp_csc``, ``osqp_Px``, ``osqp_Ax``: the lean route
    of :mod:`lcp_basal.solvers.osqp_`), and its KKT residuals in closed form
    (:meth:`residuals`, the core's definition, checked against the generic one).

    Attributes
    ----------
    k : float
        The LCP matrix multiple (``>= 0`` for a convex step) [m/s per m/s].
    v0, v1 : ndarray
        ``v = v0 + (e - d) v1`` [m/s, s].
    g0, g1 : float
        ``gamma_b = g0 + (e - d) g1`` [1/s, 1/m].
    t_v : float
        Viscous time of the layer at ``h^n``, ``h^1.5/(chi D g_perp^0.5) = 1/c`` [s].
    rate_scale, gamma_scale : float
        ``R`` [m/s] and ``Gamma`` [1/s], the scales of the dimensionless QP.
    step : MovingGridStep
        The fully implicit step it lags (the same data; used to check the lag).
    """

    #: OSQP's lean route: the upper triangle of ``P`` is always ``[[p, -p], [., p]]`` and ``A``
    #: the constant above, so every step has the same CSC pattern (explicit zeros kept)
    osqp_pattern = ("moving_grid_linear", 2, 3)

    def __init__(self, nonlinear):
        self.step = nl = nonlinear
        hn, dt, de = nl.h_n, nl.dt, nl.deta
        self.h_n, self.dt, self.H = hn, dt, nl.H
        v_n = nl.v_n
        condensed = None
        if getattr(nl, "kernels", None) is not None:
            # moving_grid's compiled route: the condensation in one compiled pass
            # (formulations._lagged_kernel; None without numba)
            kern, P, K, vn, _ = nl.bind()
            condensed = _lagged_kernel.condense(P, K, vn)
        if condensed is not None:
            self.v0, self.v1 = condensed
            g0 = kern.shear(P, K, vn, self.v0[-1], hn)
            g01 = kern.shear(P, K, vn, self.v0[-1] + self.v1[-1], hn)
        else:
            self.v0, self.v1 = self._condense(nl)
            g0 = nl.basal_shear_rate(self.v0, hn)
            g01 = nl.basal_shear_rate(self.v0 + self.v1, hn)
        c, _ = nl._coefficients(hn)
        self.t_v = 1.0 / c
        w = 1.0 - 0.25 * de
        self.g0 = g0 = float(g0)
        # (Python floats: the same IEEE operations as on numpy scalars, at a third of the cost)
        self.g1 = float(g01) - g0 - w * float(v_n[-1]) / (2.0 * c * hn ** 2)
        self.gmax = gmax = _gamma_max(nl, hn)
        self.ell = ell = nl.ell
        self.k = k = -ell * self.g1
        self.convex = k >= 0.0
        # the dimensionless QP of the module docstring: x = (e, d)/R, objective / (R ell Gamma)
        self.gamma_scale = gam = max(gmax, nl.U / hn)
        stiff = max(1.0, k / (dt * gam))
        self.rate_scale = R = ell / (dt * stiff)
        p = k / (dt * gam * stiff)
        lo = -hn / (dt * R)
        up = math.inf if nl.H is None else (nl.H - hn) / (dt * R)
        qe, qd = (gmax - g0) / gam, g0 / gam
        if not math.isfinite(p + qe + qd + lo + (0.0 if nl.H is None else up)):
            raise ProblemDataError(
                f"the lagged step from h^n = {hn:.6g} m over dt = {dt:.6g} s has non-finite "
                f"data (P = {p!r}, q = ({qe!r}, {qd!r}), bounds {lo!r}, {up!r}); check the "
                "scene's parameters and the old profile for NaN or inf")
        self._p, self._qe, self._qd, self._lo, self._up = p, qe, qd, lo, up
        # the QP's attributes (QP.__init__ checks data that are valid here by construction);
        # the dense P is made when read (__getattr__): the lean OSQP route reads osqp_Px
        self.q = np.array([qe, qd])
        self.A = _A
        self.l = np.array([0.0, 0.0, lo])
        self.u = _U_NO_FLOOR if nl.H is None else np.array([math.inf, math.inf, up])
        self.x0 = self.y0 = None
        self._kkt = self._layout = None
        self.osqp_Px = np.array([p, -p, p])
        self.osqp_Ax = _A_CSC_DATA

    def __getattr__(self, name):
        # only for attributes not set in __init__: the dense P, built on first read
        if name == "P" and "_p" in self.__dict__:
            p = self._p
            self.P = P = np.array([[p, -p], [-p, p]])
            return P
        raise AttributeError(name)

    @staticmethod
    def _condense(nl) -> tuple[np.ndarray, np.ndarray]:
        """``(v0, v1)`` by numpy and LAPACK (the reference of the compiled
        :func:`~lcp_basal_formulations._lagged_kernel.condense`): the momentum rows at
        ``h^n`` (``a = 0``) with the right-hand sides ``b0`` and ``b1`` in one ``gtsv``."""
        hn, dt, de, N = nl.h_n, nl.dt, nl.deta, nl.N
        lower, diag, upper, b0 = nl._system(hn)  # a = 0 at h = h^n
        v_n = nl.v_n
        rhs = np.empty((2, N)).T  # Fortran order: what gtsv takes without a copy
        rhs[:, 0] = b0
        b1 = rhs[:, 1]
        b1[0] = dt * (v_n[1] - v_n[0]) / (4.0 * hn)
        b1[1:N - 1] = dt * nl.eta[1:N - 1] * (v_n[2:] - v_n[:N - 2]) / (2.0 * de * hn)
        b1[N - 1] = dt * nl.eta[N - 1] * (0.0 - v_n[N - 2]) / (2.0 * de * hn)
        _, _, _, x, info = lapack.dgtsv(lower[1:], diag, upper[:-1], rhs, overwrite_b=True)
        if info != 0:  # pragma: no cover
            raise np.linalg.LinAlgError(f"gtsv failed (info = {info})")
        return x[:, 0], x[:, 1]

    def osqp_csc(self):
        """``(triu(P), A)`` as scipy CSC matrices in the pattern of ``osqp_Px, osqp_Ax``
        (explicit zeros kept), for OSQP's setup."""
        P = sp.csc_matrix((self.osqp_Px.copy(), np.array([0, 0, 1]), np.array([0, 1, 3])),
                          shape=(2, 2))
        A = sp.csc_matrix((self.osqp_Ax.copy(), np.array([0, 2, 1, 2]), np.array([0, 2, 4])),
                          shape=(3, 2))
        return P, A

    def residuals(self, x, y=None) -> Residuals:
        """The core's KKT residuals of ``(x, y)`` (:meth:`QP.residuals`, the same definition
        and the same operations: :meth:`~lcp_basal.problems.kkt.KKTLayout.residuals` on this
        QP's rows ``x_e >= 0``, ``x_d >= 0``, ``lo <= x_e - x_d [<= up]``), written out in
        float arithmetic (:func:`lcp_basal_formulations._lagged_kernel.kkt`, compiled where
        numba is): 0.4 gtsv floors at N = 200 (1.5 interpreted) instead of 18-30 for the
        generic evaluation's forty small numpy operations. ``tests/test_osqp_lean.py`` checks
        both agree (to 1e-15 of each row's scale) at random points, feasible or not, and the
        compiled body equals the interpreted one to the bit. Without a dual, or for a point
        that is not two finite numbers, the generic evaluation."""
        if y is None or len(x) != 2 or len(y) != 3:
            return QP.residuals(self, x, y)
        if type(x) is np.ndarray and type(y) is np.ndarray and x.ndim == y.ndim == 1:
            # (one tolist instead of five numpy-scalar conversions)
            (xe, xd), (y0, y1, y2) = x.tolist(), y.tolist()
        else:
            xe, xd = float(x[0]), float(x[1])
            y0, y1, y2 = float(y[0]), float(y[1]), float(y[2])
        if not math.isfinite(xe + xd + y0 + y1 + y2):
            return QP.residuals(self, x, y)
        # the rows written out in float arithmetic (_lagged_kernel._kkt), compiled where numba
        # is: 0.4 floors instead of 1.5 interpreted
        nat, comp, eqs, sc, finite = _lagged_kernel.kkt(
            self._p, self._qe, self._qd, self._lo, self._up, xe, xd, y0, y1, y2)
        if not finite:
            inf = math.inf
            return new_residuals(inf, inf, inf, inf, inf)
        return new_residuals(nat, 0.0, comp, eqs, sc)

    def velocities(self, x) -> tuple[np.ndarray, float]:
        """Velocities [m/s] and new thickness [m] from the QP's ``x = (e, d)/R``."""
        sigma = (float(x[0]) - float(x[1])) * self.rate_scale
        return self.v0 + sigma * self.v1, self.h_n + self.dt * sigma

    def implicit_thickness(self, h: float) -> float:
        """The secant estimate ``h*`` [m] of the fully implicit step's thickness, from the
        lagged answer ``h != h^n`` [m] (module docstring, "Where the lag holds").

        One tridiagonal solve (the forward sweep only, on moving_grid's compiled kernels):
        the fully implicit basal shear rate at ``h``. At ``h^n`` the
        lagged and the fully implicit steps coincide (``a = 0``, ``c(h^n)``), so the implicit
        condition is known there without a solve.
        """
        nl = self.step
        entrain = h > self.h_n
        if nl.kernels is not None:
            # the compiled forward sweep gives v_{N-1}, all gamma_b needs: moving_grid's
            # reduced residual, gamma_b(h) - gamma_max(h) or gamma_b(h), in one call (the
            # numpy reference below otherwise, tests/test_osqp_lean.py); r_h is its negative
            # when entraining, exactly (a - b = -(b - a) in IEEE arithmetic)
            k, P, K, vn, S = nl.bind()
            r_h = k.reduced(P, K, vn, S, h, entrain)
            if entrain:
                r_h = -r_h
        else:
            gamma_h = nl.basal_shear_rate(nl.solve_momentum(h), h)
            r_h = _gamma_max(nl, h) - gamma_h if entrain else gamma_h
        if entrain:  # entrainment: the implicit step stops where gamma_b = gamma_max
            r_n = self.gmax - self.g0
            if self.H is not None and h >= self.H and r_h <= 0.0:
                return h  # on the floor the implicit step may end with gamma_b > gamma_max
        else:  # detrainment: it stops where gamma_b = 0
            r_n = self.g0
        if r_h == r_n:  # no slope to go by: the implicit condition did not move at all
            return h if r_h == 0.0 else self.h_n
        h_star = h - r_h * (h - self.h_n) / (r_h - r_n)
        return min(max(h_star, 0.0), math.inf if self.H is None else self.H)


@dataclass(frozen=True)
class MovingGridLinear(MovingGrid):
    """Moving grid, linearly implicit: an exact convex QP in (e, d) per step.

    Parameters
    ----------
    cells : int
        Number of cells across the flowing layer.
    start_solver : str
        Registered solver for the step from rest (no linearisation point: the fully implicit
        ``moving_grid`` step, posed as a :class:`~lcp_basal.formulation.Request`); it must
        accept :class:`~lcp_basal_formulations.moving_grid.MovingGridStep`. Default
        ``"enumeration"`` (exact).
    on_invalid : {"warn", "raise", "ignore"}
        What a step outside the validity range of the lag does (module docstring, "Where the
        lag holds"): one :class:`~lcp_basal.errors.ValidityWarning` per run, a
        :class:`~lcp_basal.errors.ConvergenceError`, or nothing (the check is then skipped).
        A step whose QP is not convex (``k < 0``) counts as a violation too; it is taken fully
        implicitly (by ``start_solver``) whatever this setting, except ``"raise"``.
    cells, kernel, chunked
        As :class:`~lcp_basal_formulations.moving_grid.MovingGrid`'s; ``chunked`` applies to
        the lean ``osqp`` route here (:meth:`fixed_chunks`).
    """

    name = "moving_grid_linear"
    poses = (MovingGridLinearStep,)
    start_solver: str = "enumeration"
    on_invalid: str = "warn"

    def __post_init__(self):
        super().__post_init__()
        from lcp_basal import registry
        if not isinstance(self.start_solver, str):
            raise SettingError(
                f"moving_grid_linear start_solver = {self.start_solver!r} must be the name of a "
                "registered solver (a string), e.g. 'enumeration'")
        names = registry.available(registry.SOLVER_GROUP)
        if self.start_solver not in names:
            raise SettingError(
                f"moving_grid_linear start_solver = {self.start_solver!r} is not a registered "
                f"solver; choose one of {list(names)} that solves moving_grid steps "
                "(e.g. 'enumeration')")
        accepts = getattr(registry.load(registry.SOLVER_GROUP, self.start_solver), "accepts", ())
        if not any(issubclass(MovingGridStep, a) for a in accepts):
            raise SettingError(
                f"moving_grid_linear start_solver = {self.start_solver!r} does not accept the "
                f"fully implicit step from rest (a MovingGridStep; it accepts "
                f"{[a.__name__ for a in accepts]}); use 'enumeration' or 'casadi_newton'")
        if not isinstance(self.on_invalid, str) or self.on_invalid not in _ON_INVALID:
            raise SettingError(
                f"moving_grid_linear on_invalid = {self.on_invalid!r} must be one of "
                f"{list(_ON_INVALID)}")

    # -- the seam ----------------------------------------------------------------------------
    def initial_state(self, scene) -> State:
        state = super().initial_state(scene)
        return replace(state, data=LagRecord(h_ref=state.h))

    def pose(self, scene, state, t_new: float, dt: float):
        nl = super().pose(scene, state, t_new, dt)
        if nl is None:
            return None  # at rest below the threshold: advance() keeps it there
        if nl.from_rest:
            return Request(nl, solver=self.start_solver,
                           reason="start from rest: no linearisation point")
        step = MovingGridLinearStep(nl)
        if not step.convex:
            # k < 0: the lagged LCP has two solutions (bypass, and the entrainment that
            # thickening would feed) and no convex QP, so the lag does not define the step; a QP
            # solver cannot take it and two LCP solvers may pick different ones. The fully
            # implicit step defines it: posed for start_solver, as the step from rest is.
            self._violation(state, t_new, (
                f"the (e, d) LCP matrix multiple k = {step.k:.3g} < 0 (thickening would raise "
                "the basal shear): the lagged step is not a convex QP, and this step is taken "
                f"fully implicitly (moving_grid's step, solved by {self.start_solver!r})"),
                "a smaller step dt")
            return Request(nl, solver=self.start_solver,
                           reason="k < 0: the lagged QP is not convex")
        return step

    def largest_step(self, scene, state) -> float:
        """:data:`VISCOUS_RATIO_MAX` viscous times ``t_v = 1/c(h^n)`` of the layer [s]: the
        a-priori bound of the lag (module docstring), which adaptive steps then keep; no bound
        at rest (the step from rest is fully implicit). Without it the step-doubling control,
        which sees only the difference of two lagged solutions, grew the steps of a run near
        ``h_e`` to 7.7 ``t_v`` (Trento, walls ``W = 1 cm``, ``rtol = 1e-4``) and left ``h``
        1e-5 above ``h_e``, beyond the locus a brittle bed cannot give back."""
        if not state.h > 0.0:
            return math.inf
        # c = chi D g_perp^(1/2) / h^(3/2), as MovingGridStep._coefficients
        c = scene.grains.chi * scene.grains.D * math.sqrt(scene.g_perp(state.t)) / state.h ** 1.5
        # just inside the bound that pose checks (the same number up to round-off)
        return (1.0 - 1e-9) * VISCOUS_RATIO_MAX / c if c > 0.0 else math.inf

    def read(self, scene, state, problem, solution, t_new: float):
        record = _record(state)
        if not isinstance(problem, MovingGridLinearStep):
            # a fully implicit step (a Request): the step from rest, or one the lag does not
            # define (k < 0, a reversed profile), which pose/read reported as a violation
            new = MovingGrid.read(self, scene, state, problem, solution, t_new)
            record = replace(record, h_ref=max(record.h_ref, new.h))
            if not problem.from_rest and self.on_invalid != "ignore":
                record = replace(record, warned=record.warned or self.on_invalid == "warn",
                                 violations=record.violations + 1)
            return replace(new, data=record)
        nl = problem.step
        z = solution.z
        sigma = (float(z[0]) - float(z[1])) * problem.rate_scale
        h = problem.h_n + problem.dt * sigma  # as velocities(z)
        if problem.H is not None and h > problem.H:
            h = problem.H  # round-off above the floor row's bound
        # snap the floor and label with the verdict's tolerance, as moving_grid does (a solver
        # that converged only to tol cannot turn a floor step into a "detrain" of 1e-14 m), a
        # bypass with the answer's own accuracy (_resolved)
        tol = solution.tol if solution.tol is not None else 0.0
        h = settle(nl, h, tol, resolved=_resolved(solution, tol))
        # the profile v0 + sigma v1 (its extremes, shear rates and discharge) in one compiled
        # pass where numba is (_lagged_kernel.profile), else numpy (velocities, _make_state)
        made = _lagged_kernel.profile(problem.v0, problem.v1, sigma, h, _nodes(self.cells)) \
            if h > 0.0 and nl.kernels is not None else None
        if made is not None:
            u, y, vmin, vabs, smax, q = made
        else:
            v = problem.v0 + sigma * problem.v1 if h > 0.0 else np.zeros_like(problem.v0)
            vmin = float(v.min()) if v.size else 0.0
            vabs = float(np.abs(v).max()) if v.size else 0.0
        if h > 0.0 and vmin < -REVERSE_FLOW * vabs:
            # v = v0 + (e - d) v1 with the lagged coefficients can overshoot through zero where
            # the implicit profile comes to rest (a decelerating floor-bound layer detraining:
            # fragile bed, H = 1 m, 25 -> 6 deg, ended with the whole layer at -7 mm/s, and h
            # 0.29 m where moving_grid arrests): the lag does not define such a step, and it is
            # taken fully implicitly, as a step with k < 0 is
            self._violation(state, t_new, (
                f"the lagged profile reverses the flow (u_min = {vmin:.3g} m/s, "
                f"|u|_max = {vabs:.3g} m/s); this step is taken fully "
                f"implicitly (moving_grid's step, solved by {self.start_solver!r})"),
                "a smaller step dt")
            return Request(nl, solver=self.start_solver,
                           reason="the lagged profile reverses the flow")
        mode = "rest" if h == 0.0 else _classify(nl, None, h, tol)
        e = max(h - problem.h_n, 0.0) / problem.dt
        d = max(problem.h_n - h, 0.0) / problem.dt
        gb = problem.g0 + (h - problem.h_n) / problem.dt * problem.g1 if h > 0 else 0.0
        h_ref = max(record.h_ref, problem.h_n, h)
        if h_ref != record.h_ref:
            record = LagRecord(h_ref, record.warned, record.violations)
        # (a step with k < 0 never gets here: pose posed it fully implicitly)
        if self._checks(record) and h > 0.0 and h != problem.h_n:
            record = self._check_lag(problem, h, record, state, t_new)
        if made is not None:
            # moving_grid's _make_state of the same numbers (its numpy reference below)
            return _new_state(t_new, h, y, u, e, d, mode, float(u[0]), q, float(gb),
                              max(smax, gb), record)
        new = self._make_state(t_new, h, v, e, d, mode, gb)
        # the State was made here and nothing else holds it: its data is set in place, as
        # replace() would set it in a copy (2 of the 10 floors this read cost)
        object.__setattr__(new, "data", record)
        return new

    def fixed_chunks(self, scene, solver, session):
        """A runner of consecutive fixed steps for the time loop
        (:class:`lcp_basal.stepping.FixedSteps`): with the lean OSQP route, OSQP's call per
        step and the rest of the step in one compiled call
        (:class:`~lcp_basal_formulations._lagged_chunks.LaggedChunks`; the same numbers to the
        bit), or None where the steps go one by one: the numpy reference (``kernel =
        "python"``), ``chunked = False``, a solver other than ``osqp`` itself with its
        workspace reuse, or a subclass that changes how a step is posed, read, checked or
        hinted (its methods must see every step)."""
        from lcp_basal.solvers.osqp_ import OSQP
        own = all(getattr(type(self), m) is getattr(MovingGridLinear, m)
                  for m in ("pose", "read", "advance", "warm_start", "_thickness_guess",
                            "_checks", "_check_lag", "_violation"))
        if not (self.chunked and own and type(solver) is OSQP and solver.reuse):
            return None
        if self._kernels() is None:
            return None
        from lcp_basal_formulations import _lagged_chunks
        return _lagged_chunks.make(self, scene, solver, session)

    # -- the validity check -----------------------------------------------------------------
    def _checks(self, record: LagRecord) -> bool:
        """Whether this step is checked: not with ``ignore``, and with ``warn`` only until the
        run's one warning (afterwards the check has nothing left to report, and costs)."""
        return self.on_invalid == "raise" or (self.on_invalid == "warn" and not record.warned)

    def _check_lag(self, problem: MovingGridLinearStep, h: float, record: LagRecord, state,
                   t_new: float) -> LagRecord:
        """The a-priori and a-posteriori tests of the module docstring on a step that changed
        the thickness from ``h^n`` to ``h`` [m] (and did not arrest)."""
        ratio = problem.dt / problem.t_v
        h_star = problem.implicit_thickness(h)
        error = abs(h - h_star) / record.h_ref
        if ratio <= VISCOUS_RATIO_MAX and error <= LAG_ERROR_MAX:
            return record
        nl = problem.step
        if ratio > VISCOUS_RATIO_MAX:
            why = (f"the step dt = {problem.dt:.3g} s is {ratio:.3g} times the viscous time "
                   f"t_v = h^1.5/(chi D g_perp^0.5) = {problem.t_v:.3g} s of the layer "
                   f"(h = {problem.h_n:.4g} m, chi D = {nl.chi * nl.D:.3g} m)")
            fix = f"a step dt below the viscous time ({problem.t_v:.3g} s here)"
        else:
            why = (f"the coefficients lagged at h^n (c, the wall source, gamma_max) misplace the "
                   f"step although dt = {problem.dt:.3g} s is only {ratio:.3g} times the "
                   f"viscous time h^1.5/(chi D g_perp^0.5) = {problem.t_v:.3g} s")
            fix = "a smaller step dt"
        detail = (f"{why}; the step took h from {problem.h_n:.4g} m to {h:.4g} m where the fully "
                  f"implicit step would stop near {h_star:.4g} m (estimated lag error "
                  f"{error:.2g} of the layer, limit {LAG_ERROR_MAX:g})")
        self._violation(state, t_new, detail, fix, diagnostics={
            "t": t_new, "dt": problem.dt, "t_v": problem.t_v, "dt_over_t_v": ratio,
            "h_n": problem.h_n, "h": h, "h_implicit_estimate": h_star, "lag_error": error})
        return replace(record, warned=record.warned or self.on_invalid == "warn",
                       violations=record.violations + 1)

    def _violation(self, state, t_new: float, detail: str, fix: str,
                   diagnostics: dict | None = None):
        """Report a step outside the validity range as ``on_invalid`` says."""
        if self.on_invalid == "ignore" or (self.on_invalid == "warn" and _record(state).warned):
            return
        msg = (f"moving_grid_linear at t = {t_new:.6g} s: {detail}. The coefficients lagged at "
               "h^n then make O(1) errors that the solver's tolerance does not see")
        fix = f"; use {fix}, or the fully implicit formulation moving_grid"
        if self.on_invalid == "raise":
            raise ConvergenceError(msg + fix + " (or on_invalid='warn' to go on)", None,
                                   diagnostics or {"t": t_new})
        warnings.warn(msg + fix + ". Later violations in this run are not reported "
                      "(on_invalid='raise' stops at the first one)", ValidityWarning,
                      stacklevel=3)


def _new_state(t, h, y, u, e, d, mode, surface_velocity, discharge, basal_shear_rate,
               max_shear_rate, data) -> State:
    """``State(t, h, ..., data)`` with every field given, its ``__dict__`` filled at once: the
    same object as the frozen dataclass's ``__init__`` makes (equal, same repr, picklable;
    State has no ``__post_init__``), without its twelve ``object.__setattr__`` calls (1.5 us a
    step), as :func:`lcp_basal.solution.new_solution` does for a Solution."""
    state = object.__new__(State)
    object.__setattr__(state, "__dict__", {
        "t": t, "h": h, "y": y, "u": u, "e": e, "d": d, "mode": mode,
        "surface_velocity": surface_velocity, "discharge": discharge,
        "basal_shear_rate": basal_shear_rate, "max_shear_rate": max_shear_rate, "data": data})
    return state


def _resolved(solution, tol: float) -> float:
    """What a change of ``h`` must exceed to be kept (relative, :func:`settle`): the accuracy
    the core's verdict measured on this answer (its scaled residual), at most ``tol``
    (:func:`settle` keeps round-off as the least).

    ``moving_grid`` snaps an iterative solver's sub-``tol`` changes, since its answer is only
    that accurate; here the step is a two-variable QP whose answer a pivoting solver, or OSQP's
    polish, gives to round-off, and snapping its true sub-``tol`` changes would freeze the
    approach to a steady state short of it (``moving_grid_linear/osqp`` stopped 5.7e-6 below
    ``h_e`` at ``tol = 1e-6`` on Trento with walls ``W = 1 cm``, enumeration 5.5e-9 at 1e-9).
    An answer only as accurate as ``tol`` is snapped as before."""
    res = solution.residuals
    acc = getattr(res, "scaled", math.nan) if res is not None else math.nan
    if not math.isfinite(acc):
        return tol
    return min(tol, acc)


def _record(state) -> LagRecord:
    """The run's record from ``state.data`` (a fresh one for a state this formulation did not
    make, e.g. one built by hand)."""
    data = getattr(state, "data", None)
    if isinstance(data, LagRecord):
        return data
    return LagRecord(h_ref=getattr(state, "h", 0.0))
