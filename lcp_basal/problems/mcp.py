"""Nonlinear box MCPs: the general :class:`MCP`, :class:`ParametricMCP` (``F(z, p)`` traced once
per structure) and :class:`ThicknessStep` (a time step whose only nonlinearity is the new
thickness, the view the exact ``enumeration`` solver works on)."""

from __future__ import annotations

import abc
from typing import Callable

import numpy as np

from ..errors import ProblemDataError
from . import checks
from .residuals import Residuals, box_residuals

__all__ = ["MCP", "ParametricMCP", "ThicknessStep"]


class MCP:
    """A box-constrained mixed complementarity problem ``lb <= z <= ub ⊥ F(z)``.

    Parameters
    ----------
    F : callable
        ``F(z) -> ndarray`` of the same length as ``z``.
    lb, ub : array_like or float
        Bounds (``-inf``/``inf`` allowed; no NaN; ``lb <= ub``). A scalar (0-d) bound fills
        every component; a vector must have ``n`` entries (never broadcast).
    jac : callable, optional
        ``jac(z) -> ndarray or scipy.sparse matrix``, the ``(n, n)`` Jacobian of ``F``.
    x0 : array_like, optional
        A starting point (e.g. the previous step's solution).
    scale : array_like or float, optional
        Positive scale of ``z`` and ``F`` per component for the verdict's scaled residual
        (:mod:`lcp_basal.problems.residuals`); default 1 (absolute).

    Notes
    -----
    The size ``n`` is the length of ``x0`` or of a vector bound (they must agree), or 1 when
    both bounds are scalars and there is no ``x0``. The constructor does not call ``F``;
    :meth:`check` evaluates ``F`` and ``jac`` once at the starting point (the generic API does,
    before any solver runs).
    """

    def __init__(self, F: Callable, lb, ub, jac: Callable | None = None, x0=None, scale=None):
        if not callable(F):
            raise ProblemDataError(f"F must be a callable F(z) -> vector, got {type(F).__name__}")
        if jac is not None and not callable(jac):
            raise ProblemDataError(f"jac must be a callable jac(z) -> (n, n) matrix or None, "
                                   f"got {type(jac).__name__}")
        self.lb, self.ub = checks.box(lb, ub, x0)
        n = self.lb.size
        self.F = F
        self.jac = jac
        self.x0 = None if x0 is None else checks.vector(x0, "x0", n)
        self.scale = None
        if scale is not None:
            s = checks.vector(scale, "scale", n)
            if not np.all(s > 0):
                raise ProblemDataError("scale must be positive in every component")
            self.scale = s

    def start(self) -> np.ndarray:
        """The point where :meth:`check` evaluates ``F``: ``x0`` if given, else ``0`` projected
        on the box (the start of ``casadi_newton`` without a warm start)."""
        x0 = self.x0
        z = np.zeros(self.n) if x0 is None else np.asarray(x0, dtype=float).reshape(-1)
        return np.clip(z, self.lb, self.ub)

    def check(self, z=None) -> None:
        """Evaluate ``F`` (and ``jac``, if given) once at ``z`` (default :meth:`start`) and
        raise :class:`~lcp_basal.errors.ProblemDataError` unless ``F(z)`` is a finite vector
        of length ``n`` and ``jac(z)`` a finite ``(n, n)`` matrix (dense or scipy.sparse).

        This catches, before a solver runs, the mistakes that would otherwise surface as an
        obscure failure inside it (a Jacobian of the wrong shape, ``F`` returning a vector of
        another length, a NaN at the start).
        """
        import scipy.sparse as sp
        z = self.start() if z is None else np.asarray(z, dtype=float).reshape(-1)
        n = self.n
        where = f"at the starting point z = {_short(z)} (n = {n})"
        try:
            Fz = self.F(z)
        except Exception as exc:  # noqa: BLE001 - the user's F: say where it failed
            raise ProblemDataError(
                f"F raised {type(exc).__name__}: {exc} {where}; F must accept a float vector of "
                f"length {n} (n is the length of x0 or of a vector bound; pass x0 if the bounds "
                "are scalars)") from exc
        Fz = checks.numbers(Fz, "F(z)", "a vector")
        if Fz.size != n or Fz.ndim > 1 and max(Fz.shape) != Fz.size:
            raise ProblemDataError(f"F returned an array of shape {Fz.shape} {where}; F must "
                                   f"return a vector of {n} values, one per component of z")
        Fz = Fz.reshape(-1)
        if not np.all(np.isfinite(Fz)):
            bad = np.flatnonzero(~np.isfinite(Fz))
            raise ProblemDataError(f"F is not finite {where}: F(z)[{bad[:5].tolist()}] = "
                                   f"{Fz[bad[:5]].tolist()}; F must be finite at the start "
                                   "(give an x0 where it is)")
        if self.jac is None:
            return
        try:
            J = self.jac(z)
        except Exception as exc:  # noqa: BLE001 - the user's jac: say where it failed
            raise ProblemDataError(f"jac raised {type(exc).__name__}: {exc} {where}") from exc
        if sp.issparse(J):
            shape, data = J.shape, J.data
        else:
            J = checks.numbers(J, "jac(z)", "a matrix")
            shape, data = J.shape, J
        if shape != (n, n):
            raise ProblemDataError(f"jac returned a matrix of shape {shape} {where}; the "
                                   f"Jacobian of F must be ({n}, {n}): row i is the gradient "
                                   "of F_i")
        if not np.all(np.isfinite(data)):
            raise ProblemDataError(f"jac has NaN or infinite entries {where}; the Jacobian "
                                   "must be finite at the start")

    @property
    def n(self) -> int:
        """Number of variables."""
        return self.lb.size

    def restarts(self):
        """Alternative starting points for an iterative solver that failed from ``x0`` (an
        iterable of vectors, computed lazily; none by default). A problem that knows where its
        hard cases lie (a kink, an arrest) offers them here."""
        return ()

    def verdict_scales(self, z, Fz):
        """``(sigma, s)``: the variable and map scales of the verdict's scaled residual
        (:mod:`lcp_basal.problems.residuals`); here the user's ``scale`` or 1."""
        return self.scale, self.scale

    def verdict_roundoff(self, z, Fz):
        """Per-row round-off allowance of the verdict in the units of ``F`` (``None``: none);
        see :mod:`lcp_basal.problems.residuals`."""
        return None

    def verdict_residuals(self, z, Fz) -> Residuals:
        """The :class:`Residuals` of ``z`` given ``Fz = F(z)`` (with the verdict's scales and
        round-off allowance): what :meth:`residuals` returns, for a solver that has ``F(z)``
        already and stops on the verdict's number."""
        if not (np.all(np.isfinite(z)) and np.all(np.isfinite(Fz))):
            return box_residuals(z, Fz, self.lb, self.ub)
        sv, sm = self.verdict_scales(z, Fz)
        return box_residuals(z, Fz, self.lb, self.ub, sv, sm, self.verdict_roundoff(z, Fz))

    def residuals(self, z) -> Residuals:
        """Residuals of ``z`` computed from the problem data (see :class:`Residuals`)."""
        z = np.asarray(z, dtype=float).reshape(-1)
        if z.size != self.n:
            raise ProblemDataError(f"a solution of this MCP has {self.n} entries, got {z.size}")
        return self._residuals(z)

    def _residuals(self, z) -> Residuals:
        """:meth:`residuals` of a float vector ``z`` of the right size (a subclass with a
        faster evaluation of the same numbers overrides this)."""
        Fz = np.asarray(self.F(z), dtype=float).reshape(-1)
        if Fz.size != self.n:
            raise ProblemDataError(f"F(z) returned {Fz.size} values for n = {self.n} variables; "
                                   "F must return a vector of the length of z")
        return self.verdict_residuals(z, Fz)


