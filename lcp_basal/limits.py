r"""Refusal before the work: run sizes and parameter scales, checked before the first step.

Everything here raises :class:`~lcp_basal.errors.SceneError` with a message that names the key
or flag, its value, the valid range and the fix. :func:`check_run` is called by
:func:`lcp_basal.simulate` before the formulation is built; the scale checks that do not
depend on the run (:func:`check_scene_scales`) are part of scene validation
(:class:`lcp_basal.scene.Scene`).

Run sizes
---------
* **Steps.** A run takes about ``t_end/dt`` steps plus one per landmark (inclination change,
  save time) it lands on. More than :data:`MAX_STEPS` (``10**7``) is refused unless the caller
  asks for it (``max_steps``, ``--max-steps``); whatever is asked, more than ``2**52`` is refused,
  since the times ``n dt`` of the grid are then no longer distinct floats.
* **dt > t_end** is refused: the run would take no full step (the time grid drops a final
  step shorter than ``1e-9 dt``, so it could end with 0 steps). ``dt = t_end`` is one step
  (``lcp-basal list`` probes pairs that way).
* **Cells.** At least :data:`MIN_CELLS` (every built-in formulation's minimum, checked here
  before the formulation is built) and at most :data:`MAX_CELLS`: a finer grid is not more
  accurate (see :data:`MAX_CELLS`).
* **Scene file.** At most :data:`MAX_SCENE_BYTES`, valid UTF-8 text without NUL bytes, nested at
  most :data:`MAX_NESTING` containers deep (checked on the text before the TOML parser recurses,
  and on the parsed tables).

Parameter scales (where the bounds come from)
---------------------------------------------
The model computes with a handful of scales (DESIGN.md section 1, the moving grid's
coefficients in ``formulations/moving_grid.py``):

* every length ``L`` of the scene -- ``D``, ``chi D``, ``H``, ``W``, the wall length
  ``W/mu_w``, the loci ``h_c = (tan theta - tan phi_c) W/mu_w`` and ``h_e``, an initial ``h``
  (steady thickness, end of a given profile) and, for a brittle bed, the similarity thickness
  (5.18) after the shortest and the longest step of the run and at ``t_end`` -- enters as
  ``L^{3/2}`` and ``L^{-3/2}`` (the diffusion coefficient ``chi D g_perp^{1/2}/h^{3/2}``);
* the diffusivity ``kappa = chi D g_perp^{1/2}`` [m^{3/2} s^-1];
* every length taken as a possible thickness of the layer (the loci are ``W/mu_w`` times an
  O(1) factor, a fragile bed jumps to ``h_c/2`` or ``H``): its viscous time
  ``t_v(L) = L^{3/2}/kappa``, the velocity scale
  ``g_perp t_v(L)`` and the shear-rate scale ``g_perp t_v(L)/L = (g_perp L)^{1/2}/(chi D)``
  (``gamma_max`` is ``(tan phi_e - tan phi_c)`` times it);
* the accelerations ``g``, ``g_perp = g cos theta``, the driving ``g_perp |tan theta -
  tan phi_c|``, the erosion resistance ``g_perp (tan phi_e - tan phi_c)`` and the peak
  strength ``g_perp tan phi_p``;
* the dimensionless groups ``S' = (tan theta - tan phi_c)/(tan phi_e - tan phi_c)`` and
  ``S' - 1 = (tan theta - tan phi_e)/(tan phi_e - tan phi_c)`` (5.16);
* per run: ``dt``, ``t_end``, the ratio ``dt/t_v(L)`` and the moving grid's band coefficient
  ``k = dt c(L)/deta^2 = (dt/t_v(L)) N^2`` for the longest step ``dt`` and the shortest one
  (``1e-9 dt``: closer landmarks are merged into the grid), and the step's velocity scale
  ``g_perp |tan theta - tan phi_c| dt``.

Each of these is a product of a few of the others, and the code combines them further: a step
multiplies up to three of them in one expression (a velocity times ``k`` times a cell width; the
Jacobian of ``regularized``, a diffusivity over a squared cell width; a shear rate times a
length times a rate in the verdict). The bound that keeps every such product a finite normal
float without a case-by-case analysis is: **every scale ``s`` and its cube are finite and
normal**,

    (2.2e-308)^(1/3) = 2.8e-103  <=  |s|  <=  5.6e102 = (1.8e308)^(1/3)     (SCALE_MIN, SCALE_MAX)

(``s = 0`` is allowed where the model has it exactly, e.g. ``tan theta = tan phi_c``). Then the
product or quotient of any three scales is finite and normal. The square (products of two) was
the first choice and is not enough: the stress fuzz found ``regularized``'s BDF Jacobian
exactly singular at ``H = 1e-80`` m, inside the square bound and outside the cube bound. For a
length the scale is ``L^{3/2}``, so ``4.3e-69 m <= L <= 3.2e68 m`` (:data:`LENGTH_MIN`,
:data:`LENGTH_MAX`). Every scale is
evaluated as a base-10 logarithm, so checking it can itself neither overflow nor underflow.
Physical scenes are hundreds of orders of magnitude inside these bounds (the stress suite's
extremes: ``chi = 1e-6 .. 1e4``, ``W = 1e-4 .. 1e3`` m, ``dt = 1e-6 .. 10 t_c``,
``tan phi_e - tan phi_c = 1e-8``, ``theta = 89.9`` deg); what they refuse are typos of units
and fuzzed values, which used to end in a ``ZeroDivisionError`` or ``OverflowError`` deep inside
a step, or in a run that "succeeded" on numbers that meant nothing.

These bounds are about representability, not accuracy: a scene inside them may still be too
stiff or too far from the solver's precision, and then the core's verdict rejects the step
(:class:`~lcp_basal.errors.ConvergenceError`, with the partial result).
"""

