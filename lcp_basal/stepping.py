r"""How the time loop chooses its steps: a fixed grid, or error-controlled adaptive steps.

Both drivers only *take* steps through the loop's one solve path (``simulate._solve_step``: the
formulation poses, the run's solver solves in its session, the core judges); they never solve
anything themselves, and they hand the loop each accepted state to record.

Fixed steps (``simulate(..., dt=...)``)
---------------------------------------
``t_k = k dt`` with the protocol's breakpoints and the save times inserted (:func:`time_grid`):
one backward-Euler step per interval, unchanged from earlier versions.

**Chunks of fixed steps.** A formulation may offer to take *consecutive* fixed steps in one
compiled call (``fixed_chunks(scene, solver, session)``, e.g. ``moving_grid`` with its numba
kernels and ``enumeration``): the per-step Python machinery (posing, the solver call, the
verdict object, the read, the record) costs several times the compiled step itself at small
``N``. The loop still owns the time: :meth:`FixedSteps.run` decides every chunk -- from the
current state to the next landmark (a save time, a protocol breakpoint, the end), at most
:data:`CHUNK_STEPS` steps and :data:`CHUNK_CELLS` cells times steps (so that an interrupt
still stops within a fraction of a second) -- and applies the core's verdict to every step of
it (:func:`lcp_basal.verdict.accepts` on the residuals the chunk computed with the core's own
residual function; the tolerance is the solver's ``tol``, as for a single step). The steps up
to the first one rejected are kept; any step the chunk does not finish (a rejected verdict,
a start from rest, a search the compiled code leaves to the Python search, a non-finite
number) is taken by the ordinary per-step path from the last accepted state, so that failures,
their messages and the partial results are those of the per-step route. A chunk yields one
:class:`StepBlock` of records. Adaptive steps never take chunks.

Adaptive steps (``simulate(..., rtol=..., atol=...)``)
-------------------------------------------------------
**Step doubling with local extrapolation.** From the accepted state ``S`` at ``t`` the step of
``tau`` is taken three times with the formulation's own step: once whole (``C``), and twice of
``tau/2`` (``F1``, then ``F2``). Backward Euler's local error is ``c tau^2 + O(tau^3)``, so

    E = F2 - C = -(c/2) tau^2 + O(tau^3)

estimates the error of ``F2``, and the accepted state is the Richardson combination
``2 F2 - C`` (local error ``O(tau^3)``: second order globally) when the formulation can combine
two of its states (:meth:`~lcp_basal.formulation.Formulation.extrapolate`; the moving grids
can, node by node in ``eta``; the fixed grid's front is a staircase and cannot, so it stays
first order). Step doubling was chosen over an embedded pair (BE/BDF2, TR-BDF2) because it
needs nothing of a formulation but its step, it works through the complementarity conditions
(every one of the three solves is an ordinary judged step) and its extrapolation is L-stable on
the stiff diffusion (the stability function ``2/(1 - z/2)^2 - 1/(1 - z)`` tends to 0 as
``z -> -inf``). What it costs and reaches is measured in the benchmark (``lcp-basal bench``).

**Error norm.** Each quantity against its own physical scale, never a fixed metre: the
thickness against ``atol L + rtol max(|h_F|, |h_C|)`` and every velocity of the profile against
``atol U + rtol max(|u_F|, |u_C|)``, with ``L`` and ``U`` the scene's reference thickness and
velocity (:mod:`lcp_basal.scales`) and ``atol = rtol`` unless given. The norm is the largest of
these ratios; a step is accepted when it is at most 1. (A purely relative control, ``atol =
0``, would stall at a start from ``h = 0``.) The next step is
``tau (0.9 / err)^(1/q)``, within ``[0.2, 4] tau``, with ``q = 2`` (the local error order).

**The singular start from rest.** A brittle bed grows as ``h ~ t^(2/3)`` and a fragile one
jumps to ``min(h_c/2, H)`` and then departs from it as ``t^(1/2)``: the first step from rest
carries an error that is a fixed fraction of the answer, whatever ``tau`` (1.74 times the
similarity thickness on ``parez-brittle-start``), and halving ``tau`` reduces ``E`` only by
``2^alpha``, ``alpha = 2/3`` or ``1/2`` (:meth:`~lcp_basal.formulation.Formulation.
start_exponent`; measured from two attempts when a formulation does not say). The first step is
therefore *graded from t = 0 by the known local behaviour*: its size is controlled with
``q = alpha`` (so one rejection lands on the right size), it is not extrapolated (the expansion
in ``tau`` is not a power series there), and the steps after it grow geometrically, ``tau ~
t sqrt(rtol)``, which is exactly the graded grid ``t_n ~ (n/M)^p`` the local behaviour calls
for. The first step's error becomes ``atol L`` in absolute terms, a time shift of about the
first step's length, so its share of the answer at ``T`` falls as ``(rtol L/h(T))^(3/2)``
instead of staying at 74 %. Seeding the first step from the similarity solution (5.17)-(5.18)
would be exact only for a brittle bed without walls before the floor; grading applies to every
start, fragile or brittle, walls or not, and is what is used.

**Mode switches are located, not stepped over.** A step whose three solves do not all stay in
the mode the column was in (``bypass``, ``entrain``, ``detrain``, ``floor``, ``rest``) contains
a switch (detected before the error is judged: the error estimate of a step across a switch
measures the kink, not the step). Its time is found to ``xtol = rtol max(t, tau)`` by a
safeguarded secant (bisection where the secant leaves the bracket) on the formulation's
switching function (:meth:`~lcp_basal.formulation.Formulation.switching_function`: continuous,
positive while the step stays in the old mode and negative past the switch -- e.g. ``gamma_b -
d/h`` for the start of detrainment, ``(H - h) gamma_max/h - (gamma_b - gamma_max)`` for floor
contact, the surface velocity for an arrest). Where the formulation extrapolates, the function
is that of the step-doubled pair, ``2 s(F2) - s(C)``, accurate to ``O(tau^3)`` (three solves per
probe); towards an arrest, where ``h`` vanishes as a power of ``t_a - t`` and no expansion in
the step holds, and where the extrapolated crossing falls after both steps have switched, it
is that of single steps (one solve, ``O(tau^2)``); without a function, the mode label is
bisected. The run then steps to just before the switch (error-controlled like any step; the
state there is on the switch's near side), restarts there in the new mode (an arrest: at rest,
exactly, from the far side of the bracket), and the event is listed in :attr:`Result.events`
with its time and the bracket's half-width. A mode change that no location saw (a formulation
with ``locates_events = False``, a second switch right after a located one) is listed too, to
within its step. The inclination protocol's breakpoints and the save times are landed on
exactly; a breakpoint is an event, with the mode of the step after it.

**Robustness.** A solve that fails (the verdict rejects it, or the solver gives up) shrinks the
step by 4 and retries. A first step from rest that ends in another mode than the formulation's
``start_mode`` (a floor reached within it) is shortened tenfold, up to six decades; a mode that
persists over them, or shortened steps the solver cannot take (four failures), make the start
in that mode, as a fixed step would. The step size may not collapse: below ``64 eps t`` (no
longer a distinct time) or ``1e-18 t_end`` (a crawl), or after 60 rejections in a row, the run
stops with a :class:`~lcp_basal.errors.ConvergenceError` that says why (the last error estimate
or the last failed solve).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, replace

import numpy as np

from .errors import ConvergenceError

__all__ = ["Event", "FixedSteps", "AdaptiveSteps", "StepFailure", "StepBlock", "time_grid"]

#: Safety factor and the limits of the step-size change per step.
SAFETY, GROW_MAX, SHRINK_MIN = 0.9, 4.0, 0.2
#: Rejections of one step before the run stops (a collapse).
MAX_REJECTIONS = 60
#: Bisection/secant evaluations allowed to locate one switch.
MAX_LOCATE = 80
#: Decades of the first step over which a start in an unexpected mode is retried shorter.
START_DECADES = 6
#: Failed solves, after a start in an unexpected mode was shortened, before that mode is taken.
START_FAILURES = 4
#: Smallest step relative to the run's duration: below it the run is crawling (a collapse).
MIN_STEP = 1e-18
#: The ``after`` of a located switch until the step past it is accepted.
PENDING = "?"
#: Most fixed steps in one chunk, and most cells times steps (N = 200: 1000 steps, about 15 ms;
#: N = 1e5: 20 steps, about 40 ms): an interrupt is seen between chunks.
CHUNK_STEPS, CHUNK_CELLS = 1000, 2_000_000
#: Most ordinary steps taken before a chunk is tried again after one that took no step.
CHUNK_BACKOFF = 64


@dataclass(frozen=True)
class Event:
    """Something that happened at a time during a run.

    Attributes
    ----------
    t : float
        When [s] (a located switch: the middle of its bracket).
    kind : str
        ``"start"`` (a column at rest starts to flow), ``"switch"`` (a located change of the
        basal condition) or ``"inclination"`` (a breakpoint of the protocol theta(t)).
    before, after : str
        The modes on either side.
    uncertainty : float
        Half the width of the bracket the time is known within [s] (0 when exact).
    """

    t: float
    kind: str
    before: str
    after: str
    uncertainty: float = 0.0

    def to_dict(self) -> dict:
        return {"t": self.t, "kind": self.kind, "before": self.before, "after": self.after,
                "uncertainty": self.uncertainty}


class StepFailure(Exception):
    """A step could not be taken: ``message``, the solver's ``diagnostics`` and the time."""

    def __init__(self, message, diagnostics, t):
        super().__init__(message)
        self.diagnostics, self.t = diagnostics, t


