r"""Semismooth Newton for box MCPs, with the Jacobian of ``F`` by CasADi automatic differentiation.

The MCP ``lb <= z <= ub ⊥ F(z)`` is rewritten as the square system ``Phi(z) = 0`` with a
complementarity function per component (``merit`` setting):

* ``"fb"`` -- Fischer--Burmeister, ``phi(a, b) = a + b - sqrt(a^2 + b^2)`` (zero iff
  ``a, b >= 0, ab = 0``), extended to boxes as in Billups (1995):

  ==================  ==============================================
  bounds              ``Phi_i``
  ==================  ==============================================
  free                ``F_i``
  ``lb`` only         ``phi(z_i - lb_i, F_i)``
  ``ub`` only         ``-phi(ub_i - z_i, -F_i)``
  both                ``phi(z_i - lb_i, -phi(ub_i - z_i, -F_i))``
  ``lb = ub``         ``z_i - lb_i``
  ==================  ==============================================

* ``"min"`` -- the natural map ``Phi(z) = z - clip(z - F(z), lb, ub)`` (free rows: ``F_i``).

Both are semismooth; an element of the generalized Jacobian has the form
``J = diag(Da) + diag(Db) F'(z)`` (at the FB kink ``a = b = 0`` the element with
``Da = Db = 1 - 1/sqrt(2)`` is used). Each iteration solves ``J d = -Phi`` (dense LAPACK or
``scipy.sparse.linalg.spsolve``) for the Newton direction. When it fails (singular ``J``,
non-finite, or not a descent direction of the merit ``psi = 1/2 ||Phi||^2``:
``grad psi . d > -rho ||d||^p``) the step falls back to a Levenberg--Marquardt direction
``-(J'J + mu I)^{-1} J'Phi`` with ``mu = lm_factor * ||Phi||`` (a regularised gradient step,
always a descent direction), and then to the plain gradient ``-J'Phi``.

Globalisation: a watchdog
-------------------------
A fallback direction is accepted by an Armijo backtracking search on ``psi``. A Newton
direction is first taken in full (``watchdog = K > 0``): up to K full steps may follow the last
*checkpoint* without decreasing ``psi`` below the checkpoint's Armijo line; a point below it is
the next checkpoint. After K full steps without one, or a step to a non-finite ``F``, the
iteration returns to the checkpoint, backtracks from there as the monotone search would have,
and stays monotone for the rest of that start (Chamberlain, Powell, Lemarechal & Pedersen 1982;
PATH's non-monotone watchdog, Dirkse & Ferris 1995). The reason is measured on the moving grid:
there a change of ``h`` at fixed velocities raises ``psi`` a thousandfold (the momentum rows
change with ``c(h) ~ h^-3/2``) and the next step restores it, so a monotone search cuts every
step in ``h`` to a few percent and, near ``S' = 1``, stalls at a point where the velocities were
bent to meet the shear-rate condition; pure Newton steps reach the root in 5-12 iterations from
-30 % to +100 % of it. On the Siconos instances the watchdog costs nothing (iterations equal or
fewer, up to 29 -> 13 on Buck2; relay1 72 -> 77). ``watchdog = 0`` is the monotone search.

Stopping rule
-------------
Iterations stop when the core's verdict would accept the iterate: the problem's scaled
natural-map residual :meth:`~lcp_basal.problems.MCP.verdict_residuals` ``(z, F(z)).scaled``
(the problem's ``verdict_scales`` and round-off allowance: the very number
:func:`lcp_basal.verdict.judge` compares with ``tol``) is ``<= tol``. ``psi`` is only the line
search's merit, in the problem's own scaling of ``F`` (the moving grid divides each momentum
row by its diagonal, up to 1e14 near ``h = 0``), so a small ``psi`` is never taken for a
solution. After a failure from the start, the problem's :meth:`~lcp_basal.problems.MCP.restarts`
are tried in turn (each with the iteration budget); ``iterations`` sums all of them.

Starting point (the :class:`~lcp_basal.solvers.base.WarmStart` it reads)
------------------------------------------------------------------------
``warm_start.z``: a previous answer in the problem's variables (for a QP either the KKT vector
or the primal ``x``, then with ``warm_start.y`` as its dual in OSQP's convention when it has
``m`` entries, else zero duals). ``warm_start.hints`` are not read. Without a usable ``z``:
a QP's ``x0``/``y0``, else the MCP's ``x0`` (e.g. the moving grid's momentum solution at its
predicted thickness), else zeros; the start is clipped to the box.

Jacobian and session
--------------------
The Jacobian ``F'`` comes from, in order (``jacobian="auto"``): the matrix of an affine problem
(LCP, MLCP, LinearMCP, a QP's KKT system -- no CasADi needed); the problem's own ``jac``; CasADi
AD of ``F`` traced with symbols. The traced ``F`` and ``(F, F')`` :class:`casadi.Function` pair
lives in the run's :class:`~lcp_basal.solvers.base.Session`: ``session.store
["casadi_functions"]``, an ordered dict of at most 64 entries (least recently used dropped),
keyed per :class:`~lcp_basal.problems.ParametricMCP` ``(structure, n, len(p))`` (the parameters
are a Function input, so a time loop whose formulation poses ``ParametricMCP`` steps traces once
per structure and run) or per plain MCP ``(F, n, 0)``. Each entry records whether its trace was
checked against the numpy ``F`` (once, at its first use: a trace that lost the symbols is
refused). The module keeps no mutable state: a solve without a session traces afresh and keeps
nothing, and a session is discarded by the core after any solve that is not SOLVED.

One call per step
-----------------
With ``one_call`` other than ``"off"`` a :class:`~lcp_basal.problems.ParametricMCP` is first
solved by one call of a CasADi Function holding the whole iteration (FB merit, Armijo search
over halved steps, the moving grid's bordered tridiagonal Jacobian eliminated in SX): compiled C
(``"jit"``, ``"auto"``; ``"cached"`` only loads a library the disk cache holds) or CasADi's
virtual machine (:mod:`lcp_basal.solvers._casadi_onecall`), with the Jacobian the problem
states when it states one (``one_call_jacobian``; the moving grid does); its answer is kept
when the problem's verdict residual meets ``tol``, and otherwise this module's iteration runs
from the usual start. At N = 200 the compiled call costs about 6.5 gtsv floors (8 with AD of
``F``), the virtual machine's about 31 (40), against 2-4 ms for the iteration below; on the
moving grid's fixed steps the time loop takes runs of steps in one compiled call
(:mod:`lcp_basal_formulations._moving_grid_newton`), 1-6 floors a step through ``simulate``
(``benchmarks/README.md``, issue 15). It is not the default: compiling costs 6-15 s per
grid size and structure; a ParametricMCP without the bordered tridiagonal pattern gets CasADi's symbolic dense solve,
whose code grows as n^3; and this module's session contract (a trace per structure in
``session.store["casadi_functions"]``, reused with warm starts) is what callers rely on.
"""

