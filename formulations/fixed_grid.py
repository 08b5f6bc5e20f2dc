r"""Fixed (Eulerian) staggered grid, one convex viscoplastic QP per step -- DESIGN.md section 3B.

Grid
----
Nodes ``y_i = i dy``, ``i = 0..M`` (velocities ``u_i``), faces ``y_{i+1/2}`` between nodes ``i``
and ``i + 1`` (velocity jumps ``x_{i+1/2} = u_i - u_{i+1}``, shear rates ``x/dy``). Node ``M`` is
held at zero: the rigid floor ``H = M dy``, or, over a bottomless bed, the bottom of a grid whose
depth is chosen from the scene and doubled (same ``dy``, new nodes at rest) whenever the front
comes within ``max(8, M/8)`` cells of it. Node ``0`` owns the surface half cell ``[0, dy/2]``:
weights ``w_0 = dy/2``, ``w_i = dy``. Per face ``sigma = g_perp y_{i+1/2}`` (normal stress per unit
density) and ``nu = chi D (g_perp y_{i+1/2})^(1/2)``; per node the wall coefficient
``c_i = 2 mu_w g_perp ybar_i / W`` with ``ybar_0 = dy/4`` (mean depth of the half cell),
``ybar_i = y_i``. ``G = g_perp tan(theta)`` and ``g_perp`` are taken at mid-step (as in
``moving_grid``).

Discrete energy of one backward-Euler step (per unit area and density, units m^3/s^3)
------------------------------------------------------------------------------------------
.. math::
    E(u) = \sum_i w_i\Big[\frac{(u_i-u_i^n)^2}{2\Delta t} - G u_i + c_i|u_i|\Big]
           + \sum_f \Phi_f(x_f)

with one face potential per kind of face:

* **sheared face** (inside the flowing layer): ``Phi(x) = tan_phi_c sigma |x| + (nu/(2 dy)) x^2``
  -- that is ``dy (tau_y |gamma| + 1/2 chi D (g_perp y)^(1/2) gamma^2)`` with ``gamma = x/dy``
  and ``tau_y = tan_phi_c sigma``;
* **bed-interior face** (below the front, only when the scene gives ``tan_phi_p``): the same with
  ``tan_phi_p``, posed only down to the deepest face whose peak strength the stress can reach
  (:meth:`FixedGridStep.yieldable_bed_faces
  <lcp_basal_formulations._fixed_grid_step.FixedGridStep.yieldable_bed_faces>`). In a valid
  scene (``tan_phi_e <= tan_phi_p``, ``tan theta < tan_phi_p``) that is none, so, as with no
  ``tan_phi_p`` (an infinitely strong bed), the bed's nodes are not unknowns (``u = 0``) and
  the step is the same problem with or without ``tan_phi_p``;
* **front face** ``k``, the face between the flow and the virgin bed:

  - fragile bed: ``Phi(x) = tan_phi_c sigma |x|`` (rigid-plastic at the bed's resistance);
  - brittle bed: the cell ``[y_k, y_{k+1}]`` is *cut* by the front at ``h = y_k + ell``,
    ``0 <= ell <= dy``: its upper part ``[y_k, h]`` flows (viscous over the length ``ell``), its
    lower part is virgin bed resisting with ``tan_phi_e sigma``. The series of the two is the
    capped ("Huber") potential

    .. math::
        \Phi(x) = \tan\phi_c\sigma|x| + \min_a\Big[\frac{\nu}{2\ell}a^2
                  + (\tan\phi_e-\tan\phi_c)\,\sigma\,|x-a|\Big],

    whose derivative, the face stress, is ``min(tan_phi_c sigma + nu |x|/ell, tan_phi_e sigma)``
    (``ell = 0``: ``Phi = tan_phi_e sigma |x|``). ``a`` is the velocity jump carried by the
    flowing part (basal shear rate ``gamma_b = a/ell``) and ``x - a`` the *entrainment slip*;
* **floor**: no slip, ``u_M = 0``; once the flow reaches it every face is a sheared face (the
  floor lifts the erosion bound).

Optimality conditions (the discrete equations)
----------------------------------------------
``E`` is strictly convex in ``u`` (the kinetic term), so the step has one solution, characterised
by: there are ``s_i`` in ``d|u_i|`` and face stresses ``tau_f`` in ``dPhi_f(x_f)`` with

.. math::
    w_i\frac{u_i-u_i^n}{\Delta t} = w_i\,(G - c_i s_i) - (\tau_{i+1/2} - \tau_{i-1/2}),
    \qquad \tau_{-1/2} = 0,

the finite-volume form of (2.1)+(2.2), ``du/dt = g_perp tan(theta) - 2 mu_w g_perp y/W - dtau/dy``,
with on a sheared face ``tau = tan_phi_c sigma sign(x) + nu x/dy`` where ``x != 0`` and
``|tau| <= tan_phi_c sigma`` where ``x = 0`` (the linearised mu(I) law with its yield criterion:
plugs and the static bed come out by themselves), wall friction ``c_i`` where ``u_i > 0`` and at
most ``c_i`` where ``u_i = 0``, and on a brittle front face
``tau = min(tan_phi_c sigma + nu a/ell, tan_phi_e sigma)`` with ``a = min(x, gammax ell)``,
``gammax = (tan_phi_e - tan_phi_c) sigma / nu`` -- the discrete form of the paper's basal
conditions (3.3)-(3.6): the basal shear rate ``a/ell`` never exceeds ``gamma_max`` (3.4), and the
slip ``x - a`` is positive (entrainment) only when it equals it.

QP form (OSQP)
--------------
Minimising ``E`` is the QP of :class:`~lcp_basal_formulations._fixed_grid_step.FixedGridStep`:
variables ``(u, b, a, c)``, ``min 1/2 x'Px + q'x`` subject to ``u >= 0``, ``b_f >= +-x_f`` (so
``b_f = |x_f|`` at the optimum) and ``c >= +-(x_k - a)``. The wall term is linear under ``u >= 0``,
which is exact: for ``u^n >= 0`` and ``tan(theta) >= 0``, replacing ``u`` by ``max(u, 0)`` lowers
every term (the kinetic and driving terms pointwise, the wall term, and every face potential
because each is even and non-decreasing in ``|x|`` while ``|max(u_i,0) - max(u_{i+1},0)| <=
|u_i - u_{i+1}|``), so the unique minimiser is non-negative. The KKT system of the QP is an MLCP
(``QP.as_mlcp()``) and through it a box MCP (``QP.as_mcp()``), so ``casadi_newton`` solves the
same step. The face stresses are the KKT multipliers of the ``b`` rows (the wall and bed
multipliers of nodes at rest are not unique; the velocities are).

Front: moving it, and the outer loop
------------------------------------
State: the front face ``k`` (``-1`` at rest: the first pose from rest has ``k = 0``, ``ell = 0``,
node 0 free), the brittle cut length ``ell``, and ``on_floor``. Free flow nodes are ``0..k``.

* **Entrainment, brittle**: after a solve, a front-face jump ``x_k > gammax ell`` means the slip
  was active: the front advances to ``ell = x_k / gammax`` (the length of flowing material that
  carries ``x_k`` at ``gamma_b = gamma_max``). If that exceeds ``dy`` the front has passed node
  ``k + 1`` within the step: the step is **re-posed** with ``k + 1`` (node ``k + 1`` free, face
  ``k`` now sheared -- its stress ``tan_phi_c sigma + nu x/dy >= tan_phi_e sigma`` at that moment,
  so the switch is continuous -- and the new front face rigid-plastic at ``tan_phi_e``,
  ``ell = 0``) and solved again, until the front stays inside a cell. The front thus passes as
  many faces per step as the dynamics ask for.
* **Entrainment, fragile**: the front face yields (``x_k > 0``): re-pose with the front at the
  first face below that holds the static continuation of the stress (the bed at rest under the
  flow with full wall friction; an over-estimate of the load, hence of the depth), or ``s = 1,
  2, 4, ...`` faces deeper if that is further, until it holds. Overshooting is harmless for a
  fragile bed: a face labelled sheared that does not yield is exactly a bed face (the labels
  only change a bound that is not reached), and the detrainment rule below trims it.
* **Floor**: the front reaching node ``M`` of a floor makes every face sheared (``on_floor``).
* **Detrainment** (both kinds): faces that stop shearing at the base rejoin the bed: after the
  loop, with ``j`` the deepest moving node, nodes below ``j + 1`` are bed again and the front
  face becomes ``k = j + 1`` (brittle: ``ell = 0``, the front exactly at node ``j + 1`` and the
  face below it rigid-plastic at ``tan_phi_e``; fragile: node ``j + 1`` is the base at rest); a
  flow on the floor leaves it the same way. Re-posing is never needed for detrainment: making a
  face that does not yield stronger leaves the solution optimal. The same rule keeps a brittle
  front that has just passed a node but cannot move past it at ``(k, 0)`` (one solve per step).

The loop is the time loop's: when the front passes a face, :meth:`FixedGrid.read` returns the
step re-posed (a :class:`~lcp_basal.formulation.Repose` of the new
:class:`~lcp_basal_formulations._fixed_grid_step.FixedGridStep`, carrying the passes so far),
which the time loop solves with the run's solver and session -- timed, counted in
``Result.solves`` and judged by the core's verdict like the first solve -- and hands back to
``read``, until the front holds. ``read`` never solves anything itself, and every solution it
sees has passed the verdict (:mod:`lcp_basal.verdict`), whose tolerance is the solver's ``tol``:
an answer that passes it is accurate enough to place the front on. Most steps are one solve; a
step in which a brittle front passes ``p`` nodes costs ``p + 1`` solves, a fragile jump two or
three; the count, the sizes and the residuals are in ``State.data`` (:class:`FixedGridData`).

"Moving" means ``u_i > velocity_rtol * max(max(u), (g_perp h_ref)^(1/2))``; smaller velocities
are set to zero (solver round-off), which makes the front, the modes and arrest well defined.

Why a cut cell
--------------
The literal face-by-face front -- the face below the base node at ``tan_phi_e``, dropping to a
sheared face ``tan_phi_c sigma + nu x/dy`` once it yields -- is inconsistent for a brittle bed:
just after a face yields its shear ``x/dy`` is small, so the basal stress drops below
``tan_phi_e sigma`` by ``O(1)`` for a while after every passage, the flow feels a weaker bed
on average, and the front runs ahead (on ``parez-brittle-start`` at 200 cells: ``h`` 15 % and
the surface velocity 11 % too large at 10 s, converging only like ``dy^(0.5..0.7)``). The cut
cell keeps the basal stress at ``tan_phi_e sigma`` while entraining whatever the front's position
in the cell, and the switch to a sheared face at a node is continuous; the same scene is then
within 0.2 % (from the similarity state at 5 s) at 200 cells. A fragile bed has no drop, so the
literal front is consistent there and is what is used.

Front position (sub-cell, from the stresses)
--------------------------------------------
* **Brittle**: ``h = y_k + ell``, where ``ell`` is where the shear stress carried across the front
  cell, ``tan_phi_c sigma + nu x/ell``, reaches the bed's erosion resistance ``tan_phi_e sigma``
  (while entraining), and stays put in bypass. A front resting on a node (``ell = 0``) whose
  flow has fallen to ``tan_phi_c`` there (detraining) is placed like a fragile one (below), never
  below ``y_k - dy/2`` nor above ``y_k``. A brittle front comes to rest where the face centre
  below it holds, so a steady thickness is met within ``dy/2`` (the default grid has a node on
  ``h_e``, resp. ``h_c``, at the steepest inclination, and meets it exactly).
* **Fragile**: with ``tau_f`` the face stress implied by the momentum balance of the nodes above
  (:meth:`FixedGridStep.stresses`, static continuation with full wall friction through the base
  node at rest), the deficit ``D = tan_phi_c sigma - tau`` is ``-nu gamma <= 0`` on the lowest
  sheared face and ``>= 0`` on the front face below the base node (it holds). ``h`` is where the
  linear interpolation of ``D`` between the two vanishes, ``y_{j+1/2} <= h <= y_{j+3/2}``: the
  depth where the flow's stress meets the bed's resistance. In the continuum ``D`` is smooth
  through the front (the acceleration vanishes there), so this is exact for a linear ``D``; it
  is clipped to ``y_{j+3/2}`` when ``D`` does not rise (at the jump to ``h_c/2``, where its
  slope vanishes).
* **Floor**: ``h = H``; rest: ``h = 0``.

Reported quantities
-------------------
Modes from the change of ``h``: ``entrain`` / ``detrain`` / ``bypass`` (``|dh| <= 1e-12 max(h, dy)``),
``floor`` on the floor, ``rest`` when nothing moves; ``e, d`` from ``dh/dt`` (the staircase of
the discrete front shows in them: a brittle front waiting on a node is a ``bypass`` step).
Basal shear rate: brittle ``x_k/ell`` (the flowing part of the cut cell, ``<= gamma_max``; on a
node, the lowest sheared face's ``x/dy``), fragile 0 (the front is placed where the shear
vanishes), on the floor the one-sided second-order
``(4 u_{M-1} - u_{M-2})/(2 dy)``. The profile is the nodes above ``h`` and ``(h, 0)``; the
discharge its trapezoidal integral.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from lcp_basal import physics, scales
from lcp_basal.errors import SettingError
from lcp_basal.formulation import Formulation, Repose, State
from lcp_basal_formulations._fixed_grid_step import Column, FixedGridStep

__all__ = ["FixedGrid", "FixedGridData", "reference_thickness", "OSQP_SETTINGS",
           "OSQP_SETTINGS_FINE"]

#: OSQP settings that suit these steps (:meth:`FixedGrid.solver_defaults`, also for
#: ``simulate(..., solver="osqp", solver_options=OSQP_SETTINGS)``): moderate ADMM tolerances let
#: the polishing find the exact active set (tighter ones stall on the degenerate steps of a layer
#: sliding at its yield stress), and ``tol`` is the verdict tolerance every solve of a step, the
#: re-posed ones included, is judged against (see :meth:`FixedGrid.solver_defaults` for what
#: these settings reach).
OSQP_SETTINGS = {"eps_abs": 1e-7, "eps_rel": 1e-7, "tol": 1e-6}

#: OSQP settings for fine grids (issue 15; pass them as ``solver_options``): no Ruiz scaling
#: and ``rho = 1``. The step is posed dimensionless already (kinetic diagonal 1, every KKT row
#: in units of ``(g_perp h_ref)^(1/2)``); OSQP's equilibration cannot touch the viscous
#: Laplacian's ``cond(P) ~ N^2`` and only shrinks the kinetic part against rho. Measured on
#: columbia-decelerating (``benchmarks/osqp_fixed_grid_study.py``): median ADMM iterations per
#: solve 1450 -> 425 at N = 200, 6025 -> 650 at N = 800, 13 700 -> 1750 at N = 2000 (growth
#: N^0.98 -> N^0.68), every step solved; on the built-in scenes at cells = 50 (3 s) and 200
#: (2 s) the same modes and every step solved, largest residual 2e-7. Not the default: the
#: ADMM stops at a looser point of the same tolerance (a step's velocities agree with an
#: independent CVXPY statement of the energy to 4e-7 instead of 1e-7 relative; both within the
#: verdict's 1e-6), and tightening eps to 1e-8 brings back the stalls on steps that slide at
#: the yield stress ("solved inaccurate").
OSQP_SETTINGS_FINE = {"eps_abs": 1e-7, "eps_rel": 1e-7, "tol": 1e-6, "scaling": 0, "rho": 1.0}


@dataclass(frozen=True)
class FixedGridData:
    """Formulation-private part of a :class:`~lcp_basal.formulation.State`.

    Attributes
    ----------
    column : Column
        Grid and front configuration after the step.
    u : ndarray, shape (M + 1,)
        Velocities on the whole grid [m/s].
    passes : int
        QP solves the step took (1 + re-poses; 0 for a step without a solver).
    sizes : tuple of dict
        ``FixedGridStep.size()`` of every pose of the step.
    residuals : tuple of float
        The verdict's scaled residual of every solve of the step, in order.
    """

    column: Column
    u: np.ndarray
    passes: int = 0
    sizes: tuple = ()
    residuals: tuple = ()


@dataclass(frozen=True)
class _Passes:
    """What a step has done so far, carried by its re-posed problem
    (``FixedGridStep.passes``) from one ``read`` to the next: the sizes and scaled residuals of
    the solves, and the fragile front's next stride [faces]."""

    sizes: tuple = ()
    residuals: tuple = ()
    stride: int = 1