def time_grid(t_end: float, dt: float, landmarks=()) -> np.ndarray:
    """Times ``0, dt, 2 dt, ..., t_end`` with the ``landmarks`` inserted exactly [s].

    Landmarks (inclination changes, save times) split the step they fall in, so the run lands on
    them; points closer than ``1e-9 dt`` to a grid time are merged into it.
    """
    n = int(math.floor(t_end / dt + 1e-9))
    base = dt * np.arange(n + 1)
    if t_end - base[-1] > 1e-9 * dt:
        base = np.append(base, t_end)
    extra = [t for t in landmarks if 0.0 < t < t_end]
    grid = np.unique(np.concatenate((base, extra)))
    keep = np.concatenate(([True], np.diff(grid) > 1e-9 * dt))
    return grid[keep]


class _Taker:
    """Takes single steps through the loop's one solve path and sums their statistics."""

    def __init__(self, form, scene, sessions, solve_step):
        self.form, self.scene, self.sessions = form, scene, sessions
        self._solve_step = solve_step
        self.reset()

    def reset(self):
        self.iters, self.setup, self.solve_t, self.solves = 0, 0.0, 0.0, 0
        self.residual, self.compl = -math.inf, -math.inf
        self.status = "none"

    def take(self, state, t_new: float, warm):
        """The state at ``t_new`` from ``state``; raises :class:`StepFailure`."""
        step = t_new - state.t
        posed = self.form.pose(self.scene, state, t_new, step)
        if posed is None:
            return self.form.advance(self.scene, state, t_new, step)
        try:
            new, rec, diag = self._solve_step(self.form, self.scene, state, posed, t_new, step,
                                              self.sessions, warm)
        except ConvergenceError as exc:  # re-posed without settling
            raise StepFailure(str(exc), exc.diagnostics, t_new) from None
        status, iters, res, compl, setup, solve_t, solves = rec
        self.iters += iters
        self.setup += setup
        self.solve_t += solve_t
        self.solves += solves
        if diag is not None:
            raise StepFailure(
                f"step to t = {t_new:.6g} s failed: {diag['status_message']} "
                f"({diag['message']}); scaled residual {diag['residual']:.3g} "
                f"(tol {diag['tol']:.3g})", diag, t_new)
        self.residual = max(self.residual, res)
        self.compl = max(self.compl, compl)
        self.status = status
        return new

    def record(self):
        """The statistics of the accepted step (every solve it took, rejected ones included)."""
        if self.solves == 0:
            rec = ("none", 0, 0.0, 0.0, 0.0, 0.0, 0)
        else:
            res = self.residual if self.residual > -math.inf else math.nan
            compl = self.compl if self.compl > -math.inf else math.nan
            rec = (self.status, self.iters, res, compl, self.setup, self.solve_t, self.solves)
        self.reset()
        return rec