class ThicknessStep(MCP, abc.ABC):
    """A time step whose only nonlinearity is the new thickness ``h^{n+1}``.

    For a fixed ``h^{n+1}`` the momentum rows are linear in the velocities, so the whole step
    reduces to finding ``h^{n+1}`` such that the basal shear rate satisfies the complementarity
    pairs (3.5)-(3.6) (plus the floor pair ``0 <= f ⊥ H - h >= 0`` when there is a floor).
    Subclasses provide the reduced maps below; the MCP view (``F``, bounds) stays available for
    general solvers.

    Attributes (every one of them is read by the ``enumeration`` solver)
    ----------
    h_n : float
        Thickness at the start of the step [m] (0 for a bed at rest).
    dt : float
        Step [s].
    H : float or None
        Floor depth [m].
    fragile : bool
        True when ``tan_phi_e = tan_phi_c`` (the condition is then ``gamma_b = 0``).
    h_scale : float
        A thickness [m] from which a search for the first step from rest starts.
    h_arrest : float
        Thickness below which the layer has stopped [m] (a detraining search ends there).
    h_guess : float or None
        A predicted new thickness [m] (e.g. the last rate extrapolated), or ``None``.
    """

    h_n: float
    dt: float
    H: float | None
    fragile: bool
    h_scale: float
    h_arrest: float
    h_guess: float | None = None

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