from __future__ import annotations

import time
import warnings
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from ..errors import SettingError, SolverUnavailable, UnsupportedProblem
from ..problems import LCP, MCP, MLCP, QP, LinearMCP, ParametricMCP, mcp_view
from ..solution import new_solution
from .base import Solution, Solver, Status, starting_point

__all__ = ["CasadiNewton"]

_KINK = 1.0 - 1.0 / np.sqrt(2.0)
#: Traced CasADi functions kept per session (``session.store["casadi_functions"]``), keyed by
#: (structure, n, len(p)); least recently used dropped first. Each entry also records whether
#: its trace was checked against F.
_FUNCTIONS_MAX = 64


def _casadi():
    try:
        import casadi
    except ImportError as exc:  # pragma: no cover - casadi is a dependency
        raise SolverUnavailable(
            "solver 'casadi_newton' needs CasADi to differentiate a general F: pip install "
            "casadi (or pip install lcp_basal, which depends on it); affine problems and MCPs "
            "with a jac do not need it") from exc
    return casadi


def _traced(problem: MCP, store: dict):
    """``(F_fun, FJ_fun, p, entry)`` CasADi Functions of ``(z, p)`` for ``problem``, kept in the
    session's ``store``; ``entry["checked"]`` says whether the trace was checked against F."""
    functions = store.setdefault("casadi_functions", OrderedDict())
    n = problem.n
    if isinstance(problem, ParametricMCP):
        p = problem.p
        key = (problem.structure, n, p.size)
        fun = problem.F_p
    else:
        p = np.zeros(0)
        key = (problem.F, n, 0)
        fun = None
    if key in functions:
        functions.move_to_end(key)
        entry = functions[key]
        return entry["F"], entry["FJ"], p, entry
    ca = _casadi()
    zs = ca.SX.sym("z", n)
    ps = ca.SX.sym("p", p.size)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)   # casadi's numpy-mode notice
            out = fun(zs, ps) if fun is not None else problem.F(zs)
        if isinstance(out, np.ndarray) and out.dtype == object:
            out = ca.vertcat(*out.ravel().tolist())
        elif isinstance(out, (list, tuple)):
            out = ca.vertcat(*out)
        out = ca.SX(out)
        if out.shape != (n, 1):
            out = ca.reshape(out, n, 1)
    except Exception as exc:
        raise UnsupportedProblem(
            f"solver 'casadi_newton' could not trace F with CasADi symbols "
            f"({type(exc).__name__}: {exc}); write F with arithmetic, numpy ufuncs or casadi "
            "functions, or give the MCP a jac= (then CasADi is not used)") from None
    opts = {"print_in": False, "print_out": False, "print_time": False}
    F_fun = ca.Function("F", [zs, ps], [out], opts)
    FJ_fun = ca.Function("FJ", [zs, ps], [out, ca.jacobian(out, zs)], opts)
    entry = {"F": F_fun, "FJ": FJ_fun, "checked": False}
    functions[key] = entry
    if len(functions) > _FUNCTIONS_MAX:
        functions.popitem(last=False)
    return F_fun, FJ_fun, p, entry