def _nearest(times, points) -> list:
    """The index of the grid time nearest each point (the first of two equally near, as
    ``argmin(|times - s|)``), by bisection: O(log n) a point."""
    points = np.asarray(points, dtype=float)
    if not points.size:
        return []
    i = np.clip(np.searchsorted(times, points), 1, len(times) - 1)
    lower = np.abs(points - times[i - 1]) <= np.abs(times[i] - points)
    return [int(k) for k in np.where(lower, i - 1, i)]


class StepBlock:
    """Consecutive fixed steps taken in one chunk (see the module docstring): their records
    in the layout of :class:`~lcp_basal.result.StepBuffer` and the state after the last.

    Attributes
    ----------
    n : int
        Steps recorded.
    rows : ndarray, shape (n, 12)
        Per step: ``t, h, surface_velocity, discharge, basal_shear_rate, max_shear_rate, e,
        d, residual, complementarity, setup_time, solve_time`` (SI units).
    ints : ndarray of int64, shape (n, 2)
        Per step: ``iterations, solves``.
    modes, statuses : ndarray of int8, shape (n,)
        Per step: codes into ``mode_names`` and ``status_names``.
    state : State or None
        The state after the last step (None when ``n = 0``).
    warm : object
        The formulation's warm-start hint after the last step that solved.
    solved_any : bool
        True when a step of the block solved (else ``warm`` means nothing).
    reason : str
        Why the chunk ended (``"done"``, or the step it left to the per-step path).
    """

    def __init__(self, rows, ints, modes, mode_names, statuses, status_names, state, warm,
                 solved_any, reason):
        self.n = int(rows.shape[0])
        self.rows, self.ints = rows, ints
        self.modes, self.mode_names = modes, tuple(mode_names)
        self.statuses, self.status_names = statuses, tuple(status_names)
        self.state, self.warm, self.solved_any = state, warm, solved_any
        self.reason = reason

    @property
    def residual(self) -> np.ndarray:
        """The core's scaled residual of every step (0 for a step without a solve)."""
        return self.rows[:, 8]

    @property
    def solved(self) -> np.ndarray:
        """True for the steps posed to the solver."""
        return self.ints[:, 1] > 0


