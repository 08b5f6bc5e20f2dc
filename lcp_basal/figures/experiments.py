"""The three model runs compared with experiments in section 6 (figures 3 d-f and 4).

* ``fragile``: ``columbia-fragile-start`` (Capart et al. 2015), blue in figure 4;
* ``brittle``: ``trento-brittle-start`` (Larcher et al. 2018), red;
* ``decelerating``: ``columbia-decelerating``, green.

Every quantity is normalised as in the paper by the *critical-base* steady state: the stationary
state (4.1)-(4.2) of thickness ``h_c`` (``gamma_b = 0``) at the final inclination, and time by
``t_c`` (6.1) of that ``h_c``. One run per case serves both figures: profiles saved every
120 ms up to ``1.5 t_c`` (figure 3), series up to ``T_END`` ``t_c`` (figure 4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from lcp_basal.figures._common import Resolution, run

__all__ = ["Experiment", "EXPERIMENTS", "SteadyScales", "steady_scales", "steady_max_shear_rate",
           "experiment_run", "RESOLUTION", "PROFILE_INTERVAL", "PROFILE_SPAN", "T_END"]

#: quick? -> resolution of the three runs
RESOLUTION = {False: Resolution(dt=0.005, cells=200), True: Resolution(dt=0.02, cells=50)}
#: interval between saved profiles [s] (figure 3: "at intervals 120 ms")
PROFILE_INTERVAL = 0.12
#: profiles are saved up to this multiple of t_c (figure 3 colour scale 0 to 1.5)
PROFILE_SPAN = 1.5
#: duration of the runs in units of t_c
T_END = 5.0


@dataclass(frozen=True)
class Experiment:
    key: str
    scene_name: str
    colour: str
    label: str
    theta_label: str


EXPERIMENTS = {
    "fragile": Experiment("fragile", "columbia-fragile-start", "tab:blue",
                          "fragile start (Columbia)", "θ = 27.4° from rest"),
    "brittle": Experiment("brittle", "trento-brittle-start", "tab:red",
                          "brittle start (Trento)", "θ = 41.4° from rest"),
    "decelerating": Experiment("decelerating", "columbia-decelerating", "tab:green",
                               "decelerating (Columbia)",
                               "θ = 27.4° → 25.8° from steady flow"),
}


def steady_max_shear_rate(Gamma: float, gamma_b: float) -> float:
    """Largest shear rate of the stationary profile (4.1) [s^-1].

    Its shear rate is ``eta^(1/2) (Gamma (1 - eta) + gamma_b)``, largest at
    ``eta* = (Gamma + gamma_b) / (3 Gamma)`` when that is inside the layer (``2 Gamma / (3 sqrt 3)``
    at ``eta* = 1/3`` for ``gamma_b = 0``), else at the base where it is ``gamma_b``.
    """
    if Gamma <= 0.0:
        return gamma_b
    eta = (Gamma + gamma_b) / (3.0 * Gamma)
    if eta >= 1.0:
        return gamma_b
    return math.sqrt(eta) * (Gamma * (1.0 - eta) + gamma_b)


@dataclass(frozen=True)
class SteadyScales:
    """A stationary state's ``h`` [m], surface velocity [m/s], ``q`` [m^2/s], max shear rate
    [1/s], plus the critical time ``t_c`` [s] and the state itself (for its profile)."""

    h: float
    surface_velocity: float
    discharge: float
    max_shear_rate: float
    t_c: float
    state: object

    def normalise(self, name: str, values):
        """``values / scale`` for a Result series ``name``."""
        scale = {"h": self.h, "surface_velocity": self.surface_velocity,
                 "discharge": self.discharge, "max_shear_rate": self.max_shear_rate}[name]
        return np.asarray(values, dtype=float) / scale


def steady_scales(scene, h: float | None = None) -> SteadyScales:
    """Stationary state of thickness ``h`` (default ``h_c``) at the scene's final inclination."""
    from lcp_basal.analytic import stationary_state
    t_final = max(scene.protocol.breakpoints(), default=0.0)
    h = scene.h_c(t_final) if h is None else h
    state = stationary_state(h, scene.tan_theta(t_final), scene.g_perp(t_final),
                             scene.tan_phi_c, scene.grains.chi, scene.grains.D, scene.W,
                             scene.mu_w)
    return SteadyScales(h=state.h, surface_velocity=state.surface_velocity, discharge=state.q,
                        max_shear_rate=steady_max_shear_rate(state.Gamma, state.gamma_b),
                        t_c=scene.t_c(t_final), state=state)


def profile_times(t_c: float) -> tuple:
    """0.12 s, 0.24 s, ... up to ``PROFILE_SPAN t_c``."""
    n = int(math.floor(PROFILE_SPAN * t_c / PROFILE_INTERVAL + 1e-9))
    return tuple(round(PROFILE_INTERVAL * k, 10) for k in range(1, n + 1))


@lru_cache(maxsize=8)
def experiment_run(key: str, quick: bool = False):
    """``(scene, result, scales)`` of one case; cached (figures 3 and 4 share the runs)."""
    import lcp_basal
    exp = EXPERIMENTS[key]
    scene = lcp_basal.builtin_scene(exp.scene_name)
    scales = steady_scales(scene)
    res = RESOLUTION[quick]
    result = run(scene, T_END * scales.t_c, res.dt, res.cells, profile_times(scales.t_c))
    return scene, result, scales