def _fb(a, b):
    """Fischer--Burmeister value and partial derivatives (kink element at a = b = 0)."""
    r = np.hypot(a, b)
    kink = r == 0.0
    rr = np.where(kink, 1.0, r)
    return a + b - r, np.where(kink, _KINK, 1.0 - a / rr), np.where(kink, _KINK, 1.0 - b / rr)


class Box:
    """Index classes of the bounds of an MCP (free, lower only, upper only, both, fixed) and
    the complementarity maps on them (shared by casadi_newton and josephy)."""

    def __init__(self, lb, ub):
        self.lb, self.ub = lb, ub
        lo, hi = np.isfinite(lb), np.isfinite(ub)
        fixed = lo & hi & (lb == ub)
        self.free = ~lo & ~hi
        self.lo_only, self.hi_only = lo & ~hi, ~lo & hi
        self.both = lo & hi & ~fixed
        self.fixed = fixed
        self.f_idx = np.flatnonzero(self.free)
        self.c_idx = np.flatnonzero(~self.free)

    def phi(self, merit, z, Fz, lb=None, ub=None):
        """``Phi`` and the diagonals ``Da, Db`` of an element ``diag(Da) + diag(Db) F'`` of its
        generalized Jacobian (bounds ``lb, ub``: the box's, or the same box rescaled)."""
        lb = self.lb if lb is None else lb
        ub = self.ub if ub is None else ub
        Phi = np.empty_like(z)
        Da = np.zeros_like(z)
        Db = np.zeros_like(z)
        if merit == "min":
            y = z - Fz
            inner = (y > lb) & (y < ub)
            Phi[:] = z - np.clip(y, lb, ub)
            Phi[inner] = Fz[inner]
            Da[~inner], Db[inner] = 1.0, 1.0
            return Phi, Da, Db
        f = self.free
        Phi[f], Db[f] = Fz[f], 1.0
        i = self.fixed
        Phi[i], Da[i] = z[i] - lb[i], 1.0
        i = self.lo_only
        Phi[i], Da[i], Db[i] = _fb(z[i] - lb[i], Fz[i])
        i = self.hi_only
        v, a, b = _fb(ub[i] - z[i], -Fz[i])
        Phi[i], Da[i], Db[i] = -v, a, b
        i = self.both
        c, ca, cb = _fb(ub[i] - z[i], -Fz[i])
        v, a, b = _fb(z[i] - lb[i], -c)
        Phi[i], Da[i], Db[i] = v, a + b * ca, b * cb
        return Phi, Da, Db


