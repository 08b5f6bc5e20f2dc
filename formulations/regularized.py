r"""Regularised viscoplastic baseline: a smooth mu(I) column integrated by ``solve_ivp`` (BDF).

This is the field's usual alternative to a complementarity formulation, kept as the benchmark's
baseline (``lcp-basal bench``): no complementarity problem is posed (``poses = ()``, ``pose``
returns ``None``, no solver), the yield stress is smoothed so that the momentum balance is an
ODE system, and a stiff integrator (:func:`scipy.integrate.solve_ivp` with ``method="BDF"``,
analytic tridiagonal Jacobian) takes each time step inside :meth:`Regularized.advance`.

Grid and equations
------------------
Fixed (Eulerian) nodes ``y_i = i dy``, ``i = 0..M`` over the column (``M dy = H`` with a floor,
else a depth chosen from the scene and doubled when the flow nears it); node ``M`` is held at
zero. Faces ``f = i + 1/2`` between nodes ``i`` and ``i + 1`` carry the shear rate
``gamma_f = (u_i - u_{i+1})/dy`` and the stress (per unit density)

.. math::
    \tau_f = \tan\phi_f\,\sigma_f\,\frac{\gamma_f}{\sqrt{\gamma_f^2 + \varepsilon^2}}
             + \chi D (g_\perp y_f)^{1/2}\,\gamma_f,\qquad \sigma_f = g_\perp y_f,

the linearised mu(I) law of (2.2) with its yield term smoothed over shear rates of order
``epsilon``. The free nodes obey the finite-volume balance

.. math::
    w_i\,\dot u_i = w_i\Big(g_\perp\tan\theta - c_i\,\frac{u_i}{\sqrt{u_i^2+\varepsilon_u^2}}\Big)
                    - (\tau_{i+1/2} - \tau_{i-1/2}),\qquad \tau_{-1/2} = 0,

with ``w_0 = dy/2`` (surface half cell), ``w_i = dy``, the wall friction ``c_i = 2 mu_w g_perp
ybar_i / W`` (``ybar_0 = dy/4``) smoothed over velocities ``epsilon_u = epsilon D``. For a flowing
face (``gamma >> epsilon``) the balance is (2.1)+(2.2); a face below its yield stress creeps at
``gamma ~ epsilon``.

The bed (a per-face memory)
---------------------------
* **Fragile bed** (``tan_phi_e = tan_phi_c``): every face has ``tan_phi_f = tan_phi_c`` and every
  node above node ``M`` is free; where the layer ends is decided by the stresses alone.
* **Brittle bed**: faces remember whether they have flowed. Faces ``0..k-1`` have flowed
  (``tan_phi_c``, viscous); the nodes below face ``k`` are rigid (the bed interior, infinitely
  strong as in ``fixed_grid`` without ``tan_phi_p``). Face ``k``, the first one that has not
  flowed, is the *front face*: the cell below node ``k`` is being eroded, its upper part of length
  ``ell`` flows at the bed's maximum shear rate ``gamma_max`` (3.4) over the lower part, virgin
  bed at its erosion strength. As in the cut cell of ``fixed_grid`` the stress carried across it
  is the bed's, so the front face is plastic (regularised, no viscous term):
  ``tau_k = tan_phi_e sigma_k gamma_k/sqrt(gamma_k^2 + epsilon^2)``, and the velocity jump across
  it is carried by the flowing part: ``ell = dy gamma_k / gamma_max,k``. When ``gamma_k`` reaches
  ``gamma_max,k`` (the whole cell flows) the face is marked as flowed, node ``k + 1`` becomes
  free and the front moves one face down; the stress is continuous through the switch
  (``tan_phi_c sigma + nu gamma_max = tan_phi_e sigma``). The switch is located in time by a
  terminal event of ``solve_ivp``, which then restarts with one more free node. A face that has
  flowed keeps ``tan_phi_c`` after the flow has left it (a detrained deposit is re-entrained at
  ``tan_phi_c``, unlike the moving-grid model).

Reading the thickness
---------------------
A face *flows* where its stress exceeds its yield stress, ``tau_f > tan_phi_f sigma_f`` (a
positive viscous excess; creeping faces carry less). ``h`` is where the excess of the deepest
flowing face changes sign, interpolated linearly to the next face; on a floor whose bottom face
flows, ``h = H``. A brittle flow that reaches its front has ``h = y_k + ell``. No face flowing:
``rest``, ``h = 0`` (the creep velocities stay in the state; the reported profile is zero).

Settings and accuracy
---------------------
The answer depends on ``cells``, ``epsilon`` (relative to the grain rate ``(g/D)^(1/2)``) and the
integrator tolerances ``rtol``/``atol`` (``atol`` relative to ``(g_perp h_ref)^(1/2)``); all three
must be refined together for convergence, which is what the benchmark does. The time loop's
``dt`` only sets where states are reported (BDF chooses its own steps; the first step of each
call is the last one of the previous call).

Running it
----------
The formulation poses no problem (``poses = ()``, ``default_solver = None``): it runs without a
solver, and the time loop refuses one (:class:`~lcp_basal.errors.PluginError`)::

    lcp_basal.simulate("parez-brittle-start", "regularized", t_end=10.0)

``Result.solver`` is then ``"none"``; the integrator's work per step (right-hand-side and
Jacobian evaluations, LU factorisations, front events) is in ``State.data``
(:class:`RegularizedData`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import scipy.sparse as sp

from lcp_basal import physics, scales
from lcp_basal.errors import SettingError
from lcp_basal.formulation import Formulation, State

__all__ = ["Regularized", "RegularizedData"]


@dataclass(frozen=True)
class RegularizedData:
    """Formulation-private part of a :class:`~lcp_basal.formulation.State`.

    Attributes
    ----------
    u : ndarray, shape (M + 1,)
        Velocities of every node, creep included [m/s].
    dy : float
        Grid spacing [m].
    M : int
        Index of the bottom node (held at zero).
    floor : bool
        Node ``M`` is the scene's floor.
    front : int
        Brittle bed: the front face ``k`` (free nodes ``0..k``). ``-1``: no front, every node
        above ``M`` is free (a fragile bed, or a brittle one that has flowed down to the floor).
    h_ref : float
        Reference thickness of the grid [m].
    first_step : float or None
        The integrator's last step size [s], the first one of the next call.
    nfev, njev, nlu, events : int
        Right-hand-side and Jacobian evaluations, LU factorisations and front events of the
        step that ended here.
    """

    u: np.ndarray
    dy: float
    M: int
    floor: bool
    front: int
    h_ref: float
    first_step: float | None = None
    nfev: int = 0
    njev: int = 0
    nlu: int = 0
    events: int = 0

    @property
    def n_free(self) -> int:
        """Number of free nodes (``0..n_free-1``)."""
        return self.M if self.front < 0 else self.front + 1


@dataclass(frozen=True)
class Regularized(Formulation):
    """Smooth regularised mu(I) column on a fixed grid, integrated by BDF (see the module
    docstring).

    Parameters
    ----------
    cells : int
        Cells across the reference thickness (the floor depth ``H``, else the steady or the
        similarity thickness the scene tends to).
    epsilon : float
        Regularisation shear rate, relative to ``(g/D)^(1/2)`` [-].
    rtol, atol : float
        Tolerances of ``solve_ivp``; ``atol`` relative to ``(g_perp h_ref)^(1/2)``.
    max_events : int
        Largest number of front events in one step before giving up.
    """

    name = "regularized"
    poses = ()  # integrates its own steps: runs with solver=None only
    adaptive_unsupported = (
        "it integrates its own steps with solve_ivp (BDF), which already controls the error: "
        "set formulation_options={'rtol': ..., 'atol': ...} (--formulation-option rtol=...) "
        "and a long dt instead")
    default_solver = None
    cells: int = 200
    epsilon: float = 1e-5
    rtol: float = 1e-6
    atol: float = 1e-8
    max_events: int = 100000

    def __post_init__(self):
        if isinstance(self.cells, bool) or not isinstance(self.cells, (int, np.integer)) \
                or self.cells < 4:
            raise SettingError(f"regularized cells = {self.cells!r} must be an integer >= 4")
        for k in ("epsilon", "rtol", "atol"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, float)) \
                    or not (v > 0 and math.isfinite(v)):
                raise SettingError(f"regularized {k} = {v!r} must be a finite number > 0")
        if isinstance(self.max_events, bool) or not isinstance(self.max_events, (int, np.integer)) \
                or self.max_events < 1:
            raise SettingError(f"regularized max_events = {self.max_events!r} must be an integer "
                               ">= 1 (front events allowed in one step)")

    def _eps(self, scene) -> float:
        """The regularisation shear rate [1/s]."""
        return self.epsilon * math.sqrt(scene.g / scene.grains.D)

    # -- grid --------------------------------------------------------------------------------
    def _reference_thickness(self, scene) -> float:
        return scales.reference_thickness(scene, self.cells)

    def initial_state(self, scene) -> State:
        href = self._reference_thickness(scene)
        if scene.H is not None:
            M, dy, floor = self.cells, scene.H / self.cells, True
        else:
            dy = href / self.cells
            depth = max(1.5 * href, scales.initial_thickness(scene) + 0.5 * href)
            M, floor = int(math.ceil(depth / dy)) + 8, False
        y = np.arange(M + 1) * dy
        ini = scene.initial
        h0 = scales.initial_thickness(scene)
        if ini.state == "rest":
            u = np.zeros(M + 1)
        elif ini.state == "steady":
            from lcp_basal.analytic.stationary import stationary_state
            th = math.radians(ini.theta_deg)
            st = stationary_state(h0, math.tan(th), float(physics.g_perp(th, scene.g)),
                                  scene.tan_phi_c, scene.grains.chi, scene.grains.D, scene.W,
                                  scene.mu_w)
            u = np.where(y < h0, st.u(np.minimum(y, h0)), 0.0)
        else:
            u = np.interp(y, np.asarray(ini.y), np.asarray(ini.u), right=0.0)
        u = np.maximum(u, 0.0)
        u[M] = 0.0
        if scene.bed.fragile or (floor and h0 >= scene.H * (1 - 1e-12)):
            front = -1
        else:
            # the front face is the face of the cell that holds h0; nodes below it are rigid
            k = int(math.floor(h0 / dy + 1e-9)) if h0 > 0.0 else 0
            front = min(k, M - 1)
            u[front + 1:] = 0.0
        data = RegularizedData(u=u, dy=dy, M=M, floor=floor, front=front, h_ref=href)
        data = self._enlarged(data, h0)
        return self._state(scene, 0.0, data, None, None)

    @staticmethod
    def _enlarged(data: RegularizedData, h: float) -> RegularizedData:
        """Double a bottomless grid while ``h`` or the front is within ``max(8, M/8)`` cells of
        its bottom (same ``dy``, new nodes at rest)."""
        if data.floor:
            return data
        M = data.M
        deepest = max(int(math.ceil(h / data.dy)), data.front + 1)
        while deepest + max(8, M // 8) >= M:
            M *= 2
        if M == data.M:
            return data
        return replace(data, u=np.concatenate((data.u, np.zeros(M - data.M))), M=M)

    # -- the seam ----------------------------------------------------------------------------
    def pose(self, scene, state: State, t_new: float, dt: float):
        return None  # no complementarity problem: advance() integrates the ODEs

    def read(self, scene, state, problem, solution, t_new):  # pragma: no cover - never posed
        raise NotImplementedError("regularized poses no problems")

    def advance(self, scene, state: State, t_new: float, dt: float) -> State:
        from scipy.integrate import solve_ivp
        data: RegularizedData = state.data
        t_mid = t_new - 0.5 * dt
        tt, gp = scene.tan_theta(t_mid), scene.g_perp(t_mid)
        if not np.any(data.u > 0.0):
            threshold = scene.tan_phi_c if scene.bed.fragile else scene.tan_phi_e
            if tt <= threshold:  # a bed at rest below its threshold stays at rest (exactly)
                return self._state(scene, t_new, replace(data, nfev=0, njev=0, nlu=0, events=0),
                                   state.h, dt)
        eps = self._eps(scene)
        U = math.sqrt(gp * data.h_ref)
        atol = self.atol * U
        counts = dict(nfev=0, njev=0, nlu=0, events=0)
        first = data.first_step
        t = t_new - dt
        while True:
            n = data.n_free
            gmax_k = self._front_gamma_max(scene, data, gp)
            # a front cell already fully flowing passes its face before integrating
            if data.front >= 0 and data.u[n - 1] / data.dy >= gmax_k:
                data = self._advance_front(data)
                counts["events"] += 1
                if counts["events"] > self.max_events:
                    raise _too_many(self, t_new)
                continue
            rhs, jac = self._system(scene, data, tt, gp, eps)
            events = None
            if data.front >= 0:
                def front_passes(_t, u, _rate=gmax_k * data.dy):
                    return u[-1] - _rate
                front_passes.terminal, front_passes.direction = True, 1.0
                events = front_passes
            fs = None if first is None else min(first, t_new - t)
            sol = solve_ivp(rhs, (t, t_new), data.u[:n], method="BDF", jac=jac,
                            rtol=self.rtol, atol=atol, events=events, first_step=fs)
            counts["nfev"] += sol.nfev
            counts["njev"] += sol.njev
            counts["nlu"] += sol.nlu
            if sol.status < 0:
                from lcp_basal.errors import ConvergenceError
                raise ConvergenceError(f"regularized: solve_ivp failed in the step to t = "
                                       f"{t_new:.6g} s: {sol.message}; loosen epsilon or the "
                                       "tolerances", None, {"t": t_new})
            if sol.t.size >= 2 and sol.t[-1] > sol.t[-2]:
                first = float(sol.t[-1] - sol.t[-2])
            u = data.u.copy()
            u[:n] = sol.y[:, -1]
            data = replace(data, u=u)
            t = float(sol.t[-1])
            if sol.status == 1:  # the front cell is fully flowing: the front passes its face
                data = self._advance_front(data)
                counts["events"] += 1
                if counts["events"] > self.max_events:
                    raise _too_many(self, t_new)
                if t < t_new:
                    continue
            break
        data = replace(data, first_step=first, **counts)
        data = self._enlarged(data, self._thickness(scene, data, gp)[0])
        return self._state(scene, t_new, data, state.h, dt, gp)

    def _advance_front(self, data: RegularizedData) -> RegularizedData:
        """Mark the front face as flowed; the front moves one face down (to the floor: none)."""
        data = self._enlarged(data, (data.front + 2) * data.dy)
        k = data.front + 1
        return replace(data, front=-1 if k >= data.M else k)

    @staticmethod
    def _front_gamma_max(scene, data: RegularizedData, g_perp) -> float:
        """``gamma_max`` (3.4) at the front face [1/s] (inf without a front)."""
        if data.front < 0:
            return math.inf
        yk = (data.front + 0.5) * data.dy
        return (scene.tan_phi_e - scene.tan_phi_c) * g_perp * yk / (
            scene.grains.chi * scene.grains.D * math.sqrt(g_perp * yk))

    # -- the ODE system ------------------------------------------------------------------------
    def _faces(self, scene, data: RegularizedData, g_perp):
        """Yield stresses ``tan_phi_f sigma_f`` and viscosities ``nu_f`` of faces ``0..n-1``."""
        n, dy = data.n_free, data.dy
        yf = (np.arange(n) + 0.5) * dy
        tau_y = scene.tan_phi_c * g_perp * yf
        nu = scene.grains.chi * scene.grains.D * np.sqrt(g_perp * yf)
        if data.front >= 0:  # the front face: the bed's erosion strength, plastic
            tau_y[-1] = scene.tan_phi_e * g_perp * yf[-1]
            nu[-1] = 0.0
        return tau_y, nu

    def _system(self, scene, data: RegularizedData, tan_theta, g_perp, eps):
        """Right-hand side and sparse tridiagonal Jacobian for the free nodes."""
        n, dy = data.n_free, data.dy
        tau_y, nu = self._faces(scene, data, g_perp)
        w = np.full(n, dy)
        w[0] = 0.5 * dy
        ybar = np.arange(n) * dy
        ybar[0] = 0.25 * dy
        c = 2.0 * scene.wall_coefficient * g_perp * ybar
        walls = bool(c.any())
        eps_u = eps * scene.grains.D
        G = g_perp * tan_theta
        inv_w = 1.0 / w
        eps2 = eps * eps

        def face_rates(u):
            x = np.empty(n)
            x[:-1] = u[:-1] - u[1:]
            x[-1] = u[-1]
            return x / dy

        def rhs(_t, u):
            gam = face_rates(u)
            tau = tau_y * gam / np.sqrt(gam * gam + eps2) + nu * gam
            div = tau.copy()
            div[1:] -= tau[:-1]
            out = G - div * inv_w
            if walls:
                out -= c * u / np.sqrt(u * u + eps_u * eps_u)
            return out

        def jac(_t, u):
            gam = face_rates(u)
            r2 = gam * gam + eps2
            k = (tau_y * eps2 / (r2 * np.sqrt(r2)) + nu) / dy  # d tau_f / d u_f
            main = -k * inv_w
            main[1:] -= k[:-1] * inv_w[1:]
            if walls:
                s2 = u * u + eps_u * eps_u
                main -= c * eps_u * eps_u / (s2 * np.sqrt(s2))
            upper = k[:-1] * inv_w[:-1]   # d rhs_i / d u_{i+1}
            lower = k[:-1] * inv_w[1:]    # d rhs_{i+1} / d u_i
            return sp.diags((lower, main, upper), (-1, 0, 1), shape=(n, n), format="csc")

        return rhs, jac

    # -- reading -------------------------------------------------------------------------------
    def _thickness(self, scene, data: RegularizedData, g_perp):
        """``(h, gamma_b)``: thickness [m] and basal shear rate [1/s] (see the module
        docstring)."""
        n, dy, u = data.n_free, data.dy, data.u
        gam = (u[:n] - u[1:n + 1]) / dy  # faces 0..n-1 (face n-1 joins the last free node)
        tau_y, nu = self._faces(scene, data, g_perp)
        eps = self._eps(scene)
        excess = tau_y * (gam / np.sqrt(gam * gam + eps * eps) - 1.0) + nu * gam
        front = data.front
        sheared = n - 1 if front >= 0 else n  # faces with a viscous law
        flowing = np.flatnonzero(excess[:sheared] > 0.0)
        if front >= 0 and (flowing.size == 0 and front == 0 or
                           flowing.size and flowing[-1] == front - 1):
            gmax = self._front_gamma_max(scene, data, g_perp)
            ell = dy * min(max(gam[-1] / gmax, 0.0), 1.0)
            if front == 0 and ell == 0.0:
                return 0.0, 0.0
            return front * dy + ell, (gmax if ell > 0.0 else float(gam[-2]))
        if flowing.size == 0:
            return 0.0, 0.0
        f = int(flowing[-1])
        if f == n - 1:  # the bottom face of the column flows
            if data.floor:
                M = data.M
                return scene.H, (4.0 * u[M - 1] - u[M - 2]) / (2.0 * dy)
            return (f + 1.0) * dy, float(gam[f])
        frac = excess[f] / (excess[f] - excess[f + 1])
        frac = min(max(frac, 0.0), 1.0)
        return (f + 0.5 + frac) * dy, float(gam[f] + frac * (gam[f + 1] - gam[f]))

    def _state(self, scene, t, data: RegularizedData, h_old, dt, g_perp=None):
        gp = scene.g_perp(t) if g_perp is None else g_perp
        h, gb = self._thickness(scene, data, gp)
        dy, u = data.dy, data.u
        y = np.arange(data.M + 1) * dy
        if h > 0.0:
            keep = y < h * (1.0 - 1e-12)
            ys = np.concatenate((y[keep], [h]))
            us = np.concatenate((u[keep], [0.0]))
            n = data.n_free
            gam = (u[:n] - u[1:n + 1]) / dy
            gmax = max(float(gam[:n - 1 if data.front >= 0 else n].max(initial=0.0)), gb)
            q = float(np.sum(0.5 * (us[1:] + us[:-1]) * np.diff(ys)))
        else:
            ys, us, gb, gmax, q = np.zeros(1), np.zeros(1), 0.0, 0.0, 0.0
        e = d = 0.0
        on_floor = scene.H is not None and h >= scene.H
        if h_old is None:
            mode = "rest" if h == 0.0 else ("floor" if on_floor else "bypass")
        else:
            dh = h - h_old
            if dt:
                e, d = max(dh, 0.0) / dt, max(-dh, 0.0) / dt
            if h == 0.0:
                mode = "rest"
            elif on_floor:
                mode = "floor"
            elif dh > 1e-12 * max(h, dy):
                mode = "entrain"
            elif dh < -1e-12 * max(h, dy):
                mode = "detrain"
            else:
                mode = "bypass"
        return State(t=t, h=h, y=ys, u=us, e=e, d=d, mode=mode, surface_velocity=float(us[0]),
                     discharge=q, basal_shear_rate=float(gb), max_shear_rate=gmax, data=data)


def _too_many(form: Regularized, t_new: float):
    from lcp_basal.errors import ConvergenceError
    return ConvergenceError(f"regularized: more than max_events = {form.max_events} front events "
                            f"in the step to t = {t_new:.6g} s; use a smaller dt", None,
                            {"t": t_new})
