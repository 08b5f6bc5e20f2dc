r"""The core's residuals of a candidate solution, and the one quantity the verdict judges.

Every solver's answer is judged by the same number, computed here from the problem data and
never taken from a backend (:func:`lcp_basal.verdict.judge`).

The scaled natural-map residual
-------------------------------
For the box MCP ``lb <= z <= ub ⊥ F(z)`` with a positive *variable scale* ``sigma_i`` and
*map scale* ``s_i`` per component (both in the units of ``z_i`` and ``F_i``),

.. math::
    \rho(z) = \max_i \bigl|\tilde z_i - \Pi_{[\tilde l_i, \tilde u_i]}(\tilde z_i - \tilde F_i)
              \bigr|,\qquad \tilde z = z/\sigma,\ \tilde F = F/s,\ \tilde l = lb/\sigma,\
              \tilde u = ub/\sigma,

the natural map of the problem written in dimensionless variables. ``rho`` is zero exactly at a
solution and, for a free row, is ``|F_i| / s_i``. A problem supplies its scales through
``verdict_scales(z, Fz)``, and may supply a *round-off allowance* ``a_i >= 0`` per row through
``verdict_roundoff(z, Fz)``: the part of ``|F_i|`` that floating point cannot resolve (a few
ulps of the row's terms), removed before scaling (``F_i -> sign(F_i) max(|F_i| - a_i, 0)``), so
that the verdict never demands more than a backward-stable computation can give (the moving
grid's momentum rows at N = 1e5: each term is 4e9 times the step's velocity scale, and an exact
tridiagonal solve leaves ``|A v - b|_i`` of about one ulp of the terms, 1e-6 of that scale).

* a generic linear problem (LCP, MLCP, box LCP, a QP's KKT system): per row
  ``s_i = sigma_i = max(1, |q_i|, (|M| |z|)_i)`` -- each row relative to the size of its own
  terms, with an absolute floor of 1 (so a row with ``q_i = -6`` is judged against 6 however
  large another row's ``q`` is);
* a generic nonlinear MCP: ``1`` (absolute), or the ``scale`` the user gives;
* a time step of a formulation: physical scales, e.g. for the moving grid the momentum
  residual as a velocity error relative to the step's velocity scale (the driving force times
  ``dt``), the thickness change relative to the layer, the shear-rate conditions relative to
  the step's shear-rate scale -- never a formulation's internal row scaling of ``F``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Residuals", "box_residuals", "residuals_of", "linear_scales", "ROUNDOFF_ULPS"]


@dataclass(frozen=True)
class Residuals:
    """Complementarity residuals of a candidate solution.

    Attributes
    ----------
    natural : float
        ``||z - clip(z - F(z), lb, ub)||_inf`` in the problem's own units.
    feasibility : float
        Largest bound violation of ``z``.
    complementarity : float
        Largest ``|min(z - lb, F)|``-type product violation: ``max_i |(z_i - lb_i) F_i|`` over
        rows with a finite lower bound (and likewise for upper bounds).
    equations : float
        Largest ``|F_i|`` over free rows.
    scaled : float
        The scaled natural-map residual ``rho`` of the module docstring: the one number the
        core's verdict compares with the tolerance (``nan`` never: inf when ``z`` or ``F(z)``
        is not finite).
    """

    natural: float
    feasibility: float
    complementarity: float
    equations: float
    scaled: float = float("nan")


def linear_scales(M, q, z) -> np.ndarray:
    """``max(1, |q_i|, (|M| |z|)_i)``: the size of each row's terms (see the module docstring)."""
    absMz = abs(M) @ np.abs(z)
    return np.maximum(np.maximum(1.0, np.abs(q)), np.asarray(absMz).reshape(-1))


#: The round-off allowance of a row, in ulps of the size of its terms (an exact tridiagonal
#: solve leaves |A v - b|_i <= 1.3 eps (|A||v| + |b|)_i, measured on the moving grid at N = 1e5).
ROUNDOFF_ULPS = 8.0


def box_residuals(z, Fz, lb, ub, var_scale=None, map_scale=None, roundoff=None) -> Residuals:
    """The :class:`Residuals` of ``lb <= z <= ub ⊥ F(z)`` at ``z`` with ``Fz = F(z)``.

    ``var_scale`` and ``map_scale`` (positive, broadcastable; default 1) and ``roundoff``
    (non-negative, in the units of ``F``; default 0) define ``scaled``.
    """
    z = np.asarray(z, dtype=float)
    Fz = np.asarray(Fz, dtype=float)
    if z.shape != Fz.shape or not (np.all(np.isfinite(z)) and np.all(np.isfinite(Fz))):
        inf = float("inf")
        return Residuals(inf, inf, inf, inf, inf)
    nat = z - np.clip(z - Fz, lb, ub)
    feas = np.maximum(np.maximum(lb - z, z - ub), 0.0)
    lo, hi = np.isfinite(lb), np.isfinite(ub)
    free = ~lo & ~hi
    comp = 0.0
    if lo.any():
        comp = max(comp, float(np.max(np.abs((z[lo] - lb[lo]) * np.maximum(Fz[lo], 0)))))
    if hi.any():
        comp = max(comp, float(np.max(np.abs((ub[hi] - z[hi]) * np.minimum(Fz[hi], 0)))))
    sv = 1.0 if var_scale is None else var_scale
    sm = 1.0 if map_scale is None else map_scale
    Fv = Fz if roundoff is None else np.sign(Fz) * np.maximum(np.abs(Fz) - roundoff, 0.0)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        zt = z / sv
        scaled_nat = zt - np.clip(zt - Fv / sm, lb / sv, ub / sv)
    scaled = float(np.max(np.abs(scaled_nat))) if scaled_nat.size else 0.0
    if not np.isfinite(scaled):
        scaled = float("inf")
    return Residuals(
        natural=float(np.max(np.abs(nat))) if nat.size else 0.0,
        feasibility=float(np.max(feas)) if feas.size else 0.0,
        complementarity=comp,
        equations=float(np.max(np.abs(Fz[free]))) if free.any() else 0.0,
        scaled=scaled,
    )


def residuals_of(problem, z, info: dict | None = None) -> Residuals:
    """The core's residuals of a solution ``z`` (and, for a QP, its dual ``info['y']``)."""
    z = np.asarray(z, dtype=float).reshape(-1)
    if getattr(problem, "residuals_need_dual", False):      # a QP: its KKT residuals
        y = None if not info else info.get("y")
        return problem.residuals(z, y)
    return problem.residuals(z)