from __future__ import annotations

import math
import sys
from typing import Iterable, Sequence

import numpy as np

from .errors import SceneError

__all__ = ["check_run", "check_scene_scales", "MAX_STEPS", "MAX_CELLS", "MIN_CELLS",
           "MAX_NESTING", "MAX_SCENE_BYTES", "SCALE_MIN", "SCALE_MAX", "LENGTH_MIN",
           "LENGTH_MAX", "scene_lengths", "shorten"]

#: Default largest number of steps of a run (``max_steps=None``). 100 times the longest run of
#: the test suite (1e5 steps at steady state); the fastest pair (``moving_grid/enumeration``)
#: takes about 0.7 ms a step at N = 200 on the reference machine, so 1e7 steps are about two
#: hours, and the per-step series of the result (about 15 float64 each) fill 1.2 GB. A run
#: asking for more is almost always a ``dt`` given in the wrong unit; pass ``max_steps`` (CLI
#: ``--max-steps``) to run it anyway.
MAX_STEPS = 10_000_000

#: Hard limit on the steps, whatever ``max_steps`` says: beyond ``2**52`` steps the grid times
#: ``n dt`` are no longer distinct floats (``dt/t_end`` below the float epsilon).
HARD_MAX_STEPS = 2 ** 52

#: Largest number of cells across the layer. Refining the grid beyond it makes the answer
#: worse, not better: the second difference ``(v_{i+1} - 2 v_i + v_{i-1})/deta^2`` carries a
#: relative round-off ``eps N^2`` (2.2e-4 at N = 1e6), far above the O(N^-2) truncation error
#: it is meant to reduce (the two cross near N ~ eps^(-1/4) ~ 1e4). It is also 10 times the
#: largest grid the benchmark and the stress suite run (1e5, 13 s for 200 steps); a state of
#: 1e6 cells is 16 MB and a step takes about a second.
MAX_CELLS = 1_000_000

