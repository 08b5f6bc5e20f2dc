"""The formulation seam: turn (scene, state, dt) into a posed problem and read the state back.

A Formulation is a frozen dataclass whose fields are its discretisation settings. The time loop
(:func:`lcp_basal.simulate`) only talks to this interface; it never imports a formulation by name
(the registry finds them through the ``lcp_basal.formulations`` entry points).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

__all__ = ["State", "Formulation"]

#: The modes a step can be in (reported per step in results).
MODES = ("rest", "bypass", "entrain", "detrain", "floor")


@dataclass(frozen=True)
class State:
    """The column at one instant, as every formulation reports it.

    Attributes
    ----------
    t : float
        Time [s].
    h : float
        Flow thickness [m].
    y, u : ndarray
        Depths [m] (from 0 at the surface to ``h``) and velocities [m/s] of the profile.
    e, d : float
        Entrainment and detrainment rates over the step that ended here [m/s].
    mode : str
        One of ``rest, bypass, entrain, detrain, floor``.
    surface_velocity, discharge, basal_shear_rate, max_shear_rate : float
        ``u(0)`` [m/s], ``q = integral of u dy`` [m^2/s], ``-du/dy`` at the base and the largest
        shear rate in the layer [s^-1].
    data : object
        Formulation-private data (e.g. the velocities on its own grid).
    """

    t: float
    h: float
    y: np.ndarray
    u: np.ndarray
    e: float
    d: float
    mode: str
    surface_velocity: float
    discharge: float
    basal_shear_rate: float
    max_shear_rate: float
    data: Any = None


@dataclass(frozen=True)
class Formulation(abc.ABC):
    """Base class of formulation plugins.

    Subclasses set ``name`` and ``poses`` (the problem classes their steps are instances of) and
    implement the three methods below.
    """

    name: ClassVar[str] = "formulation"
    poses: ClassVar[tuple[type, ...]] = ()

    @abc.abstractmethod
    def initial_state(self, scene) -> State:
        """The state at ``t = 0`` from ``scene.initial``."""

    @abc.abstractmethod
    def pose(self, scene, state: State, t_new: float, dt: float):
        """The problem of the step from ``state`` to ``t_new = state.t + dt``.

        Returns ``None`` when there is nothing for a solver to do (a bed at rest below its
        threshold, or a step the formulation takes itself): :meth:`advance` then gives the state.
        """

    @abc.abstractmethod
    def read(self, scene, state: State, problem, solution, t_new: float) -> State:
        """The state at ``t_new`` from the solved problem."""

    def advance(self, scene, state: State, t_new: float, dt: float) -> State:
        """The state at ``t_new`` when ``pose`` returned ``None``; by default the column stays
        at rest."""
        from dataclasses import replace
        return replace(state, t=t_new, e=0.0, d=0.0, mode="rest")

    def solver_defaults(self, solver_name: str) -> dict:
        """Settings this formulation recommends for the solver registered as ``solver_name``
        (used by :func:`lcp_basal.simulate` unless the user passes their own)."""
        return {}

    def warm_start(self, state: State, previous: State) -> dict | None:
        """Hints for the next solve (solvers may ignore them)."""
        return None
