"""The benchmark's test cases: scenes with known answers and how a run's error is measured.

=============  ========================  ====================================================
case           scene                     reference and error (relative, dimensionless)
=============  ========================  ====================================================
similarity     parez-brittle-start       similarity solution (5.16)-(5.18), exact: ``h`` and
                                         ``u(0)`` at ``t = 10 s``
series         parez-fragile-start       series solution (5.3)-(5.6) at ``h = H``, exact:
                                         ``u(0)`` at ``t = 5, 20 s``
stop           parez-stop                ``t_d`` from the series (exact: ``h`` is constant
                                         before it), ``t_a`` from a converged run
trento         trento-brittle-start      converged run: ``h`` and ``u(0)`` at ``t = 1, 4 s``
columbia       columbia-decelerating     converged run: ``h`` and ``u(0)`` at ``t = 0.5, 2 s``
=============  ========================  ====================================================

The error of a run is the largest relative deviation over the listed quantities. "Converged
run" means ``moving_grid`` + ``enumeration`` on a fine grid, Richardson-extrapolated in ``dt``
(backward Euler is first order) from three step sizes; the spread of the two extrapolations is
kept as the reference's own uncertainty (:mod:`lcp_basal.bench.references`).

Event times of the stopping case are read from a run as follows: ``t_d`` is the zero of the
basal shear rate extrapolated linearly from the last two floor-bound steps, kept inside the step
that first detrains; ``t_a`` is the zero of the surface velocity (which falls almost linearly to
the arrest) extrapolated from the last two flowing steps, kept inside the step that first comes
to rest. That is the reading for fixed steps. An adaptive run (``simulate(..., rtol=...)``)
locates its switches in time and lists them in ``Result.events``; its ``t_d`` and ``t_a`` are
read from there (:func:`located_event_times`): ``t_d`` is the first located switch out of the
floor-bound mode after which the column detrains, ``t_a`` the first located switch into rest
(from detrainment).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Case", "CASES", "cases", "keys", "values", "exact_values", "relative_error",
           "event_times", "located_event_times", "similarity_of", "series_of",
           "stopping_of"]


@dataclass(frozen=True)
class Case:
    """One test case.

    Attributes
    ----------
    key : str
        Short name (``similarity``, ``series``, ``stop``, ``trento``, ``columbia``).
    scene : str
        Built-in scene name.
    t_end : float
        Duration of a run [s].
    dt0 : float
        Base step [s]; the sweep uses multiples of it.
    times : tuple of float
        Times at which the run is compared [s] (the time loop lands on them exactly).
    quantities : tuple of str
        Series compared at ``times`` (``h``, ``surface_velocity``) or ``("t_d", "t_a")``.
    exact : str
        How the reference is known (for tables).
    quick_t_end, quick_times, quick_dt0 : optional
        Duration, times and base step in quick mode.
    title : str
        Plot title.
    """

    key: str
    scene: str
    t_end: float
    dt0: float
    times: tuple = ()
    quantities: tuple = ("h", "surface_velocity")
    exact: str = ""
    quick_t_end: float | None = None
    quick_times: tuple | None = None
    quick_dt0: float | None = None
    title: str = field(default="", compare=False)

    def scaled(self, quick: bool) -> "Case":
        """The case as run in quick mode (shorter and coarser, where it allows)."""
        if not quick:
            return self
        from dataclasses import replace
        return replace(self, t_end=self.quick_t_end or self.t_end,
                       times=self.quick_times or self.times, dt0=self.quick_dt0 or self.dt0)

    @property
    def heading(self) -> str:
        """Plot title: the case and what is compared."""
        if not self.times:
            return self.title or self.key
        what = ", ".join(q.replace("surface_velocity", "u(0)") for q in self.quantities)
        at = ", ".join(f"{t:g}" for t in self.times)
        return f"{self.title or self.key}: {what} at t = {at} s"

    def get_scene(self):
        from lcp_basal.scene import builtin_scene
        return builtin_scene(self.scene)


CASES = (
    Case("similarity", "parez-brittle-start", 10.0, 0.05, (10.0,), exact="similarity (exact)",
         quick_t_end=2.0, quick_times=(2.0,), quick_dt0=0.1,
         title="Parez brittle start vs similarity solution (exact)"),
    Case("series", "parez-fragile-start", 20.0, 0.05, (5.0, 20.0), ("surface_velocity",),
         exact="series (exact)", quick_t_end=5.0, quick_times=(5.0,), quick_dt0=0.1,
         title="Parez fragile start vs series solution (exact)"),
    Case("stop", "parez-stop", 7.0, 0.01, (), ("t_d", "t_a"),
         exact="t_d series (exact), t_a converged run", quick_dt0=0.1,
         title="Parez stop: t_d (series, exact) and t_a (converged run)"),
    Case("trento", "trento-brittle-start", 4.0, 0.01, (1.0, 4.0), exact="converged run",
         quick_t_end=1.0, quick_times=(1.0,), quick_dt0=0.02,
         title="Trento brittle start vs converged moving_grid run"),
    Case("columbia", "columbia-decelerating", 2.0, 0.005, (0.5, 2.0), exact="converged run",
         quick_t_end=0.5, quick_times=(0.5,), quick_dt0=0.01,
         title="Columbia decelerating vs converged moving_grid run"),
)


def cases(quick: bool = False) -> tuple:
    """The cases, shortened in quick mode."""
    return tuple(c.scaled(quick) for c in CASES)


# ---------------------------------------------------------------------------------------------
# analytic references


def similarity_of(scene):
    """The similarity solution of a brittle start (no walls)."""
    from lcp_basal.analytic.similarity import SimilaritySolution
    return SimilaritySolution(scene.tan_theta(0.0), scene.g_perp(0.0), scene.tan_phi_c,
                              scene.tan_phi_e, scene.grains.chi, scene.grains.D)


def series_of(scene):
    """The series solution of a fragile start over the floor (thickness ``H``)."""
    from lcp_basal.analytic.series import SeriesSolution
    return SeriesSolution(scene.H, scene.tan_theta(0.0), scene.g_perp(0.0), scene.tan_phi_c,
                          scene.grains.chi, scene.grains.D, scene.W, scene.mu_w)


def stopping_of(scene):
    """The stopping approximation of section 5.3 for a steady floor-bound flow."""
    from lcp_basal.analytic.stopping import StoppingApproximation
    th0 = math.radians(scene.initial.theta_deg)
    return StoppingApproximation.from_steady_flow(
        scene.steady_initial_thickness(), math.tan(th0), scene.g * math.cos(th0),
        scene.tan_theta(0.0), scene.g_perp(0.0), scene.tan_phi_c, scene.grains.chi,
        scene.grains.D)


# ---------------------------------------------------------------------------------------------
# reading a run


def event_times(result) -> dict:
    """``{"t_d": ..., "t_a": ...}`` of a stopping run [s] (NaN when the event is not seen)."""
    t, mode = result.t, np.asarray(result.mode)
    out = {"t_d": math.nan, "t_a": math.nan}
    det = np.flatnonzero(mode[1:] == "detrain") + 1
    if det.size:
        k = int(det[0])
        t_d = float(t[k])
        gb = result.basal_shear_rate
        fl = [j for j in range(k) if mode[j] == "floor" and gb[j] > 0.0]
        if len(fl) >= 2:
            j1, j2 = fl[-2], fl[-1]
            slope = (gb[j2] - gb[j1]) / (t[j2] - t[j1])
            if slope < 0.0:
                t_d = t[j2] - gb[j2] / slope
        out["t_d"] = float(min(max(t_d, t[k - 1]), t[k]))
    rest = np.flatnonzero((mode[1:] == "rest")) + 1
    rest = [k for k in rest if np.any(result.h[:k] > 0.0)]
    if rest:
        k = int(rest[0])
        t_a = float(t[k])
        us = result.surface_velocity
        if k >= 2 and result.h[k - 1] > 0.0 and us[k - 2] > us[k - 1] > 0.0:
            slope = (us[k - 1] - us[k - 2]) / (t[k - 1] - t[k - 2])
            t_a = t[k - 1] - us[k - 1] / slope
        out["t_a"] = float(min(max(t_a, t[k - 1]), t[k]))
    return out


def located_event_times(result) -> dict:
    """``{"t_d": ..., "t_a": ...}`` of an adaptive stopping run, from its located switches
    (``Result.events``) [s]; NaN when the event is not listed.

    ``t_d`` is the first ``switch`` event out of ``floor`` whose next recorded step detrains
    (``after`` is not relied on: the next step's mode says where the column went); ``t_a`` the
    first ``switch`` event into ``rest`` from a flowing mode.
    """
    t, mode = np.asarray(result.t, dtype=float), np.asarray(result.mode)
    out = {"t_d": math.nan, "t_a": math.nan}

    def next_mode(te):
        k = int(np.searchsorted(t, te, side="right"))
        return mode[k] if k < mode.size else None

    for e in result.events:
        if e.kind != "switch":
            continue
        if math.isnan(out["t_d"]) and e.before == "floor" and (
                e.after == "detrain" or next_mode(e.t) == "detrain"):
            out["t_d"] = float(e.t)
        if math.isnan(out["t_a"]) and e.after == "rest" and e.before != "rest":
            out["t_a"] = float(e.t)
    return out


def keys(case: Case) -> list:
    """Names of the compared values: ``["h@10", "surface_velocity@10"]`` or ``["t_d", "t_a"]``."""
    if case.quantities == ("t_d", "t_a"):
        return ["t_d", "t_a"]
    return [f"{q}@{t:g}" for q in case.quantities for t in case.times]


def values(case: Case, result) -> dict:
    """The compared values of a run, by :func:`keys` (the stopping case's event times from
    the steps, :func:`event_times`, or for an adaptive run from its located switches,
    :func:`located_event_times`)."""
    if case.quantities == ("t_d", "t_a"):
        if getattr(result, "adaptive", False):
            return located_event_times(result)
        return event_times(result)
    return {f"{q}@{t:g}": result.at(q, t) for q in case.quantities for t in case.times}


def exact_values(case: Case) -> dict:
    """The analytic reference values of a case, where they are known (else empty)."""
    scene = case.get_scene()
    if case.key == "similarity":
        sim = similarity_of(scene)
        return {f"{q}@{t:g}": float(getattr(sim, "h" if q == "h" else q)(t))
                for q in case.quantities for t in case.times}
    if case.key == "series":
        ser = series_of(scene)
        return {f"surface_velocity@{t:g}": float(ser.surface_velocity(t)) for t in case.times}
    if case.key == "stop":
        return {"t_d": float(stopping_of(scene).t_d)}
    return {}


def relative_error(got: dict, ref: dict) -> tuple[float, dict]:
    """Largest relative deviation over the keys of ``ref`` (inf when a value is missing)."""
    parts = {}
    for k, r in ref.items():
        g = got.get(k, math.nan)
        parts[k] = abs(g - r) / abs(r) if math.isfinite(g) and r != 0 else math.inf
    return (max(parts.values()) if parts else math.nan), parts