#: Fewest cells every built-in formulation accepts (``moving_grid``, ``moving_grid_linear``,
#: ``fixed_grid`` and ``regularized`` each refuse fewer in their settings: a surface half cell,
#: interior nodes and a three-node one-sided basal difference). Checked here too so that the
#: refusal names ``--cells`` and comes before any formulation is built.
MIN_CELLS = 4

#: Deepest nesting of containers (tables, arrays, inline tables) a scene has:
#: ``protocol = {schedule = [{t = 0.0, theta_deg = 17.0}]}`` is 3 (a table, its array, the
#: array's inline table). Deeper input cannot be a scene; TOML parsers recurse on it.
MAX_NESTING = 3

#: Largest scene file [bytes]. The largest thing a scene holds is an initial profile, at most
#: ``MAX_CELLS + 1`` points of (y, u), about 25 characters each: 50 MB.
MAX_SCENE_BYTES = 64 * 2 ** 20



def _cube_root_bounds() -> tuple[float, float]:
    lo, hi = sys.float_info.min ** (1.0 / 3.0), sys.float_info.max ** (1.0 / 3.0)
    while lo ** 3 < sys.float_info.min:
        lo = math.nextafter(lo, math.inf)
    while not math.isfinite(hi ** 3):
        hi = math.nextafter(hi, 0.0)
    return lo, hi


#: Smallest and largest magnitude of a scale: the cube roots of the normal float range, so that
#: a scale's cube (and the product of any three scales) is a finite normal float.
SCALE_MIN, SCALE_MAX = _cube_root_bounds()  # 2.81e-103, 5.64e102
#: Their base-10 logarithms (the checks work on logarithms).
LOG_SCALE_MIN = math.log10(SCALE_MIN)
LOG_SCALE_MAX = math.log10(SCALE_MAX)
#: Smallest and largest length [m]: ``L^{3/2}`` within ``[SCALE_MIN, SCALE_MAX]``.
LENGTH_MIN = 10.0 ** (LOG_SCALE_MIN / 1.5)
LENGTH_MAX = 10.0 ** (LOG_SCALE_MAX / 1.5)

#: The time grid merges landmarks closer than this fraction of dt (simulate.time_grid), so it
#: is the shortest step a run can take, relative to dt.
SHORTEST_STEP = 1e-9


# ----------------------------------------------------------------------------------------------
# formatting


def shorten(items: Sequence, first: int = 5) -> str:
    """``['a', 'b', 'c', ... and 49997 more (50000 in all)]``: a list for a message, cut after
    ``first`` items, each item's repr cut to 40 characters."""
    items = list(items)
    shown = [_cut(repr(x), 40) for x in items[:first]]
    if len(items) > first:
        return f"[{', '.join(shown)}, ... and {len(items) - first} more ({len(items)} in all)]"
    return f"[{', '.join(shown)}]"


def _cut(text: str, n: int) -> str:
    return text if len(text) <= n else text[:n - 3] + "..."


def _fmt_log(lg: float) -> str:
    """``10**lg`` formatted, also where it is not a float (``1.2e+400``)."""
    if math.isinf(lg):
        return "0" if lg < 0 else "inf"
    e = math.floor(lg)
    m = 10.0 ** (lg - e)
    if m >= 9.995:
        m, e = 1.0, e + 1
    return f"{m:.3g}e{e:+03d}"


def _log10(x: float) -> float:
    x = abs(float(x))
    return -math.inf if x == 0.0 else (math.inf if not math.isfinite(x) else math.log10(x))


def _range_text(unit: str, power: float = 1.0) -> str:
    lo, hi = LOG_SCALE_MIN / power, LOG_SCALE_MAX / power
    return f"[{_fmt_log(lo)}, {_fmt_log(hi)}]{(' ' + unit) if unit else ''}"


def _join(*parts: str) -> str:
    """``"a = 1, b = 2"`` from parts that are themselves such lists, each key once."""
    seen, out = set(), []
    for part in parts:
        for item in part.split(", "):
            if item.split(" = ")[0] not in seen:
                seen.add(item.split(" = ")[0])
                out.append(item)
    return ", ".join(out)


