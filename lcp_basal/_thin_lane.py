"""The thin lane of :func:`lcp_basal.solve_lcp`: a dense LCP with ``lemke``'s default settings
in one compiled call, judged by the core.

A small LCP's pivots take about a microsecond; the general path around them (the checked
:class:`~lcp_basal.problems.LCP`, the solver's settings and session, the kernel's dispatch, the
verdict's call of the residual, three Solutions) took fifteen. For the call the generic API
sees most -- ``solve_lcp(M, q)`` with float64 ndarrays and no settings, ``x0`` or warm start --
this lane makes one call of a compiled function that

1. checks ``M`` square, ``q`` of its size, both finite (anything else returns at once, and the
   general path then refuses the data with its own message);
2. runs ``lemke``'s pivoting kernel (:func:`lcp_basal.solvers._lemke_kernel.lemke_kernel`, the
   compiled function the solver calls, with the settings of a default
   :class:`~lcp_basal.solvers.lemke.Lemke`);
3. computes the answer's residuals with the core's compiled residual
   (:mod:`lcp_basal.problems._linear_kernel`, the function the verdict calls on an LCP);

and then Python applies the verdict's rule (:func:`lcp_basal.verdict.judge_solved`, the rule of
:func:`~lcp_basal.verdict.judge`) and builds the Solution. Only a clean exit takes this way:
an answer the kernel asks to polish, a secondary ray, the pivot limit or a singular basis is
mapped by the solver's own :meth:`~lcp_basal.solvers.lemke.Lemke._outcome` (the polish, the
messages) and judged by :func:`~lcp_basal.verdict.judge` itself, as on the general path. The
lane is invisible in results: same ``z`` bit for bit, same status, message, residuals,
iterations and ``info`` (``tests/test_thin_lane.py``); only ``setup_time``/``solve_time`` differ.

It steps aside (the general path runs) when numba is missing or cannot compile it, when
``"lemke"`` names a class other than the built-in one (a plugin registered under that name),
and for input of another type, dtype, layout or shape.

The compiled function is built on the first lane call of a process through
:class:`lcp_basal._compiled.Kernel` (the statistics: :func:`compile_stats`). numba caches it on
disk; its cache key includes a fingerprint of the two kernels' source files, because numba
checks only the caller's file for changes and would otherwise keep a stale copy of an edited
kernel.
"""

from __future__ import annotations

import hashlib
import math
import time
import types
from typing import NamedTuple

import numpy as np

from . import _compiled, registry
from .problems import LCP
from .problems.residuals import Residuals
from .solution import Solution, Status, new_solution
from .verdict import judge, judge_solved

__all__ = ["solve", "compile_stats", "LANE"]

#: The lane's exit for data it does not take (the general path then checks and refuses them).
BAD = -1

_SIGNATURE = ("Tuple((int64, int64, float64, float64, float64, float64, float64))"
              "(float64[:, :], float64[::1], float64[::1], int64[::1])")


def _fused(deps, pivot_tol, tie_tol, refactor_every, max_iter):
    """The lane's body (compiled by :func:`_build`, whose globals bind ``_pivots`` and
    ``_residual`` to the two compiled kernels). The closure's values are part of numba's cache
    key: ``deps`` (the kernels' fingerprint) and the settings."""
    def thin_lcp(M, q, z, basis):
        deps    # noqa: B018 - in the closure so that it is in numba's cache key
        n = q.shape[0]
        if n == 0 or M.shape[0] != n or M.shape[1] != n:
            return _BAD, 0, 0.0, 0.0, 0.0, 0.0, 0.0
        for i in range(n):
            if not math.isfinite(q[i]):
                return _BAD, 0, 0.0, 0.0, 0.0, 0.0, 0.0
            for j in range(n):
                if not math.isfinite(M[i, j]):
                    return _BAD, 0, 0.0, 0.0, 0.0, 0.0, 0.0
        none = np.empty(0)      # the kernel's d = (1, ..., 1) and the LCP's bounds [0, inf)
        code, pivots = _pivots(M, q, none, pivot_tol, tie_tol, refactor_every, max_iter, z,
                               basis)
        if code == _SOLVED or code == _TRIVIAL:
            nat, feas, comp, eqs, scaled = _residual(M, q, z, none, none)
            return code, pivots, nat, feas, comp, eqs, scaled
        return code, pivots, 0.0, 0.0, 0.0, 0.0, 0.0
    return thin_lcp


class _Lane(NamedTuple):
    fn: object              # the compiled thin_lcp
    cls: type               # the solver class it runs (the built-in Lemke)
    lemke: object           # its default instance (the settings compiled in)
    name: str               # its name, for the verdict's messages
    tol: float              # its verdict tolerance
    solved: int             # the kernel's exit codes of a clean solve, and of q >= 0
    trivial: int
    solved_message: str     # the solver's messages for them
    trivial_message: str


def _fingerprint(*modules) -> str | None:
    h = hashlib.sha256()
    for m in modules:
        try:
            with open(m.__file__, "rb") as fh:
                h.update(fh.read())
        except (OSError, TypeError, AttributeError):
            return None
    return h.hexdigest()