class ParametricMCP(MCP):
    """A box MCP whose map depends on parameters: ``F(z, p)``.

    Time steps of one formulation share the *structure* of ``F`` and differ only in the values
    ``p`` (old state, step, inclination ...). Solvers that build code from ``F`` (CasADi in
    ``casadi_newton``) trace ``F(z, p)`` once per ``(structure, n, len(p))`` and re-use it
    within a session.

    Parameters
    ----------
    F : callable
        ``F(z, p) -> vector``; must accept CasADi symbols for ``casadi_newton`` to trace it
        (arithmetic, ``casadi`` functions and most numpy ufuncs do).
    lb, ub : array_like
        Bounds.
    p : array_like
        Parameter values of this instance.
    structure : hashable, optional
        Key naming the structure of ``F`` (default: ``F`` itself, so re-using the same function
        object re-uses the generated code).
    jac : callable, optional
        ``jac(z, p)``, the Jacobian of ``F`` in ``z``.
    x0 : array_like, optional
        Starting point.
    scale : array_like or float, optional
        As for :class:`MCP`.

    The size follows from ``lb``, ``ub`` and ``x0`` as for :class:`MCP` (no broadcasting of
    vectors); ``p`` may hold infinities but no NaN.
    """

    def __init__(self, F: Callable, lb, ub, p, structure=None, jac: Callable | None = None,
                 x0=None, scale=None):
        self.F_p = F
        self.jac_p = jac
        if not callable(F):
            raise ProblemDataError(f"F must be a callable F(z, p) -> vector, got "
                                   f"{type(F).__name__}")
        if jac is not None and not callable(jac):
            raise ProblemDataError(f"jac must be a callable jac(z, p) -> (n, n) matrix or None, "
                                   f"got {type(jac).__name__}")
        self.p = checks.numbers(p, "p", "a vector").reshape(-1)
        if np.any(np.isnan(self.p)):
            raise ProblemDataError(f"p has NaN entries (at {np.flatnonzero(np.isnan(self.p))[:5]}"
                                   "); every parameter must be a number")
        self.structure = F if structure is None else structure
        super().__init__(lambda z: F(z, self.p), lb, ub,
                         jac=None if jac is None else (lambda z: jac(z, self.p)), x0=x0,
                         scale=scale)

    def _set_data(self, F, lb, ub, p, structure, F_z=None) -> None:
        """Set the data of a problem whose data are valid by construction, without the checks
        of the constructor: a subclass that poses a time step from its own numbers (the moving
        grid's step posed once per time step) calls this instead of ``__init__``, whose checks
        of ``lb``, ``ub`` and ``p`` cost more than posing the step.

        The caller guarantees what ``__init__`` would check: ``lb``, ``ub`` float64 vectors of
        one length with ``lb <= ub`` and no NaN, ``p`` a float64 vector without NaN, ``F``
        callable. ``F_z`` is the map of ``z`` alone (default ``F(z, p)`` with this ``p``); no
        ``jac``, ``x0`` or ``scale`` is set (``x0``: the subclass's own).
        """
        self.F_p, self.jac_p, self.jac, self.scale = F, None, None, None
        self.p, self.lb, self.ub = p, lb, ub
        self.structure = structure
        self.F = (lambda z: F(z, self.p)) if F_z is None else F_z


def _short(z, k: int = 4) -> str:
    """A short rendering of a vector for messages."""
    z = np.asarray(z).reshape(-1)
    body = ", ".join(f"{v:.4g}" for v in z[:k])
    return f"[{body}{', ...' if z.size > k else ''}]"