def _scale_ok(lg: float) -> bool:
    return LOG_SCALE_MIN <= lg <= LOG_SCALE_MAX


# ----------------------------------------------------------------------------------------------
# the scene's scales


class _Length:
    """A length of the scene: its label (``floor.H``, ``h_c at 27.4 deg``), its log10 [m], and
    the keys that set it (``None``: the label is the key)."""

    __slots__ = ("label", "log", "keys")

    def __init__(self, label: str, log: float, keys: str | None):
        self.label, self.log, self.keys = label, log, keys

    @property
    def source(self) -> str:
        """The keys that set it, for a message."""
        return self.keys or f"{self.label} = {_fmt_log(self.log)} m"


def _angles(scene) -> list[float]:
    """The inclinations [deg] at which the scale extremes occur (the protocol's extremes and an
    initial steady inclination): every scale below is monotonic in theta."""
    lo, hi = scene.protocol.theta_deg_range()
    out = sorted({lo, hi})
    th0 = scene.initial.theta_deg
    if th0 is not None and th0 not in out:
        out.append(th0)
    return out


def _g_perp_log(scene, th: float) -> float:
    return _log10(scene.g) + _log10(math.cos(math.radians(th)))


def primary_lengths(scene) -> list[_Length]:
    """The lengths set directly by keys: ``D``, ``chi D``, ``H``, ``W``, ``W/mu_w``, the end of an
    initial profile."""
    g = scene.grains
    out = [_Length("grains.D", _log10(g.D), None),
           _Length("chi D", _log10(g.chi) + _log10(g.D),
                   f"grains.chi = {g.chi:g}, grains.D = {g.D:g} m")]
    if scene.floor is not None:
        out.append(_Length("floor.H", _log10(scene.H), None))
    if scene.walls is not None:
        w = scene.walls
        out.append(_Length("walls.W", _log10(w.W), None))
        out.append(_Length("the wall length W/mu_w", _log10(w.W) - _log10(w.mu_w),
                           f"walls.W = {w.W:g} m, walls.mu_w = {w.mu_w:g}"))
    ini = scene.initial
    if ini.state == "profile":
        out.append(_Length("initial.y[-1]", _log10(ini.y[-1]), None))
    if ini.state == "steady" and ini.h is not None:
        out.append(_Length("initial.h", _log10(ini.h), None))
    return out


def scene_lengths(scene) -> list[_Length]:
    """Every length of the scene (see the module docstring): the primary lengths, the loci
    ``h_c``, ``h_e`` where positive, and a steady initial thickness."""
    out = primary_lengths(scene)
    if scene.walls is not None:
        w = scene.walls
        for th in _angles(scene):
            tt = math.tan(math.radians(th))
            for name, phi, key in (("h_c", scene.tan_phi_c, "grains.tan_phi_c"),
                                   ("h_e", scene.tan_phi_e, "bed.tan_phi_e")):
                if name == "h_e" and scene.bed.fragile:
                    continue
                if tt > phi:
                    out.append(_Length(
                        f"{name} = (tan theta - {key.split('.')[1]}) W/mu_w at {th:g} deg",
                        _log10(tt - phi) + _log10(w.W) - _log10(w.mu_w),
                        f"walls.W = {w.W:g} m, walls.mu_w = {w.mu_w:g}, {key} = {phi:g}, "
                        f"theta = {th:g} deg"))
    ini = scene.initial
    if ini.state == "steady" and ini.h is None:
        h = scene.steady_initial_thickness()
        out.append(_Length("the steady initial thickness", _log10(h),
                           f"initial.theta_deg = {ini.theta_deg:g} (h = {h:g} m)"))
    return out