@dataclass(frozen=True)
class CasadiNewton(Solver):
    """Semismooth Newton (Fischer--Burmeister or min-map) with Armijo line search.

    Parameters
    ----------
    tol : float
        The verdict tolerance: stop (solved) when the problem's scaled natural-map residual,
        the verdict's number, is at most ``tol``.
    max_iter : int
        Maximum Newton iterations.
    merit : {"fb", "min"}
        Complementarity function: Fischer--Burmeister with Billups' box extension, or the
        natural (min) map.
    sigma : float
        Armijo sufficient-decrease constant.
    beta : float
        Backtracking factor of the step length.
    max_backtracks : int
        Backtracking steps before the direction is given up.
    rho, p : float
        Descent test of the Newton direction: ``grad psi . d <= -rho ||d||^p``.
    lm_factor : float
        Regularisation ``mu = lm_factor * ||Phi||`` of the Levenberg--Marquardt fallback.
    watchdog : int
        Full Newton steps allowed without sufficient decrease of the merit before returning to
        the last checkpoint and backtracking from there (0: a monotone Armijo search on every
        step); see the module docstring.
    jacobian : {"auto", "casadi", "given", "fd"}
        Source of ``F'``: see the module docstring; ``"fd"`` uses forward differences
        (diagnostics only).
    linear_solver : {"auto", "dense", "sparse"}
        ``"auto"``: sparse (``spsolve``) when the Jacobian is a sparse matrix, else dense.
    one_call : {"off", "cached", "auto", "jit", "vm"}
        A :class:`~lcp_basal.problems.ParametricMCP` solved by one CasADi Function call per
        step (:mod:`lcp_basal.solvers._casadi_onecall`: ``one_call_iterations`` Newton
        iterations with an Armijo search over ``one_call_steps`` step lengths, the bordered
        tridiagonal elimination in SX), compiled to C and cached on disk (``"jit"``; ``"auto"``:
        when a C compiler is found, else CasADi's virtual machine, ``"vm"``). ``"cached"``
        loads the compiled Function when the disk cache holds it (an earlier ``"jit"`` or
        ``"auto"`` run compiled it) and otherwise runs the virtual machine: it never compiles
        (6-15 s per grid size and structure the first time, where a whole 400-step run of the
        Python iteration at N = 200 takes about 1 s; the virtual machine's Function is built
        in 0.1 s and its step costs a tenth of the Python iteration's). The answer of the one
        call is kept when the problem's verdict residual meets ``tol``; otherwise this
        solver's Python iteration runs as with ``"off"`` (the default: the Python iteration
        only; see the module docstring for why).
    one_call_iterations, one_call_steps : int
        ``K`` and ``L`` of the one-call Function.
    one_call_jacobian : {"auto", "ad"}
        ``F'`` in the one-call Function: the Jacobian the problem states when it states one
        (``F_jac_p``, the moving grid's step: a third fewer instructions per iteration at N =
        200; the answers agree with AD's to round-off), else CasADi's AD of ``F``; ``"ad"``:
        always the AD (the Python iteration always uses AD).
    """

    name = "casadi_newton"
    accepts = (MCP, LCP, MLCP, QP)
    max_iter: int = 100
    merit: str = "fb"
    sigma: float = 1e-4
    beta: float = 0.5
    max_backtracks: int = 40
    rho: float = 1e-12
    p: float = 2.1
    lm_factor: float = 1.0
    watchdog: int = 5
    jacobian: str = "auto"
    linear_solver: str = "auto"
    one_call: str = "off"
    one_call_iterations: int = 6
    one_call_steps: int = 3
    one_call_jacobian: str = "auto"

    def __post_init__(self):
        super().__post_init__()
        choices = {"merit": ("fb", "min"), "jacobian": ("auto", "casadi", "given", "fd"),
                   "linear_solver": ("auto", "dense", "sparse"),
                   "one_call": ("off", "cached", "auto", "jit", "vm"),
                   "one_call_jacobian": ("auto", "ad")}
        for k, allowed in choices.items():
            if getattr(self, k) not in allowed:
                raise SettingError(f"CasadiNewton.{k} = {getattr(self, k)!r}; choose one of "
                                 f"{list(allowed)}")
        if not self.tol > 0:
            raise SettingError(f"CasadiNewton.tol = {self.tol!r} must be > 0")
        if not (isinstance(self.watchdog, int) and not isinstance(self.watchdog, bool)
                and self.watchdog >= 0):
            raise SettingError(f"CasadiNewton.watchdog = {self.watchdog!r} must be an integer "
                               ">= 0 (0: every step backtracks)")
        for k in ("max_iter", "max_backtracks", "one_call_iterations", "one_call_steps"):
            if not (isinstance(getattr(self, k), int) and getattr(self, k) > 0):
                raise SettingError(f"CasadiNewton.{k} = {getattr(self, k)!r} must be a positive "
                                 "integer")
        for k in ("sigma", "beta"):
            if not 0 < getattr(self, k) < 1:
                raise SettingError(f"CasadiNewton.{k} = {getattr(self, k)!r} must be in (0, 1)")
        if not (self.rho > 0 and self.p > 1 and self.lm_factor > 0):
            raise SettingError("CasadiNewton needs rho > 0, p > 1 and lm_factor > 0")

    # ---------------------------------------------------------------------------------------
    def _maps(self, mcp: MCP, store: dict):
        """``(F, F', source, unchecked)``: callables for the chosen Jacobian source, its name,
        and the session entry of a trace not yet checked against ``F`` (else ``None``)."""
        src = self.jacobian
        if src == "auto":
            src = ("affine" if isinstance(mcp, LinearMCP)
                   else "given" if mcp.jac is not None else "casadi")
        if src == "affine" or (src == "given" and isinstance(mcp, LinearMCP)):
            return mcp.F, mcp.jac, "matrix", None
        if src == "given":
            if mcp.jac is None:
                raise UnsupportedProblem("CasadiNewton(jacobian='given') needs an MCP with a jac=")
            return mcp.F, mcp.jac, "given", None
        if src == "fd":
            return mcp.F, lambda z: _fd_jacobian(mcp.F, z), "finite differences", None
        F_fun, FJ_fun, p, entry = _traced(mcp, store)
        # a trace is checked against F on its first use only (see _solve)
        unchecked = None if entry["checked"] else entry

        def F(z):
            return np.asarray(F_fun(z, p)).reshape(-1)

        def J(z):
            Jz = FJ_fun(z, p)[1]
            if Jz.nnz() < 0.25 * Jz.numel() and Jz.shape[0] > 50:
                return Jz.sparse()
            return Jz.full()

        return F, J, "casadi AD", unchecked

    def _start(self, problem, mcp, warm_start):
        """The starting point (:func:`lcp_basal.solvers.base.starting_point`)."""
        return starting_point(problem, mcp, warm_start)

    def _solve(self, problem, warm_start, session) -> Solution:
        t0 = time.perf_counter()
        view = mcp_view(problem)
        mcp = view.problem
        if (self.one_call != "off" and mcp is problem and isinstance(mcp, ParametricMCP)
                and self.merit == "fb" and self.jacobian in ("auto", "casadi")):
            sol = self._one_call(mcp, _mcp_start(mcp, warm_start), session, t0)
            if sol is not None:
                return sol
        F, Jac, jac_source, unchecked = self._maps(mcp, session.store)
        lb, ub = mcp.lb, mcp.ub
        box = Box(lb, ub)
        z = self._start(problem, mcp, warm_start)
        if unchecked is not None:
            # once per traced function: losing the symbols is a property of the trace, not of
            # the parameters (and every answer is checked on the problem's own F below)
            _check_trace(mcp, F, z)
            unchecked["checked"] = True
        t1 = time.perf_counter()
        counts = {"newton": 0, "levenberg_marquardt": 0, "gradient": 0, "evaluations": 0,
                  "full_steps": 0}

        def merit(x):
            Fx = np.asarray(F(x), dtype=float).reshape(-1)
            counts["evaluations"] += 1
            Phi, Da, Db = box.phi(self.merit, x, Fx)
            return Fx, Phi, Da, Db, 0.5 * float(Phi @ Phi)

        def run(z):
            """Newton from ``z``: ``(z, psi, status, message, iterations)``.

            With ``watchdog = K > 0`` a Newton direction is taken in full, without a line
            search, for up to K iterations after the last checkpoint (the last point where the
            merit had decreased enough); a full step that brings the merit below the
            checkpoint's Armijo line makes a new checkpoint. After K full steps without one,
            the iteration returns to the checkpoint and backtracks from there, as a monotone
            search would have, and stays monotone for the rest of this start (the watchdog of
            Chamberlain, Powell, Lemarechal & Pedersen 1982, with one watch per start)."""
            Fz, Phi, Da, Db, psi = merit(z)
            status, message, it = Status.MAX_ITERATIONS, "", 0
            check = None         # the checkpoint: (z, (Fz, Phi, Da, Db, psi), slope)
            relaxed = 0          # full steps taken since the checkpoint
            watch = self.watchdog  # 0 after a failed watch: monotone from then on
            for it in range(self.max_iter + 1):
                if not (np.all(np.isfinite(Fz)) and np.isfinite(psi)):
                    if check is not None and relaxed:
                        # a full step left the domain: back to the checkpoint, backtrack there
                        z, (Fz, Phi, Da, Db, psi), _ = check
                        relaxed, watch = 0, 0
                        continue
                    status, message = Status.FAILED, "F is not finite at the iterate"
                    break
                # stop on the number the core's verdict judges (the problem's scaled residual)
                nat = mcp.verdict_residuals(z, Fz).scaled
                if nat <= self.tol:
                    status, message = Status.SOLVED, f"scaled residual {nat:.3g} <= tol"
                    break
                if relaxed and check is not None:
                    if psi <= check[1][-1] + self.sigma * check[2]:
                        relaxed = 0          # enough decrease: this point is the checkpoint
                    elif relaxed >= watch:
                        z, (Fz, Phi, Da, Db, psi), _ = check
                        relaxed, watch = 0, 0
                        nat = mcp.verdict_residuals(z, Fz).scaled
                if it == self.max_iter:
                    message = f"{it} iterations, scaled residual {nat:.3g} > tol"
                    break
                J = _combine(Da, Db, Jac(z))
                g = J.T @ Phi
                accepted = False
                for kind in ("newton", "levenberg_marquardt", "gradient"):
                    d = self._direction(kind, J, Phi, g, psi)
                    if d is None:
                        continue
                    slope = float(g @ d)
                    if kind == "newton" and slope > -self.rho * float(np.linalg.norm(d)) ** self.p:
                        continue
                    if kind == "newton" and watch:
                        if relaxed == 0:
                            check = (z, (Fz, Phi, Da, Db, psi), slope)
                        z = z + d
                        Fz, Phi, Da, Db, psi = merit(z)
                        relaxed += 1
                        counts["full_steps"] += 1
                        counts[kind] += 1
                        accepted = True
                        break
                    step = self._armijo(z, d, psi, slope, merit)
                    if step is not None:
                        z, (Fz, Phi, Da, Db, psi) = step
                        counts[kind] += 1
                        accepted = True
                        relaxed += 1 if relaxed else 0   # a step of the watch all the same
                        break
                if not accepted and relaxed and check is not None:
                    z, (Fz, Phi, Da, Db, psi), _ = check   # stuck during a watch: go back
                    relaxed, watch = 0, 0
                    continue
                if not accepted:
                    status = Status.FAILED
                    message = (f"line search failed in every direction at iteration {it} "
                               f"(scaled residual {nat:.3g}): a stationary point of the merit "
                               "function that is not a solution, or a badly scaled problem")
                    break
            if status is not Status.SOLVED and relaxed and check is not None \
                    and check[1][-1] < psi:
                z, (Fz, Phi, Da, Db, psi), _ = check   # report the better point
            return z, psi, status, message, it

        z, psi, status, message, it = run(z)
        restarts = 0
        if status is not Status.SOLVED and mcp is problem:
            # a failure from the given start: try the problem's own alternative starts (e.g. a
            # step that may stop within itself offers the arrest), which cost nothing otherwise
            for z_alt in problem.restarts():
                restarts += 1
                z2, psi2, status2, message2, it2 = run(
                    np.clip(np.asarray(z_alt, dtype=float).reshape(-1), lb, ub))
                it += it2
                if status2 is Status.SOLVED:
                    z, psi, status = z2, psi2, status2
                    message = f"{message2} (from the problem's alternative start {restarts}, " \
                              f"after: {message})"
                    break

        zz, info = view.lift(z)
        if isinstance(problem, QP) and status is Status.SOLVED:
            zz, info["y"] = problem.polish(zz, info["y"])
        info.update(merit=self.merit, jacobian=jac_source, merit_value=psi, restarts=restarts,
                    **counts)
        return Solution(z=zz, status=status, message=message, iterations=it,
                        setup_time=t1 - t0, solve_time=time.perf_counter() - t1, info=info)

    @property
    def one_call_psi_stop(self) -> float:
        """The merit ``psi = |Phi|^2 / 2`` at which the one call stops iterating: ``|Phi|`` a
        thousandth of ``tol`` (the iteration's merit is in the problem's scaling of ``F``, not
        the verdict's: the verdict decides after it)."""
        return 0.5 * (1e-3 * self.tol) ** 2

    def one_call_function(self, mcp, session):
        """The one-call Newton Function of ``mcp``'s structure for this solver's settings
        (:class:`~lcp_basal.solvers._casadi_onecall.OneCall`), built on first use and kept in
        ``session.store``; ``False`` when it could not be built (said once per session and
        structure; the Python iteration solves those steps). Shared by :meth:`_solve` and the
        moving grid's chunks of fixed steps, so that both call the same Function on the same
        buffers."""
        from . import _casadi_onecall as onecall
        K, L = self.one_call_iterations, self.one_call_steps
        key = onecall.key_of(mcp, K, L) + (self.sigma, self.one_call, self.one_call_jacobian)
        built = session.store.get(key)
        if built is None:
            mode = {"auto": "auto", "jit": "yes", "vm": "no",
                    "cached": "cached"}[self.one_call]
            try:
                built = onecall.build(mcp, iterations=K, steps=L, sigma=self.sigma,
                                      compile=mode, jacobian=self.one_call_jacobian)
            except SolverUnavailable:
                raise  # one_call="jit" without a compiler: the user asked for it
            except Exception as exc:  # noqa: BLE001 - a trace or compile that fails: say so
                # once per session and structure, then the Python iteration
                warnings.warn(f"casadi_newton one_call could not build the Newton function "
                              f"for this structure ({type(exc).__name__}: {exc}); the Python "
                              "iteration solves these steps", RuntimeWarning, stacklevel=4)
                built = False
            session.store[key] = built
        return built

    def _one_call(self, mcp, z0, session, t0):
        """The one-call path (``one_call`` setting): the Solution when its answer meets
        ``tol`` on the problem's verdict residual, else None (the Python iteration follows)."""
        built = self.one_call_function(mcp, session)
        t1 = time.perf_counter()
        if built is False:
            return None
        try:
            z, psi, it = built(z0, mcp.p, mcp.lb, mcp.ub, self.one_call_psi_stop)
        except Exception:  # noqa: BLE001 - a failed call falls back to the Python iteration
            return None
        if not np.isfinite(z).all():
            return None
        nat = mcp.residuals(z).scaled  # the verdict's number (compiled for the moving grid)
        if not nat <= self.tol:
            return None
        info = {"merit": "fb", "jacobian": f"{built.jacobian} (one call)", "merit_value": psi,
                "restarts": 0, "one_call": True, "one_call_compiled": built.compiled,
                "one_call_compile_time": built.compile_time,
                "one_call_generate_time": built.generate_time,
                "one_call_cached": built.cached}
        # (the dataclass __init__ of a Solution costs 1.3 us; the core fills residuals, tol)
        return new_solution(z, Status.SOLVED, f"one call: {it} Newton iterations, scaled "
                            f"residual {nat:.3g} <= tol", it, t1 - t0,
                            time.perf_counter() - t1, None, info, None)

    def _direction(self, kind, J, Phi, g, psi):
        import scipy.sparse as sp
        sparse = sp.issparse(J)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                if kind == "newton":
                    if sparse and self.linear_solver != "dense":
                        from scipy.sparse.linalg import spsolve
                        d = spsolve(sp.csc_matrix(J), -Phi)
                    else:
                        d = np.linalg.solve(J.toarray() if sparse else J, -Phi)
                elif kind == "levenberg_marquardt":
                    mu = self.lm_factor * np.sqrt(2.0 * psi)
                    if sparse and self.linear_solver != "dense":
                        from scipy.sparse.linalg import spsolve
                        A = (J.T @ J + mu * sp.identity(J.shape[0])).tocsc()
                        d = spsolve(A, -g)
                    else:
                        Jd = J.toarray() if sparse else J
                        d = np.linalg.solve(Jd.T @ Jd + mu * np.eye(Jd.shape[0]), -g)
                else:
                    d = -g
            except (np.linalg.LinAlgError, RuntimeError, ValueError):
                return None
        d = np.asarray(d, dtype=float).reshape(-1)
        return d if np.all(np.isfinite(d)) and np.any(d != 0.0) else None

    def _armijo(self, z, d, psi, slope, merit):
        if not slope < 0.0:
            return None
        t = 1.0
        for _ in range(self.max_backtracks):
            zt = z + t * d
            out = merit(zt)
            if np.isfinite(out[-1]) and out[-1] <= psi + self.sigma * t * slope:
                return zt, out
            t *= self.beta
        return None