def reference_thickness(scene) -> float:
    """The thickness [m] that ``cells`` cells resolve when the grid spacing is not given
    (:func:`lcp_basal.scales.reference_thickness`: ``H``, else the steady or similarity thickness
    the scene tends to)."""
    return scales.reference_thickness(scene)


@dataclass(frozen=True)
class FixedGrid(Formulation):
    """Fixed staggered grid, viscoplastic QP per step (DESIGN.md section 3B).

    Parameters
    ----------
    cells : int
        Cells across the reference thickness (:func:`reference_thickness`: the floor depth
        ``H``, else the steady thickness the bed tends to); sets ``dy`` unless ``dy`` is given.
    dy : float or None
        Grid spacing [m]; overrides ``cells``. With a floor it is rounded so that ``H`` is a node.
    velocity_rtol : float
        Velocities below ``velocity_rtol * max(max(u), (g_perp h_ref)^(1/2))`` count as rest (and
        are set to 0).
    max_passes : int
        Largest number of solves of one step (the posed step and its re-poses; the time loop's
        bound, :attr:`~lcp_basal.formulation.Formulation.max_requests`) before the loop gives
        up with :class:`~lcp_basal.errors.ConvergenceError`.
    """

    name = "fixed_grid"
    poses = (FixedGridStep,)
    default_solver = "osqp"
    cells: int = 200
    dy: float | None = None
    velocity_rtol: float = 1e-7
    max_passes: int = 10_000

    @property
    def max_requests(self) -> int:
        """The time loop's bound on the solves of one step: ``max_passes``."""
        return self.max_passes

    def solver_defaults(self, solver_name: str) -> dict:
        """:data:`OSQP_SETTINGS` for ``osqp``; nothing for the other solvers.

        ``osqp`` at its default eps 1e-9 stalls on steps where a layer slides exactly at its
        yield stress; eps 1e-7 with polishing solves them, and its answers meet the verdict's
        ``tol = 1e-6`` (the scaled residual of the step's KKT system, each row relative to the
        size of its own terms, :mod:`lcp_basal.problems.residuals`, the step posed in units
        of ``(g_perp h_ref)^(1/2)``) with a margin of 4 or more. Measured (every solve,
        re-poses included): on the built-in scenes at cells = 50 over the test runs (3-40 s),
        largest 1.7e-7 (``parez-stop``; medians 1e-8 to 1e-16); at cells = 200 over 3 s, 2.5e-7
        (``parez-stop``); at cells = 400 over 2 s, 2.2e-7; on a near-threshold brittle start
        with ``tan_phi_p = 0.75`` (Trento at 35.2 deg, cells = 200, 1 s), 6e-10. The other
        solvers need no settings from here: at cells = 32 over 0.5 s, ``cvxpy`` (its default
        ``tol``, 1e-6) reaches at most 3e-8 on every built-in scene, ``casadi_newton`` (``tol``
        1e-9) 1e-9, and ``lemke`` (``tol`` 1e-9) 2e-16 on the steps it solves -- it
        ray-terminates on a floor-bound step of ``parez-fragile-start`` through pivot round-off
        (no setting or exact rescaling of the step cures it reliably). On fine grids
        :data:`OSQP_SETTINGS_FINE` takes 3-8 times fewer ADMM iterations (N >= 200).
        """
        return dict(OSQP_SETTINGS) if solver_name == "osqp" else {}

    def __post_init__(self):
        if isinstance(self.cells, bool) or not isinstance(self.cells, (int, np.integer)) \
                or self.cells < 4:
            raise SettingError(f"fixed_grid cells = {self.cells!r} must be an integer >= 4")
        if self.dy is not None and not (isinstance(self.dy, (int, float)) and self.dy > 0
                                        and math.isfinite(self.dy)):
            raise SettingError(f"fixed_grid dy = {self.dy!r} must be a positive grid spacing [m] "
                             "or None (then cells sets it)")
        if not (isinstance(self.velocity_rtol, (int, float)) and 0.0 < self.velocity_rtol < 1e-2):
            raise SettingError(f"fixed_grid velocity_rtol = {self.velocity_rtol!r} must be in "
                               "(0, 1e-2)")
        if isinstance(self.max_passes, bool) or not isinstance(self.max_passes, (int, np.integer)) \
                or self.max_passes < 1:
            raise SettingError(f"fixed_grid max_passes = {self.max_passes!r} must be an integer "
                               ">= 1 (solves allowed in one step)")

    # -- grid ------------------------------------------------------------------------------------
    def grid(self, scene) -> Column:
        """The initial grid (no front) for ``scene``."""
        if scene.H is not None:
            M = self.cells if self.dy is None else max(4, int(round(scene.H / self.dy)))
            return Column(dy=scene.H / M, M=M, floor=True, h_ref=scene.H)
        href = reference_thickness(scene)
        dy = href / self.cells if self.dy is None else float(self.dy)
        depth = max(1.5 * href, scales.initial_thickness(scene) + 0.5 * href)
        M = int(math.ceil(depth / dy)) + 8
        return Column(dy=dy, M=M, floor=False, h_ref=href)

    @staticmethod
    def _enlarged(col: Column, u: np.ndarray, deepest: int):
        """Double a bottomless grid while ``deepest`` is within ``max(8, M/8)`` cells of its
        bottom (same ``dy``, new nodes at rest)."""
        if col.floor:
            return col, u
        M = col.M
        while deepest + max(8, M // 8) >= M:
            M *= 2
        if M == col.M:
            return col, u
        return replace(col, M=M), np.concatenate((u, np.zeros(M - col.M)))

    def _pose(self, scene, col: Column, u_full, dt, t_mid) -> FixedGridStep:
        return FixedGridStep(col, u_full, dt, tan_theta=scene.tan_theta(t_mid),
                             g_perp=scene.g_perp(t_mid), tan_phi_c=scene.tan_phi_c,
                             tan_phi_e=scene.tan_phi_e, chi=scene.grains.chi, D=scene.grains.D,
                             wall=scene.wall_coefficient, tan_phi_p=scene.bed.tan_phi_p)

    # -- the seam --------------------------------------------------------------------------------
    def initial_state(self, scene) -> State:
        col = self.grid(scene)
        ini = scene.initial
        if ini.state == "rest":
            u = np.zeros(col.M + 1)
            return self._state(0.0, col, u, 0.0, "rest", 0.0, 0.0, FixedGridData(col, u))
        if ini.state == "steady":
            from lcp_basal.analytic.stationary import stationary_state
            h0 = scene.steady_initial_thickness()
            th = math.radians(ini.theta_deg)
            gp = float(physics.g_perp(th, scene.g))
            st = stationary_state(h0, math.tan(th), gp, scene.tan_phi_c, scene.grains.chi,
                                  scene.grains.D, scene.W, scene.mu_w)
            prof = st.u
            gb0 = st.gamma_b
        else:
            y0, u0 = np.asarray(ini.y, dtype=float), np.asarray(ini.u, dtype=float)
            h0 = float(y0[-1])

            def prof(y):
                return np.interp(y, y0, u0, right=0.0)
            gb0 = None
        y = col.y
        if not col.floor:
            col, _ = self._enlarged(col, np.zeros(col.M + 1), int(math.ceil(h0 / col.dy)))
            y = col.y
        u = np.where(y < h0, prof(np.minimum(y, h0)), 0.0)
        u = np.maximum(u, 0.0)
        u[-1] = 0.0
        on_floor = col.floor and h0 >= col.depth * (1 - 1e-12)
        if on_floor:
            col = replace(col, k=col.M - 1, ell=col.dy, on_floor=True)
            mode = "floor"
        elif scene.bed.fragile:
            col = replace(col, k=int(math.ceil(h0 / col.dy - 1e-9)))
            mode = "bypass"
        else:
            k = int(math.ceil(h0 / col.dy - 1e-9)) - 1
            col = replace(col, k=k, ell=min(h0 - k * col.dy, col.dy))
            mode = "bypass"
        if gb0 is None:
            gb0 = (u[col.k] / (h0 - col.k * col.dy)) if (not on_floor and not scene.bed.fragile
                                                        and h0 > col.k * col.dy) else 0.0
        nsh = col.M if on_floor else col.k
        x = u[:nsh] - u[1:nsh + 1]
        gmax0 = max(float(np.max(x, initial=0.0)) / col.dy, gb0)
        return self._state(0.0, col, u, h0, mode, gb0, gmax0, FixedGridData(col, u))

    def pose(self, scene, state: State, t_new: float, dt: float):
        t_mid = t_new - 0.5 * dt
        data: FixedGridData = state.data
        col = data.column
        if col.k < 0:
            if scene.tan_theta(t_mid) <= scene.tan_phi_e:
                return None  # a bed at rest below its threshold stays at rest
            col = replace(col, k=0, ell=0.0)
        return self._pose(scene, col, data.u, dt, t_mid)

    def advance(self, scene, state: State, t_new: float, dt: float) -> State:
        data = state.data
        return self._state(t_new, data.column, data.u, 0.0, "rest", 0.0, 0.0,
                           FixedGridData(data.column, data.u))

    def read(self, scene, state: State, problem: FixedGridStep, solution, t_new: float):
        """The state at ``t_new``, or the step re-posed (:class:`~lcp_basal.formulation.Repose`)
        when the front passed a face in it (see "Front: moving it" in the module docstring).

        ``solution`` passed the core's verdict, so it is accurate enough to place the front on;
        the passes so far ride on the re-posed step (:class:`_Passes`), which the loop hands
        back here with its solution.
        """
        step, sol = problem, solution
        dt = step.dt
        t_mid = t_new - 0.5 * dt
        done = step.passes if step.passes is not None else _Passes()
        done = _Passes(done.sizes + (step.size(),), done.residuals + (float(sol.residuals.scaled),),
                       done.stride)
        col = step.column
        u = self._clean(step.velocities(sol.z), step)
        if not col.on_floor:
            k = col.k
            xk = u[k] - (u[k + 1] if k + 1 < step.n_free else 0.0)
            passed = False
            if step.fragile:
                passed = xk > 0.0
            else:
                gmax = step.dtau / step.nu[k]
                if xk > gmax * col.dy * (1.0 + 1e-12):
                    passed = True
                elif xk > gmax * col.ell * (1.0 + 1e-9):
                    col = replace(col, ell=min(xk / gmax, col.dy))
            if passed:
                u_n = step.u_n_full
                stride = done.stride
                if k + 1 >= col.M:  # only a floor: a bottomless grid is enlarged before this
                    col = replace(col, k=col.M - 1, ell=col.dy, on_floor=True)
                    why = "front reached the floor"
                else:
                    if step.fragile:
                        k_new = max(self._fragile_hold(step, u, k), k + stride)
                        stride *= 2
                    else:
                        k_new = k + 1
                    k_new = min(k_new, col.M - 1)
                    col = replace(col, k=k_new, ell=0.0)
                    col, u_n = self._enlarged(col, u_n, k_new + 1)
                    why = f"front passed face {k}"
                again = self._pose(scene, col, u_n, dt, t_mid)
                again.passes = replace(done, stride=stride)
                return Repose(again, reason=why)
        return self._finish(scene, state, step, col, u, t_new,
                            FixedGridData(col, None, len(done.sizes), done.sizes,
                                          done.residuals))

    @staticmethod
    def _fragile_hold(step: FixedGridStep, u, k: int) -> int:
        """First face below ``k`` that holds the static continuation of the stress (the bed at
        rest under the flow, full wall friction): a deepest-possible new front for a fragile
        bed (overshooting only costs nodes; the reading trims it). ``M - 1`` if none."""
        col = step.column
        tau = step.stresses(u[:step.n_free])
        tk = float(tau[min(k, step.n_free - 1)])
        f = np.arange(k + 1, col.M)
        yf = (f + 0.5) * col.dy
        G = step.g_perp * step.tan_theta
        # nodes k+1..f at rest: tau_f = tau_k + sum_i dy (G - 2 mu_w g_perp y_i / W)
        load = tk + np.cumsum(col.dy * (G - 2.0 * step.wall * step.g_perp * f * col.dy))
        hold = np.flatnonzero(load <= step.tan_phi_c * step.g_perp * yf)
        return int(f[hold[0]]) if hold.size else col.M - 1

    def warm_start(self, state: State, previous: State) -> dict | None:
        return None

    # -- reading ---------------------------------------------------------------------------------
    def _clean(self, u: np.ndarray, step: FixedGridStep) -> np.ndarray:
        u = np.asarray(u, dtype=float).copy()
        scale = max(float(u.max(initial=0.0)), math.sqrt(step.g_perp * step.column.h_ref))
        u[u <= self.velocity_rtol * scale] = 0.0
        return u

    def _finish(self, scene, state, step: FixedGridStep, col: Column, u_free, t_new, data):
        """Detrainment, front position, outputs."""
        dy = col.dy
        u = np.zeros(col.M + 1)
        u[:step.n_free] = u_free
        last = col.M - 1 if col.on_floor else col.k
        moving = np.flatnonzero(u[:last + 1] > 0.0)
        fragile = scene.bed.fragile
        if moving.size == 0:
            col = replace(col, k=-1, ell=0.0, on_floor=False)
            u[:] = 0.0
            return self._state(t_new, col, u, 0.0, "rest", 0.0, 0.0,
                               replace(data, column=col, u=u), h_old=state.h, dt=step.dt)
        j = int(moving[-1])
        if col.on_floor:
            if j < col.M - 1:
                col = replace(col, on_floor=False, k=j + 1, ell=0.0)
        elif j + 1 < col.k or (not fragile and j < col.k):
            # nodes below j stopped: they rejoin the bed; the front sits at node j + 1
            col = replace(col, k=j + 1, ell=0.0)
        if col.on_floor:
            h, mode = col.depth, "floor"
            M = col.M
            gb = (4.0 * u[M - 1] - u[M - 2]) / (2.0 * dy) if M >= 2 else u[M - 1] / dy
            n_sheared = M
        elif fragile:
            h = self._deficit_front(step, u, col)
            mode, gb = None, 0.0
            n_sheared = col.k
        else:
            h = col.k * dy + col.ell
            if col.ell == 0.0:
                # a front resting on node k: where the flow's stress has dropped to tan_phi_c
                # (a detraining front, gamma_b = 0) it is placed like a fragile one
                hd = self._deficit_front(step, u, col, strict=True)
                if hd is not None:
                    h = min(hd, h)
            if col.ell > 0.0:
                gb = (u[col.k] - u[col.k + 1]) / col.ell
            else:  # front exactly at node k: the lowest sheared face carries the basal shear
                gb = (u[col.k - 1] - u[col.k]) / dy if col.k > 0 else 0.0
            mode = None
            n_sheared = col.k
        x = u[:n_sheared] - u[1:n_sheared + 1]
        gmax = max(float(np.max(x, initial=0.0)) / dy, gb)
        data = replace(data, column=col, u=u)
        return self._state(t_new, col, u, h, mode, gb, gmax, data, h_old=state.h, dt=step.dt)

    @staticmethod
    def _deficit_front(step: FixedGridStep, u, col: Column, strict: bool = False):
        """Zero of the stress deficit ``D = tan_phi_c sigma - tau`` interpolated linearly between
        the lowest sheared face ``k - 1`` and the front face ``k`` below the base node at rest
        (``tau`` from :meth:`FixedGridStep.stresses`), kept in ``[y_{k-1/2}, y_{k+1/2}]``.
        ``strict``: ``None`` unless ``D`` changes sign there."""
        k, dy = col.k, col.dy
        j = k - 1
        if j < 0 or k >= step.n_free:
            return None if strict else max(k, 0) * dy
        tau = step.stresses(u[:step.n_free])
        D = step.tan_phi_c * step.sigma[j:k + 1] - tau[j:k + 1]
        Dj, Dk = float(D[0]), float(D[-1])
        if strict and not (Dj < 0.0 <= Dk):
            return None
        if Dj >= 0.0:
            frac = 0.0
        elif Dk <= Dj:
            frac = 1.0
        else:
            frac = min(-Dj / (Dk - Dj), 1.0)
        return (j + 0.5 + frac) * dy

    def _state(self, t, col: Column, u, h, mode, gb, gmax, data, h_old=None, dt=None) -> State:
        dy = col.dy
        y = col.y
        if h > 0.0:
            keep = y < h * (1.0 - 1e-12)
            ys = np.concatenate((y[keep], [h]))
            us = np.concatenate((u[keep], [0.0]))
        else:
            ys, us = np.zeros(1), np.zeros(1)
        e = d = 0.0
        if mode is None:
            dh = h - (h_old or 0.0)
            if dh > 1e-12 * max(h, dy):
                mode = "entrain"
            elif dh < -1e-12 * max(h, dy):
                mode = "detrain"
            else:
                mode = "bypass"
        if dt is not None and h_old is not None:
            e = max(h - h_old, 0.0) / dt
            d = max(h_old - h, 0.0) / dt
        q = float(np.sum(0.5 * (us[1:] + us[:-1]) * np.diff(ys))) if ys.size > 1 else 0.0
        return State(t=t, h=h, y=ys, u=us, e=e, d=d, mode=mode, surface_velocity=float(us[0]),
                     discharge=q, basal_shear_rate=float(gb), max_shear_rate=float(gmax),
                     data=data)