def _refuse(label: str, lg: float, unit: str, keys: str | None, fix: str, power: float = 1.0,
            what: str = "") -> None:
    side = "too large" if lg * power > 0 else "too small"
    src = "" if keys is None else f"; set by {keys}"
    raise SceneError(
        f"{label} = {_fmt_log(lg)}{(' ' + unit) if unit else ''} is {side}: it must lie in "
        f"{_range_text(unit, power)}, where {what or 'it'} and its cube are finite normal "
        f"floats{src}; {fix}")


_FIX = "give the parameters in SI units (m, s) and physical magnitudes"


def check_length(length: _Length, fix: str = _FIX) -> None:
    """Refuse a length ``L`` whose ``L^{3/2}`` is outside ``[SCALE_MIN, SCALE_MAX]``."""
    if not _scale_ok(1.5 * length.log):
        if length.keys is None:
            fix = f"give {length.label} in metres, within that range"
        _refuse(length.label, length.log, "m", length.keys, fix, power=1.5,
                what="L^(3/2) (the model divides by it)")


def check_primary_scales(scene) -> None:
    """The scales set directly by keys (lengths, ``g``, accelerations, ``kappa``, an initial
    profile's velocities), before anything derived from them is computed."""
    lg = _log10(scene.g)
    if not _scale_ok(lg):
        _refuse("g", lg, "m/s^2", f"g = {scene.g:g}", "give g in m/s^2 (9.81 on Earth)")
    for length in primary_lengths(scene):
        check_length(length)
    g = scene.grains
    for th in _angles(scene):
        lgp = _g_perp_log(scene, th)
        keys = f"g = {scene.g:g}, theta = {th:g} deg"
        if not _scale_ok(lgp):
            _refuse(f"g_perp = g cos theta at {th:g} deg", lgp, "m/s^2", keys,
                    "give g in m/s^2 and theta < 90 deg")
        tt = math.tan(math.radians(th))
        for label, coef, ckeys in (
                ("the driving acceleration g_perp |tan theta - tan_phi_c|", tt - g.tan_phi_c,
                 f"grains.tan_phi_c = {g.tan_phi_c:g}"),
                ("the erosion resistance g_perp (tan_phi_e - tan_phi_c)",
                 scene.tan_phi_e - g.tan_phi_c, f"bed.tan_phi_e = {scene.tan_phi_e:g}"),
                ("the peak strength g_perp tan_phi_p", scene.bed.tan_phi_p or 0.0,
                 f"bed.tan_phi_p = {scene.bed.tan_phi_p}")):
            if coef != 0.0:
                la = lgp + _log10(coef)
                if not _scale_ok(la):
                    _refuse(f"{label} at {th:g} deg", la, "m/s^2", f"{ckeys}, {keys}",
                            "friction coefficients are of order 1: give tan values, not angles "
                            "or percentages")
        lk = _log10(g.chi) + _log10(g.D) + 0.5 * lgp
        if not _scale_ok(lk):
            _refuse(f"the diffusivity chi D g_perp^(1/2) at {th:g} deg", lk, "m^(3/2)/s",
                    f"grains.chi = {g.chi:g}, grains.D = {g.D:g} m, {keys}", _FIX)
    ini = scene.initial
    if ini.state == "profile":
        umax = max(ini.u)
        if umax > 0.0 and not _scale_ok(_log10(umax)):
            _refuse("the initial profile's largest velocity max(initial.u)", _log10(umax), "m/s",
                    f"initial.u = {umax:g} m/s", "give the velocities in m/s")


