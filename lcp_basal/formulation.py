"""The formulation seam: turn (scene, state, dt) into a posed problem and read the state back.

A Formulation is a frozen dataclass whose fields are its discretisation settings. The time loop
(:func:`lcp_basal.simulate`) only talks to this interface; it never imports a formulation by name
(the registry finds them through the ``lcp_basal.formulations`` entry points).

The plugin contract
-------------------
* **Settings.** Fields of the dataclass. A formulation that discretises the column must accept
  ``cells`` (the time loop passes the scene's or the user's count); one that does not sets
  ``takes_cells = False`` and the loop passes nothing.
* **Classes.** ``poses`` lists the problem classes its steps are instances of (the loop checks
  the solver accepts one of them); ``poses = ()`` declares a formulation that integrates its own
  steps and runs without a solver (``solver=None``). ``default_solver`` names the solver used
  when the user gives none.
* **Only the loop solves.** ``pose`` returns a problem, a :class:`Request` (a problem for a
  named solver, e.g. a first step of another class), or ``None`` (then ``advance`` gives the
  state). ``read`` returns the new :class:`State`, or a :class:`Request` (a re-posed step, e.g.
  a front that passed a face), which the loop solves with the same solver and session, timed
  and counted, before calling ``read`` again. A formulation never calls a solver itself.
* **What read gets.** The solved problem and the core's verdict on it: ``solution.status`` is
  SOLVED, ``solution.tol`` the verdict tolerance -- mode labels and snapping (a thickness on
  the floor, a bypass) must use that tolerance, not one of their own.
* ``warm_start`` returns hints for the next solve (a dict; see
  :class:`lcp_basal.solvers.base.WarmStart`).

Adaptive steps (``simulate(..., rtol=...)``, :mod:`lcp_basal.stepping`)
---------------------------------------------------------------------
Every formulation that poses steps can run with error-controlled steps; these optional hooks
make it better at it (the defaults are safe):

* ``extrapolate(scene, start, fine, coarse)``: the Richardson combination ``2 fine - coarse``
  of the two-half-step and the whole-step solutions as a :class:`State` (second order), or
  ``None`` (default: no extrapolation, first order).
* ``switching_function(scene, before, after)``: a continuous number, > 0 while a step from
  ``before`` stays in ``before.mode`` and <= 0 past a switch, to locate switches by a secant
  (default ``None``: bisection on the mode label).
* ``start_exponent(scene, state, t)`` and ``start_mode(scene, state, t)``: how the first step
  from rest departs from its limit (``~ dt^alpha``) and the mode it starts in (default: the
  exponent is measured from two attempts, the mode not checked).
* ``arrested_state(scene, state, t)``: the column at rest at ``t``, for a detraining layer
  thinner than the absolute tolerance whose steps can no longer be solved (default ``None``).
* ``largest_step(scene, state)``: the longest step [s] the formulation's discretisation is
  valid for from ``state`` (default ``inf``); adaptive steps never exceed it (fixed steps are
  the user's choice: the formulation reports a longer one as it sees fit).
* ``locates_events = False`` when mode labels flip from step to step for reasons of the
  discretisation (nothing to locate); ``adaptive_unsupported = "reason"`` refuses adaptive
  steps with that reason.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

__all__ = ["State", "Formulation", "Request", "Repose"]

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
class Request:
    """A problem for the time loop to solve, returned by ``pose`` or ``read``.

    Attributes
    ----------
    problem : object
        The posed problem.
    solver : str or None
        A registered solver name for this problem (e.g. ``enumeration`` for a step of a class
        the run's solver does not accept); ``None``: the run's solver and session.
    reason : str
        Why (reported in the per-step statistics, e.g. ``"front passed a face"``).
    """

    problem: Any
    solver: str | None = None
    reason: str = ""


#: The name ``read`` uses: a re-posed step for the run's solver.
Repose = Request


@dataclass(frozen=True)
class Formulation(abc.ABC):
    """Base class of formulation plugins (see the plugin contract in the module docstring).

    Subclasses set ``name``, ``poses`` (the problem classes their steps are instances of) and
    ``default_solver``, and implement the three methods below.
    """

    name: ClassVar[str] = "formulation"
    poses: ClassVar[tuple[type, ...]] = ()
    default_solver: ClassVar[str | None] = None
    takes_cells: ClassVar[bool] = True
    #: Re-poses allowed in one step before the loop gives up.
    max_requests: ClassVar[int] = 10_000
    #: Adaptive steps locate mode switches (module docstring).
    locates_events: ClassVar[bool] = True
    #: Why this formulation cannot take adaptive steps ("" when it can).
    adaptive_unsupported: ClassVar[str] = ""

    @property
    def needs_solver(self) -> bool:
        """False for a formulation that poses nothing (``poses = ()``)."""
        return bool(self.poses)

    @abc.abstractmethod
    def initial_state(self, scene) -> State:
        """The state at ``t = 0`` from ``scene.initial``."""

    @abc.abstractmethod
    def pose(self, scene, state: State, t_new: float, dt: float):
        """The problem of the step from ``state`` to ``t_new = state.t + dt`` (or a
        :class:`Request`).

        Returns ``None`` when there is nothing for a solver to do (a bed at rest below its
        threshold, or a formulation that integrates its own steps): :meth:`advance` then gives
        the state.
        """

    @abc.abstractmethod
    def read(self, scene, state: State, problem, solution, t_new: float):
        """The state at ``t_new`` from the solved problem, or a :class:`Request` to solve
        next (a re-posed step)."""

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

    # -- adaptive steps (optional; see the module docstring) -----------------------------------
    def extrapolate(self, scene, start: State, fine: State, coarse: State) -> State | None:
        """``2 fine - coarse`` as a State, or None (no local extrapolation)."""
        return None

    def switching_function(self, scene, before: State, after: State) -> float | None:
        """> 0 while a step from ``before`` stays in its mode, <= 0 past a switch; or None."""
        return None

    def start_exponent(self, scene, state: State, t: float) -> float | None:
        """``alpha`` of the first step's departure ``~ dt^alpha`` from rest, or None."""
        return None

    def start_mode(self, scene, state: State, t: float) -> str | None:
        """The mode just after a start from rest at ``t``, or None (not checked)."""
        return None

    def largest_step(self, scene, state: State) -> float:
        """The longest step [s] this formulation's discretisation is valid for from ``state``;
        adaptive steps are capped by it (default: no cap)."""
        return float("inf")

    def arrested_state(self, scene, state: State, t: float) -> State | None:
        """The column at rest at ``t`` after ``state`` (a layer that has stopped), or None."""
        return None