def _mcp_start(mcp: MCP, warm_start) -> np.ndarray:
    """:func:`lcp_basal.solvers.base.starting_point` of an MCP that is its own view (never a QP,
    so no KKT vector to assemble): the warm start's ``z``, else ``mcp.x0``, else zeros (a point
    of the wrong size or not finite is skipped), projected on the box -- the same point in a
    third of the time (its class tests and ``np.clip`` were 2-3 gtsv floors of a one-call step
    at N = 200)."""
    n = mcp.n
    z0 = None if warm_start is None else warm_start.z
    if z0 is None or np.size(z0) != n or not np.isfinite(z0).all():
        z0 = mcp.x0
        if z0 is None or np.size(z0) != n or not np.isfinite(z0).all():
            z0 = np.zeros(n)
    z0 = np.asarray(z0, dtype=float).reshape(-1)
    return np.minimum(np.maximum(z0, mcp.lb), mcp.ub)


def _check_trace(mcp: MCP, F_traced, z) -> None:
    """Refuse a trace that silently lost track of the symbols (e.g. ``np.asarray(z, float)``)."""
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        Ft = np.asarray(F_traced(z), dtype=float).reshape(-1)
        try:
            Fn = np.asarray(mcp.F(z), dtype=float).reshape(-1)
        except Exception:  # noqa: BLE001 - the message below says what to do
            Fn = np.full(Ft.shape, np.nan)
    ok = Fn.shape == Ft.shape and np.allclose(Ft, Fn, rtol=1e-6, atol=1e-8 * (1 + np.abs(Fn).max(
        initial=0.0)))
    if not ok:
        raise UnsupportedProblem(
            "solver 'casadi_newton' could not trace F with CasADi symbols: at the starting point "
            f"the traced F gives {Ft[:3]} but F gives {Fn[:3]} (a conversion to float or a "
            "math-module call drops the symbols); write F with arithmetic, numpy ufuncs or "
            "casadi functions, or give the MCP a jac= (then CasADi is not used)")


def _combine(Da, Db, JF):
    import scipy.sparse as sp
    if sp.issparse(JF):
        # diag(Da) + diag(Db) JF: scale the rows in place of a sparse product (a compressed
        # matrix's row of each stored entry is known), then one sparse sum
        J = JF.tocsc(copy=True)
        J.data *= Db[J.indices]
        return (J + sp.diags(Da, format="csc")).tocsc()
    JF = np.asarray(JF, dtype=float)
    return np.diag(Da) + Db[:, None] * JF


def _fd_jacobian(F, z):
    z = np.asarray(z, dtype=float)
    F0 = np.asarray(F(z), dtype=float)
    J = np.empty((F0.size, z.size))
    for j in range(z.size):
        h = 1e-7 * max(1.0, abs(z[j]))
        e = z.copy()
        e[j] += h
        J[:, j] = (np.asarray(F(e), dtype=float) - F0) / h
    return J