def check_scene_scales(scene) -> None:
    """The derived scales (after the scene's physics checks): every length of
    :func:`scene_lengths`, and for each its viscous time, velocity and shear-rate scales, and
    the dimensionless groups ``S'`` and ``S' - 1`` of a brittle bed."""
    g = scene.grains
    lengths = scene_lengths(scene)
    for length in lengths:
        check_length(length)
    for th in _angles(scene):
        lgp = _g_perp_log(scene, th)
        lk = _log10(g.chi) + _log10(g.D) + 0.5 * lgp
        for length in lengths:
            ltv = 1.5 * length.log - lk
            keys = _join(length.source, f"grains.chi = {g.chi:g}, grains.D = {g.D:g} m, "
                                        f"theta = {th:g} deg")
            for label, lv, unit in (
                    ("the viscous time L^(3/2)/(chi D g_perp^(1/2))", ltv, "s"),
                    ("the velocity scale g_perp^(1/2) L^(3/2)/(chi D)", ltv + lgp, "m/s"),
                    ("the shear-rate scale (g_perp L)^(1/2)/(chi D)", ltv + lgp - length.log,
                     "1/s")):
                if not _scale_ok(lv):
                    _refuse(f"{label} of L = {length.label}", lv, unit, keys, _FIX)
        if not scene.bed.fragile:
            tt = math.tan(math.radians(th))
            gap = scene.tan_phi_e - g.tan_phi_c
            for label, num in (("S' = (tan theta - tan_phi_c)/(tan_phi_e - tan_phi_c)",
                                tt - g.tan_phi_c),
                               ("S' - 1 = (tan theta - tan_phi_e)/(tan_phi_e - tan_phi_c)",
                                tt - scene.tan_phi_e)):
                if num != 0.0:
                    lv = _log10(num) - _log10(gap)
                    if not _scale_ok(lv):
                        _refuse(f"{label} at {th:g} deg", lv, "", (
                            f"grains.tan_phi_c = {g.tan_phi_c:g}, bed.tan_phi_e = "
                            f"{scene.tan_phi_e:g}, theta = {th:g} deg"),
                            "widen tan_phi_e - tan_phi_c, or make the bed fragile")


# ----------------------------------------------------------------------------------------------
# the run


def _flag(flag: str, key: str, value, scene_value) -> str:
    """Where a run setting came from, for a message."""
    try:
        same = scene_value is not None and bool(value == scene_value)
    except Exception:  # e.g. an array, whose == is elementwise
        same = False
    if same:
        return f"the scene's run.{key}"
    return f"{flag} / {key}="


def _integer(value) -> int | None:
    if isinstance(value, bool):
        return None
    if isinstance(value, np.integer):
        return int(value)
    return value if isinstance(value, int) else None


def _similarity_lengths(scene, times: Iterable[tuple[str, float]]) -> list[_Length]:
    """The similarity thickness (5.18) of a brittle bed driven above tan_phi_e, at the given
    times: ``h^{3/2} = (3/2) (S' - 1) chi D g_perp^{1/2} t``."""
    out = []
    if scene.bed.fragile:
        return out
    g = scene.grains
    gap = scene.tan_phi_e - g.tan_phi_c
    for th in _angles(scene):
        tt = math.tan(math.radians(th))
        if tt <= scene.tan_phi_e:
            continue
        lgp = _g_perp_log(scene, th)
        base = (math.log10(1.5) + _log10(tt - scene.tan_phi_e) - _log10(gap) + _log10(g.chi)
                + _log10(g.D) + 0.5 * lgp)
        for label, t in times:
            out.append(_Length(f"the similarity thickness (5.18) after {label} at {th:g} deg",
                               (base + _log10(t)) / 1.5,
                               f"grains.chi = {g.chi:g}, grains.D = {g.D:g} m, grains.tan_phi_c "
                               f"= {g.tan_phi_c:g}, bed.tan_phi_e = {scene.tan_phi_e:g}, "
                               f"theta = {th:g} deg, t = {t:g} s"))
    return out


