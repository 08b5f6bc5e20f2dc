r"""Moving-grid formulation in (u, e, d), fully implicit (backward Euler) -- DESIGN.md section 3A.

Continuous problem
------------------
With ``eta = y/h(t)`` the momentum balance (2.1)+(2.2) on the flowing layer ``0 <= eta <= 1`` is

.. math::
    \partial_t v|_\eta = s(\eta) + c\,\partial_\eta(\eta^{1/2}\partial_\eta v)
                         + a\,\eta\,\partial_\eta v,\qquad
    s = g_\perp(\tan\theta - \tan\phi_c) - 2\mu_w g_\perp h\eta/W,\quad
    c = \chi D g_\perp^{1/2}/h^{3/2},\quad a = \dot h/h,

with ``eta^(1/2) v_eta -> 0`` at the surface, ``v = 0`` at the base, basal shear rate
``gamma_b = -v_eta(1)/h``, ``dh/dt = e - d`` and the pairs (3.5)-(3.6)
``0 <= e ⊥ gamma_max(h) - gamma_b >= 0``, ``0 <= d ⊥ gamma_b >= 0``; with a floor ``h <= H`` and a
third pair ``0 <= f ⊥ H - h >= 0`` whose ``f`` is added to the slack of the first pair.

Discrete problem (one step from ``t^n`` to ``t^{n+1} = t^n + dt``)
-------------------------------------------------------------------
Nodes ``eta_i = i/N``, ``i = 0..N`` (``N = cells``), ``v_N = 0``; faces ``eta_{i+1/2}`` with
``p_{i+1/2} = eta_{i+1/2}^{1/2}``; unknowns ``v_0..v_{N-1}`` and ``e, d`` (and ``f``), with
``h = h^n + dt (e - d)`` and every coefficient taken at the new thickness (fully implicit):
``c = c(h)``, ``a = (h - h^n)/(dt h)``, ``s_i = s(eta_i; h, theta^{n+1/2})``; the inclination is
sampled at mid-step (the time loop lands on every change of theta(t), so a step change acts from
the step after it).

* interior control volumes ``[eta_i - deta/2, eta_i + deta/2]``, ``1 <= i <= N-1``:

  ``v_i - v_i^n = dt s_i + dt c (p_{i+1/2}(v_{i+1}-v_i) - p_{i-1/2}(v_i-v_{i-1}))/deta^2
  + dt a eta_i (v_{i+1} - v_{i-1})/(2 deta)``;

* the surface half volume ``[0, deta/2]`` (zero flux at ``eta = 0``; ``s`` and ``eta`` averaged
  over the half cell, hence at ``eta = deta/4``):

  ``v_0 - v_0^n = dt s(deta/4) + 2 dt c p_{1/2}(v_1 - v_0)/deta^2 + dt a (v_1 - v_0)/4``;

* the basal flux ``F_b = v_eta(1)`` from the balance of the basal half volume ``[1 - deta/2, 1]``
  (``v_N = 0`` at all times, so ``dv/dt`` there is the 1/4-weighted value of node ``N-1``):

  ``c (F_b + p_{N-1/2} v_{N-1}/deta) = -(deta/2) [s(1-deta/4) - a (1-deta/4) v_{N-1}/deta
  - (v_{N-1} - v_{N-1}^n)/(4 dt)]``, and ``gamma_b = -F_b/h``.

  This is second order in ``deta`` (it is exact for the Bagnold profile ``1 - eta^(3/2)`` up to
  ``O(deta^2)``), where the plain two-point difference would be first order.

For a fixed ``h`` the momentum rows form one tridiagonal system (LAPACK ``gtsv``), and
``gamma_b`` is a linear function of ``v``: the step is an MCP whose only nonlinearity is ``h``
(:class:`lcp_basal.problems.ThicknessStep`), solved exactly by the ``enumeration`` solver.

Start from rest
---------------
When ``h^n = 0`` the whole column is at rest, ``u^n(y) = 0`` at *every* depth, so the step is
posed in fixed coordinates: ``a = 0`` and ``v^n = 0`` (the grid-stretch term corrects the
transport of a non-zero old profile and there is none). This single Eulerian step reproduces the
fragile jump to ``min(h_c/2, H)`` and the first step of the brittle ``t^(2/3)`` growth by itself,
without seeding.

MCP view and scaling
--------------------
``z = [v_0..v_{N-1}, e, d (, phi)] / U``: momentum rows multiplied by ``dt`` and divided by their
diagonal (a velocity error, whatever ``N``), shear-rate rows multiplied by a length ``ell``, the
floor multiplier ``phi = ell f`` paired with ``(H - h)/dt``, and every row and variable divided
by the step's velocity scale ``U = max(|v^n|, |g_perp (tan theta - tan phi_c)| dt,
g_perp (tan phi_e - tan phi_c) dt)``: residuals are relative velocity errors, comparable across
scenes and solvers. A fragile bed without floor has a free ``s = dh/dt`` instead of ``e, d`` and the
single equation ``-ell gamma_b = 0``. Thinning is bounded: ``d <= (h^n - h_arrest)/dt`` (or
``s >= -(h^n - h_arrest)/dt``), and a step that ends on that bound, with the basal shear rate
still negative, is an arrest: the layer stops within the step and is read back as ``h = 0``,
``v = 0``, mode ``rest``. ``h_arrest`` is a thousandth of the smallest length of the step
(``D``, ``chi D``, ``h^n`` or, from rest, the first step's expected thickness).

From rest a driven brittle bed cannot end the step on that bound: with ``e = 0`` the layer is
``h_arrest`` thin, where the momentum solution has ``gamma_b / gamma_max -> S' > 1`` (the
quasi-steady profile), so the first pair is violated; a solver that reports it has bent the
velocities off the momentum solution, which the verdict (judging momentum rows as velocity
errors, :meth:`MovingGridStep.verdict_scales`) rejects. Iterative solvers start from the exact
first backward-Euler step of the continuous column (:func:`first_step_thickness`), within
``O(deta^2)`` of the discrete answer: near ``S' = 1`` the step's residual depends on ``h`` only
through ``S' - 1`` and a Newton path from the similarity thickness (5.18), 1.41 times too thin,
stalled.

One statement of the equations
------------------------------
The discrete equations are written once, in :class:`_Equations`, over a small namespace of
operations (``sqrt``, ``fmax``, the band product, the tridiagonal product, concatenation):
:class:`MovingGridStep` evaluates them in numpy (``_NumpyOps``) for the core's residuals and
for ``enumeration``'s reduced maps (``solve_momentum``, ``basal_shear_rate``), and
:func:`_symbolic_residual` evaluates the same methods on CasADi symbols (``_CasadiOps``) for
``casadi_newton``'s automatic differentiation. Decided by measuring against the former two
copies (numpy methods and a hand-written CasADi function), N = 200, CPU time, minimum of 21:
the numpy results are bit-identical; ``solve_momentum`` (7.9-10.2 us) and ``basal_shear_rate``
(0.97-1.32 us) changed by 0 to +5 %, ``F`` by -2 to 0 %, a whole ``enumeration`` step by -1 to
+4 % (the noise of repeated runs on the shared machine is larger); the CasADi trace has 3 %
fewer instructions (13128 vs 13503 at N = 200) and the same Jacobian sparsity. A test still evaluates both at random states
of every structure (``tests/test_newton_moving_grid.py``), as a guard on the namespaces.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass

import numpy as np
from scipy.linalg import lapack

from lcp_basal import physics
from lcp_basal.errors import SettingError, SolverUnavailable
from lcp_basal.formulation import Formulation, State
from lcp_basal.problems import ParametricMCP, Residuals, ThicknessStep

from . import _moving_grid_kernel as _kernel

__all__ = ["MovingGrid", "MovingGridStep", "first_step_thickness"]


@functools.lru_cache(maxsize=32)
def _grid(N: int):
    """Per-``N`` constants of a step: nodes ``eta_i = i/N`` (``i < N``), face weights
    ``p_{i+1/2} = sqrt(eta_{i+1/2})``, the band matrix ``T`` (3 x 3N: rows are the coefficients
    of ``k``, ``A`` and 1; columns the lower, diagonal and upper bands) and the source depths
    ``eta_s`` (``eta`` with the surface half cell's ``deta/4``). Read-only arrays."""
    de = 1.0 / N
    eta = np.arange(N) * de
    pw = np.sqrt((np.arange(N) + 0.5) * de)  # p_{i+1/2}, i = 0..N-1
    pe = np.concatenate(([0.0], pw[:-1]))  # p_{i-1/2}, zero flux at the surface
    E = eta / (2.0 * de)
    T = np.zeros((3, 3, N))  # [coefficient of k, A, 1][lower, diag, upper][i]
    T[0, 0], T[1, 0] = -pe, E  # lower = -k p_{i-1/2} + A eta_i/(2 deta)
    T[0, 1], T[2, 1] = pe + pw, 1.0  # diag = 1 + k (p_{i-1/2} + p_{i+1/2})
    T[0, 2], T[1, 2] = -pw, -E  # upper = -k p_{i+1/2} - A eta_i/(2 deta)
    # surface half cell (divided by its width deta/2)
    T[0, 1, 0], T[1, 1, 0] = 2.0 * pw[0], 0.25
    T[0, 2, 0], T[1, 2, 0] = -2.0 * pw[0], -0.25
    eta_s = eta.copy()
    eta_s[0] = 0.25 * de
    T = T.reshape(3, 3 * N)
    for x in (eta, pw, T, eta_s):
        x.flags.writeable = False
    return eta, pw, T, eta_s


@functools.lru_cache(maxsize=32)
def _kernel_grid(N: int):
    """The grid constants of the compiled kernels, one (4, N) array: ``p_{i+1/2}``,
    ``p_{i-1/2}`` (0 at the surface), ``eta_i/(2 deta)`` and the source depths ``eta_s``.
    Read-only."""
    eta, pw, _, eta_s = _grid(N)
    K = np.empty((4, N))
    K[0] = pw
    K[1, 0], K[1, 1:] = 0.0, pw[:-1]
    K[2] = eta / (2.0 * (1.0 / N))  # as _grid's E, to the bit
    K[3] = eta_s
    K.flags.writeable = False
    return K


@functools.lru_cache(maxsize=32)
def _nodes(N: int):
    """``eta_0..eta_N`` (``N + 1`` nodes), read-only."""
    eta = np.linspace(0.0, 1.0, N + 1)
    eta.flags.writeable = False
    return eta


class _NumpyOps:
    """The operations of :class:`_Equations` on floats and float arrays (the hot path)."""

    numeric = True
    sqrt = staticmethod(math.sqrt)

    @staticmethod
    def fmax(a, b):
        return a if a >= b else b

    @staticmethod
    def bands(k, A, T, N):
        b = np.array((k, A, 1.0)) @ T
        return b[:N], b[N:2 * N], b[2 * N:]

    @staticmethod
    def tridiagonal_product(lower, diag, upper, v):
        Av = diag * v
        Av[1:] += lower[1:] * v[:-1]
        Av[:-1] += upper[:-1] * v[1:]
        return Av

    @staticmethod
    def old_velocities(v_n, from_rest):
        return np.zeros(v_n.size) if from_rest else v_n

    @staticmethod
    def vector(head, tail):
        n = head.size
        out = np.empty(n + len(tail))
        out[:n] = head
        out[n:] = tail
        return out


class _CasadiOps:
    """The same operations on CasADi ``SX`` symbols (for the trace of ``casadi_newton``)."""

    numeric = False

    def __init__(self):
        import casadi
        self.ca = casadi
        self.sqrt = casadi.sqrt
        self.fmax = casadi.fmax

    def bands(self, k, A, T, N):
        ca = self.ca
        b = ca.mtimes(ca.horzcat(k, A, 1.0), ca.sparsify(ca.DM(T))).T
        return b[0:N], b[N:2 * N], b[2 * N:3 * N]

    def tridiagonal_product(self, lower, diag, upper, v):
        ca, N = self.ca, v.shape[0]
        # lower_0 multiplies nothing (v_{-1}) and upper_{N-1} the basal v_N = 0
        return (diag * v + lower * ca.vertcat(0.0, v[0:N - 1])
                + upper * ca.vertcat(v[1:N], 0.0))

    @staticmethod
    def old_velocities(v_n, from_rest):
        return 0.0 * v_n if from_rest else v_n

    def vector(self, head, tail):
        return self.ca.vertcat(head, *tail)


_NUMPY = _NumpyOps()


class _Equations:
    """The discrete equations of one step, written once (module docstring, "Discrete
    problem"): the numpy evaluation of :class:`MovingGridStep` and the CasADi trace of
    :func:`_symbolic_residual` are these methods, over the namespace ``_xp`` (``_NumpyOps`` on
    floats, ``_CasadiOps`` on symbols). A subclass sets the step's numbers (or symbols):
    ``N, deta, p_face, _T, _eta_s, v_n, h_n, dt, G, g_perp, tan_phi_c, tan_phi_e, chi, D,
    wall, H, ell, h_arrest, U, from_rest, free_rate`` and ``_viscous = chi D g_perp^(1/2)``."""

    _xp = _NUMPY

    def _source(self, eta, h):
        """Source ``G - 2 (mu_w/W) g_perp h eta`` at depths ``eta`` (just ``G`` without walls:
        a scalar, which broadcasts, and saves the vector operations on the hot path)."""
        if self._xp.numeric and not self.wall:
            return self.G
        return self.G - 2.0 * self.wall * self.g_perp * h * eta

    def _coefficients(self, h):
        c = self._viscous / h ** 1.5  # chi D g_perp^(1/2) / h^(3/2)
        a = 0.0 if self.from_rest else (h - self.h_n) / (self.dt * h)
        return c, a

    def _system(self, h):
        """Tridiagonal (lower, diag, upper) and right-hand side of the momentum rows at ``h``.

        The bands are linear in ``k = dt c(h)/deta^2``, ``A = dt a(h)`` and 1, so they come out
        of one product ``(k, A, 1) @ T`` with the per-``N`` constant ``T`` of :func:`_grid`
        (the same numbers as assembling them term by term, in one vector operation instead of
        about twenty: a step evaluates this several times)."""
        N, dt, de = self.N, self.dt, self.deta
        c, a = self._coefficients(h)
        lower, diag, upper = self._xp.bands(dt * c / (de * de), dt * a, self._T, N)
        # the source at the nodes, with eta_0 -> deta/4 in the surface half cell
        rhs = (self._xp.old_velocities(self.v_n, self.from_rest)
               + dt * self._source(self._eta_s, h))
        return lower, diag, upper, rhs

    def basal_shear_rate(self, v, h_new):
        if self._xp.numeric and h_new <= 0.0:
            return 0.0
        de, last = self.deta, self.N - 1
        c, a = self._coefficients(h_new)
        vl = v[last]
        vln = 0.0 if self.from_rest else self.v_n[last]
        w = 1.0 - 0.25 * de
        bracket = self._source(w, h_new) - a * w * vl / de - (vl - vln) / (4.0 * self.dt)
        Fb = -self.p_face[last] * vl / de - 0.5 * de / c * bracket
        return -Fb / h_new

    def gamma_max(self, h_new):
        """(3.4), as :func:`lcp_basal.physics.gamma_max` (a test checks they agree)."""
        xp = self._xp
        return ((self.tan_phi_e - self.tan_phi_c) / (self.chi * self.D)
                * xp.sqrt(self.g_perp * xp.fmax(h_new, 0.0)))

    def _F(self, z):
        """``F(z)`` of the MCP view (module docstring, "MCP view and scaling")."""
        xp, N, U = self._xp, self.N, self.U
        if xp.numeric:
            z = np.asarray(z, dtype=float)
        v = U * z[0:N]
        rate = z[N] if self.free_rate else z[N] - z[N + 1]
        # no layer thinner than h_arrest
        h = xp.fmax(self.h_n + self.dt * U * rate, self.h_arrest)
        lower, diag, upper, rhs = self._system(h)
        rows = (xp.tridiagonal_product(lower, diag, upper, v) - rhs) / diag
        gb = self.basal_shear_rate(v, h)
        if self.free_rate:
            # sign so that the arrest bound (lb) pairs with gamma_b <= 0
            return xp.vector(rows / U, [-self.ell * gb / U])
        first = self.ell * (self.gamma_max(h) - gb) / U
        tail = [first, self.ell * gb / U]
        if self.H is not None:
            tail = [first + z[N + 2], tail[1], (self.H - h) / self.dt / U]
        return xp.vector(rows / U, tail)


class MovingGridStep(_Equations, ParametricMCP, ThicknessStep):
    """One backward-Euler step of the moving-grid formulation (see the module docstring).

    It is both a :class:`~lcp_basal.problems.ThicknessStep` (for the exact ``enumeration``
    solver) and a :class:`~lcp_basal.problems.ParametricMCP` whose ``F(z, p)`` CasADi can trace
    once per structure (``N``, bed kind, floor, start from rest) for ``casadi_newton``.

    Parameters
    ----------
    v_n : ndarray, shape (N,)
        Old velocities at nodes ``eta_0..eta_{N-1}`` [m/s].
    h_n : float
        Old thickness [m] (0: column at rest).
    dt : float
        Step [s].
    tan_theta, g_perp : float
        Inclination and normal gravity at the new time.
    tan_phi_c, tan_phi_e, chi, D : float
        Material and bed parameters.
    wall : float
        ``mu_w / W`` [1/m] (0 without walls).
    H : float or None
        Floor depth [m].
    h_scale, h_arrest : float
        A thickness scale used to start bracketing from rest, and the thickness below which the
        layer counts as arrested [m].
    """

    def __init__(self, v_n, h_n, dt, *, tan_theta, g_perp, tan_phi_c, tan_phi_e, chi, D, wall,
                 H, h_scale, h_arrest, kernels=None):
        self.v_n = np.asarray(v_n, dtype=float)
        self.N = self.v_n.size
        self.h_n = float(h_n)
        self.dt = float(dt)
        self.tan_theta, self.g_perp = tan_theta, g_perp
        self.tan_phi_c, self.tan_phi_e, self.chi, self.D = tan_phi_c, tan_phi_e, chi, D
        self.wall, self.H = wall, H
        self.fragile = tan_phi_e == tan_phi_c
        self.h_scale, self.h_arrest = h_scale, h_arrest
        self.from_rest = self.h_n == 0.0
        self.ell = max(self.h_n, h_scale)
        N = self.N
        self.deta = 1.0 / N
        self.eta, self.p_face, self._T, self._eta_s = _grid(N)
        self.G = g_perp * (tan_theta - tan_phi_c)
        self._viscous = chi * D * math.sqrt(g_perp)
        self.free_rate = self.fragile and H is None
        # velocity scale of this step: the MCP is posed in z = (velocities, rates)/U and F/U,
        # so residuals and solver tolerances are relative, whatever the scene
        if kernels is not None:
            vmax = kernels.absmax(self.v_n)
        else:
            vmax = max(float(self.v_n.max()), -float(self.v_n.min())) if N else 0.0
        U = max(vmax, abs(self.G) * self.dt, g_perp * (tan_phi_e - tan_phi_c) * self.dt)
        self.U = U if U > 0.0 and math.isfinite(U) else 1.0
        self._n_pairs = 1 if self.free_rate else (2 if H is None else 3)
        # the layer can thin to h_arrest and no further: the bound on thinning is the arrest
        # (at it, the basal shear rate may stay negative: the flow stops within the step)
        self._thin_max = max(self.h_n - h_arrest, 0.0) / (self.dt * self.U)
        self.structure = ("moving_grid", N, self.free_rate, H is not None, self.from_rest)
        self.F = self._F  # the numpy evaluation of the same equations (_Equations)
        self._x0 = None
        self.h_guess = None
        # the compiled kernels (formulations._moving_grid_kernel) or None (numpy reference);
        # the parameter vector and the run's workspace are attached on first use (bind)
        self.kernels = kernels
        self._P = None
        self._ws = None

    #: The MCP data a general solver reads (bounds, parameters, the traceable F(z, p)), built
    #: on first use: the exact route never reads them, and building them is most of the cost
    #: of posing a step.
    _MCP_DATA = frozenset({"lb", "ub", "p", "F_p", "jac_p", "jac", "scale"})
    #: the core's residuals need no dual (not a QP)
    residuals_need_dual = False

    def __getattr__(self, name):
        if name in MovingGridStep._MCP_DATA and "lb" not in self.__dict__:
            self._build_mcp()
            return getattr(self, name)
        raise AttributeError(name)

    def _build_mcp(self):
        """The MCP data a general solver reads: the bounds, the parameter vector ``p`` (the
        order of :class:`_SymbolicStep`) and the traceable ``F(z, p)``. They are valid by
        construction (finite numbers of the step, ``lb <= ub``), so they are set without
        :class:`~lcp_basal.problems.ParametricMCP`'s checks, which cost about ten gtsv floors
        a step at N = 200, more than the compiled one-call Newton iteration they feed."""
        N, H = self.N, self.H
        n = N + self._n_pairs
        lb = np.full(n, -np.inf)
        ub = np.full(n, np.inf)
        if self.free_rate:
            lb[N] = -self._thin_max
        else:
            lb[N:] = 0.0
            ub[N + 1] = self._thin_max
        p = np.empty(N + 13)
        p[:N] = self.v_n
        p[N:] = (self.h_n, self.dt, self.tan_theta, self.g_perp, self.tan_phi_c,
                 self.tan_phi_e, self.chi, self.D, self.wall, 0.0 if H is None else H,
                 self.ell, self.h_arrest, self.U)
        self._set_data(_symbolic_residual(self.structure), lb, ub, p, self.structure,
                       F_z=self._F)

    @property
    def F_jac_p(self):
        """``(F(z, p), F'(z, p))`` for CasADi symbols, the Jacobian stated from the equations
        (:func:`_symbolic_jacobian`): read by ``casadi_newton``'s one call, whose iteration
        then has a third fewer instructions than with AD of ``F``."""
        return _symbolic_jacobian(self.structure)

    @property
    def n(self) -> int:
        """Number of variables: ``N`` velocities and the rates' pairs."""
        return self.N + self._n_pairs

    # -- the compiled route (formulations._moving_grid_kernel) ------------------------------
    @property
    def compiled(self) -> bool:
        """True when this step carries the compiled kernels (``MovingGrid(kernel=...)``)."""
        return self.kernels is not None

    def bind(self, store: dict | None = None):
        """Attach the run's workspace (buffers of ``N``, kept in ``store``, the solver's
        session store; a private one without it) and the step's parameter vector for the
        compiled kernels; returns ``(kernels, P, K, v_n, sweep buffers)``."""
        ws = self._ws
        if ws is None:
            key = ("moving_grid.workspace", self.N)
            ws = None if store is None else store.get(key)
            if ws is None:
                ws = _kernel.Workspace(self.N)
                if store is not None:
                    store[key] = ws
            self._ws = ws
        if self._P is None:
            H = self.H
            self._P = np.array((
                self.N, self.deta, self.h_n, self.dt, self.G, self.g_perp, self.wall,
                self._viscous, (self.tan_phi_e - self.tan_phi_c) / (self.chi * self.D),
                math.nan if H is None else H, self.ell, self.h_arrest, self.U, self.h_scale,
                float(self.from_rest), float(self.free_rate), float(H is not None),
                -self._thin_max, self._thin_max))
        return self.kernels, self._P, _kernel_grid(self.N), self.v_n, ws.sweep

    def packed(self, h_new: float, swept: bool) -> np.ndarray:
        """:meth:`pack` of the momentum solution at ``h_new`` on the compiled route: one
        back-substitution of the last forward sweep (``swept``: the workspace holds the sweep
        at ``h_new``; otherwise it is swept first)."""
        k, P, K, vn, S = self.bind()
        if not swept:
            k.forward(P, K, vn, S, h_new)
        N, U = self.N, self.U
        z = np.empty(N + self._n_pairs)
        k.back(S, z, U)
        if self.free_rate:
            z[N] = (h_new - self.h_n) / self.dt / U
            return z
        z[N] = max(h_new - self.h_n, 0.0) / self.dt / U
        z[N + 1] = max(self.h_n - h_new, 0.0) / self.dt / U
        if self.H is not None:
            phi = 0.0
            if h_new >= self.H:
                gb = k.shear(P, K, vn, S[1, N - 1], h_new)
                phi = max(-self.ell * (self.gamma_max(h_new) - gb), 0.0)
            z[N + 2] = phi / U
        return z

    def residuals(self, z):
        """The core's residuals of ``z`` (:meth:`lcp_basal.problems.MCP.residuals`); on the
        compiled route one kernel computes the same numbers from the problem data."""
        if self.kernels is None:
            return super().residuals(z)
        if not (type(z) is np.ndarray and z.dtype == np.float64 and z.ndim == 1):
            z = np.asarray(z, dtype=float).reshape(-1)
        if z.size != self.N + self._n_pairs:
            from lcp_basal.errors import ProblemDataError
            raise ProblemDataError(f"a solution of this MCP has {self.n} entries, got {z.size}")
        if self._P is None:
            self.bind()
        out = self._ws.out
        self.kernels.residuals(self._P, _kernel_grid(self.N), self.v_n, z, out)
        return Residuals(*out.tolist())

    @property
    def x0(self):
        """Starting point for iterative solvers: the momentum solution at ``h_guess`` (built on
        first use, so that exact solvers, which never ask, pay nothing); on the compiled route
        by the compiled forward sweep and back-substitution (:meth:`packed`, the same vector
        to round-off: 1 floor at N = 200 where the numpy ``gtsv`` and packing take 5)."""
        if self._x0 is None and self.h_guess is not None:
            h = min(max(self.h_guess, self.h_arrest), math.inf if self.H is None else self.H)
            if self.kernels is not None:
                self._x0 = self.packed(h, swept=False)
            else:
                self._x0 = self.pack(self.solve_momentum(h), h)
        return self._x0

    @x0.setter
    def x0(self, value):
        self._x0 = value

    def restarts(self):
        """After a failure from ``x0``: the old thickness (``h = h_n``), then the arrest
        (``h = h_arrest``, the thinning rate at its bound), each with its momentum solution;
        from rest, the first-step guess ``h_guess`` times 4, 1/4 and 16 (never the arrest: a
        driven bed from rest cannot stop within its first step, module docstring).

        Near an arrest the thin-layer range is stiff and a Newton path from the extrapolated
        thickness can stall at a kink of the complementarity function. The step can then have
        two solutions, a detrainment to a thin layer and the arrest; the physical one is the
        root nearest ``h_n`` (as ``enumeration`` chooses), hence ``h_n`` first."""
        if self.from_rest:
            # from rest the only hint is the first-step guess, and a Newton path that starts
            # too thin can stall at the singular h = 0 (c(h) ~ h^-3/2): try it scaled
            if self.h_guess is None:
                return
            for factor in (4.0, 0.25, 16.0):
                h = min(self.h_guess * factor, math.inf if self.H is None else self.H)
                yield self.pack(self.solve_momentum(h), h)
            return
        for h in (self.h_n, self.h_arrest):
            yield self.pack(self.solve_momentum(h), h)

    n_velocities = property(lambda self: self.N)

    # -- the reduced maps (the equations themselves are in _Equations) ---------------------
    def solve_momentum(self, h_new: float) -> np.ndarray:
        lower, diag, upper, rhs = self._system(h_new)
        _, _, _, x, info = lapack.dgtsv(lower[1:], diag, upper[:-1], rhs)
        if info != 0:  # pragma: no cover - the matrix is an M-matrix for sane inputs
            raise np.linalg.LinAlgError(f"gtsv failed (info = {info}) at h = {h_new}")
        return x

    # -- the MCP view ------------------------------------------------------------------------
    def unpack(self, z):
        z = np.asarray(z, dtype=float)
        N, U = self.N, self.U
        v = U * z[:N]
        if self.free_rate:
            h = self.h_n + self.dt * U * z[N]
        else:
            h = self.h_n + self.dt * U * (z[N] - z[N + 1])
        return v, h

    def thickness_of(self, z) -> float:
        """The new thickness of an MCP vector ``z`` [m] (as :meth:`unpack`)."""
        N, U = self.N, self.U
        if self.free_rate:
            return self.h_n + self.dt * U * float(z[N])
        return self.h_n + self.dt * U * (float(z[N]) - float(z[N + 1]))

    def pack(self, v, h_new):
        U = self.U
        if self.free_rate:
            return np.concatenate((v, [(h_new - self.h_n) / self.dt])) / U
        e = max(h_new - self.h_n, 0.0) / self.dt
        d = max(self.h_n - h_new, 0.0) / self.dt
        extra = [e, d]
        if self.H is not None:
            phi = 0.0
            if h_new >= self.H:
                slack = self.ell * (self.gamma_max(h_new) - self.basal_shear_rate(v, h_new))
                phi = max(-slack, 0.0)
            extra.append(phi)
        return np.concatenate((v, extra)) / U

    def verdict_scales(self, z, Fz):
        """The physical scales of the core's verdict (:mod:`lcp_basal.problems.residuals`).

        ``F`` is posed with each momentum row divided by its diagonal (a conditioning choice
        that can reach 1e14 near h = 0 and would hide a velocity field 5 % off the momentum
        solution). The verdict undoes it: a momentum row is judged as its velocity error
        ``(A v - b)_i`` relative to the step's velocity scale ``U`` (the driving force times
        ``dt``, or the old velocity); a rate ``e, d`` as the thickness change it makes,
        ``dt e / ell_h`` with ``ell_h = max(h^n, h, h_scale)``; its shear-rate condition
        relative to ``Gamma = gamma_max(h)`` (a fragile bed: ``max(|u_0|/h, U/h)``); the floor pair as
        ``(H - h)/ell_h`` against ``f/Gamma``.
        """
        N, U = self.N, self.U
        z = np.asarray(z, dtype=float)
        v, h = self.unpack(z)
        h = max(h, self.h_arrest)
        _, diag, _, _ = self._system(h)
        sv = np.ones(z.size)
        sm = np.empty(z.size)
        sm[:N] = 1.0 / diag
        ell_h = max(self.h_n, h, self.h_scale)
        # the shear-rate conditions are judged against gamma_max (3.4) where the bed is
        # brittle: near threshold (S' -> 1) U/h is 1/(2.5 (S' - 1)) times gamma_max on a step
        # from rest, and a scale that large let a first step 30 % off pass; a fragile bed has
        # gamma_max = 0, and its condition gamma_b = 0 is judged against the layer's shear
        gm = self.gamma_max(h)
        gam = gm if gm > 0.0 else max(abs(float(v[0])) / h, U / h)
        rate_scale = ell_h / (self.dt * U)
        pair_scale = self.ell * gam / U
        sv[N:], sm[N:] = rate_scale, pair_scale
        if self.H is not None and not self.free_rate:
            sv[N + 2], sm[N + 2] = pair_scale, rate_scale
        return sv, sm

    def verdict_roundoff(self, z, Fz):
        """The momentum rows' round-off allowance: ``ROUNDOFF_ULPS`` ulps of each row's terms
        ``(|A||v| + |b|)_i`` (in the units of ``F``: divided by the diagonal and ``U``). At
        N = 1e5 the terms reach 4e9 U, and an exact solve leaves about one ulp of them; the
        shear-rate and floor conditions get none."""
        from lcp_basal.problems.residuals import ROUNDOFF_ULPS
        N = self.N
        v, h = self.unpack(np.asarray(z, dtype=float))
        h = max(h, self.h_arrest)
        lower, diag, upper, rhs = self._system(h)
        T = np.abs(diag * v) + np.abs(rhs)
        T[1:] += np.abs(lower[1:] * v[:-1])
        T[:-1] += np.abs(upper[:-1] * v[1:])
        a = np.zeros(np.size(z))
        a[:N] = ROUNDOFF_ULPS * np.finfo(float).eps * T / (diag * self.U)
        return a


@dataclass(frozen=True)
class MovingGrid(Formulation):
    """Moving grid in ``eta = y/h``, fully implicit in (u, e, d) (DESIGN.md section 3A).

    Parameters
    ----------
    cells : int
        Number of cells ``N`` across the flowing layer (the grid moves with ``h``).
    kernel : {"auto", "numba", "python"}
        Where a step's numbers are computed on the exact route (``enumeration``'s reduced maps
        and search, the core's residual check of the step, ``read``): compiled by numba
        (``"numba"``; refused with the install hint when numba is missing), in the numpy
        reference of this module (``"python"``), or compiled when numba is importable
        (``"auto"``). The two agree to round-off (``tests/test_moving_grid_kernel.py``); the
        compiled kernels are :mod:`lcp_basal_formulations._moving_grid_kernel`.
    chunked : bool
        On the compiled route with ``enumeration`` and fixed steps, let the time loop take
        runs of consecutive steps in one compiled call (:meth:`fixed_chunks`; the same numbers
        to the bit, ``tests/test_chunks.py``); ``False`` takes every step through ``pose``,
        the solver and ``read``.
    """

    name = "moving_grid"
    poses = (MovingGridStep,)
    default_solver = "enumeration"
    cells: int = 200
    kernel: str = "auto"
    chunked: bool = True

    def __post_init__(self):
        if isinstance(self.cells, bool) or not isinstance(self.cells, (int, np.integer)) \
                or self.cells < 4:
            raise ValueError(f"moving_grid cells = {self.cells!r} must be an integer >= 4")
        if self.kernel not in ("auto", "numba", "python"):
            raise SettingError(f"moving_grid kernel = {self.kernel!r}; choose 'auto' (numba "
                               "when it is installed), 'numba' or 'python' (the numpy "
                               "reference)")
        if not isinstance(self.chunked, (bool, np.bool_)):
            raise SettingError(f"moving_grid chunked = {self.chunked!r} must be True or False")

    def _kernels(self):
        """The compiled kernels for this run's steps, or None (the numpy reference)."""
        try:
            return _kernel.get(self.kernel)
        except ImportError as exc:
            raise SolverUnavailable(f"moving_grid(kernel='numba') cannot run: {exc}; pip "
                                    "install lcp_basal[numba] (or pass kernel='auto', which "
                                    "runs the numpy reference without it)") from exc

    # -- helpers ---------------------------------------------------------------------------
    @property
    def eta(self) -> np.ndarray:
        """Node coordinates ``eta_0..eta_N`` [-] (read-only)."""
        return _nodes(self.cells)

    @staticmethod
    def _driven(scene, t) -> bool:
        """True when a bed at rest starts to move at time ``t`` (tan theta above threshold)."""
        return scene.tan_theta(t) > scene.tan_phi_e

    def _make_state(self, t, h, v, e, d, mode, gamma_b) -> State:
        # (the compiled route builds its state in _read_compiled, in one kernel pass)
        eta = self.eta
        u = np.concatenate((v, [0.0])) if h > 0.0 else np.zeros(self.cells + 1)
        if h > 0.0:
            shear = -np.diff(u) / (h / self.cells)
            gmax = max(float(shear.max()), gamma_b)
            q = h * float(np.sum(0.5 * (u[1:] + u[:-1])) / self.cells)
        else:
            gmax, q, gamma_b = 0.0, 0.0, 0.0
        return State(t=t, h=h, y=eta * h, u=u, e=e, d=d, mode=mode,
                     surface_velocity=float(u[0]), discharge=q,
                     basal_shear_rate=float(gamma_b), max_shear_rate=gmax, data=None)

    # -- the seam ----------------------------------------------------------------------------
    def initial_state(self, scene) -> State:
        from lcp_basal.analytic.stationary import stationary_profile
        ini = scene.initial
        eta = self.eta
        if ini.state == "rest":
            return self._make_state(0.0, 0.0, np.zeros(self.cells), 0.0, 0.0, "rest", 0.0)
        if ini.state == "steady":
            h = scene.steady_initial_thickness()
            theta0 = math.radians(ini.theta_deg)
            gp = float(physics.g_perp(theta0, scene.g))
            chi, D = scene.grains.chi, scene.grains.D
            Gam = float(physics.steady_wall_shear_scale(h, gp, chi, D, scene.W, scene.mu_w))
            gb = float(physics.steady_basal_shear_rate(h, math.tan(theta0), gp, scene.tan_phi_c,
                                                       chi, D, scene.W, scene.mu_w))
            u = stationary_profile(eta, h, Gam, gb)
            mode = "floor" if scene.H is not None and h >= scene.H else "bypass"
            return self._make_state(0.0, h, u[:-1], 0.0, 0.0, mode, gb)
        y, u0 = np.asarray(ini.y), np.asarray(ini.u)
        h = float(y[-1])
        u = np.interp(eta * h, y, u0)
        # second-order one-sided estimate of the basal shear rate of the given profile
        de = 1.0 / self.cells
        gb = (3 * u[-1] - 4 * u[-2] + u[-3]) / (2 * de * h)
        return self._make_state(0.0, h, u[:-1], 0.0, 0.0, "bypass", max(gb, 0.0))

    def pose(self, scene, state: State, t_new: float, dt: float):
        # The inclination is sampled at the middle of the step: the time loop lands on every
        # change of the protocol, so this is the exact mean of a step change and second order on
        # a ramp, and a change at t_k acts on the steps after t_k, not on the one ending there.
        t_mid = t_new - 0.5 * dt
        if state.h == 0.0 and not self._driven(scene, t_mid):
            return None
        v_n = state.u[:-1]
        h_guess = self._thickness_guess(scene, state, t_mid, dt)
        # a layer thinner than a thousandth of the smallest length of the step (D, the viscous
        # length chi D, the old thickness or, from rest, the first step's) has stopped
        h_arrest = 1e-3 * min(scene.grains.D, scene.grains.chi * scene.grains.D,
                              h_guess if state.h == 0.0 else state.h)
        step = MovingGridStep(
            v_n, state.h, dt, tan_theta=scene.tan_theta(t_mid), g_perp=scene.g_perp(t_mid),
            tan_phi_c=scene.tan_phi_c, tan_phi_e=scene.tan_phi_e, chi=scene.grains.chi,
            D=scene.grains.D, wall=scene.wall_coefficient, H=scene.H,
            h_scale=min(scene.grains.D, scene.H or math.inf), h_arrest=h_arrest,
            kernels=self._kernels())
        step.h_guess = h_guess
        return step

    @staticmethod
    def _thickness_guess(scene, state: State, t: float, dt: float) -> float:
        """A starting thickness for iterative solvers [m]: the last rate extrapolated, or from
        rest the fragile jump min(h_c/2, H) / the brittle bed's first backward-Euler step
        (:func:`first_step_thickness`, exact without walls as N -> inf)."""
        if state.h > 0.0:
            # the last rate, extrapolated but by at most a quarter of h (the rate of a jump
            # from rest says nothing about the next step)
            change = dt * (state.e - state.d)
            return state.h + max(min(change, 0.25 * state.h), -0.25 * state.h)
        tt, gp = scene.tan_theta(t), scene.g_perp(t)
        if scene.bed.fragile:
            return physics.fragile_jump(tt, scene.tan_phi_c, scene.W, scene.mu_w, scene.H)
        h = first_step_thickness(tt, gp, scene.tan_phi_c, scene.tan_phi_e, scene.grains.chi,
                                 scene.grains.D, dt)
        return min(h, scene.h_e(t), math.inf if scene.H is None else scene.H)

    def read(self, scene, state: State, problem: MovingGridStep, solution, t_new: float) -> State:
        if problem.kernels is not None:
            return self._read_compiled(problem, solution, t_new)
        v, h = problem.unpack(solution.z)
        mode = solution.info.get("mode")
        tol = solution.tol if solution.tol is not None else 0.0
        # a solver that decides the mode exactly (enumeration reports it) keeps its h; an
        # iterative one has its sub-tol changes snapped (see settle)
        h = settle(problem, h, tol, resolved=0.0 if mode is not None else None)
        if h == 0.0:
            v = np.zeros_like(v)
        if mode is None or mode in ("entrain", "detrain"):
            # the label follows from the verdict's tolerance: a change of h the verdict cannot
            # tell from none is a bypass, whatever the solver called it
            mode = _classify(problem, v, h, tol)
        if h == 0.0:
            mode = "rest"
        e = max(h - problem.h_n, 0.0) / problem.dt
        d = max(problem.h_n - h, 0.0) / problem.dt
        gb = problem.basal_shear_rate(v, h) if h > 0.0 else 0.0
        return self._make_state(t_new, h, v, e, d, mode, gb)

    def _read_compiled(self, problem: MovingGridStep, solution, t_new: float) -> State:
        """:meth:`read` on the compiled route: the same decisions, and the profile, its
        basal and largest shear rates and its discharge in one compiled pass."""
        z = solution.z
        h = problem.thickness_of(z)
        mode = solution.info.get("mode")
        tol = solution.tol if solution.tol is not None else 0.0
        h = settle(problem, h, tol, resolved=0.0 if mode is not None else None)
        if mode is None or mode in ("entrain", "detrain"):
            mode = _classify(problem, None, h, tol)
        if h == 0.0:
            e, d = 0.0, problem.h_n / problem.dt
            return self._make_state(t_new, 0.0, None, e, d, "rest", 0.0)
        e = max(h - problem.h_n, 0.0) / problem.dt
        d = max(problem.h_n - h, 0.0) / problem.dt
        k, P, K, vn, _ = problem.bind()
        N = self.cells
        u = np.empty(N + 1)
        y = np.empty(N + 1)
        gb, smax, q = k.profile(P, K, vn, z, h, _nodes(N), u, y)
        return State(t=t_new, h=h, y=y, u=u, e=e, d=d, mode=mode,
                     surface_velocity=float(u[0]), discharge=q, basal_shear_rate=float(gb),
                     max_shear_rate=max(smax, gb), data=None)

    def warm_start(self, state: State, previous: State) -> dict | None:
        if previous.h > 0.0 and state.h > 0.0:
            return {"rel_change": abs(state.h - previous.h) / previous.h}
        return None

    def fixed_chunks(self, scene, solver, session):
        """A runner of consecutive fixed steps in one compiled call for the time loop
        (:class:`lcp_basal.stepping.FixedSteps`; see :class:`_Chunks`, and for
        ``casadi_newton`` with ``one_call`` :class:`._moving_grid_newton.NewtonChunks`), or
        None where the steps must go one by one: the numpy reference (``kernel="python"``),
        ``chunked = False``, a solver other than ``enumeration`` itself with its prediction
        or ``casadi_newton`` itself with its one call, or a
        subclass that changes how a step is posed, read or hinted (its methods must see every
        step)."""
        from lcp_basal.solvers.casadi_newton import CasadiNewton
        from lcp_basal.solvers.enumeration import Enumeration
        own = all(getattr(type(self), m) is getattr(MovingGrid, m)
                  for m in ("pose", "read", "advance", "warm_start", "_read_compiled",
                            "_thickness_guess"))
        if not (self.chunked and own):
            return None
        # casadi_newton's one call per step (with the settings under which _solve takes it
        # first): the steps in one compiled call too (formulations._moving_grid_newton)
        newton = (type(solver) is CasadiNewton and solver.one_call != "off"
                  and solver.merit == "fb" and solver.jacobian in ("auto", "casadi"))
        if not (newton or (type(solver) is Enumeration and solver.predict)):
            return None
        kernels = self._kernels()
        if kernels is None:
            return None
        if newton:
            from . import _moving_grid_newton
            ns = _moving_grid_newton.get()
            return None if ns is None else _moving_grid_newton.NewtonChunks(
                self, scene, solver, session, ns)
        return _Chunks(self, scene, solver, kernels)

    # -- adaptive steps (lcp_basal.stepping) -------------------------------------------------
    def extrapolate(self, scene, start: State, fine: State, coarse: State) -> State | None:
        """The Richardson combination ``2 fine - coarse`` of two backward-Euler solutions of
        the same step (two half steps and one whole), node by node in ``eta``: ``h``, the
        velocities ``v_i`` and the basal shear rate (a linear function of them and ``h``).

        Both solutions are in the same mode (the time loop checks), so the combination keeps
        the mode's equalities exactly: a bypass keeps ``h^n``, the floor ``H``, detrainment
        ``gamma_b = 0``. None (no extrapolation) when the combined layer would leave ``(0, H]``.
        """
        h = 2.0 * fine.h - coarse.h
        if fine.mode == "bypass":
            h = start.h
        elif fine.mode == "floor":
            h = scene.H
        if not h > 0.0 or (scene.H is not None and h > scene.H) or fine.mode == "rest":
            return None
        v = 2.0 * fine.u[:-1] - coarse.u[:-1]
        gb = 2.0 * fine.basal_shear_rate - coarse.basal_shear_rate
        if fine.mode == "detrain":
            gb = 0.0
        dt = fine.t - start.t
        e = max(h - start.h, 0.0) / dt
        d = max(start.h - h, 0.0) / dt
        return self._make_state(fine.t, h, v, e, d, fine.mode, gb)

    def arrested_state(self, scene, state: State, t: float) -> State:
        """The column at rest at ``t``: ``h = 0``, ``u = 0``, the layer detrained over the step
        (what :meth:`read` returns for a step that ends on the arrest bound)."""
        dt = t - state.t
        return self._make_state(t, 0.0, np.zeros(self.cells), 0.0, state.h / dt, "rest", 0.0)

    def start_exponent(self, scene, state: State, t: float) -> float | None:
        """How the first step from rest departs from its limit, ``~ dt^alpha``: ``alpha = 2/3``
        for a brittle bed (``h ~ t^(2/3)``, (5.18)), ``1/2`` for a fragile one (the jump to
        ``min(h_c/2, H)``, then a diffusive ``t^(1/2)`` departure)."""
        return 0.5 if scene.bed.fragile else 2.0 / 3.0

    def start_mode(self, scene, state: State, t: float) -> str | None:
        """The mode just after a start from rest at ``t``: ``entrain`` (a brittle bed grows from
        ``h = 0``; a fragile one jumps to ``h_c/2``), or ``floor`` for a fragile jump that
        reaches the floor (``h_c/2 >= H``). A first step that ends in another mode has a
        switch inside it."""
        if scene.bed.fragile and scene.H is not None:
            jump = physics.fragile_jump(scene.tan_theta(t), scene.tan_phi_c, scene.W,
                                        scene.mu_w, scene.H)
            if jump >= scene.H:
                return "floor"
        return "entrain"

    def switching_function(self, scene, before: State, after: State) -> float | None:
        """A continuous function of a step's outcome, > 0 while the step stays in
        ``before.mode`` and <= 0 past the switch, for the time loop to locate the switch.

        Each term pairs a quantity that is positive in the old mode with the multiplier that
        takes over past the switch, both as rates [1/s] relative to ``Gamma = gamma_max(h)``
        (a fragile bed: the layer's ``u_0/h``): the start of detrainment ``gamma_b - d/h``,
        of entrainment ``(gamma_max - gamma_b) - e/h``, its end ``e/h - (gamma_max -
        gamma_b)``, the end of detrainment ``d/h - gamma_b``, floor contact ``(H - h)
        Gamma/h - (gamma_b - gamma_max)`` (on the floor ``gamma_b`` exceeds ``gamma_max``),
        the arrest ``u_0/(Gamma h)`` (the surface velocity falls linearly to 0 there, section
        5.3, where ``h`` vanishes as a power). The smallest term is returned.
        """
        mode = before.mode
        if mode == "rest":
            return None
        if after.mode == "rest" or after.h <= 0.0:
            return -1.0
        h = after.h
        t_mid = 0.5 * (before.t + after.t)
        fragile = scene.bed.fragile
        gmax = 0.0 if fragile else float(scene.gamma_max(h, t_mid))
        gb = after.basal_shear_rate
        ref = gmax if gmax > 0.0 else max(abs(after.surface_velocity) / h, 1e-300)
        e, d = after.e / h, after.d / h
        terms = []
        floor = scene.H is not None
        if mode == "bypass":
            terms.append(gb - d)
            if not fragile:
                terms.append(gmax - gb - e)
        elif mode == "entrain":
            if fragile:
                terms.append(e - d)
            else:
                terms.append(e - (gmax - gb))
                terms.append(gb - d)
            if floor:
                terms.append((scene.H - h) * ref / h - max(gb - gmax, 0.0))
        elif mode == "floor":
            terms.append(gb - d)
        elif mode == "detrain":
            terms.append(d - e if fragile else d - gb)
            terms.append(after.surface_velocity / h)
        else:  # a mode this formulation does not know: no function
            return None
        return min(terms) / ref


def step_forcing(scene, times, j0: int, j1: int):
    """``tan(theta)`` and ``g_perp`` [m s-2] of the steps to ``times[j0]``, ...,
    ``times[j1 - 1]``, each at its step's middle as :meth:`MovingGrid.pose` samples them (for
    the chunk runners of a protocol that varies in time)."""
    t = times[j0 - 1:j1]
    mids = (t[1:] - 0.5 * (t[1:] - t[:-1])).tolist()
    return (np.array([scene.tan_theta(x) for x in mids]),
            np.array([scene.g_perp(x) for x in mids]))


class _Chunks:
    """Consecutive fixed steps of one run in one compiled call (:func:`_moving_grid_kernel.chunk`:
    pose, ``enumeration``'s compiled search, the core's residual check with the function the
    verdict calls on this route, read), for the time loop, which decides every chunk and
    judges every step of it (:class:`lcp_basal.stepping.FixedSteps`). Holds the run's buffers
    (one runner per run, made by :meth:`MovingGrid.fixed_chunks`).

    The numbers are the compiled per-step route's to the bit. Timing: the steps of a chunk are
    not timed one by one; every step that solved records the wall time of the whole chunk
    (its pose, search, residual check and read, and the chunk's own set-up) divided by the
    number of those steps as its ``solve_time``, and ``setup_time = 0``.
    """

    #: the kernel's mode and status codes by name
    MODES = ("?", "bypass", "floor", "entrain", "detrain", "rest")
    STATUSES = ("?", "?", "solved", "none")
    REASONS = ("done", "start from rest", "undecided", "not finite")

    def __init__(self, form, scene, solver, kernels):
        from lcp_basal.solvers.enumeration import _ROUNDOFF
        N = form.cells
        self.cells, self.k, self.scene = N, kernels, scene
        H = scene.H
        # MovingGrid.pose's numbers of the scene (kernel.BATCH_CONSTANTS)
        self.C = np.array((scene.tan_phi_c, scene.tan_phi_e, scene.grains.chi, scene.grains.D,
                           scene.wall_coefficient, math.nan if H is None else H,
                           min(scene.grains.D, H or math.inf)))
        self.settings = (solver.rtol, solver.max_secant, _ROUNDOFF, solver.mode_tol,
                         solver.tol)
        # a constant inclination is evaluated once (the same call, the same number)
        self.constant = len(scene.protocol.schedule) == 1
        if self.constant:
            self.tts = np.array((scene.tan_theta(0.0),))
            self.gps = np.array((scene.g_perp(0.0),))
        self.Kg, self.eta = _kernel_grid(N), _nodes(N)
        self.ua, self.ub = np.empty(N + 1), np.empty(N + 1)
        self.ya, self.yb = np.empty(N + 1), np.empty(N + 1)
        self.P, self.S = np.zeros(_kernel.NP), np.empty((3, N))
        self.z, self.out = np.empty(N + 3), np.empty(5)
        self.st, self.hint = np.empty(len(_kernel.CHUNK_STATE)), np.zeros(2)

    def take(self, state: State, times, j0: int, j1: int):
        """The steps to ``times[j0]``, ..., ``times[j1 - 1]`` from ``state`` (at
        ``times[j0 - 1]``), up to the first the kernel cannot take: a
        :class:`lcp_basal.stepping.StepBlock`, unjudged."""
        from lcp_basal.stepping import StepBlock
        t0 = time.perf_counter()
        scene, n = self.scene, j1 - j0
        if self.constant:
            tts, gps = self.tts, self.gps
        else:   # at each step's middle, as MovingGrid.pose samples it
            tts, gps = step_forcing(scene, times, j0, j1)
        st = self.st
        st[:] = (state.h, state.e, state.d, state.surface_velocity, state.discharge,
                 state.basal_shear_rate, state.max_shear_rate)
        self.ua[:] = state.u
        self.ya[:] = state.y
        rows = np.empty((n, 12))
        ints = np.empty((n, 2), dtype=np.int64)
        modes, stats = np.empty(n, dtype=np.int8), np.empty(n, dtype=np.int8)
        hint = self.hint
        hint[:] = 0.0
        rtol, max_secant, roundoff, mode_tol, tol = self.settings
        m, reason, swapped = self.k.chunk(
            self.C, tts, gps, times, j0, j1, st, self.ua, self.ya, self.ub, self.yb, self.Kg,
            self.eta, self.P, self.S, self.z, self.out, rtol, max_secant, roundoff, mode_tol,
            tol, rows, ints, modes, stats, hint)
        rows, ints, modes, stats = rows[:m], ints[:m], modes[:m], stats[:m]
        state_after, solved_any = None, False
        if m:
            u, y = (self.ub, self.yb) if swapped else (self.ua, self.ya)
            state_after = State(t=float(times[j0 + m - 1]), h=float(st[0]), y=y.copy(),
                                u=u.copy(), e=float(st[1]), d=float(st[2]),
                                mode=self.MODES[modes[m - 1]],
                                surface_velocity=float(st[3]), discharge=float(st[4]),
                                basal_shear_rate=float(st[5]), max_shear_rate=float(st[6]),
                                data=None)
            solved = ints[:, 1] > 0
            n_solved = int(np.count_nonzero(solved))
            solved_any = n_solved > 0
            if solved_any:   # the chunk's time, spread evenly over its solved steps
                rows[solved, 11] = (time.perf_counter() - t0) / n_solved
        warm = {"rel_change": float(hint[1])} if hint[0] else None
        return StepBlock(rows, ints, modes, self.MODES, stats, self.STATUSES, state_after,
                         warm, solved_any, self.REASONS[reason])


def first_step_thickness(tan_theta, g_perp, tan_phi_c, tan_phi_e, chi, D, dt) -> float:
    r"""The thickness [m] one backward-Euler step of ``dt`` from rest gives a brittle bed, exactly
    for the continuous column without walls or floor (the limit ``N -> inf`` of the step).

    From rest the step is Eulerian (module docstring): ``v - dt chi D g^(1/2) (y^(1/2) v_y)_y =
    dt G`` on ``0 < y < h``, ``v(h) = 0``, with ``-v_y(h) = gamma_max(h)``. In units of the
    viscous length ``ell = (dt chi D g^(1/2))^(2/3)`` and ``dt G`` the profile is ``f = 1 -
    g(Y)/g(H)``, ``g = Y^(1/4) I_{-1/3}(4/3 Y^(3/4))``, and the basal condition reads

    .. math:: S' = \tfrac34\,\kappa\,I_{-1/3}(\kappa)/I_{2/3}(\kappa),\qquad
              \kappa = \tfrac43 H^{3/4},\qquad h = \ell H,

    with ``S' = (tan theta - tan phi_c)/(tan phi_e - tan phi_c)``. As ``S' -> 1``, ``H^(3/2) =
    2.5 (S' - 1)/S'`` (the series ``-f'(H)/H^(1/2) = 1 - 0.4 x + 0.2 x^2 - ...``, ``x =
    H^(3/2)``): the first step is ``(5/3)^(2/3) = 1.41`` times the similarity thickness (5.18)
    at ``dt`` (:class:`lcp_basal.analytic.SimilaritySolution`), and far more for ``S' >> 1``
    (``H -> S'^(4/3)``). Newton needs this start: near ``S' = 1`` the step's residual depends on
    ``h`` only through ``S' - 1``, and from the similarity thickness it stalls.
    """
    from scipy import optimize, special
    excess = (tan_theta - tan_phi_e) / (tan_phi_e - tan_phi_c)  # S' - 1 > 0
    ell = (dt * chi * D * math.sqrt(g_perp)) ** (2.0 / 3.0)
    if excess < 1e-4:
        # 0.4 x - 0.2 x^2 = (S' - 1)/S' (error O(x^3) ~ 1e-11 relative here)
        eps = excess / (1.0 + excess)
        x = 5.0 * eps / (1.0 + math.sqrt(1.0 - 5.0 * eps))
        return ell * x ** (2.0 / 3.0)
    target = 1.0 + excess
    if target > 1e6:
        # large S': I_{-1/3}(k)/I_{2/3}(k) = 1 + 1/(6k) + O(k^-2), so S' = 3k/4 + 1/8 + O(1/k)
        # (scipy's ive is NaN beyond k ~ 1e9; the root here is exact to ~1e-13 relative)
        k = (target - 0.125) / 0.75
        return ell * (0.75 * k) ** (4.0 / 3.0)

    def mismatch(k):
        return 0.75 * k * special.ive(-1.0 / 3.0, k) / special.ive(2.0 / 3.0, k) - target

    k = optimize.brentq(mismatch, 1e-9, 2.0 * target + 10.0, xtol=1e-300, rtol=1e-13)
    return ell * (0.75 * k) ** (4.0 / 3.0)


def _snap(tol: float) -> float:
    """Relative thickness change below which a step cannot be told from none: the verdict
    tolerance (the verdict judges a rate by the thickness change ``dt e / ell_h`` it makes),
    and never below round-off."""
    return max(tol, 1e-12)


def settle(problem: MovingGridStep, h: float, tol: float = 0.0,
           resolved: float | None = None) -> float:
    """The new thickness with what the verdict cannot resolve settled.

    ``tol`` is the verdict tolerance of the solution (:attr:`Solution.tol`): a layer within
    ``tol`` (relative to ``ell_h = max(h^n, h, h_scale)``) of the floor stays exactly on it (the
    floor is absorbing: snapping there accumulates nothing), and a layer on the arrest bound
    ``h_arrest`` has stopped (``h = 0``). A change of ``h`` within ``tol`` of none is a bypass
    (``h^n`` exactly, ``e = d = 0``): an iterative solver's answer is only that accurate, and
    its sub-tol rates would otherwise add up over a steady run (casadi_newton drifted 9e-5 off
    ``h_e`` in 1e5 steps). ``resolved`` (default ``tol``) is the relative change the answer
    does resolve, when the caller knows it is finer: 0 for an exact solution (one whose solver
    decided the mode exactly, as enumeration does), so that only round-off (1e-12 ``ell_h``)
    is removed, or the answer's own verdict residual (moving_grid_linear's polished QP
    answers): snapping true sub-tol changes would freeze an approach to a steady state
    ``tol tau/dt`` short of it. The floor and the label follow from ``tol`` either way
    (:func:`_classify`), so a solver converging only to ``tol`` cannot make a bypass plateau
    look like detrainment.
    """
    ell_h = max(problem.h_n, h, problem.h_scale)
    if problem.H is not None and abs(h - problem.H) <= _snap(tol) * ell_h:
        h = problem.H
    if abs(h - problem.h_n) <= _snap(tol if resolved is None else resolved) * ell_h:
        h = problem.h_n
    if h <= problem.h_arrest * (1.0 + 1e-6):
        h = 0.0
    return h


def _classify(problem: MovingGridStep, v, h, tol: float = 0.0) -> str:
    """Mode of a step from its outcome (for solvers that do not report one), with the
    verdict's tolerance (see :func:`settle`)."""
    if h <= 0.0:
        return "rest"
    scale = _snap(tol) * max(problem.h_n, h, problem.h_scale)
    if problem.H is not None and h >= problem.H - scale:
        return "floor"
    dh = h - problem.h_n
    if dh > scale:
        return "entrain"
    if dh < -scale:
        return "detrain"
    return "bypass"


class _SymbolicStep(_Equations):
    """The step's numbers as CasADi symbols: ``v_n = p[:N]``, then ``h_n, dt, tan_theta,
    g_perp, tan_phi_c, tan_phi_e, chi, D, wall, H, ell, h_arrest, U`` (the order of
    :class:`MovingGridStep`'s ``p``)."""

    def __init__(self, structure, p):
        _, N, free_rate, has_floor, from_rest = structure
        self._xp = _CasadiOps()
        self.N, self.deta = N, 1.0 / N
        _, self.p_face, self._T, self._eta_s = _grid(N)
        self.free_rate, self.from_rest = free_rate, from_rest
        self.v_n = p[0:N]
        (self.h_n, self.dt, tan_theta, self.g_perp, self.tan_phi_c, self.tan_phi_e, self.chi,
         self.D, self.wall, H, self.ell, self.h_arrest, self.U) = (p[N + i] for i in range(13))
        self.H = H if has_floor else None
        self.G = self.g_perp * (tan_theta - self.tan_phi_c)
        self._viscous = self.chi * self.D * self._xp.sqrt(self.g_perp)
        self._seen = None

    def _system(self, h):
        # the momentum rows' bands as _F built them, kept for _jacobian (the same SX nodes,
        # so the generated code computes them once)
        out = super()._system(h)
        self._seen = (h,) + out
        return out

    def _jacobian(self, z, Fz):
        """``F'(z)`` stated from the equations, given ``Fz = self._F(z)`` traced on this
        object (its bands and ``h`` are reused).

        At fixed ``h`` the momentum rows ``F_i = (A(h) v - b(h))_i / (diag_i U)`` are linear
        in ``v = U z_v``: ``dF_i/dz_j = A_ij / diag_i`` (1 on the diagonal). ``h`` enters only
        through the rate ``e - d`` (or ``s``), so the two rate columns are one column
        ``dF_i/dh = ((A'v - b')_i / U - F_i diag'_i) / diag_i`` times ``dh/dz_N`` and
        ``dh/dz_{N+1}``, with the bands' ``A' = k' T_k + A'_g T_A`` (``k = dt c/deta^2 ~
        h^-3/2``: ``k' = -3k/(2h)``; the stretch ``dt a = 1 - h^n/h``: ``h^n/h^2``, 0 from
        rest) and ``b' = -2 dt (mu_w/W) g_perp eta_s``. CasADi's AD of the whole ``F`` made
        each rate column a forward sweep through every row (10 500 of the one-call
        iteration's 26 000 instructions at N = 200). The few shear-rate and floor rows, and
        ``dh/dz`` (its ``fmax`` at ``h_arrest``, CasADi's rule at a tie included), are
        differentiated by CasADi."""
        ca = self._xp.ca
        N, U, dt, de = self.N, self.U, self.dt, self.deta
        h, lower, diag, upper, _ = self._seen
        n = Fz.shape[0]
        c, _ = self._coefficients(h)
        k = dt * c / (de * de)
        kp = -1.5 * k / h
        # the band products with z (F is linear in v = U z): with w_i = z_i - z_{i+1} (z_N =
        # 0) and q_i = p_{i+1/2} w_i, the k-part of row i is q_i - q_{i-1} (p_{i-1/2} =
        # p_{(i-1)+1/2}; the surface half cell 2 q_0), the stretch part eta_i/(2 deta)
        # (w_{i-1} + w_i) (the surface 0.25 w_0)
        pw, E = self.p_face, self._T.reshape(3, 3, N)[1, 0]
        zv = [z[i] for i in range(N)] + [0.0]
        w = [zv[i] - zv[i + 1] for i in range(N)]
        q = [pw[i] * w[i] for i in range(N)]
        Pk = [2.0 * q[0]] + [q[i] - q[i - 1] for i in range(1, N)]
        dd = [kp * (2.0 * pw[0])] + [kp * (pw[i - 1] + pw[i]) for i in range(1, N)]
        if self.from_rest:
            num = [kp * Pk[i] for i in range(N)]
        else:
            Ap = self.h_n / (h * h)
            PA = [0.25 * w[0]] + [E[i] * (w[i - 1] + w[i]) for i in range(1, N)]
            num = [kp * Pk[i] + Ap * PA[i] for i in range(N)]
            dd[0] = dd[0] + 0.25 * Ap
        # b' = -2 dt (mu_w/W) g_perp eta_s, in units of U
        cb = (2.0 * dt * self.wall * self.g_perp) / U
        es = self._eta_s
        # dF_i/dh, and the rate columns: dh/dz_N s times it, dh/dz_{N+1} = -dh/dz_N
        hz = ca.jacobian(h, z)
        s_e = hz[0, N]
        rows, cols, vals = [], [], []
        for i in range(N):
            dFdh = ((num[i] + cb * es[i]) - Fz[i] * dd[i]) / diag[i]
            if i > 0:
                rows.append(i), cols.append(i - 1), vals.append(lower[i] / diag[i])
            rows.append(i), cols.append(i), vals.append(ca.SX(1.0))
            if i < N - 1:
                rows.append(i), cols.append(i + 1), vals.append(upper[i] / diag[i])
            ce = dFdh * s_e
            rows.append(i), cols.append(N), vals.append(ce)
            if not self.free_rate:
                rows.append(i), cols.append(N + 1), vals.append(-ce)
        tail = ca.jacobian(Fz[N:], z)
        tr, tc = tail.sparsity().get_triplet()
        for r, qq in zip(tr, tc):
            rows.append(N + r), cols.append(qq), vals.append(tail[r, qq])
        return ca.SX.triplet(rows, cols, ca.vertcat(*vals), n, n)


@functools.lru_cache(maxsize=None)
def _symbolic_residual(structure):
    """``F(z, p)`` of :class:`MovingGridStep` for CasADi symbols (one function per structure):
    the methods of :class:`_Equations` that :meth:`MovingGridStep._F` evaluates in numpy, over
    CasADi operations, so that ``casadi_newton`` traces and differentiates the same equations
    (``tests/test_newton_moving_grid.py`` checks both at random states of every structure)."""

    def F(z, p):
        return _SymbolicStep(structure, p)._F(z)

    F.__qualname__ = f"moving_grid_residual{structure[1:]}"
    return F


@functools.lru_cache(maxsize=None)
def _symbolic_jacobian(structure):
    """``(F(z, p), F'(z, p))`` of :class:`MovingGridStep` for CasADi symbols, ``F`` as
    :func:`_symbolic_residual` traces it and ``F'`` stated (:meth:`_SymbolicStep._jacobian`;
    ``tests/test_casadi_onecall.py`` checks it against CasADi's AD of ``F`` at random states
    of every structure)."""

    def FJ(z, p):
        step = _SymbolicStep(structure, p)
        Fz = step._F(z)
        return Fz, step._jacobian(z, Fz)

    FJ.__qualname__ = f"moving_grid_jacobian{structure[1:]}"
    return FJ
