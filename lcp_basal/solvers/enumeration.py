"""Exact mode enumeration for a thickness step (:class:`~lcp_basal.problems.ThicknessStep`).

A step of the (u, e, d) problem can only be in one of a few modes, each fixing the new thickness
``h`` by one scalar condition (``g(h)`` is the basal shear rate of the momentum solution at
thickness ``h``, ``gmax(h)`` the bound (3.4), ``h_n`` the old thickness):

==========  ======================  ============================================
mode        thickness               condition to check
==========  ======================  ============================================
bypass      ``h = h_n``             ``0 <= g(h_n) <= gmax(h_n)``
floor       ``h = H``               ``g(H) >= 0`` (the floor lifts the upper bound)
entrain     ``h > h_n``             root of ``g(h) - gmax(h)``
detrain     ``h < h_n``             root of ``g(h)``
rest        ``h = 0``               detrainment has no root above 0 (arrest)
==========  ======================  ============================================

The mode is found from the sign of the bypass candidate (entrain when ``g(h_n) > gmax(h_n)``,
detrain when ``g(h_n) < 0``), then the root is bracketed by scanning outwards from ``h_n`` with
geometrically growing offsets and polished by :func:`scipy.optimize.brentq`. Each evaluation of
``g`` is one tridiagonal solve. Scanning outwards from ``h_n`` selects the root nearest to the
old thickness, which is the physical branch when several exist.

When the step carries a predicted thickness (``h_guess``: the last rate extrapolated, set by the
formulation) the root is first sought by secant steps from ``(h_n, r(h_n))`` and the prediction
(``predict=True``, the default): in a smooth run a step then takes about five evaluations in
all (the bypass test, the prediction, three secant steps) instead of the bracketing's seven or
eight. Their answer is accepted only when it is bracketed by a
sign change from ``h_n`` and ``r`` falls through it; otherwise the bracketing search decides, as
it does every step without a prediction.

It is exact up to the root-finding tolerance, hence the reference against which the other
solvers are checked.

On fine grids ``r(h)`` is round-off noise near the root (``|r| ~ 1e-10`` at N = 1e5, where
the thickness it resolves is 1e-12 relative): a secant search whose steps shrink below
``_ROUNDOFF`` relative while ``|r|`` stops falling has stagnated there, and keeps its best
point, or the nearest point past the sign change when the best lies beyond it within the same
round-off band, instead of spending the bracketing search's 15-20 evaluations to land in the
same band (:func:`_stagnated`).

A step that carries compiled reduced maps (``p.compiled``: the moving grid with numba) runs
the bypass test and the secant search in one compiled call of the same rules
(:meth:`Enumeration._solve_compiled`, on buffers kept in the run's session); a start from rest
or a search the secant steps do not decide falls back to the Python search on the step's numpy
maps, its evaluations counted with the compiled attempt's.

Small linear problems (LCP, MLCP, box MCP, QP through its KKT system)
---------------------------------------------------------------------
The same solver enumerates the complementary bases of the box-MCP view
(:func:`lcp_basal.problems.mcp_view`): every component is at its lower bound, at its upper bound
or "interior" (``F_i = 0``; free components are always interior), which gives ``2^n`` bases for
an LCP and ``2^m`` for an MLCP with ``m`` pairs. For each basis the interior components solve
``M_II z_I = -(q_I + M_IB z_B)`` (LU after an equilibration); the basis is accepted when ``z_I``
lies in its bounds and each bound component has ``F`` of the right sign. A basis whose system is
singular (``rcond < singular_rcond``) is decided by a linear feasibility problem instead (HiGHS),
so the search is complete: when no basis is accepted the problem has no solution
(:attr:`Status.NO_SOLUTION`). Bases are tried with the fewest interior components first, all
those of one level solved together by batched LAPACK (:mod:`lcp_basal.solvers._bases`), regular
bases before singular ones (a singular basis costs a linear program); the first accepted one is
returned. Problems with more than ``max_bases`` bases are refused.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from ..errors import SettingError, UnsupportedProblem
from ..problems import LCP, MLCP, QP, LinearMCP, ThicknessStep, mcp_view
from ._bases import enumerate_bases
from .base import Solution, Solver, Status

__all__ = ["Enumeration"]

#: Relative change of the thickness below which a secant search that stops reducing ``|r|``
#: has reached the round-off of ``r`` (see :meth:`Enumeration._secant`).
_ROUNDOFF = 1e-10

def _stagnated(hn: float, xb: float, far):
    """The answer of a secant search that stagnated in round-off (see
    :meth:`Enumeration._secant`): the best point ``xb`` when the nearest evaluated point past
    the sign change from ``r(h_n)``, ``far``, does not lie between it and ``h_n``; else ``far``
    if it lies within the round-off band of ``xb`` (``4 _ROUNDOFF |xb|``); else ``None``."""
    if far is None:
        return None
    if abs(far - hn) >= abs(xb - hn):
        return xb
    if abs(far - xb) <= 4.0 * _ROUNDOFF * abs(xb):
        return far
    return None


#: The modes of the compiled thickness kernel, by its code (0: undecided).
_MODES = (None, "bypass", "floor", "entrain", "detrain")


@dataclass(frozen=True)
class Enumeration(Solver):
    """Exact mode enumeration with a scalar root on the new thickness.

    Parameters
    ----------
    rtol : float
        Relative tolerance on the new thickness handed to ``brentq``.
    first_offset : float
        Relative offset of the first bracketing probe when no warm start is given.
    growth : float
        Factor by which bracketing offsets grow.
    max_probes : int
        Bracketing probes before giving up.
    mode_tol : float
        Relative tolerance of the bypass test: a basal shear rate within
        ``mode_tol * max(gmax, |u_surface|/h)`` of a bound counts as on it, so that a converged
        steady state is reported as ``bypass`` instead of flickering with round-off.
    max_bases : int
        Largest number of complementary bases enumerated for a linear problem (4096: an LCP
        with n = 12); larger problems raise :class:`~lcp_basal.errors.UnsupportedProblem`.
    feas_tol : float
        Relative tolerance of the bound and sign checks of a basis.
    singular_rcond : float
        Reciprocal condition number below which a basis system counts as singular (decided by
        a linear feasibility problem instead of a solve).
    predict : bool
        Start the root of an entraining or detraining step from the problem's predicted
        thickness ``h_guess`` (the last rate extrapolated) by secant steps, with the bracketing
        search as the fallback. The mode is decided as without it (from ``g(h_n)``); the root
        is the same to ``rtol``; a moving step takes about a third fewer evaluations.
    max_secant : int
        Secant steps before falling back to the bracketing search.
    """

    name = "enumeration"
    accepts = (ThicknessStep, LCP, MLCP, LinearMCP, QP)
    rtol: float = 4e-15
    first_offset: float = 1e-3
    growth: float = 4.0
    max_probes: int = 200
    mode_tol: float = 1e-11
    max_bases: int = 4096
    feas_tol: float = 1e-10
    singular_rcond: float = 1e-12
    predict: bool = True
    max_secant: int = 12

    def __post_init__(self):
        super().__post_init__()
        for k in ("rtol", "first_offset"):
            if not getattr(self, k) > 0:
                raise SettingError(f"Enumeration.{k} = {getattr(self, k)!r} must be > 0")
        if not self.growth > 1:
            raise SettingError(f"Enumeration.growth = {self.growth!r} must be > 1")
        if not (isinstance(self.max_secant, int) and self.max_secant >= 0):
            raise SettingError(f"Enumeration.max_secant = {self.max_secant!r} must be an integer "
                             ">= 0")
        if not (isinstance(self.max_bases, int) and self.max_bases > 0):
            raise SettingError(f"Enumeration.max_bases = {self.max_bases!r} must be a positive "
                             "integer")
        for k in ("feas_tol", "singular_rcond"):
            if not 0 < getattr(self, k) < 1:
                raise SettingError(f"Enumeration.{k} = {getattr(self, k)!r} must be in (0, 1)")

    def _solve(self, p, warm_start, session) -> Solution:
        if not isinstance(p, ThicknessStep):
            return self._solve_bases(p)
        return self._solve_thickness(p, warm_start, session)

    def _solve_thickness(self, p: ThicknessStep, warm_start, session=None) -> Solution:
        spent = 0
        if getattr(p, "compiled", False):
            sol = self._solve_compiled(p, warm_start, session)
            if not isinstance(sol, int):
                return sol
            spent = sol  # evaluations of the compiled attempt, counted in the answer's
        return self._solve_python(p, warm_start, spent)

    def _solve_compiled(self, p, warm_start, session):
        """The bypass test and the secant search of :meth:`_solve_python` in one compiled
        call (the moving grid's ``thickness`` kernel, the same rules), on the buffers of the
        run (``session.store``), for a step that carries compiled reduced maps
        (``p.compiled``). Where the Python search must decide (a start from rest, a secant
        search that gives no answer, ``predict=False``) it returns the number of evaluations
        it spent, and the Python search runs from the beginning, on the step's numpy maps."""
        if not (p.h_n > 0.0 and self.predict):
            return 0
        t0 = time.perf_counter()
        k, P, K, vn, S = p.bind(None if session is None else session.store)
        guess = p.h_guess
        z = np.empty(p.n)
        mode, h, evals = k.thickness(P, K, vn, S, math.nan if guess is None else guess,
                                     self.rtol, self.max_secant, _ROUNDOFF, self.mode_tol, z)
        if mode == 0:
            return int(evals)
        mode = _MODES[mode]
        return Solution(z=z, status=Status.SOLVED, message=mode, iterations=evals,
                        solve_time=time.perf_counter() - t0,
                        info={"mode": mode, "h": h, "kernel": "numba"})

    def _solve_python(self, p: ThicknessStep, warm_start, spent: int = 0) -> Solution:
        t0 = time.perf_counter()
        evals = [spent]
        cache: dict[float, tuple[float, np.ndarray]] = {}

        def g(h: float) -> float:
            if h not in cache:
                v = p.solve_momentum(h)
                evals[0] += 1
                cache[h] = (p.basal_shear_rate(v, h), v)
            return cache[h][0]

        def finish(h: float, mode: str, status=Status.SOLVED, msg: str = "") -> Solution:
            h = max(h, p.h_arrest)  # an arrest ends on the thinning bound h_arrest
            g(h)
            v = cache[h][1]
            return Solution(z=p.pack(v, h), status=status, message=msg or mode,
                            iterations=evals[0], solve_time=time.perf_counter() - t0,
                            info={"mode": mode, "h": h, "kernel": "python"})

        H = math.inf if p.H is None else p.H
        hn = p.h_n
        rel0 = self.first_offset
        hints = warm_start.hints if warm_start is not None else {}
        if hints.get("rel_change", 0.0) > 0.0:
            rel0 = min(max(2.0 * hints["rel_change"], 1e-9), 0.5)

        if hn > 0.0:
            gb = g(hn)
            gm = p.gamma_max(hn)
            slack = self.mode_tol * max(gm, abs(cache[hn][1][0]) / hn)
            if hn >= H:
                if gb >= -slack:
                    return finish(hn, "floor")
                direction = "detrain"
            elif gb > gm + slack:
                direction = "entrain"
            elif gb < -slack:
                direction = "detrain"
            else:
                return finish(hn, "bypass")
        else:
            direction = "entrain"  # the formulation only poses a step from rest when driven

        if direction == "entrain":
            def r(h):
                return g(h) - p.gamma_max(h)
            if hn > 0.0 and self.predict:
                h = self._secant(r, hn, gb - gm, getattr(p, "h_guess", None), hn, H)
                if h is not None:
                    if p.H is not None and H - h <= 1e-12 * H:
                        return finish(H, "floor")
                    return finish(h, "entrain")
            if hn > 0.0:
                lo, off = hn, rel0 * hn
            else:
                # from rest: find a tiny thickness where the bound is exceeded (there always is
                # one above threshold: the quasi-steady shear rate beats gmax as h -> 0)
                lo = p.h_scale
                for _ in range(self.max_probes):
                    if r(lo) > 0.0:
                        break
                    lo /= self.growth
                else:
                    return finish(0.0, "rest", Status.FAILED,
                                  "no entraining thickness found near h = 0")
                off = lo * (self.growth - 1.0)
            hi = lo
            for _ in range(self.max_probes):
                hi = min(lo + off, H)
                if r(hi) <= 0.0:
                    break
                if hi >= H:
                    return finish(H, "floor")
                lo, off = hi, off * self.growth
            else:
                return finish(hn, "entrain", Status.FAILED,
                              f"no entrainment root found up to h = {hi:.6g} m")
            h = brentq(r, lo, hi, xtol=1e-300, rtol=self.rtol, maxiter=500)
            if p.H is not None and H - h <= 1e-12 * H:  # lands on the floor to round-off
                return finish(H, "floor")
            return finish(h, "entrain")

        # detrain: g(hn) < 0; thinning lifts the base into the flow and raises g
        if self.predict:
            h = self._secant(g, hn, gb, getattr(p, "h_guess", None), p.h_arrest, hn)
            if h is not None:
                return finish(h, "detrain")
        hi, off = hn, rel0 * hn
        lo = hn
        for _ in range(self.max_probes):
            lo = hi - off
            if lo <= p.h_arrest:
                break
            if g(lo) >= 0.0:
                h = brentq(g, lo, hi, xtol=1e-300, rtol=self.rtol, maxiter=500)
                return finish(h, "detrain")
            hi, off = lo, min(off * self.growth, 0.5 * lo)
        # no root above the arrest thickness: the layer stops within this step
        return finish(0.0, "rest")

    def _secant(self, r, hn: float, r_hn: float, guess, lo: float, hi: float):
        """The root of ``r`` by secant steps from ``(hn, r(hn))`` and the predicted thickness
        ``guess``, or ``None`` (then the bracketing search runs, reusing the evaluations).

        Accepted only when the iterates stay strictly inside ``(lo, hi)`` (the side of ``h_n``
        that the mode allows), converge to ``rtol`` within ``max_secant`` steps, the root is
        bracketed by ``h_n`` and an evaluated point of the other sign (so it lies on the side
        of the mode, at a sign change from ``r(h_n)``), and ``r`` falls through it (the
        physical branch: for entrainment a thicker layer shears less at its base, for
        detrainment a thinner one more). Anything else falls back to the bracketing search,
        which decides every case the secant steps do not.
        """
        if guess is None or not (lo < guess < hi) or not math.isfinite(guess) \
                or not (r_hn != 0.0 and math.isfinite(r_hn)):
            return None
        x0, f0 = hn, r_hn
        x1 = float(guess)
        f1 = r(x1)
        far = x1 if f1 * r_hn < 0.0 else None  # nearest evaluated point past the sign change
        best = (abs(f1), x1)
        for _ in range(self.max_secant):
            if f1 == 0.0:  # an exact root (x1 is inside (lo, hi), on the side of the mode)
                return x1
            if f1 == f0 or not math.isfinite(f1):
                return None
            x2 = x1 - f1 * (x1 - x0) / (f1 - f0)
            if not (lo < x2 < hi):
                return None
            slope = (f1 - f0) / (x1 - x0)
            if abs(x2 - x1) <= 4.0 * self.rtol * abs(x2):
                # converged: r must fall through the root, which a sign change must bracket
                # x1 is within |x2 - x1| of the root and already evaluated: finish reuses it
                if slope >= 0.0 or far is None or abs(far - hn) < abs(x1 - hn):
                    return None
                return x1
            x0, f0, x1 = x1, f1, x2
            f1 = r(x1)
            if f1 * r_hn < 0.0 and (far is None or abs(x1 - hn) < abs(far - hn)):
                far = x1
            if abs(x1 - x0) <= _ROUNDOFF * abs(x1) and abs(f1) > 0.5 * best[0]:
                # stagnation within round-off of a root: on fine grids (N ~ 1e5) r(h) is noise
                # at the 1e-12 level, and no search resolves it better; keep the best point if
                # a sign change brackets it on the side of the mode, else the nearest point
                # past the sign change when it lies within the same round-off band (a noisy
                # r need not change sign where |r| is smallest; the bracketing search would
                # spend ~15 more evaluations to land in the same band)
                return _stagnated(hn, best[1], far)
            if abs(f1) < best[0]:
                best = (abs(f1), x1)
        return None

    # ---------------------------------------------------------------------------------------
    # complementary bases of a linear box MCP
    # ---------------------------------------------------------------------------------------
    def _solve_bases(self, problem) -> Solution:
        t0 = time.perf_counter()
        view = mcp_view(problem)
        mcp = view.problem
        if not isinstance(mcp, LinearMCP):
            raise UnsupportedProblem(
                f"solver 'enumeration' enumerates bases of linear problems only, not a "
                f"{type(mcp).__name__} with a general F; use casadi_newton")
        M = mcp.M.toarray() if hasattr(mcp.M, "toarray") else np.asarray(mcp.M, dtype=float)
        q, lb, ub = mcp.q, mcp.lb, mcp.ub
        n = q.size
        lo, hi = np.isfinite(lb), np.isfinite(ub)
        fixed = lo & hi & (lb == ub)
        # states per component: -1 at lb, +1 at ub, 0 interior
        states = [(-1,) if fixed[i] else
                  (0,) if not (lo[i] or hi[i]) else
                  ((-1, 0) if not hi[i] else (1, 0) if not lo[i] else (-1, 1, 0))
                  for i in range(n)]
        count = 1
        for st in states:
            count *= len(st)
        if count > self.max_bases:
            raise UnsupportedProblem(
                f"solver 'enumeration' would enumerate {count} complementary bases for this "
                f"{type(problem).__name__} (n = {n}), more than max_bases = {self.max_bases}; "
                "use lemke or casadi_newton, or raise max_bases")
        z, tried, singular, interior = enumerate_bases(
            M, q, lb, ub, states, self.feas_tol, self.singular_rcond, self._feasible)
        if z is not None:
            zz, info = view.lift(z)
            info.update(bases_tried=tried, singular_bases=singular, interior=interior)
            return Solution(z=zz, status=Status.SOLVED,
                            message=f"basis {tried} of {count} accepted", iterations=tried,
                            solve_time=time.perf_counter() - t0, info=info)
        z, info = view.lift(np.zeros(n))
        return Solution(z=np.full(z.size, np.nan), status=Status.NO_SOLUTION,
                        message=f"none of the {count} complementary bases yields a solution "
                                f"({singular} singular ones decided by linear feasibility)",
                        iterations=tried, solve_time=time.perf_counter() - t0,
                        info={**info, "bases_tried": tried, "singular_bases": singular})

    @staticmethod
    def _feasible(M, q, lb, ub, I, Bset, choice, zB):
        """A point of a singular basis by linear feasibility (HiGHS), or None."""
        from scipy.optimize import linprog
        cB = q[Bset] + M[np.ix_(Bset, Bset)] @ zB
        sign = np.where(choice < 0, -1.0, 1.0)        # at lb: -w <= 0; at ub: w <= 0
        kw = {}
        if Bset.size:
            kw = dict(A_ub=sign[:, None] * M[np.ix_(Bset, I)], b_ub=-sign * cB)
        bounds = [(lb[i] if np.isfinite(lb[i]) else None, ub[i] if np.isfinite(ub[i]) else None)
                  for i in I]
        res = linprog(np.zeros(I.size), A_eq=M[np.ix_(I, I)],
                      b_eq=-(q[I] + M[np.ix_(I, Bset)] @ zB), bounds=bounds, method="highs",
                      **kw)
        return res.x if res.status == 0 else None