def check_tolerances(rtol, atol) -> tuple[float, float]:
    """The adaptive run's ``(rtol, atol)``, checked: ``rtol`` in ``[1e-10, 0.5]`` (below, the
    steps' own round-off and the verdict's tolerance, 1e-9, dominate the error, and the graded
    first step from rest would fall below the loop's smallest step; above, the error estimate
    is meaningless), ``atol`` in ``[0, 1]`` relative to the scene's scales (default
    ``rtol``). Refused with :class:`~lcp_basal.errors.SceneError`."""
    if rtol is None:
        raise SceneError(f"atol = {atol!r} was given without rtol; adaptive steps need rtol "
                         "(e.g. --rtol 1e-4), and atol defaults to it")
    out = []
    for name, value, lo, hi in (("rtol", rtol, 1e-10, 0.5),
                                ("atol", rtol if atol is None else atol, 0.0, 1.0)):
        try:
            x = float(value)
        except (TypeError, ValueError):
            raise SceneError(f"{name} = {value!r} must be a number") from None
        if isinstance(value, bool) or not (math.isfinite(x) and lo <= x <= hi):
            raise SceneError(
                f"{name} = {value!r} must be a number in [{lo:g}, {hi:g}] ({name} is relative: "
                + ("to each quantity" if name == "rtol" else "to the scene's thickness and "
                   "velocity scales") + "); e.g. --rtol 1e-4")
        out.append(x)
    return out[0], out[1]