def _build(nb):
    """``(lane, stats)``: the compiled lane and how it was obtained (the build hook of
    :data:`LANE`).

    The body's globals are a dict of its own that binds ``_pivots`` and ``_residual`` to the
    two compiled kernels, rather than closure cells: numba's cache key pickles the closure,
    and a compiled function pickles differently in every process (the cache would never
    hit), while the fingerprint and the settings in the closure pickle the same.
    """
    t0 = time.perf_counter()
    # the lane runs this solver's kernel with its default settings (looked up by name only
    # here, on the first call; solve() checks that "lemke" still names this class)
    from .problems import _linear_kernel
    from .solvers import _lemke_kernel
    from .solvers import lemke as _lemke
    pivots, _ = _lemke_kernel.get("numba")
    residual, _ = _linear_kernel.KERNEL.get("numba")
    solver = _lemke.Lemke()
    if solver.covering is not None or solver.kernel != "auto":   # pragma: no cover - defaults
        raise RuntimeError("the thin lane is built for Lemke's default settings")
    deps = _fingerprint(_lemke_kernel, _linear_kernel)
    body = _fused(deps, float(solver.pivot_tol), float(solver.tie_tol),
                  int(solver.refactor_every or 0), int(solver.max_iter or 0))
    names = {"__name__": __name__, "math": math, "np": np, "_pivots": pivots,
             "_residual": residual, "_SOLVED": _lemke_kernel.SOLVED,
             "_TRIVIAL": _lemke_kernel.TRIVIAL, "_BAD": BAD}
    fn = types.FunctionType(body.__code__, names, body.__name__, None, body.__closure__)
    cached = deps is not None
    try:
        compiled = nb.njit(_SIGNATURE, cache=cached, **_compiled.JIT)(fn)
    except Exception:  # noqa: BLE001 - no writable cache directory: compile without a cache
        cached = False
        compiled = nb.njit(_SIGNATURE, cache=False, **_compiled.JIT)(fn)
    z, basis = np.empty(2), np.empty(2, dtype=np.int64)
    compiled(np.array([[2.0, 1.0], [1.0, 2.0]]), np.array([-5.0, -6.0]), z, basis)
    hits = compiled.stats.cache_hits if cached else {}
    stats = dict(numba=nb.__version__, seconds=time.perf_counter() - t0, cache=cached,
                 cache_hit=bool(sum(hits.values())),
                 cache_path=compiled.stats.cache_path if cached else None)
    lane = _Lane(compiled, _lemke.Lemke, solver, solver.name, float(solver.tol),
                 _lemke_kernel.SOLVED, _lemke_kernel.TRIVIAL, _lemke.SOLVED_MESSAGE,
                 _lemke.TRIVIAL_MESSAGE)
    return lane, stats


#: The compiled lane (a code cache: it holds no problem or run; see :mod:`lcp_basal._compiled`).
LANE = _compiled.Kernel("the thin lane of solve_lcp", None, build=_build, owner="solve_lcp",
                        fallback="solve_lcp takes the general path")


def compile_stats() -> dict:
    """How the lane's compiled function was obtained in this process
    (:meth:`lcp_basal._compiled.Kernel.stats`); empty before the first lane call."""
    return LANE.stats()


def solve(M: np.ndarray, q: np.ndarray, solver: str = "lemke") -> Solution | None:
    """The judged Solution of ``0 <= z ⊥ M z + q >= 0`` by the registered ``solver`` with its
    default settings, or None when the lane does not apply (see the module docstring).

    ``M`` and ``q`` must be ndarrays (the caller checks the type); everything else about them
    is checked here or in the compiled call.
    """
    lane, kind = LANE.get()
    if kind != "numba":
        return None
    fn, cls, lemke, name, tol, solved, trivial, solved_message, trivial_message = lane
    if _load(_GROUP, solver) is not cls:
        return None
    n = q.size
    z = np.empty(n)
    basis = np.empty(n, dtype=_INT64)
    t0 = _clock()
    try:
        code, pivots, nat, feas, comp, eqs, scaled = fn(M, q, z, basis)
    except TypeError:   # another dtype, dimension or layout: the general path's checks
        return None
    t = _clock() - t0
    info = {"pivots": pivots, "lcp_size": n, "kernel": "numba"}
    if code == solved or code == trivial:
        # the Residuals and the Solution built as new_residuals/new_solution do (their
        # __dict__ at once), inline: two calls are 0.2 us of a 3 us solve
        res = _new(Residuals)
        _set(res, "__dict__", {"natural": nat, "feasibility": feas, "complementarity": comp,
                               "equations": eqs, "scaled": scaled})
        status, message = judge_solved(res, tol, name, solved_message if code == solved
                                       else trivial_message)
        if status is not _SOLVED:
            info["claimed"] = "solved"
        sol = _new(Solution)
        _set(sol, "__dict__", {"z": z, "status": status, "message": message,
                               "iterations": pivots, "setup_time": 0.0, "solve_time": t,
                               "residuals": res, "info": info, "tol": tol})
        return sol
    if code == BAD:
        return None
    # the rest as on the general path: the solver's claim (and polish), the core's judge
    z, status, message = lemke._outcome(M, q, code, pivots, z, basis, "numba")
    sol = new_solution(z, status, message, pivots, 0.0, _clock() - t0, None, info, None)
    return judge(LCP(M, q), sol, tol, name)


_load, _GROUP = registry.load, registry.SOLVER_GROUP
_INT64, _clock, _SOLVED = np.int64, time.perf_counter, Status.SOLVED
_new, _set = object.__new__, object.__setattr__
