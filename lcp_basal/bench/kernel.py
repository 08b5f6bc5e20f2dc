"""A lean exact solver for ``moving_grid`` steps: what the solver part of a step can cost.

:class:`LeanEnumeration` is a prototype, not a registered solver: a subclass of the
``enumeration`` solver that solves a :class:`~lcp_basal_formulations.moving_grid.MovingGridStep`
with the same equations and the same answer (to the root tolerance), but with the work per
step cut down, to measure how much of the ``enumeration`` solver's cost is algorithm and how
much is Python around it. It is the change proposed for ``enumeration`` in the benchmark's
report:

* the three diagonals of one momentum solve are linear in ``k = dt c(h)/deta^2``, ``A = dt a(h)``
  and 1, so they come out of one small product ``(k, A, 1) @ T`` with a per-``N`` constant
  ``T``, then one ``dgtsv`` (``MovingGridStep._system`` rebuilds them from scratch with about
  twenty vector operations);
* the mode of the step is predicted from the previous step (the solver keeps a little state
  between calls of one run) and only verified: a bypass or floor step costs one solve, an
  entraining or detraining step a chord iteration on the thickness that starts at the
  thickness extrapolated from the previous step's rate with the previous step's slope of the
  root function, then secant steps -- typically three solves instead of about eight for the
  bracketing and ``brentq`` of ``enumeration``;
* the answer is accepted only when its complementarity conditions hold (``e > 0`` with
  ``gamma_b = gamma_max``, or ``d > 0`` with ``gamma_b = 0``, or the bypass/floor inequalities);
  anything else -- a start from rest, an arrest, a mode change the prediction missed, a root
  the chord iteration does not converge to -- falls back to ``enumeration`` itself.

The core's residual check after the solve is unchanged (it is the framework's, see the
breakdown table), so the solutions are judged exactly as the registered solvers'.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from scipy.linalg import lapack

from lcp_basal.solvers.base import Solution, Status
from lcp_basal.solvers.enumeration import Enumeration

__all__ = ["LeanEnumeration", "reset", "study"]

_CONSTANTS: dict = {}


def _constants(step):
    """Per-``N`` constants: ``T`` with ``(k, A, 1) @ T`` = the three diagonals (lower, diag,
    upper) of the momentum rows for ``k = dt c / deta^2`` and ``A = dt a``, and the source
    weights ``eta_s`` (``eta`` with the surface half cell's ``deta/4``)."""
    N = step.N
    if N not in _CONSTANTS:
        pw = step.p_face.copy()
        pe = np.concatenate(([0.0], pw[:-1]))
        E = step.eta / (2.0 * step.deta)
        T = np.zeros((3, 3, N))          # [coefficient of k, A, 1][lower, diag, upper]
        T[0, 0], T[1, 0] = -pe, E
        T[0, 1], T[2, 1] = pe + pw, 1.0
        T[0, 2], T[1, 2] = -pw, -E
        T[0, 1, 0], T[1, 1, 0] = 2.0 * pw[0], 0.25   # surface half cell
        T[0, 2, 0], T[1, 2, 0] = -2.0 * pw[0], -0.25
        eta_s = step.eta.copy()
        eta_s[0] = 0.25 * step.deta
        _CONSTANTS[N] = (T.reshape(3, 3 * N), pw[-1], eta_s)
    return _CONSTANTS[N]


@dataclass(frozen=True)
class LeanEnumeration(Enumeration):
    """Prototype (see the module docstring); same settings as ``enumeration``.

    Parameters
    ----------
    max_chord : int
        Chord/secant iterations before falling back to ``enumeration``.
    """

    name = "lean_enumeration"
    max_chord: int = 8

    def _solve(self, p, warm_start) -> Solution:
        from lcp_basal_formulations.moving_grid import MovingGridStep
        if type(p) is not MovingGridStep or p.from_rest or p.h_n <= 0.0:
            return super()._solve(p, warm_start)
        t0 = time.perf_counter()
        out = self._lean(p, warm_start)
        if out is None:
            sol = super()._solve(p, warm_start)
            _memory(self).update(mode=sol.info.get("mode"), history=[])
            return sol
        v, h, mode, evals = out
        return Solution(z=p.pack(v, h), status=Status.SOLVED, message=f"{mode} (lean)",
                        iterations=evals, solve_time=time.perf_counter() - t0,
                        info={"mode": mode, "h": h})

    def _lean(self, p, warm_start):
        T, pwl, eta_s = _constants(p)
        N = p.N
        dt, de, hn, gp = p.dt, p.deta, p.h_n, p.g_perp
        cD = p.chi * p.D * math.sqrt(gp)
        rhs0 = p.v_n + dt * p.G
        wall2 = 2.0 * p.wall * gp * dt
        vln = p.v_n[-1]
        w = 1.0 - 0.25 * de
        gm_coef = (p.tan_phi_e - p.tan_phi_c) / (p.chi * p.D) * math.sqrt(gp)
        coef = np.empty(3)
        coef[2] = 1.0
        gtsv = lapack.dgtsv
        evals = [0]

        def solve(h):
            A = (h - hn) / h
            coef[0] = dt * cD / (h * math.sqrt(h)) / (de * de)
            coef[1] = A
            bands = coef @ T
            rhs = rhs0 - (wall2 * h) * eta_s if wall2 else rhs0.copy()
            v = gtsv(bands[1:N], bands[N:2 * N], bands[2 * N:3 * N - 1], rhs,
                     overwrite_b=True)[3]
            evals[0] += 1
            c = cD / (h * math.sqrt(h))
            a = A / dt
            bracket = (p.G - 2.0 * p.wall * gp * h * w) - a * w * v[-1] / de \
                - (v[-1] - vln) / (4.0 * dt)
            gb = (pwl * v[-1] / de + 0.5 * de / c * bracket) / h
            return v, gb

        mem = _memory(self)
        mode = mem.get("mode")
        H = math.inf if p.H is None else p.H
        if mode in (None, "bypass", "floor", "rest") or mem.get("h_prev") is None:
            v, gb = solve(hn)
            gm = gm_coef * math.sqrt(hn)
            slack = self.mode_tol * max(gm, abs(v[0]) / hn)
            if hn >= H and gb >= -slack:
                mem.update(mode="floor", h_prev=hn, history=[])
                return v, hn, "floor", evals[0]
            if hn < H and -slack <= gb <= gm + slack:
                mem.update(mode="bypass", h_prev=hn, history=[])
                return v, hn, "bypass", evals[0]
            mode = "entrain" if gb > gm + slack else "detrain"
            mem.update(mode=mode, slope=None)
            if mode == "entrain" and hn >= H:
                return None
        # entraining or detraining: chord-secant iteration on the new thickness
        if mode == "entrain":
            def r(h):
                v, gb = solve(h)
                return v, gb - gm_coef * math.sqrt(h)
        else:
            def r(h):
                v, gb = solve(h)
                return v, gb
        x0 = _predict(mem, hn, dt, mode, (warm_start or {}).get("rel_change", 0.0) or 1e-3)
        v1, f1 = r(x0)
        x1 = x0
        s = mem.get("slope")
        if s is None or not math.isfinite(s) or s == 0.0:
            x1 = x0 + 0.5 * (x0 - hn)
            v1, f2 = r(x1)
            s = (f2 - f1) / (x1 - x0) if x1 != x0 else 0.0
            f1 = f2
        for _ in range(self.max_chord):
            if s == 0.0 or not math.isfinite(s):
                return None
            dx = -f1 / s
            if abs(dx) <= 4.0 * self.rtol * x1:
                break
            x2 = x1 + dx
            if not (0.0 < x2 < H):
                return None
            v2, f2 = r(x2)
            s = (f2 - f1) / (x2 - x1) if x2 != x1 else s
            x1, v1, f1 = x2, v2, f2
        else:
            return None
        mem["slope"] = s
        h = x1
        # the answer must satisfy the complementarity conditions of its mode
        if (mode == "entrain" and not h > hn) or (mode == "detrain" and not h < hn) \
                or h <= p.h_arrest:
            return None
        mem.update(mode=mode, h_prev=h)
        hist = mem.setdefault("history", [])
        hist.append((hn, dt))
        del hist[:-2]
        return v1, h, mode, evals[0]


def _predict(mem, hn, dt, mode, rel):
    """The new thickness extrapolated from the last steps (quadratic when the last two steps had
    the same ``dt``), else from the relative change of the last step."""
    hist = mem.get("history", [])
    if mem.get("mode") == mode and len(hist) == 2 and hist[0][1] == hist[1][1] == dt:
        (h2, _), (h1, _) = hist
        return 3.0 * hn - 3.0 * h1 + h2
    sign = 1.0 if mode == "entrain" else -1.0
    return hn * (1.0 + sign * rel)


_STATE: dict = {}


def _memory(solver) -> dict:
    """Per-solver-instance memory between the steps of a run (the solver is frozen)."""
    return _STATE.setdefault(id(solver), {})


def reset(solver=None) -> None:
    """Forget the memory of ``solver`` (all solvers: ``None``) before a new run."""
    if solver is None:
        _STATE.clear()
    else:
        _STATE.pop(id(solver), None)


def study(case_list, N: int = 200, steps: int = 100) -> dict:
    """The prototype against ``enumeration``: ``{"agreement": rows, "breakdown": rows}``.

    Agreement: on every case at ``(N, dt0)``, the largest relative differences of ``h`` and of
    the surface velocity between the two solvers, the mean evaluations per step, and how many
    steps fell back to ``enumeration``. Breakdown: :func:`lcp_basal.bench.breakdown.breakdown`
    of both (``columbia-decelerating``).
    """
    from lcp_basal import simulate
    from .breakdown import breakdown
    rows = []
    for case in case_list:
        kw = dict(t_end=case.t_end, dt=case.dt0, cells=N, save_times=case.times, progress=False)
        a = simulate(case.get_scene(), "moving_grid", "enumeration", **kw)
        reset()
        b = simulate(case.get_scene(), "moving_grid", LeanEnumeration, **kw)
        scale = max(float(np.max(np.abs(a.surface_velocity))), 1e-300)
        rows.append({
            "case": case.key, "steps": int(a.status.size),
            "max |dh|/h": float(np.max(np.abs(a.h - b.h) / np.maximum(np.abs(a.h), 1e-300))),
            "max |du|/max u": float(np.max(np.abs(a.surface_velocity - b.surface_velocity))
                                    / scale),
            "evaluations enumeration": float(a.iterations.mean()),
            "evaluations lean": float(b.iterations.mean()),
            "same modes": float(np.mean(a.mode == b.mode)),
            "max residual lean": float(np.max(b.residual)),
        })
    reset()
    split = breakdown([("moving_grid", "enumeration"), ("moving_grid", LeanEnumeration)],
                      N=N, steps=steps)
    return {"agreement": rows, "breakdown": split}