def check_run(scene, *, t_end: float, dt: float, cells: int | None, max_steps: int | None,
              n_save: int, adaptive: bool = False) -> None:
    """Refuse, with :class:`~lcp_basal.errors.SceneError`, a run that cannot be done as asked,
    before any step is taken: too many steps (more than ``max_steps``, default
    :data:`MAX_STEPS`), ``dt > t_end``, too few or too many cells (:data:`MIN_CELLS`,
    :data:`MAX_CELLS`), or a step whose scales overflow or underflow a float (the module
    docstring derives the bounds).

    Parameters
    ----------
    scene : Scene
        The validated scene.
    t_end, dt : float
        Duration and step [s] (finite and positive: :func:`lcp_basal.simulate` checks that).
    cells : int or None
        The user's or the scene's cell count.
    max_steps : int or None
        The user's limit on the steps; ``None``: :data:`MAX_STEPS`.
    n_save : int
        Number of save times (each may split a step).
    adaptive : bool
        Adaptive steps: ``dt`` is the first (or largest) step, and the number of steps is
        enforced as the run goes instead of from ``t_end/dt``.
    """
    run = scene.run
    dt_src = _flag("--dt", "dt", dt, run.dt)
    te_src = _flag("--t-end", "t_end", t_end, run.t_end)
    if dt > t_end:
        raise SceneError(
            f"dt = {dt:g} s (from {dt_src}) is longer than t_end = {t_end:g} s (from {te_src}): "
            "the run would not take a single full step (it would end at t = 0 with nothing "
            f"computed); give dt <= t_end (dt = t_end takes one step), e.g. --dt {t_end / 100:g}")
    # -- steps
    if max_steps is not None:
        m = _integer(max_steps)
        if m is None or m < 1:
            raise SceneError(f"max_steps = {shorten([max_steps])[1:-1]} (--max-steps) must be a "
                             f"positive integer (the default is {MAX_STEPS}); give e.g. "
                             "--max-steps 20000000")
        if m > HARD_MAX_STEPS:
            raise SceneError(f"max_steps = {m} (--max-steps) is above 2**52 = {HARD_MAX_STEPS}, "
                             "beyond which the times n dt of the grid are no longer distinct "
                             "floats; give at most that")
        max_steps = m
    limit = MAX_STEPS if max_steps is None else max_steps
    # the steps of simulate.time_grid: floor(t_end/dt), one more for a remainder longer than
    # 1e-9 dt, and at most one more per landmark (save time, inclination change) inside
    landmarks = n_save + len(scene.protocol.breakpoints())
    q = t_end / dt
    if math.isfinite(q):
        n_full = math.floor(q + 1e-9)
        steps = n_full + (1 if t_end - n_full * dt > 1e-9 * dt else 0) + landmarks
    else:
        steps = math.inf
    if steps > limit and not adaptive:
        how = (f"pass --max-steps {math.ceil(steps)} (max_steps=) to run it anyway"
               if steps <= HARD_MAX_STEPS else "no max_steps can allow it (beyond 2**52 steps "
                                               "the grid times are not distinct floats)")
        raise SceneError(
            f"t_end/dt = {t_end:g} s / {dt:g} s (from {te_src} and {dt_src}) is about "
            f"{steps:.4g} steps, more than the limit of {limit} "
            + ("(MAX_STEPS, the default)" if max_steps is None else "(max_steps)")
            + f"; give a larger dt or a shorter t_end (is dt in seconds?), or {how}")
    # -- the run's own scales (after the step count, which says more about a tiny dt)
    for name, value, src in (("dt", dt, dt_src), ("t_end", t_end, te_src)):
        lv = _log10(value)
        if not _scale_ok(lv):
            _refuse(f"{name} (from {src})", lv, "s", f"{name} = {value!r}",
                    f"give {name} in seconds, within that range")
    # -- cells
    n = _integer(cells)
    c_src = _flag("--cells", "cells", cells, run.cells)
    if n is None or not MIN_CELLS <= n <= MAX_CELLS:
        shown = shorten([cells])[1:-1]
        if n is None:
            why = f"has type {type(cells).__name__}; an integer is required"
        elif n < MIN_CELLS:
            why = (f"is below {MIN_CELLS}, the fewest cells every formulation needs (a surface "
                   "half cell, interior nodes and a three-node basal difference)")
        else:
            why = (f"is above MAX_CELLS = {MAX_CELLS}, beyond which the round-off of the second "
                   "difference (eps N^2) exceeds the discretisation error it is meant to reduce")
        raise SceneError(f"cells = {shown} (from {c_src}) {why}; give {MIN_CELLS} <= cells <= "
                         f"{MAX_CELLS} (200 is the scenes' default)")
    # -- the step's scales
    g = scene.grains
    shortest = SHORTEST_STEP * dt
    # the similarity thickness after the first step (the shortest possible and dt), and at
    # t_end when neither a floor nor walls (h <= h_e) bound the growth
    times = [("the shortest step", shortest), ("the first step dt", dt)]
    if scene.floor is None and scene.walls is None:
        times.append(("t_end", t_end))
    lengths = scene_lengths(scene) + _similarity_lengths(scene, times)
    fix = (f"give dt and t_end in seconds and the parameters in SI units; the shortest step "
           f"is {SHORTEST_STEP:g} dt (landmarks closer than that are merged)")
    for length in lengths:
        check_length(length, fix)
    two_log_n = 2.0 * math.log10(n)
    for th in _angles(scene):
        lgp = _g_perp_log(scene, th)
        lk = _log10(g.chi) + _log10(g.D) + 0.5 * lgp
        for length in lengths:
            ltv = 1.5 * length.log - lk
            for step_name, step in (("dt", dt), (f"the shortest step {SHORTEST_STEP:g} dt",
                                                  shortest)):
                keys = _join(f"{step_name} = {step:g} s (from {dt_src})", f"cells = {n}",
                             length.source, f"grains.chi = {g.chi:g}, grains.D = {g.D:g} m")
                lr = _log10(step) - ltv
                if not _scale_ok(lr):
                    _refuse(f"the ratio of {step_name} to the viscous time of L = "
                            f"{length.label}", lr, "", keys, fix)
                if not _scale_ok(lr + two_log_n):
                    _refuse(f"the band coefficient k = (dt/t_v) N^2 of {step_name} for L = "
                            f"{length.label}", lr + two_log_n, "", keys, fix)
        tt = math.tan(math.radians(th))
        if tt != g.tan_phi_c:
            lu = lgp + _log10(tt - g.tan_phi_c) + _log10(dt)
            if not _scale_ok(lu):
                _refuse(f"the step's velocity scale g_perp |tan theta - tan_phi_c| dt at {th:g} "
                        "deg", lu, "m/s", f"dt = {dt:g} s (from {dt_src}), grains.tan_phi_c = "
                        f"{g.tan_phi_c:g}, g = {scene.g:g}", fix)
