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

It is exact up to the root-finding tolerance, hence the reference against which the other
solvers are checked.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from ..problems import ThicknessStep
from .base import Solution, Solver, Status

__all__ = ["Enumeration"]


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
    """

    name = "enumeration"
    accepts = (ThicknessStep,)
    rtol: float = 4e-15
    first_offset: float = 1e-3
    growth: float = 4.0
    max_probes: int = 200
    mode_tol: float = 1e-11

    def __post_init__(self):
        for k in ("rtol", "first_offset"):
            if not getattr(self, k) > 0:
                raise ValueError(f"Enumeration.{k} = {getattr(self, k)!r} must be > 0")
        if not self.growth > 1:
            raise ValueError(f"Enumeration.growth = {self.growth!r} must be > 1")

    def _solve(self, p: ThicknessStep, warm_start) -> Solution:
        t0 = time.perf_counter()
        evals = [0]
        cache: dict[float, tuple[float, np.ndarray]] = {}

        def g(h: float) -> float:
            if h not in cache:
                v = p.solve_momentum(h)
                evals[0] += 1
                cache[h] = (p.basal_shear_rate(v, h), v)
            return cache[h][0]

        def finish(h: float, mode: str, status=Status.SOLVED, msg: str = "") -> Solution:
            if h == 0.0:
                v = np.zeros(p.n_velocities)
            else:
                g(h)
                v = cache[h][1]
            return Solution(z=p.pack(v, h), status=status, message=msg or mode,
                            iterations=evals[0], solve_time=time.perf_counter() - t0,
                            info={"mode": mode, "h": h})

        H = math.inf if p.H is None else p.H
        hn = p.h_n
        rel0 = self.first_offset
        if warm_start is not None and warm_start.get("rel_change", 0.0) > 0.0:
            rel0 = min(max(2.0 * warm_start["rel_change"], 1e-9), 0.5)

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
            return finish(h, "entrain")

        # detrain: g(hn) < 0; thinning lifts the base into the flow and raises g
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
