"""Scenes: what is simulated (grains, bed, walls, floor, inclination protocol, initial state).

A :class:`Scene` carries only what it needs: no ``walls`` means no wall-friction term and no ``W``;
no ``floor`` means a bottomless bed. Scenes are built in Python or read from TOML
(:func:`load_scene`), and every path goes through the same validation, which refuses malformed
input and physically ill-posed scenes with a message naming the value, the valid range and the fix.

TOML layout (every table but ``[walls]``, ``[floor]`` and ``[run]`` is required)::

    name = "my-scene"                  # optional
    description = "..."                # optional
    reference = "..."                  # optional
    g = 9.81                           # optional [m s^-2]

    [grains]
    tan_phi_c = 0.26                   # critical friction coefficient [-]
    chi = 1.51                         # mu(I) viscosity coefficient [-]
    D = 0.1                            # grain diameter [m]

    [bed]
    kind = "brittle"                   # "fragile" or "brittle"
    tan_phi_e = 0.28                   # erosion resistance, brittle only [-]
    tan_phi_p = 0.40                   # optional peak strength of the bed interior [-]

    [walls]                            # optional: channel side walls
    W = 0.04                           # channel width [m]
    mu_w = 0.212                       # grain-wall friction coefficient [-]

    [floor]                            # optional: rigid floor
    H = 9.6                            # depth of the floor below the free surface [m]

    [protocol]
    theta_deg = 17.0                   # constant inclination [deg], or instead:
    # schedule = [{t = 0.0, theta_deg = 17.0}, {t = 60.0, theta_deg = 0.0, ramp = 0.0}]

    [initial]
    state = "rest"                     # "rest", "steady" or "profile"
    # theta_deg = 17.0, h = 9.6        # steady: inclination it is steady at, optional thickness
    # y = [...], u = [...]             # profile: depths from 0 to h [m] and velocities [m/s]

    [run]                              # optional defaults for simulate() and the CLI
    t_end = 40.0                       # [s]
    dt = 0.05                          # [s]
    cells = 200
    save_times = [5.0, 20.0, 40.0]     # times of saved velocity profiles [s]
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import reprlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from . import limits, physics
from .errors import SceneError

__all__ = [
    "Grains", "Bed", "Walls", "Floor", "Protocol", "InitialState", "RunSettings", "Scene",
    "load_scene", "scene_from_dict", "builtin_scene_names", "builtin_scene", "get_scene",
]


# ----------------------------------------------------------------------------------------------
# small validation helpers: every message names the value, the valid range and the fix

_REPR = reprlib.Repr()
_REPR.maxstring, _REPR.maxother, _REPR.maxlong = 60, 60, 40
_REPR.maxlist = _REPR.maxtuple = _REPR.maxdict = _REPR.maxset = 6
_REPR.maxlevel = 3


def _short(value: Any) -> str:
    """``repr(value)`` cut to a readable size (a value in a message can be a fuzzed megabyte)."""
    try:
        return _REPR.repr(value)
    except Exception:  # a broken __repr__ of a user's object
        return f"<{type(value).__name__}>"


def _number(where: str, value: Any, *, positive: bool = False, nonnegative: bool = False,
            below: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise SceneError(f"{where} = {_short(value)} has type {type(value).__name__}; a number is "
                         f"required (write it without quotes, e.g. {where.split('.')[-1]} = 0.5)")
    try:
        x = float(value)
    except OverflowError:  # an integer beyond the float range
        raise SceneError(f"{where} = {_short(value)} is too large for a float (at most "
                         f"{np.finfo(float).max:.3g}); give a physical value in SI units") \
            from None
    if not math.isfinite(x):
        raise SceneError(f"{where} = {x} is not finite; give a finite number")
    if positive and x <= 0.0:
        raise SceneError(f"{where} = {x} must be > 0; give a positive value in SI units")
    if nonnegative and x < 0.0:
        raise SceneError(f"{where} = {x} must be >= 0; give a non-negative value")
    if below is not None and x >= below:
        raise SceneError(f"{where} = {x} must be < {below}; give a smaller value")
    return x


def _check_keys(where: str, data: Mapping, required: Sequence[str], optional: Sequence[str]):
    if not isinstance(data, Mapping):
        raise SceneError(f"[{where}] must be a table (a TOML section or a dict), got "
                         f"{type(data).__name__} {_short(data)}")
    allowed = set(required) | set(optional)
    unknown = sorted((k for k in data if k not in allowed), key=str)
    if unknown:
        raise SceneError(f"unknown key(s) {limits.shorten(unknown)} in [{where}]; valid keys are "
                         f"{sorted(allowed)} (check the spelling)")
    missing = [k for k in required if k not in data]
    if missing:
        raise SceneError(f"missing key(s) {missing} in [{where}]; add them (required keys: "
                         f"{list(required)})")


# ----------------------------------------------------------------------------------------------
# the parts of a scene


@dataclass(frozen=True)
class Grains:
    """The granular material (linearised mu(I) rheology, eq. 2.2).

    Parameters
    ----------
    tan_phi_c : float
        Critical (residual) friction coefficient [-], ``>= 0``.
    chi : float
        Dimensionless viscosity coefficient [-], ``> 0``.
    D : float
        Grain diameter [m], ``> 0``.
    """

    tan_phi_c: float
    chi: float
    D: float

    def __post_init__(self):
        object.__setattr__(self, "tan_phi_c",
                           _number("grains.tan_phi_c", self.tan_phi_c, nonnegative=True))
        object.__setattr__(self, "chi", _number("grains.chi", self.chi, positive=True))
        object.__setattr__(self, "D", _number("grains.D", self.D, positive=True))


@dataclass(frozen=True)
class Bed:
    """The erodible bed below the flow.

    Parameters
    ----------
    kind : {"fragile", "brittle"}
        A fragile bed resists erosion no more than sustained shear (``tan_phi_e = tan_phi_c``, so
        the basal shear rate is always zero); a brittle bed has an excess resistance
        ``tan_phi_e > tan_phi_c``.
    tan_phi_e : float or None
        Erosion resistance [-]; required for a brittle bed, omitted for a fragile one.
    tan_phi_p : float or None
        Peak strength of the bed interior [-] (eq. 5.19-5.21); ``None`` means infinitely strong.
    """

    kind: str
    tan_phi_e: float | None = None
    tan_phi_p: float | None = None

    def __post_init__(self):
        if self.kind not in ("fragile", "brittle"):
            raise SceneError(f"bed.kind = {_short(self.kind)} is not a bed kind; choose 'fragile' "
                             "(tan_phi_e = tan_phi_c) or 'brittle' (give tan_phi_e > tan_phi_c)")
        if self.kind == "brittle":
            if self.tan_phi_e is None:
                raise SceneError("bed.kind = 'brittle' needs bed.tan_phi_e (the erosion "
                                 "resistance, > grains.tan_phi_c); add it or use kind = 'fragile'")
            object.__setattr__(self, "tan_phi_e", _number("bed.tan_phi_e", self.tan_phi_e,
                                                          nonnegative=True))
        elif self.tan_phi_e is not None:
            raise SceneError(f"bed.tan_phi_e = {_short(self.tan_phi_e)} given for a fragile bed, "
                             "whose erosion resistance is tan_phi_c by definition; remove it, or "
                             "set kind = 'brittle'")
        if self.tan_phi_p is not None:
            object.__setattr__(self, "tan_phi_p", _number("bed.tan_phi_p", self.tan_phi_p,
                                                          nonnegative=True))

    @property
    def fragile(self) -> bool:
        """True for a fragile bed."""
        return self.kind == "fragile"


@dataclass(frozen=True)
class Walls:
    """Smooth channel side walls with Coulomb friction ``tau_w = mu_w sigma``.

    Parameters
    ----------
    W : float
        Channel width [m], ``> 0``.
    mu_w : float
        Grain-wall friction coefficient [-], ``> 0`` (frictionless walls: omit ``[walls]``).
    """

    W: float
    mu_w: float

    def __post_init__(self):
        object.__setattr__(self, "W", _number("walls.W", self.W, positive=True))
        mu = _number("walls.mu_w", self.mu_w, nonnegative=True)
        if mu == 0.0:
            raise SceneError("walls.mu_w = 0 makes the walls frictionless, which is the same as "
                             "having none; remove the [walls] table (then no W is needed)")
        object.__setattr__(self, "mu_w", mu)


@dataclass(frozen=True)
class Floor:
    """A rough rigid floor at depth ``H`` [m] below the free surface (no slip there)."""

    H: float

    def __post_init__(self):
        object.__setattr__(self, "H", _number("floor.H", self.H, positive=True))


@dataclass(frozen=True)
class Protocol:
    """Inclination history theta(t).

    The schedule is a list of ``(t, theta_deg, ramp)`` points: at time ``t`` [s] the inclination
    starts to move from its previous value to ``theta_deg`` [deg], linearly over ``ramp`` [s]
    (``ramp = 0``: an abrupt step, as in the seesaw experiments). The first point is at ``t = 0``
    and sets the inclination the run starts with (its ramp is ignored).

    Build with :meth:`constant` or :meth:`steps`.
    """

    schedule: tuple[tuple[float, float, float], ...]

    def __post_init__(self):
        pts = []
        if len(self.schedule) == 0:
            raise SceneError("protocol.schedule is empty; give at least one point "
                             "{t = 0.0, theta_deg = ...}, or use protocol.theta_deg")
        for k, p in enumerate(self.schedule):
            if len(p) != 3:
                raise SceneError(f"protocol.schedule[{k}] = {_short(p)} must be "
                                 "(t, theta_deg, ramp)")
            t = _number(f"protocol.schedule[{k}].t", p[0], nonnegative=True)
            th = _number(f"protocol.schedule[{k}].theta_deg", p[1])
            if not 0.0 <= th < 90.0:
                raise SceneError(f"protocol.schedule[{k}].theta_deg = {th} is outside [0, 90) deg; "
                                 "the model describes flows down a slope of 0 <= theta < 90 deg "
                                 "(reverse slopes are not modelled)")
            ramp = _number(f"protocol.schedule[{k}].ramp", p[2], nonnegative=True)
            pts.append((t, th, ramp))
        if pts[0][0] != 0.0:
            raise SceneError(f"protocol.schedule[0].t = {pts[0][0]} must be 0: the first point "
                             "sets the inclination at the start of the run")
        for k in range(1, len(pts)):
            if pts[k][0] <= pts[k - 1][0] or \
                    pts[k][0] < pts[k - 1][0] + (pts[k - 1][2] if k > 1 else 0.0):
                raise SceneError(f"protocol.schedule[{k}].t = {pts[k][0]} starts before the "
                                 f"previous change has finished (t = {pts[k - 1][0]} + ramp "
                                 f"{pts[k - 1][2]}); sort the points by time, one per instant, and "
                                 "space them out")
        object.__setattr__(self, "schedule", tuple(pts))

    @classmethod
    def constant(cls, theta_deg: float) -> "Protocol":
        """A constant inclination ``theta_deg`` [deg]."""
        return cls(((0.0, theta_deg, 0.0),))

    @classmethod
    def steps(cls, points: Sequence[Sequence[float]]) -> "Protocol":
        """From ``[(t, theta_deg), ...]`` or ``[(t, theta_deg, ramp), ...]`` points."""
        pts = []
        for k, p in enumerate(points):
            if not isinstance(p, (tuple, list)) or len(p) not in (2, 3):
                raise SceneError(f"protocol point {k} = {_short(p)} must be (t, theta_deg) or "
                                 "(t, theta_deg, ramp), with t [s], theta_deg [deg], ramp [s]")
            pts.append((p[0], p[1], p[2] if len(p) > 2 else 0.0))
        return cls(tuple(pts))

    def theta_deg(self, t: float) -> float:
        """Inclination at time ``t`` [deg] (right-continuous at steps)."""
        th = self.schedule[0][1]
        for t0, target, ramp in self.schedule[1:]:
            if t < t0:
                break
            if ramp > 0.0 and t < t0 + ramp:
                return th + (target - th) * (t - t0) / ramp
            th = target
        return th

    def theta(self, t: float) -> float:
        """Inclination at time ``t`` [rad]."""
        return math.radians(self.theta_deg(t))

    def breakpoints(self) -> tuple[float, ...]:
        """Times where theta(t) jumps or changes slope [s]; the time loop lands on them."""
        out = set()
        for t0, _, ramp in self.schedule[1:]:
            out.add(t0)
            if ramp > 0.0:
                out.add(t0 + ramp)
        return tuple(sorted(out))

    def theta_deg_range(self) -> tuple[float, float]:
        """Smallest and largest inclination ever reached [deg]."""
        ths = [p[1] for p in self.schedule]
        return min(ths), max(ths)


@dataclass(frozen=True)
class InitialState:
    """The state at ``t = 0``.

    Parameters
    ----------
    state : {"rest", "steady", "profile"}
        ``rest``: no flow (``h = 0``). ``steady``: the stationary profile (4.1)-(4.2) at
        inclination ``theta_deg``, of thickness ``h`` (default: ``H`` when the flow reaches the
        floor, else ``h_c`` over a fragile bed and ``h_e`` over a brittle one, the thicknesses
        reached by entraining). ``profile``: the velocity ``u`` [m/s] at depths ``y`` [m],
        ``y[0] = 0`` (surface) to ``y[-1] = h`` (base, where ``u = 0``).
    """

    state: str = "rest"
    theta_deg: float | None = None
    h: float | None = None
    y: tuple[float, ...] | None = None
    u: tuple[float, ...] | None = None

    def __post_init__(self):
        if self.state not in ("rest", "steady", "profile"):
            raise SceneError(f"initial.state = {_short(self.state)} is not a known initial state; "
                             "choose 'rest', 'steady' (with theta_deg) or 'profile' (with y and u)")
        extra = {"rest": ("theta_deg", "h", "y", "u"), "steady": ("y", "u"),
                 "profile": ("theta_deg", "h")}[self.state]
        for k in extra:
            if getattr(self, k) is not None:
                raise SceneError(f"initial.{k} is not used by initial.state = "
                                 f"{_short(self.state)}; "
                                 "remove it")
        if self.state == "steady":
            if self.theta_deg is None:
                raise SceneError("initial.state = 'steady' needs initial.theta_deg, the inclination "
                                 "[deg] at which the initial flow is steady")
            th = _number("initial.theta_deg", self.theta_deg)
            if not 0.0 <= th < 90.0:
                raise SceneError(f"initial.theta_deg = {th} is outside [0, 90) deg; give the "
                                 "inclination of the initial steady flow in degrees")
            object.__setattr__(self, "theta_deg", th)
            if self.h is not None:
                object.__setattr__(self, "h", _number("initial.h", self.h, positive=True))
        if self.state == "profile":
            if self.y is None or self.u is None:
                raise SceneError("initial.state = 'profile' needs both initial.y (depths [m], from "
                                 "0 at the surface to h at the base) and initial.u (velocities "
                                 "[m/s])")
            y = np.asarray([_number(f"initial.y[{i}]", v) for i, v in enumerate(self.y)])
            u = np.asarray([_number(f"initial.u[{i}]", v) for i, v in enumerate(self.u)])
            if y.size != u.size or y.size < 2:
                raise SceneError(f"initial.y has {y.size} values and initial.u {u.size}; give the "
                                 "same number, at least 2")
            if y[0] != 0.0 or np.any(np.diff(y) <= 0.0):
                raise SceneError("initial.y must start at 0 (the free surface) and increase "
                                 f"strictly; got y[0] = {y[0]} and min step {np.diff(y).min()}")
            if np.any(u < 0.0):
                raise SceneError(f"initial.u has negative values (min {u.min()}); the model has "
                                 "no reverse flow: give u >= 0")
            if u[-1] != 0.0:
                raise SceneError(f"initial.u[-1] = {u[-1]} must be 0 (no slip at the base "
                                 f"y = {y[-1]})")
            object.__setattr__(self, "y", tuple(y.tolist()))
            object.__setattr__(self, "u", tuple(u.tolist()))


@dataclass(frozen=True)
class RunSettings:
    """Default run settings of a scene (overridable in :func:`lcp_basal.simulate`).

    Parameters
    ----------
    t_end : float
        Duration [s].
    dt : float
        Time step [s].
    cells : int
        Number of cells across the flowing layer.
    save_times : tuple of float
        Times at which velocity profiles are saved [s].
    """

    t_end: float = 10.0
    dt: float = 0.01
    cells: int = 200
    save_times: tuple[float, ...] = ()

    def __post_init__(self):
        object.__setattr__(self, "t_end", _number("run.t_end", self.t_end, positive=True))
        object.__setattr__(self, "dt", _number("run.dt", self.dt, positive=True))
        if isinstance(self.cells, bool) or not isinstance(self.cells, (int, np.integer)) \
                or not limits.MIN_CELLS <= self.cells <= limits.MAX_CELLS:
            raise SceneError(f"run.cells = {_short(self.cells)} must be an integer >= "
                             f"{limits.MIN_CELLS} and <= {limits.MAX_CELLS} (MAX_CELLS: a finer "
                             "grid only adds round-off); 200 is the built-in scenes' choice")
        object.__setattr__(self, "cells", int(self.cells))
        st = tuple(_number(f"run.save_times[{i}]", v, nonnegative=True)
                   for i, v in enumerate(self.save_times))
        late = [s for s in st if s > self.t_end]
        if late:
            raise SceneError(f"run.save_times {late} are after run.t_end = {self.t_end}; remove "
                             "them or lengthen the run")
        object.__setattr__(self, "save_times", tuple(sorted(st)))


@dataclass(frozen=True)
class Scene:
    """A complete, validated scene.

    Parameters
    ----------
    grains, bed, protocol : Grains, Bed, Protocol
    walls : Walls or None
        ``None``: no side walls, hence no wall-friction term.
    floor : Floor or None
        ``None``: a bottomless bed.
    initial : InitialState
    g : float
        Gravitational acceleration [m s^-2].
    run : RunSettings
    name, description, reference : str
    """

    grains: Grains
    bed: Bed
    protocol: Protocol
    initial: InitialState = field(default_factory=InitialState)
    walls: Walls | None = None
    floor: Floor | None = None
    g: float = physics.G_DEFAULT
    run: RunSettings = field(default_factory=RunSettings)
    name: str = "custom"
    description: str = ""
    reference: str = ""

    def __post_init__(self):
        for attr, cls in (("grains", Grains), ("bed", Bed), ("protocol", Protocol),
                          ("initial", InitialState), ("run", RunSettings)):
            if not isinstance(getattr(self, attr), cls):
                raise SceneError(f"Scene.{attr} must be a {cls.__name__}, got "
                                 f"{type(getattr(self, attr)).__name__}")
        if self.walls is not None and not isinstance(self.walls, Walls):
            raise SceneError(f"Scene.walls must be a Walls or None, got {type(self.walls).__name__}")
        if self.floor is not None and not isinstance(self.floor, Floor):
            raise SceneError(f"Scene.floor must be a Floor or None, got {type(self.floor).__name__}")
        object.__setattr__(self, "g", _number("g", self.g, positive=True))
        # scales set by keys first (the physics checks compute with them), the derived ones
        # (h_c, h_e, viscous times, S') after; bounds and their derivation: lcp_basal.limits
        limits.check_primary_scales(self)
        self._check_physics()
        limits.check_scene_scales(self)

    # -- derived quantities ------------------------------------------------------------------
    @property
    def tan_phi_c(self) -> float:
        """Critical friction coefficient [-]."""
        return self.grains.tan_phi_c

    @property
    def tan_phi_e(self) -> float:
        """Erosion resistance [-] (``tan_phi_c`` for a fragile bed)."""
        return self.grains.tan_phi_c if self.bed.fragile else self.bed.tan_phi_e

    @property
    def H(self) -> float | None:
        """Floor depth [m] or None."""
        return None if self.floor is None else self.floor.H

    @property
    def W(self) -> float | None:
        """Channel width [m] or None."""
        return None if self.walls is None else self.walls.W

    @property
    def mu_w(self) -> float:
        """Wall friction coefficient [-] (0 without walls)."""
        return 0.0 if self.walls is None else self.walls.mu_w

    @property
    def wall_coefficient(self) -> float:
        """``mu_w / W`` [m^-1], 0 without walls: the wall term is ``2 mu_w g_perp y / W``."""
        return 0.0 if self.walls is None else self.walls.mu_w / self.walls.W

    def tan_theta(self, t: float) -> float:
        """Tangent of the inclination at time ``t`` [-]."""
        return math.tan(self.protocol.theta(t))

    def g_perp(self, t: float) -> float:
        """Normal gravity at time ``t`` [m s^-2]."""
        return float(physics.g_perp(self.protocol.theta(t), self.g))

    def gamma_max(self, h, t: float):
        """Maximum basal shear rate (3.4) for thickness ``h`` at time ``t`` [s^-1]."""
        return physics.gamma_max(h, self.g_perp(t), self.tan_phi_e, self.tan_phi_c,
                                 self.grains.chi, self.grains.D)

    def h_c(self, t: float) -> float:
        """Critical (detrainment-locus) thickness at time ``t`` [m]; inf without walls."""
        if self.walls is None:
            return math.inf
        return float(physics.h_c(self.tan_theta(t), self.tan_phi_c, self.W, self.mu_w))

    def h_e(self, t: float) -> float:
        """Entrainment-locus thickness at time ``t`` [m]; inf without walls."""
        if self.walls is None:
            return math.inf
        return float(physics.h_e(self.tan_theta(t), self.tan_phi_e, self.W, self.mu_w))

    def t_c(self, t: float = 0.0) -> float:
        """Characteristic time (6.1) at time ``t`` [s]; uses ``min(h_c, H)`` as the thickness."""
        hc = min(self.h_c(t), self.H if self.H is not None else math.inf)
        if not math.isfinite(hc) or hc <= 0.0:
            raise SceneError(f"scene {_short(self.name)} has no finite critical thickness at "
                             f"t = {t} "
                             "(no walls and no floor, or tan theta <= tan_phi_c), so t_c (6.1) is "
                             "undefined")
        return physics.t_c(hc, self.g_perp(t), self.grains.chi, self.grains.D)

    def steady_initial_thickness(self) -> float:
        """Thickness of a ``steady`` initial state [m] (see :class:`InitialState`)."""
        ini = self.initial
        if ini.h is not None:
            return ini.h
        tt = math.tan(math.radians(ini.theta_deg))
        wall_h = math.inf
        if self.walls is not None:
            locus = physics.h_c if self.bed.fragile else physics.h_e
            phi = self.tan_phi_c if self.bed.fragile else self.tan_phi_e
            wall_h = float(locus(tt, phi, self.W, self.mu_w))
        if self.H is not None and wall_h >= self.H:
            return self.H
        if math.isfinite(wall_h) and wall_h > 0.0:
            return wall_h
        raise SceneError(
            f"initial.state = 'steady' at theta_deg = {ini.theta_deg} has no thickness implied by "
            "the scene (no floor reached and no wall-friction locus h_e/h_c > 0); give initial.h")

    def _check_physics(self):
        g, b, ini = self.grains, self.bed, self.initial
        if not b.fragile:
            if b.tan_phi_e < g.tan_phi_c:
                raise SceneError(f"bed.tan_phi_e = {b.tan_phi_e} < grains.tan_phi_c = "
                                 f"{g.tan_phi_c}: a bed cannot resist erosion less than sustained "
                                 "shear; give tan_phi_e >= tan_phi_c")
            if b.tan_phi_e == g.tan_phi_c:
                raise SceneError(f"bed.tan_phi_e = tan_phi_c = {g.tan_phi_c} describes a fragile "
                                 "bed; set bed.kind = 'fragile' and remove tan_phi_e")
        if b.tan_phi_p is not None and b.tan_phi_p < self.tan_phi_e:
            raise SceneError(f"bed.tan_phi_p = {b.tan_phi_p} < erosion resistance "
                             f"{self.tan_phi_e}: the peak strength of the bed interior must be at "
                             "least its resistance to erosion (section 5.2)")
        lo, hi = self.protocol.theta_deg_range()
        angles = [lo, hi] + ([ini.theta_deg] if ini.theta_deg is not None else [])
        for th in angles:
            tt = math.tan(math.radians(th))
            if not physics.deposit_is_stable(tt, b.tan_phi_p):
                raise SceneError(
                    f"inclination {th} deg has tan theta = {tt:.4g} >= bed.tan_phi_p = "
                    f"{b.tan_phi_p}: the deposit below the flow would fail (eq. 5.21), which this "
                    f"model does not describe; use theta < {math.degrees(math.atan(b.tan_phi_p)):.3f}"
                    " deg or a stronger bed")
        if self.floor is None and self.walls is None and b.fragile \
                and math.tan(math.radians(hi)) > g.tan_phi_c:
            # at rest or flowing, the zero-shear base of a fragile bed then leaves every depth
            # below overstressed (tan theta > tan_phi_c everywhere, nothing to hold it)
            raise SceneError(
                f"ill-posed scene: a fragile bed tilted to {hi} deg (tan theta = "
                f"{math.tan(math.radians(hi)):.4g} > tan_phi_c = {g.tan_phi_c}) with neither "
                "side walls nor a floor would mobilise its whole infinite depth at once (the "
                "thickness jumps to min(h_c/2, H) = infinity, section 5.2); add [walls] or "
                "[floor], make the bed brittle, or keep theta <= phi_c")
        if ini.state == "steady":
            self._check_steady_initial()
        if ini.state == "profile" and self.H is not None and ini.y[-1] > self.H * (1 + 1e-12):
            raise SceneError(f"initial profile reaches y = {ini.y[-1]} m below the floor "
                             f"H = {self.H} m; end it at y <= H")

    def _check_steady_initial(self):
        ini = self.initial
        h = self.steady_initial_thickness()
        if self.H is not None and h > self.H * (1 + 1e-12):
            raise SceneError(f"initial.h = {h} m is below the floor H = {self.H} m; give h <= H")
        tt = math.tan(math.radians(ini.theta_deg))
        gp = float(physics.g_perp(math.radians(ini.theta_deg), self.g))
        gb = float(physics.steady_basal_shear_rate(h, tt, gp, self.tan_phi_c, self.grains.chi,
                                                   self.grains.D, self.W, self.mu_w))
        gmax = float(physics.gamma_max(h, gp, self.tan_phi_e, self.tan_phi_c, self.grains.chi,
                                       self.grains.D))
        on_floor = self.H is not None and h >= self.H * (1 - 1e-12)
        # gb is a difference of O(1) terms that cancel at h = h_c: judge it against their size
        scale = math.sqrt(gp * h) / (self.grains.chi * self.grains.D) * (
            abs(tt - self.tan_phi_c) + self.mu_w * h / (self.W or 1.0))
        tol = 1e-9 * max(scale, abs(gmax))
        if gb < -tol:
            raise SceneError(f"initial steady state h = {h:.6g} m at {ini.theta_deg} deg would "
                             f"need a negative basal shear rate ({gb:.4g} 1/s): it is thicker than "
                             "h_c and would detrain; give a smaller initial.h")
        if not on_floor and gb > gmax + tol:
            raise SceneError(f"initial steady state h = {h:.6g} m at {ini.theta_deg} deg would "
                             f"need a basal shear rate {gb:.4g} 1/s above the bed's maximum "
                             f"{gmax:.4g} 1/s: it would erode; give "
                             + ("h = h_c (a fragile bed keeps gamma_b = 0)" if self.bed.fragile
                                else "h between h_e and h_c"))

    def replace(self, **changes) -> "Scene":
        """A copy with some fields replaced (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        """The scene as a plain dictionary in the TOML layout (for summaries)."""
        d: dict[str, Any] = {"name": self.name, "description": self.description,
                             "reference": self.reference, "g": self.g,
                             "grains": dataclasses.asdict(self.grains),
                             "bed": {k: v for k, v in dataclasses.asdict(self.bed).items()
                                     if v is not None}}
        if self.walls is not None:
            d["walls"] = dataclasses.asdict(self.walls)
        if self.floor is not None:
            d["floor"] = dataclasses.asdict(self.floor)
        d["protocol"] = {"schedule": [{"t": t, "theta_deg": th, "ramp": r}
                                      for t, th, r in self.protocol.schedule]}
        d["initial"] = {k: (list(v) if isinstance(v, tuple) else v)
                        for k, v in dataclasses.asdict(self.initial).items() if v is not None}
        r = dataclasses.asdict(self.run)
        r["save_times"] = list(r["save_times"])
        d["run"] = r
        return d

    def to_toml(self) -> str:
        """The scene as TOML text that :func:`load_scene` reads back to an equal scene (e.g.
        the fitted scene of :func:`lcp_basal.fit`, for ``lcp-basal run``)."""
        d = self.to_dict()
        lines = [f"{k} = {_toml_value(d[k])}" for k in ("name", "description", "reference", "g")]
        for table in ("grains", "bed", "walls", "floor", "protocol", "initial", "run"):
            if table in d:
                lines.append(f"\n[{table}]")
                lines += [f"{k} = {_toml_value(v)}" for k, v in d[table].items() if v is not None]
        return "\n".join(lines) + "\n"


def _toml_value(v) -> str:
    """One TOML value: a string (JSON's escapes are TOML's basic-string escapes), a number
    (``repr`` round-trips a float; TOML spells infinities ``inf``), a bool, a list or a table."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, (int, float)):
        v = float(v) if isinstance(v, float) else int(v)
        if isinstance(v, float) and not math.isfinite(v):
            return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
        return repr(v)
    if isinstance(v, Mapping):
        return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()
                               if x is not None) + "}"
    return "[" + ", ".join(_toml_value(x) for x in v) + "]"


# ----------------------------------------------------------------------------------------------
# reading scenes


def _protocol_from_dict(p: Mapping) -> Protocol:
    _check_keys("protocol", p, (), ("theta_deg", "schedule"))
    if ("theta_deg" in p) == ("schedule" in p):
        raise SceneError("[protocol] needs exactly one of theta_deg (a constant inclination "
                         "[deg]) or schedule (a list of {t, theta_deg, ramp} points)")
    if "theta_deg" in p:
        th = _number("protocol.theta_deg", p["theta_deg"])
        if not 0.0 <= th < 90.0:
            raise SceneError(f"protocol.theta_deg = {th} is outside [0, 90) deg; the model "
                             "describes flows down a slope of 0 <= theta < 90 deg (reverse slopes "
                             "are not modelled)")
        return Protocol.constant(th)
    sched = p["schedule"]
    if not isinstance(sched, (list, tuple)):
        raise SceneError(f"protocol.schedule = {_short(sched)} must be a list of tables "
                         "{t = ..., theta_deg = ..., ramp = ...}")
    pts = []
    for k, item in enumerate(sched):
        _check_keys(f"protocol.schedule[{k}]", item, ("t", "theta_deg"), ("ramp",))
        pts.append((item["t"], item["theta_deg"], item.get("ramp", 0.0)))
    return Protocol(tuple(pts))


def scene_from_dict(data: Mapping, *, source: str = "<dict>") -> Scene:
    """Build and validate a :class:`Scene` from a dictionary in the TOML layout.

    Raises
    ------
    SceneError
        With a message naming the offending key or value, what is valid, and the fix.
    """
    _check_data_nesting(data)
    _check_keys("scene", data, ("grains", "bed", "protocol"),
                ("name", "description", "reference", "g", "walls", "floor", "initial", "run"))
    for k in ("name", "description", "reference"):
        if k in data and not isinstance(data[k], str):
            raise SceneError(f"{k} = {_short(data[k])} must be a string")
    gr = data["grains"]
    _check_keys("grains", gr, ("tan_phi_c", "chi", "D"), ())
    bed = data["bed"]
    _check_keys("bed", bed, ("kind",), ("tan_phi_e", "tan_phi_p"))
    walls = data.get("walls")
    if walls is not None:
        _check_keys("walls", walls, ("W", "mu_w"), ())
    floor = data.get("floor")
    if floor is not None:
        _check_keys("floor", floor, ("H",), ())
    ini = data.get("initial", {"state": "rest"})
    _check_keys("initial", ini, ("state",), ("theta_deg", "h", "y", "u"))
    for k in ("y", "u"):
        if k in ini and not isinstance(ini[k], (list, tuple)):
            raise SceneError(f"initial.{k} = {_short(ini[k])} must be a list of numbers")
    run = data.get("run", {})
    _check_keys("run", run, (), ("t_end", "dt", "cells", "save_times"))
    if "save_times" in run and not isinstance(run["save_times"], (list, tuple)):
        raise SceneError(f"run.save_times = {_short(run['save_times'])} must be a list of "
                         "times [s]")
    return Scene(
        grains=Grains(**gr),
        bed=Bed(**bed),
        walls=None if walls is None else Walls(**walls),
        floor=None if floor is None else Floor(**floor),
        protocol=_protocol_from_dict(data["protocol"]),
        initial=InitialState(**{k: (tuple(v) if isinstance(v, list) else v)
                                for k, v in ini.items()}),
        run=RunSettings(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in run.items()}),
        g=data.get("g", physics.G_DEFAULT),
        name=data.get("name", Path(source).stem if source != "<dict>" else "custom"),
        description=data.get("description", ""),
        reference=data.get("reference", ""),
    )


# TOML tokens that matter for nesting: comments and strings (skipped), brackets (counted)
_NESTING_TOKENS = re.compile(
    r'#[^\n]*|"""(?:[^"\\]|\\.|"(?!""))*"{3,5}|\'\'\'.*?\'{3,5}|"(?:[^"\\\n]|\\.)*"'
    r"|'[^'\n]*'|[\[\]{}]", re.S)


def _check_text_nesting(text: str, source: str) -> None:
    """Refuse text whose arrays and inline tables nest deeper than a scene can, before the TOML
    parser (which recurses on them) sees it."""
    depth = 0
    for m in _NESTING_TOKENS.finditer(text):
        tok = m.group()
        if tok in ("[", "{"):
            depth += 1
            if depth > limits.MAX_NESTING:
                line = text.count("\n", 0, m.start()) + 1
                raise SceneError(
                    f"{source}: arrays or tables nested more than {limits.MAX_NESTING} deep at "
                    f"line {line}; a scene nests at most {limits.MAX_NESTING} (e.g. protocol = "
                    "{schedule = [{t = 0.0, theta_deg = 17.0}]}): this is not a scene file, "
                    "or a bracket is unbalanced")
        elif tok in ("]", "}"):
            depth = max(depth - 1, 0)


def _check_data_nesting(data: Any, where: str = "scene") -> None:
    """Refuse tables or lists nested deeper than a scene can be (dotted keys, table headers or a
    Python dict), before any message tries to print them."""
    stack = [(data, where, 0)]
    while stack:
        node, path, depth = stack.pop()
        if isinstance(node, Mapping):
            children = [(v, f"{path}.{_short(k) if not isinstance(k, str) else k[:40]}")
                        for k, v in node.items()]
        elif isinstance(node, (list, tuple)):
            children = [(v, f"{path}[{i}]") for i, v in enumerate(node)]
        else:
            continue
        if depth > limits.MAX_NESTING:
            raise SceneError(f"{path} is nested {depth} tables or lists deep; a scene nests at "
                             f"most {limits.MAX_NESTING} (protocol.schedule[k] is a table in a "
                             "list in a table): remove the extra levels")
        for v, p in children:
            if isinstance(v, (Mapping, list, tuple)):
                stack.append((v, p, depth + 1))


def _read_toml_text(text: str, source: str) -> dict:
    try:
        import tomllib
    except ModuleNotFoundError:  # Python < 3.11
        import tomli as tomllib
    _check_text_nesting(text, source)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"{source} is not valid TOML: {exc}") from None
    except RecursionError:  # pragma: no cover - _check_text_nesting refuses what recurses
        raise SceneError(f"{source}: nested too deeply for the TOML parser; a scene nests at "
                         f"most {limits.MAX_NESTING} levels") from None


def _decode_scene_bytes(raw: bytes, source: str) -> str:
    """The text of a scene file: UTF-8 (a byte-order mark is allowed), no NUL bytes."""
    if b"\0" in raw:
        at = raw.index(b"\0")
        raise SceneError(f"{source} is a binary file (a NUL byte at offset {at}), not a TOML "
                         "scene; give a .toml text file or the name of a built-in scene "
                         "(lcp-basal scenes)")
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        raise SceneError(f"{source} is not UTF-8 text: byte {raw[exc.start]:#04x} at offset "
                         f"{exc.start} (line {line}) cannot be decoded ({exc.reason}); TOML files "
                         "are UTF-8: save it as UTF-8 (e.g. iconv -f latin1 -t utf-8)") from None


def load_scene(path: str | Path) -> Scene:
    """Read and validate a scene from a TOML file.

    Errors name the file: ``SceneError("scene.toml: grains.D = -1.0 must be > 0; ...")``. A file
    larger than :data:`lcp_basal.limits.MAX_SCENE_BYTES`, binary, not UTF-8, or nested deeper
    than a scene can be is refused before it is parsed.
    """
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            raw = fh.read(limits.MAX_SCENE_BYTES + 1)
    except OSError as exc:
        raise SceneError(f"cannot read scene file {str(path)!r}: {exc.strerror}; give the path "
                         "to a .toml file or the name of a built-in scene (lcp-basal scenes)") \
            from None
    if len(raw) > limits.MAX_SCENE_BYTES:
        raise SceneError(f"{path} is larger than {limits.MAX_SCENE_BYTES} bytes (MAX_SCENE_BYTES, "
                         "room for an initial profile of MAX_CELLS points); a scene is a small "
                         "text file: check the path")
    text = _decode_scene_bytes(raw, str(path))
    data = _read_toml_text(text, str(path))
    try:
        return scene_from_dict(data, source=str(path))
    except SceneError as exc:
        raise SceneError(f"{path.name}: {exc}") from None


def builtin_scene_names() -> tuple[str, ...]:
    """Names of the built-in scenes (TOML files shipped in ``lcp_basal/scenes``)."""
    from importlib import resources
    files = resources.files("lcp_basal") / "scenes"
    return tuple(sorted(f.name[:-5] for f in files.iterdir() if f.name.endswith(".toml")))


def builtin_scene(name: str) -> Scene:
    """A built-in scene by name (see :func:`builtin_scene_names`)."""
    from importlib import resources
    names = builtin_scene_names()
    if name not in names:
        raise SceneError(f"no built-in scene named {name!r}; choose one of {list(names)} or give "
                         "the path to a .toml file")
    text = (resources.files("lcp_basal") / "scenes" / f"{name}.toml").read_text(encoding="utf-8")
    return scene_from_dict(_read_toml_text(text, name), source=name)


def get_scene(scene: "Scene | str | Path") -> Scene:
    """A Scene from a Scene, a built-in name, or a path to a TOML file."""
    if isinstance(scene, Scene):
        return scene
    if isinstance(scene, Path) or (isinstance(scene, str) and scene.endswith(".toml")):
        return load_scene(scene)
    if isinstance(scene, str):
        return builtin_scene(scene)
    raise SceneError(f"scene = {_short(scene)} must be a Scene, a built-in scene name or a "
                     ".toml path")