class FixedSteps:
    """One backward-Euler step per interval of :func:`time_grid` (the default), in chunks
    where the formulation offers them (module docstring)."""

    adaptive = False

    def __init__(self, t_end, dt, landmarks, save_times):
        self.times = time_grid(t_end, dt, landmarks)
        self.n_steps = len(self.times) - 1
        self._save = set(_nearest(self.times, [s for s in save_times if 0.0 < s <= t_end]))
        # the step indices a chunk ends at: every landmark and the end
        self._marks = sorted(set(_nearest(self.times, [s for s in landmarks
                                                       if 0.0 < s <= t_end]))
                             | {self.n_steps})
        self.events = []
        self.bar_total, self.bar_unit = self.n_steps, "step"

    def run(self, form, scene, state, sessions, solve_step):
        """Yield ``(state, record, save, steps)`` per step, or per chunk of steps (``record``
        a :class:`StepBlock`, ``steps`` its length); raises :class:`StepFailure`."""
        taker = _Taker(form, scene, sessions, solve_step)
        warm = None
        chunks, tol = self._chunks(form, scene, sessions)
        limit = 0 if chunks is None else max(1, min(CHUNK_STEPS, CHUNK_CELLS // chunks.cells))
        wait, backoff = 0, 1
        k = 1
        while k <= self.n_steps:
            if chunks is not None and wait == 0:
                stop = min(self._marks[bisect.bisect_left(self._marks, k)], k + limit - 1)
                block = self._chunk(chunks, state, k, stop + 1, tol)
                if block.n:
                    k += block.n
                    state = block.state
                    if block.solved_any:
                        warm = block.warm
                    backoff = 1
                    yield state, block, (k - 1) in self._save, block.n
                    if block.reason == "done":
                        continue
                else:   # nothing taken: the ordinary path for a while
                    wait, backoff = backoff, min(2 * backoff, CHUNK_BACKOFF)
                if k > self.n_steps:  # pragma: no cover - a chunk stops before the end only
                    break             # on a step it leaves to the per-step path
            new = taker.take(state, float(self.times[k]), warm)
            if taker.solves:
                warm = form.warm_start(new, state)
            yield new, taker.record(), k in self._save, 1
            state = new
            k += 1
            wait = max(wait - 1, 0)

    @staticmethod
    def _chunks(form, scene, sessions):
        """The formulation's chunk runner for this run and the verdict's tolerance, or
        ``(None, None)`` (every step the ordinary way)."""
        get = getattr(form, "fixed_chunks", None)
        if get is None or None not in sessions:
            return None, None
        solver, session = sessions[None]
        chunks = get(scene, solver, session)
        return (chunks, solver.tol) if chunks is not None else (None, None)

    def _chunk(self, chunks, state, k0, k1, tol) -> StepBlock:
        """The steps ``k0 .. k1 - 1`` taken in one chunk, up to the first the core's verdict
        rejects (that step and the rest are left to the per-step path)."""
        from .verdict import accepts
        block = chunks.take(state, self.times, k0, k1)
        ok = accepts(block.residual, tol) | ~block.solved
        if not ok.all():
            r = int(np.flatnonzero(~ok)[0])
            # the chunk from the same state, to just before the rejected step (the same numbers)
            block = chunks.take(state, self.times, k0, k0 + r)
            block.reason = "rejected"
        return block


class AdaptiveSteps:
    """Error-controlled steps with located switches (see the module docstring).

    Parameters
    ----------
    scene : Scene
    t_end : float
        Duration [s].
    rtol, atol : float
        Relative and absolute tolerances (``atol`` relative to the scene's scales).
    landmarks : sequence of float
        Times the run must land on (breakpoints, save times) [s].
    breakpoints : sequence of float
        The protocol's breakpoints (each one an event).
    first_step : float
        The first step tried [s].
    max_step : float
        The largest step [s].
    max_steps : int
        Largest number of accepted steps.
    """

    adaptive = True

    def __init__(self, scene, t_end, rtol, atol, landmarks, breakpoints, save_times,
                 first_step, max_step, max_steps):
        from . import scales
        self.t_end, self.rtol, self.atol = t_end, rtol, atol
        self.L = scales.reference_thickness(scene)
        self.U = scales.reference_velocity(scene)
        marks = sorted({float(t) for t in tuple(landmarks) + (t_end,) if 0.0 < t <= t_end})
        self.landmarks = marks
        self.breakpoints = {float(t) for t in breakpoints}
        self.save_times = {float(t) for t in save_times}
        self.first_step, self.max_step, self.max_steps = first_step, max_step, max_steps
        self.events: list[Event] = []
        self.bar_total, self.bar_unit = t_end, "s"

    # -- the error norm ------------------------------------------------------------------------
    def error(self, fine, coarse) -> float:
        """The scaled error of ``fine`` estimated by ``fine - coarse`` (module docstring)."""
        eh = abs(fine.h - coarse.h) / (self.atol * self.L
                                       + self.rtol * max(abs(fine.h), abs(coarse.h)))
        uf = np.asarray(fine.u, dtype=float)
        if coarse.u.shape == uf.shape:
            # the same nodes: both moving grids in eta = y/h, or one fixed grid in y
            uc = np.asarray(coarse.u, dtype=float)
        elif len(coarse.y) > 1 and coarse.h > 0.0:
            uc = np.interp(fine.y, coarse.y, coarse.u, right=0.0)
        else:
            uc = np.zeros_like(uf)
        eu = np.abs(uf - uc) / (self.atol * self.U + self.rtol * np.maximum(np.abs(uf),
                                                                            np.abs(uc)))
        return float(max(eh, float(np.max(eu, initial=0.0))))

    # -- the loop --------------------------------------------------------------------------------
    def run(self, form, scene, state, sessions, solve_step):
        """Yield ``(state, record, save, dt)`` per accepted step; raises :class:`StepFailure`
        or :class:`~lcp_basal.errors.ConvergenceError` (a collapse)."""
        self._taker = _Taker(form, scene, sessions, solve_step)
        self._form, self._scene = form, scene
        self._warm = None
        self._start_fallback = False
        tau = min(self.first_step, self.max_step, self.t_end)
        allow_switch = state.mode == "rest"
        just_cut = False
        accepted = 0
        marks = list(self.landmarks)
        while state.t < self.t_end:
            while marks and marks[0] <= state.t:
                marks.pop(0)
            if not marks:
                break
            t = state.t
            n_events = len(self.events)
            # the mode the column is documented to be in: the far side of a switch the last
            # step was cut at, else its own
            last = self.events[-1] if self.events else None
            documented = state.mode
            if last is not None and (just_cut or last.t >= t):
                documented = last.after
            self._rejections, self._last_err, self._last_fail = 0, None, None
            seen = []  # (step, err) of rejected singular starts, to measure the exponent
            at_switch = 0
            while True:
                if self._rejections > MAX_REJECTIONS or tau <= 0.0 \
                        or tau < max(64.0 * np.finfo(float).eps * t, MIN_STEP * self.t_end):
                    self._collapse(t, tau)
                # the formulation's own bound (e.g. a lag valid only below the viscous time)
                step = min(tau, self.max_step, form.largest_step(scene, state))
                remaining = marks[0] - t
                landed = remaining <= step * (1.0 + 1e-9)
                if landed:
                    t_new = marks[0]
                elif remaining < 2.0 * step:
                    t_new = t + 0.5 * remaining  # two equal steps, not one and a sliver
                else:
                    t_new = t + step
                out = self._attempt(state, t_new, allow_switch, seen, just_cut)
                if out[0] == "retry":
                    tau = out[1]
                    continue
                if out[0] == "at start":  # a switch right at t: step on in the new mode
                    at_switch += 1
                    allow_switch = just_cut = True
                    if at_switch == 1:
                        continue
                    out = ("accept", out[1], out[2], 2.0, t_new - t, False)
                _, new, err, q, step, cut = out
                if cut:
                    landed = False
                break
            accepted += 1
            if accepted > self.max_steps:
                raise ConvergenceError(
                    f"the adaptive run took more than max_steps = {self.max_steps} steps by "
                    f"t = {new.t:.6g} s of {self.t_end:g} s (rtol = {self.rtol:g}); loosen "
                    "rtol or raise max_steps", None, {"t": new.t, "steps": accepted})
            if self._taker.solves:
                self._warm = form.warm_start(new, state)
            grow = GROW_MAX if self._rejections == 0 else 1.0
            fac = SAFETY * err ** (-1.0 / q) if err > 0.0 else grow
            tau_next = step * min(max(fac, SHRINK_MIN), grow)
            if tau > step and self._rejections == 0:
                # a landmark clipped the step: the clip does not shrink the next one
                tau_next = max(tau_next, tau)
            tau = tau_next
            # a switch the step was cut at is crossed by the next step; one found right at
            # the start of a step was crossed by that step already
            allow_switch = just_cut = bool(cut)
            if landed and new.t in self.breakpoints:
                # the mode after it is that of the next step (settled when it is accepted)
                self.events.append(Event(new.t, "inclination", new.mode, PENDING))
                allow_switch = True
            self._settle_pending(new)
            if len(self.events) == n_events and documented != PENDING \
                    and new.mode != documented:
                # a change of mode no location saw (a formulation that does not locate, a
                # second switch right after a located one): listed, to within the step
                self.events.append(Event(new.t - 0.5 * step, "switch", documented, new.mode,
                                         0.5 * step))
            save = landed and new.t in self.save_times
            yield new, self._taker.record(), save, new.t - state.t
            state = new

    def _settle_pending(self, new):
        """Give a located switch whose far side was not seen the mode of the step after it
        (or drop it, when that step is still in the old mode: a spurious crossing)."""
        for k in range(len(self.events) - 1, -1, -1):
            ev = self.events[k]
            if ev.after != PENDING:
                continue
            if new.t <= ev.t:
                continue  # the step that ends just short of it
            if new.mode == ev.before and ev.kind == "switch":
                del self.events[k]
            else:
                self.events[k] = replace(ev, after=new.mode)

    def _arrest_within_tolerance(self, state, step, failure):
        """A detraining layer thinner than the absolute tolerance ``atol L`` whose steps the
        solver can no longer take (the verdict's round-off at a vanishing thickness) has
        stopped, to within the tolerance: the arrested state from the formulation
        (:meth:`~lcp_basal.formulation.Formulation.arrested_state`) at the time the layer's
        thinning rate empties it, within the step; None when that does not apply."""
        get = getattr(self._form, "arrested_state", None)
        if get is None or state.mode != "detrain" or not 0.0 < state.h <= self.atol * self.L:
            return None
        span = step if state.d <= 0.0 else min(step, state.h / state.d)
        new = get(self._scene, state, state.t + span)
        if new is None:
            return None
        self.events.append(Event(state.t + 0.5 * span, "switch", "detrain", "rest", 0.5 * span))
        return ("accept", new, 0.0, 2.0, span, True)

    def _reject(self, tau, failure=None):
        self._rejections += 1
        if failure is not None:
            self._last_fail = failure
        return ("retry", tau)

    def _attempt(self, state, t_new, allow_switch, seen, just_cut=False):
        """One try of the step to ``t_new``: ``("retry", tau)``, ``("at start", fine, err)``
        or ``("accept", new, err, q, step, cut)`` (``cut``: the step ends at a switch)."""
        form, scene, take, warm = self._form, self._scene, self._taker.take, self._warm
        t = state.t
        step = t_new - t
        C = fail_c = None
        try:
            C = take(state, t_new, warm)
        except StepFailure as exc:
            fail_c = exc
        try:
            F1 = take(state, t + 0.5 * step, warm)
            F2 = take(F1, t_new, warm)
        except StepFailure as exc:
            arrest = self._arrest_within_tolerance(state, step, exc)
            if arrest is not None:
                return arrest
            mismatched = [k[0] for k in seen if k[1] == "mode"]  # their step sizes
            if state.mode == "rest" and state.h == 0.0 and mismatched:
                # shortening a start that reached another mode has led to steps the solver
                # cannot take: after a few, take the start in that mode, as a fixed step does
                seen.append((step, "fail"))
                if sum(1 for k in seen if k[1] == "fail") >= START_FAILURES:
                    self._start_fallback = True
                    return self._reject(mismatched[-1], exc)
            return self._reject(0.25 * step, exc)
        singular = state.mode == "rest" and state.h == 0.0 and F1.mode != "rest"
        locates = getattr(form, "locates_events", True)
        if C is None and (singular or not locates):
            return self._reject(0.25 * step, fail_c)
        ref = F1.mode if (allow_switch or singular) else state.mode
        if C is not None:
            err = self.error(F2, C)
            self._last_err = (err, step)
        if singular:
            expected = self._start_mode(state, t_new, step)
            mismatch = expected is not None and any(x is not None and x.mode != expected
                                                    for x in (F1, F2, C))
            if mismatch and sum(1 for k in seen if k[1] == "mode") < START_DECADES \
                    and not self._start_fallback:
                # the first step already reached another mode (a floor, say): a switch after
                # the start, which the clipped error estimate cannot see; the start is shorter.
                # A mode that persists over START_DECADES decades of the step is the start's
                # own (the discrete column jumps there at any step, e.g. a brittle bed so
                # close to fragile that its first step reaches the floor at every dt)
                self._last_err = (math.inf, step)
                seen.append((step, "mode"))
                return self._reject(0.1 * step)
            q = self._start_exponent(form, scene, state, t_new, step, seen)
            if not math.isfinite(err) or err > 1.0:
                seen.append((step, err))
                fac = SAFETY * err ** (-1.0 / q) if math.isfinite(err) else 1e-6
                return self._reject(step * min(max(fac, 1e-6), 0.9))
            self.events.append(Event(t, "start", state.mode, F1.mode))
            self._start_fallback = False
            return ("accept", F2, err, q, step, False)
        # a switch inside the step is located before the error is judged: the error estimate
        # of a step across a switch measures the kink, not the step
        if locates and (C is None or self._switched(state, ref, C, F1, F2)):
            return self._to_switch(state, ref, step, C, F1, F2, just_cut)
        if not math.isfinite(err) or err > 1.0:
            fac = SAFETY * err ** -0.5 if math.isfinite(err) else SHRINK_MIN
            return self._reject(step * min(max(fac, SHRINK_MIN), 0.9))
        return ("accept", self._combine(state, F2, C, ref), err, 2.0, step, False)

    def _to_switch(self, state, ref, step, C, F1, F2, just_cut, single=False):
        """Locate the switch inside the step and take the step to it."""
        take, warm, t = self._taker.take, self._warm, state.t
        full_c, F1_full, F2_full = C, F1, F2
        located = self._locate(state, ref, step, C, F1, F2, single)
        if located is None:  # the switch is at t itself, within xtol
            if just_cut:  # ... the one the previous step was cut at: step on across it
                err = self.error(F2, C) if C is not None else 0.0
                if C is not None and err > 1.0:
                    return self._reject(step * min(max(SAFETY * err ** -0.5, SHRINK_MIN),
                                                   0.9))
                return ("accept", F2, err, 2.0, step, False)
            # settled by the step after it (dropped if that one stays in ref)
            self.events.append(Event(t, "switch", ref, PENDING, self._xtol(t, step)))
            return ("at start", F2, 0.0)
        a, b, left, right, xtol = located
        past = right.get("past_state")
        if past is not None and past.mode == "rest" and past.h == 0.0:
            # an arrest: the column past it is exactly at rest, so the step ends there (a step
            # to just short of it would leave a layer too thin to resolve, and the next one
            # would have to locate the same instant again). A long step can have two
            # solutions, a detrainment and an arrest: the arrest is taken only when the two
            # half steps to b arrest too
            try:
                half = take(state, t + 0.5 * b, warm)
                twice = take(half, t + b, warm)
            except StepFailure as exc:
                return self._reject(0.25 * b, exc)
            if twice.mode != "rest":
                self._last_err = (math.inf, b)
                return self._reject(0.5 * b)
            self.events.append(Event(t + 0.5 * (a + b), "switch", ref, "rest", 0.5 * (b - a)))
            return ("accept", past, 0.0, 2.0, b, True)
        # the step to just short of the switch, error-controlled like any
        try:
            C = left["C"] if left.get("C") is not None else take(state, t + a, warm)
            if left.get("F2") is not None:
                F2 = left["F2"]
            else:
                F1 = take(state, t + 0.5 * a, warm)
                F2 = take(F1, t + a, warm)
        except StepFailure as exc:
            return self._reject(0.25 * a, exc)
        if C.mode != ref and F2.mode != ref and not single:
            # both steps to a have switched already: the extrapolated switching function
            # crossed later than the steps do; locate on the single steps instead, so that
            # every state before the listed switch is on its near side
            return self._to_switch(state, ref, step, full_c,
                                   F1_full, F2_full, just_cut, single=True)
        err = self.error(F2, C)
        self._last_err = (err, a)
        if err > 1.0:
            return self._reject(a * min(max(SAFETY * err ** -0.5, SHRINK_MIN), 0.9))
        if past is not None:  # a switch of the basal condition (not a step that failed)
            # the mode past it is the probe's, or (when only the extrapolated switching
            # function crossed) the next step's: filled in when that step is accepted
            after = past.mode if past.mode != ref else PENDING
            self.events.append(Event(t + 0.5 * (a + b), "switch", ref, after, 0.5 * (b - a)))
        return ("accept", self._combine(state, F2, C, ref), err, 2.0, a, past is not None)

    # -- pieces ----------------------------------------------------------------------------------
    @staticmethod
    def _start_exponent(form, scene, state, t_new, step, seen) -> float:
        get = getattr(form, "start_exponent", None)
        alpha = get(scene, state, t_new - 0.5 * step) if get is not None else None
        seen = [k for k in seen if k[1] not in ("mode", "fail")]
        if alpha is None and len(seen) >= 2:
            (t1, e1), (t2, e2) = seen[-2], seen[-1]
            if e1 > 0 and e2 > 0 and t1 != t2:
                alpha = math.log(e1 / e2) / math.log(t1 / t2)
        if alpha is None or not (0.05 <= alpha <= 2.0):
            alpha = 1.0
        return float(alpha)

    def _start_mode(self, state, t_new, step):
        get = getattr(self._form, "start_mode", None)
        return None if get is None else get(self._scene, state, t_new - 0.5 * step)

    def _value(self, before, after):
        get = getattr(self._form, "switching_function", None)
        return None if get is None else get(self._scene, before, after)

    def _past(self, base, new, ref):
        """``(past, s)``: whether the outcome ``new`` left the mode ``ref``, and the switching
        function's value (None when the formulation has none)."""
        s = self._value(base, new)
        return (new.mode != ref or (s is not None and s <= 0.0)), s

    def _switched(self, state, ref, C, F1, F2) -> bool:
        """True when a solve of the step left the mode ``ref``."""
        base = replace(state, mode=ref)
        return (self._past(base, C, ref)[0] or self._past(base, F1, ref)[0]
                or self._past(replace(F1, mode=ref), F2, ref)[0])

    def _probe(self, state, ref, x, extrapolated, C=None, F1=None, F2=None):
        """The outcome of the step of ``x`` from ``state``: ``{"past": bool, "s": value or
        None, "C", "F2", "past_state"}``. ``extrapolated``: the switching function of the
        Richardson combination ``2 s(F2) - s(C)`` of the whole step and its two halves
        (accurate to O(x^3), so the switch time is as accurate as the steps); else the
        single step's (O(x^2)) or its mode label. A step that fails counts as past."""
        take, warm, t = self._taker.take, self._warm, state.t
        base = replace(state, mode=ref)
        try:
            if C is None:
                C = take(state, t + x, warm)
            if extrapolated and F2 is None:
                F1 = take(state, t + 0.5 * x, warm)
                F2 = take(F1, t + x, warm)
        except StepFailure:
            return {"past": True, "s": None, "C": None, "F2": None, "past_state": None}
        sc = self._value(base, C)
        if extrapolated:
            sf = self._value(replace(F1, mode=ref), F2)
            s = 2.0 * sf - sc
            past = s <= 0.0
            # the state past the switch to keep, for an arrest: the finer one
            ps = F2 if F2.mode != ref else C
        else:
            s = sc
            past = C.mode != ref or (s is not None and s <= 0.0)
            ps = C
        return {"past": past, "s": s, "C": C, "F2": F2 if extrapolated else None,
                "past_state": ps if past else None}

    def _xtol(self, t, step):
        """How closely a switch is located [s]: ``rtol`` of the time (or of the step)."""
        return max(self.rtol * max(t, step), 64.0 * np.finfo(float).eps * max(t, step))

    def _locate(self, state, ref, step, C, F1, F2, single=False):
        """Bracket the switch: ``(a, b, left, right, xtol)`` with the step of ``a`` still in
        ``ref`` and that of ``b`` past it, ``b - a <= xtol`` (``left``/``right``: their
        probes, :meth:`_probe`); None when the switch is within ``xtol`` of ``state.t``.
        ``C`` is the whole step's outcome (None: it failed)."""
        t = state.t
        xtol = self._xtol(t, step)
        base = replace(state, mode=ref)
        # with a switching function and an extrapolating formulation the switch is located on
        # the extrapolated function (3 solves per probe); else on single steps (1 solve)
        # (not towards an arrest: h vanishes there as a power of t_a - t, the expansion in the
        # step fails, and single steps locate it)
        extrapolated = (not single and C is not None and "rest" not in (C.mode, F2.mode)
                        and self._value(base, C) is not None
                        and self._combine(state, F2, C, F2.mode) is not F2)
        full = None
        if extrapolated:
            full = self._probe(state, ref, step, True, C, F1, F2)
            if not full["past"]:
                extrapolated = False  # only the labels saw it: fall back to them
        if not extrapolated:
            full = self._probe(state, ref, step, False, C)
            if not full["past"]:
                # the single step stays in ref: only the two-half-step path switched, so the
                # switch is within O(tau^2) of the step's end
                full = {"past": True, "s": None, "C": C, "F2": None, "past_state": F2}
                return step, step, {"C": C, "F2": F2}, full, xtol
        a, b, left, right = 0.0, step, None, full
        pts = []
        side = 1.0
        for _ in range(MAX_LOCATE):
            if b - a <= xtol:
                break
            x = None
            if len(pts) >= 2:
                (x1, s1), (x2, s2) = pts[-2], pts[-1]
                if s1 != s2:
                    # secant on the values left of the switch, aimed alternately just past
                    # and just short of the root so that the bracket closes from both sides
                    x = x2 - s2 * (x2 - x1) / (s2 - s1) + side * 0.5 * xtol
                    side = -side
            if x is None or not (a + 0.01 * (b - a) < x < b - 0.01 * (b - a)):
                x = 0.5 * (a + b)
            p = self._probe(state, ref, x, extrapolated)
            if p["past"]:
                b, right = x, p
            else:
                a, left = x, p
                if p["s"] is not None:
                    pts.append((x, p["s"]))
        if a == 0.0:
            return None
        return a, b, left, right, xtol

    def _combine(self, start, fine, coarse, ref):
        """The Richardson combination ``2 fine - coarse`` when the formulation can make it and
        both stayed in ``ref``; else ``fine``, or ``coarse`` when only the fine path left
        ``ref`` (a step cut short of a switch must end on its near side)."""
        if fine.mode != ref and coarse.mode == ref:
            return coarse
        if fine.mode != ref or coarse.mode != ref:
            return fine
        get = getattr(self._form, "extrapolate", None)
        new = get(self._scene, start, fine, coarse) if get is not None else None
        return fine if new is None else new

    def _collapse(self, t, tau):
        why = []
        if self._last_fail is not None:
            why.append(f"the last attempt failed: {self._last_fail}")
        if self._last_err is not None:
            why.append(f"the last error estimate was {self._last_err[0]:.3g} times the "
                       f"tolerance at a step of {self._last_err[1]:.3g} s")
        reason = "; ".join(why) or "no attempt succeeded"
        diag = None if self._last_fail is None else self._last_fail.diagnostics
        raise ConvergenceError(
            f"the adaptive step size collapsed at t = {t:.6g} s (step {tau:.3g} s after "
            f"{self._rejections} rejections, rtol = {self.rtol:g}): {reason}. Loosen rtol, "
            "refine the grid, or use fixed steps (dt=...)", None, diag or {"t": t, "step": tau})
