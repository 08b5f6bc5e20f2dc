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
*increases* towards the base; the sign is checked every step and a warning says when it fails.

For ``k >= 0`` the LCP is exactly the QP::

    min  1/2 k (e - d)^2 + ell (gmax^n - g0) e + ell g0 d
    s.t. e >= 0,  d >= 0,  -h^n/dt <= e - d [<= (H - h^n)/dt with a floor],

the floor row carrying the multiplier ``f`` of the third pair (its KKT rows reproduce
``w_e + f`` and leave ``w_d`` unchanged whenever the floor is active, see DESIGN.md 1), the lower
row keeping ``h^{n+1} >= 0`` (a step that hits it is an arrest, read back as ``rest``).

A step from rest (``h^n = 0``) has no linearisation point (``c`` is infinite); that one step is
taken by the formulation itself with the exact fully implicit update of ``moving_grid`` (a scalar
root, the same as the ``enumeration`` reference), and no solver is called.
"""

from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.linalg import lapack

from lcp_basal.problems import QP
from lcp_basal_formulations.moving_grid import MovingGrid, MovingGridStep, _classify, settle

__all__ = ["MovingGridLinear", "MovingGridLinearStep"]

log = logging.getLogger(__name__)


class MovingGridLinearStep(QP):
    """One linearly implicit step as the QP in ``x = (e, d)`` of the module docstring.

    Attributes
    ----------
    k : float
        The LCP matrix multiple (``>= 0`` for a convex step).
    v0, v1 : ndarray
        ``v = v0 + (e - d) v1``.
    g0, g1 : float
        ``gamma_b = g0 + (e - d) g1`` [1/s, s/m^2].
    """

    def __init__(self, nonlinear: MovingGridStep):
        self.step = nl = nonlinear
        hn, dt, de = nl.h_n, nl.dt, nl.deta
        self.h_n, self.dt, self.H = hn, dt, nl.H
        lower, diag, upper, b0 = nl._system(hn)  # a = 0 at h = h^n
        vn = np.concatenate((nl.v_n, [0.0]))
        b1 = np.empty(nl.N)
        b1[0] = dt * (vn[1] - vn[0]) / (4.0 * hn)
        b1[1:] = dt * nl.eta[1:] * (vn[2:] - vn[:-2]) / (2.0 * de * hn)
        rhs = np.column_stack((b0, b1))
        _, _, _, x, info = lapack.dgtsv(lower[1:], diag, upper[:-1], rhs)
        if info != 0:  # pragma: no cover
            raise np.linalg.LinAlgError(f"gtsv failed (info = {info})")
        self.v0, self.v1 = x[:, 0], x[:, 1]
        c, _ = nl._coefficients(hn)
        w = 1.0 - 0.25 * de
        self.g0 = nl.basal_shear_rate(self.v0, hn)
        self.g1 = (nl.basal_shear_rate(self.v0 + self.v1, hn) - self.g0
                   - w * nl.v_n[-1] / (2.0 * c * hn ** 2))
        self.gmax = nl.gamma_max(hn)
        ell = nl.ell
        self.ell = ell
        self.k = -ell * self.g1
        self.convex = self.k >= 0.0
        P = self.k * np.array([[1.0, -1.0], [-1.0, 1.0]])
        q = np.array([ell * (self.gmax - self.g0), ell * self.g0])
        A = sp.csr_matrix(np.array([[1.0, 0.0], [0.0, 1.0], [1.0, -1.0]]))
        up = np.inf if nl.H is None else (nl.H - hn) / dt
        super().__init__(P, q, A, l=[0.0, 0.0, -hn / dt], u=[np.inf, np.inf, up])

    def velocities(self, x) -> tuple[np.ndarray, float]:
        """Velocities and new thickness from ``x = (e, d)``."""
        sigma = float(x[0] - x[1])
        return self.v0 + sigma * self.v1, self.h_n + self.dt * sigma


@dataclass(frozen=True)
class MovingGridLinear(MovingGrid):
    """Moving grid, linearly implicit: an exact convex QP in (e, d) per step.

    Parameters
    ----------
    cells : int
        Number of cells across the flowing layer.
    """

    name = "moving_grid_linear"
    poses = (MovingGridLinearStep,)

    def pose(self, scene, state, t_new: float, dt: float):
        nl = super().pose(scene, state, t_new, dt)
        if nl is None or nl.from_rest:
            return None  # at rest, or the start from rest: advance() takes it
        step = MovingGridLinearStep(nl)
        if not step.convex:
            msg = (f"moving_grid_linear: at t = {t_new:.6g} s the (e, d) LCP matrix multiple "
                   f"k = {step.k:.3g} < 0 (thickening would raise the basal shear): the step is "
                   "not a convex QP; use moving_grid for such profiles")
            log.warning(msg)
            warnings.warn(msg, RuntimeWarning, stacklevel=2)
        return step

    def advance(self, scene, state, t_new: float, dt: float):
        nl = MovingGrid.pose(self, scene, state, t_new, dt)
        if nl is None:
            return super().advance(scene, state, t_new, dt)
        from lcp_basal.solvers.enumeration import Enumeration
        sol = Enumeration().solve(nl)
        return MovingGrid.read(self, scene, state, nl, sol, t_new)

    def read(self, scene, state, problem: MovingGridLinearStep, solution, t_new: float):
        v, h = problem.velocities(solution.z)
        nl = problem.step
        if problem.H is not None and h > problem.H:
            h = problem.H  # round-off above the floor row's bound
        h = settle(nl, h)
        if h == 0.0:
            v = np.zeros_like(v)
        mode = "rest" if h == 0.0 else _classify(nl, v, h)
        e = max(h - problem.h_n, 0.0) / problem.dt
        d = max(problem.h_n - h, 0.0) / problem.dt
        gb = problem.g0 + (h - problem.h_n) / problem.dt * problem.g1 if h > 0 else 0.0
        return self._make_state(t_new, h, v, e, d, mode, gb)
