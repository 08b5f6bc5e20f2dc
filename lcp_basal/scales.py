"""The physical scales of a scene: a reference thickness and a velocity scale.

They are what "small" means for a scene, used where a quantity must be judged against the scene
rather than against a fixed metre: the fixed grids' spacing (``cells`` across the reference
thickness) and the error norm of the adaptive time stepping (:mod:`lcp_basal.stepping`), where a
purely relative control would stall at a self-similar start from ``h = 0``.
"""

from __future__ import annotations

import math

from . import physics

__all__ = ["reference_thickness", "reference_velocity", "initial_thickness"]


def initial_thickness(scene) -> float:
    """The thickness of the scene's initial state [m] (0 for a column at rest)."""
    ini = scene.initial
    if ini.state == "steady":
        return scene.steady_initial_thickness()
    if ini.state == "profile":
        return float(ini.y[-1])
    return 0.0


def reference_thickness(scene, fallback_cells: int | None = None) -> float:
    """The thickness [m] the scene's flow reaches: its length scale.

    With a floor, ``H``. Without: the largest of the initial thickness and the steady thickness
    the bed tends to at the steepest inclination of the protocol (``h_c`` over a fragile bed,
    ``h_e`` over a brittle one when positive, else ``h_c``); without walls (brittle bed), the
    similarity thickness (5.18) at ``scene.run.t_end``. A scene that never flows falls back to
    ``fallback_cells`` (default ``scene.run.cells``) grain diameters.
    """
    if scene.H is not None:
        return scene.H
    h0 = initial_thickness(scene)
    th = math.radians(scene.protocol.theta_deg_range()[1])
    tt, gp = math.tan(th), float(physics.g_perp(th, scene.g))
    hb = 0.0
    if scene.walls is not None:
        hc = float(physics.h_c(tt, scene.tan_phi_c, scene.W, scene.mu_w))
        he = float(physics.h_e(tt, scene.tan_phi_e, scene.W, scene.mu_w))
        hb = hc if scene.bed.fragile else (he if he > 0.0 else hc)
    elif not scene.bed.fragile and tt > scene.tan_phi_e:
        from .analytic.similarity import SimilaritySolution
        hb = float(SimilaritySolution(tt, gp, scene.tan_phi_c, scene.tan_phi_e, scene.grains.chi,
                                      scene.grains.D).h(scene.run.t_end))
    h = max(h0, hb)
    cells = scene.run.cells if fallback_cells is None else fallback_cells
    return h if h > 0.0 else cells * scene.grains.D


def reference_velocity(scene) -> float:
    """The scene's velocity scale [m/s]: the surface velocity of the Bagnold profile (4.1)
    without walls, ``(2/3) |tan theta - tan phi_c| (g_perp)^(1/2) h^(3/2) / (chi D)``, at the
    reference thickness and the inclination (over the protocol and the initial state) farthest
    from ``tan phi_c``; never below the free-fall speed over a grain diameter times 1e-6 (a
    scene at exactly ``tan phi_c`` has no driving).
    """
    h = reference_thickness(scene)
    thetas = list(scene.protocol.theta_deg_range())
    if getattr(scene.initial, "theta_deg", None) is not None:
        thetas.append(scene.initial.theta_deg)
    best = 0.0
    for deg in thetas:
        th = math.radians(deg)
        gp = float(physics.g_perp(th, scene.g))
        u = (2.0 / 3.0) * abs(math.tan(th) - scene.tan_phi_c) * math.sqrt(gp) * h ** 1.5 \
            / (scene.grains.chi * scene.grains.D)
        best = max(best, u)
    return max(best, 1e-6 * math.sqrt(scene.g * scene.grains.D))
