"""Problem classes that a formulation poses and a solver solves.

* :class:`MCP` -- a box-constrained mixed complementarity problem: find ``z`` with
  ``lb <= z <= ub`` and, componentwise, ``F_i(z) >= 0`` where ``z_i = lb_i``, ``F_i(z) <= 0`` where
  ``z_i = ub_i``, ``F_i(z) = 0`` in between. Free variables have ``lb = -inf, ub = +inf`` (their
  rows are equations); ``0 <= z_i ⊥ F_i(z) >= 0`` is ``lb = 0, ub = inf``.
* :class:`ThicknessStep` -- an MCP that also exposes its structure as a one-dimensional
  problem in the new flow thickness: once ``h^{n+1}`` is fixed, the momentum rows are a linear
  (tridiagonal) system. The exact mode-enumeration solver works on this view.

Residuals are the core's, not the backend's: :meth:`MCP.residuals` recomputes them from the
problem data for whatever ``z`` a solver returns, so that every solver is judged on equal terms.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Callable

import numpy as np

__all__ = ["Residuals", "MCP", "ThicknessStep"]


@dataclass(frozen=True)
class Residuals:
    """Complementarity residuals of a candidate solution, in the problem's (scaled) units.

    Attributes
    ----------
    natural : float
        ``||z - clip(z - F(z), lb, ub)||_inf``, the natural-map residual: zero iff ``z`` solves.
    feasibility : float
        Largest bound violation of ``z``.
    complementarity : float
        Largest ``|min(z - lb, F)|``-type product violation: ``max_i |(z_i - lb_i) F_i|`` over rows
        with a finite lower bound (and likewise for upper bounds).
    equations : float
        Largest ``|F_i|`` over free rows.
    """

    natural: float
    feasibility: float
    complementarity: float
    equations: float


class MCP:
    """A box-constrained mixed complementarity problem ``lb <= z <= ub ⊥ F(z)``.

    Parameters
    ----------
    F : callable
        ``F(z) -> ndarray`` of the same length as ``z``.
    lb, ub : array_like
        Bounds (``-inf``/``inf`` allowed).
    jac : callable, optional
        ``jac(z) -> ndarray or scipy.sparse matrix``, the Jacobian of ``F``.
    x0 : array_like, optional
        A starting point (e.g. the previous step's solution).
    """

    def __init__(self, F: Callable, lb, ub, jac: Callable | None = None, x0=None):
        self.F = F
        self.lb = np.asarray(lb, dtype=float)
        self.ub = np.asarray(ub, dtype=float)
        self.jac = jac
        self.x0 = None if x0 is None else np.asarray(x0, dtype=float)
        if self.lb.shape != self.ub.shape or np.any(self.lb > self.ub):
            raise ValueError("MCP bounds must have the same shape and satisfy lb <= ub")

    @property
    def n(self) -> int:
        """Number of variables."""
        return self.lb.size

    def residuals(self, z) -> Residuals:
        """Residuals of ``z`` computed from the problem data (see :class:`Residuals`)."""
        z = np.asarray(z, dtype=float)
        Fz = np.asarray(self.F(z), dtype=float)
        if not (np.all(np.isfinite(z)) and np.all(np.isfinite(Fz))):
            inf = float("inf")
            return Residuals(inf, inf, inf, inf)
        nat = z - np.clip(z - Fz, self.lb, self.ub)
        feas = np.maximum(np.maximum(self.lb - z, z - self.ub), 0.0)
        free = ~np.isfinite(self.lb) & ~np.isfinite(self.ub)
        comp = 0.0
        lo = np.isfinite(self.lb)
        if lo.any():
            comp = max(comp, float(np.max(np.abs((z[lo] - self.lb[lo]) * np.maximum(Fz[lo], 0)))))
        hi = np.isfinite(self.ub)
        if hi.any():
            comp = max(comp, float(np.max(np.abs((self.ub[hi] - z[hi]) * np.minimum(Fz[hi], 0)))))
        return Residuals(
            natural=float(np.max(np.abs(nat))) if nat.size else 0.0,
            feasibility=float(np.max(feas)) if feas.size else 0.0,
            complementarity=comp,
            equations=float(np.max(np.abs(Fz[free]))) if free.any() else 0.0,
        )


class ThicknessStep(MCP, abc.ABC):
    """A time step whose only nonlinearity is the new thickness ``h^{n+1}``.

    For a fixed ``h^{n+1}`` the momentum rows are linear in the velocities, so the whole step
    reduces to finding ``h^{n+1}`` such that the basal shear rate satisfies the complementarity
    pairs (3.5)-(3.6) (plus the floor pair ``0 <= f ⊥ H - h >= 0`` when there is a floor).
    Subclasses provide the reduced maps below; the MCP view (``F``, bounds) stays available for
    general solvers.

    Attributes
    ----------
    h_n : float
        Thickness at the start of the step [m] (0 for a bed at rest).
    dt : float
        Step [s].
    H : float or None
        Floor depth [m].
    fragile : bool
        True when ``tan_phi_e = tan_phi_c`` (the condition is then ``gamma_b = 0``).
    """

    h_n: float
    dt: float
    H: float | None
    fragile: bool

    @abc.abstractmethod
    def solve_momentum(self, h_new: float) -> np.ndarray:
        """Velocities solving the momentum rows for a given new thickness ``h_new`` [m]."""

    @abc.abstractmethod
    def basal_shear_rate(self, v: np.ndarray, h_new: float) -> float:
        """Basal shear rate ``-du/dy`` at ``y = h_new`` of the velocities ``v`` [s^-1]."""

    @abc.abstractmethod
    def gamma_max(self, h_new: float) -> float:
        """Maximum basal shear rate (3.4) at thickness ``h_new`` [s^-1]."""

    @abc.abstractmethod
    def pack(self, v: np.ndarray, h_new: float) -> np.ndarray:
        """The MCP vector ``z`` of velocities ``v`` and thickness ``h_new`` (multipliers made
        consistent with the complementarity pairs)."""

    @abc.abstractmethod
    def unpack(self, z: np.ndarray) -> tuple[np.ndarray, float]:
        """Velocities and new thickness from an MCP vector ``z``."""
