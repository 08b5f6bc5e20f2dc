"""OSQP (operator-splitting QP solver, osqp >= 1.0) for convex QPs and monotone symmetric LCPs.

OSQP solves ``min 1/2 x'Px + q'x  s.t.  l <= A x <= u`` for positive semidefinite ``P``.
An LCP, MLCP or box MCP with a symmetric positive semidefinite ``M`` is *exactly* such a QP
(:func:`lcp_basal.problems.qp_view`: its KKT conditions are the complementarity problem); any
other matrix raises :class:`~lcp_basal.errors.UnsupportedProblem` naming the solvers that can.

Workspaces are re-used within a session (one per run, :class:`~lcp_basal.solvers.base.Session`):
the OSQP object set up for a problem is kept under the problem's *structure* (sizes and sparsity
patterns of ``P`` and ``A``, and the settings). A later problem
with the same structure only updates what changed -- the vectors ``q, l, u`` (no new
factorisation) or the matrix values (``update(Px=..., Ax=...)``, a refactorisation without a new
setup) -- and starts from the previous solution (OSQP's ``warm_starting``), or from the
``warm_start`` given to :meth:`solve` (a :class:`~lcp_basal.solvers.base.WarmStart`). A failed
solve discards the session's workspaces (the core does), so a problem that left OSQP in a bad
state cannot spoil later ones.

OSQP 1.x prints a few messages even with ``verbose=False`` ("Polishing not needed ..." through
Python's ``sys.stdout``, errors from C); they are silenced while OSQP runs. The silencer is
made once per session (:class:`_Quiet`: ``/dev/null`` opened and the C library's ``fflush``
looked up once), so each solve pays a swap instead of opening ``/dev/null`` and loading the C
library again (17 us). Whether file descriptor 1 must be redirected too is found once per
session by a probe (:func:`_prints_at_fd_level`): the osqp wheels print everything through
``PySys_WriteStdout``, and then a solve only swaps ``sys.stdout`` (0.1 us); a build that may
print with C's stdio gets the fd-level redirection as well (a ``dup``, two ``dup2``, a
``close`` and an ``fflush``: 1.3 gtsv floors of a step in a run at N = 200).

The lean route
--------------
A QP that declares a fixed sparsity pattern skips every per-call conversion: it offers

* ``osqp_pattern``: a hashable key, equal for two problems exactly when the upper triangle of
  ``P`` and ``A`` have the same CSC pattern (explicit zeros included);
* ``osqp_csc()``: ``(triu(P), A)`` as scipy CSC matrices in that pattern (called once, at setup);
* ``osqp_Px``, ``osqp_Ax``: their data in that order (numpy vectors);

besides the QP's ``q, l, u``. The session keeps one OSQP workspace per pattern; a solve updates
the vectors (``update_data_vec``: no refactorisation; a bound vector only when its bytes
changed) and, when the bytes of ``P`` or ``A`` changed, the matrix values
(``update_data_mat``), then solves, with no scipy.sparse object, hash or conversion per call.
It calls the workspace's extension object (``OSQP._solver``, the pybind11
``OSQPSolver`` of osqp >= 1.0, whose ``update_data_vec``, ``update_data_mat``, ``solve``,
``solution`` and ``info`` the public ``update``/``solve`` wrap): the wrapper's ``solve`` builds a
namespace of the whole info struct per call and its ``update`` clips and caches copies for
derivatives, 40 of the 70 us of a 2-variable solve. Infinite bounds are clipped to
``OSQP_INFTY`` here, as ``update`` does. If the extension object is missing (another osqp
version), the public ``update``/``solve`` are used. ``moving_grid_linear``'s step is such a QP:
the route measures about 5-6 gtsv floors per solve at N = 200 (``benchmarks/README.md``).

``moving_grid_linear``'s chunks of fixed steps (``lcp_basal_formulations._lagged_chunks``) call
the same workspace from their own loop, through :func:`lean_send` and the extension's
``solve``. A step a chunk solved but cannot finish (a reversed lagged profile, a step the lag
check flags, a residual the verdict rejects, an OSQP status other than solved) is taken by the
per-step path from the same state; OSQP's workspace has by then moved past that step's
solve, so the chunk leaves OSQP's answer in the session (:func:`leave_pending`), and the next
lean solve of a QP with the same bytes on that workspace returns it (:func:`take_pending`)
instead of solving the QP a second time from a different warm start: each step's QP is solved
once, from the state the per-step route would solve it from, and the core judges the answer as
always.
"""

from __future__ import annotations

import contextlib
import ctypes
import hashlib
import os
import sys
import time
from collections import OrderedDict
from types import MappingProxyType
from dataclasses import dataclass

import numpy as np

from ..errors import SettingError, SolverUnavailable
from ..problems import LCP, MLCP, QP, LinearMCP, qp_view
from ..solution import new_solution
from .base import Solution, Solver, Status

__all__ = ["OSQP", "quiet_stdout", "lean_send", "leave_pending", "take_pending", "PENDING"]

#: OSQP workspaces kept per session, by structure key (least recently used dropped first).
_WORKSPACES_MAX = 16


@contextlib.contextmanager
def quiet_stdout():
    """Send file descriptor 1 (C-level prints of a backend) and ``sys.stdout`` to ``/dev/null``
    for the block (a one-off silencer; a session's solves use :class:`_Quiet`).

    Process-wide while active (as any fd redirection); C's stdio buffer is flushed before the
    descriptor is restored so that nothing leaks out afterwards.
    """
    try:
        sys.stdout.flush()
    except Exception:  # pragma: no cover - exotic stdout objects
        pass
    try:
        saved = os.dup(1)
    except OSError:  # pragma: no cover - no fd 1 (embedded interpreters)
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    try:
        # OSQP's extension prints through sys.stdout (PySys_WriteStdout), not only fd 1
        with open(os.devnull, "w", encoding="utf-8") as null, contextlib.redirect_stdout(null):
            yield
    finally:
        with contextlib.suppress(Exception):
            ctypes.CDLL(None).fflush(None)
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


class _Quiet:
    """The per-session silencer of OSQP's prints. OSQP's extension prints through Python's
    ``sys.stdout`` (``PySys_WriteStdout``: "Polishing not needed - no active set detected at
    optimal point" on every step of a steady flow) and, in a build whose C code prints with
    the C library's stdio, through file descriptor 1; both are sent to ``/dev/null`` while a
    solve runs: ``sys.stdout`` is swapped for a ``/dev/null`` text stream and, with
    ``fd_level``, file descriptor 1 is pointed at ``/dev/null`` (C's stdio flushed before it is
    restored). ``/dev/null`` is opened and the C library's ``fflush`` found once per session;
    the descriptor saved is taken per solve, so a redirection of stdout between solves (e.g.
    by pytest) is respected. Process-wide while active, as any redirection. The streams are
    closed when the session goes.

    Parameters
    ----------
    fd_level : bool
        Redirect file descriptor 1 too (two ``dup2`` calls, a ``dup``, a ``close`` and an
        ``fflush`` per solve: 1.3 gtsv floors of a step at N = 200 in a run). A session drops
        it when :func:`_prints_at_fd_level` finds that OSQP prints through ``sys.stdout``
        only, as the osqp wheels do.
    """

    def __init__(self, fd_level: bool = True):
        import weakref
        self.fd_level = bool(fd_level)
        self._null = open(os.devnull, "w", encoding="utf-8")
        self._devnull = self._null.fileno()
        weakref.finalize(self, self._null.close)
        try:
            self._fflush = ctypes.CDLL(None).fflush
        except (OSError, AttributeError):  # pragma: no cover - no C library to flush
            self._fflush = None
        self._saved = None
        self._stdout = None

    def __enter__(self):
        stdout = self._stdout = sys.stdout
        sys.stdout = self._null
        if not self.fd_level:
            return self
        if stdout is not None:
            try:  # what Python wrote before goes out before fd 1 is pointed away
                stdout.flush()
            except Exception:  # pragma: no cover - exotic stdout objects
                pass
        try:
            self._saved = os.dup(1)
        except OSError:  # pragma: no cover - no fd 1 (embedded interpreters)
            self._saved = None
            return self
        os.dup2(self._devnull, 1)
        return self

    def __exit__(self, *exc):
        if self._saved is not None:
            if self._fflush is not None:
                with contextlib.suppress(Exception):
                    self._fflush(None)
            os.dup2(self._saved, 1)
            os.close(self._saved)
            self._saved = None
        sys.stdout = self._stdout
        self._stdout = None
        return False


def _prints_at_fd_level() -> bool:
    """Whether the installed OSQP may print below Python (so that a silencer must redirect
    file descriptor 1): False only when a verbose solve of a one-variable QP, run with
    ``sys.stdout`` captured and file descriptor 1 sent to a temporary file, printed its
    banner to the former and nothing to the latter -- a build whose every print goes through
    ``PySys_WriteStdout`` (osqp-python's ``printing.h``, errors included: ``c_eprint`` is
    made of ``c_print`` calls). Anything else (no banner seen, bytes on fd 1, an error)
    keeps the fd-level redirection. Run once per session, about a millisecond."""
    import io
    import tempfile
    try:
        import scipy.sparse as sp
        osqp = _osqp()
        try:
            sys.stdout.flush()
        except Exception:  # pragma: no cover - exotic stdout objects
            pass
        buf = io.StringIO()
        with tempfile.TemporaryFile() as tmp:
            saved = os.dup(1)
            old = sys.stdout
            os.dup2(tmp.fileno(), 1)
            sys.stdout = buf
            try:
                solver = osqp.OSQP()
                one = sp.csc_matrix(np.ones((1, 1)))
                solver.setup(one, np.ones(1), one, np.zeros(1), np.ones(1), verbose=True)
                solver.solve(raise_error=False)
            finally:
                with contextlib.suppress(Exception):
                    ctypes.CDLL(None).fflush(None)
                sys.stdout = old
                os.dup2(saved, 1)
                os.close(saved)
            tmp.seek(0)
            below = tmp.read()
        return bool(below) or "OSQP" not in buf.getvalue()
    except Exception:  # noqa: BLE001 - cannot tell: redirect both, as before
        return True


def _quiet(session) -> _Quiet:
    """The session's :class:`_Quiet` (made on first use)."""
    q = session.store.get("osqp_quiet")
    if q is None:
        q = session.store["osqp_quiet"] = _Quiet(fd_level=_prints_at_fd_level())
    return q


def _osqp():
    try:
        import osqp
    except ImportError as exc:  # pragma: no cover - osqp is a dependency
        raise SolverUnavailable("solver 'osqp' needs the osqp package: pip install osqp "
                                "(or pip install lcp_basal, which depends on it)") from exc
    return osqp


def _pattern_hash(A) -> str:
    h = hashlib.blake2b(digest_size=16)
    h.update(np.asarray(A.shape, dtype=np.int64).tobytes())
    h.update(np.asarray(A.indptr, dtype=np.int64).tobytes())
    h.update(np.asarray(A.indices, dtype=np.int64).tobytes())
    return h.hexdigest()


def _fresh_solution(ext) -> bool:
    """True when the extension object's ``solution.x`` and ``.y`` are new float arrays on
    every read (osqp 1.x's pybind11 ``OSQPSolution`` copies them out of the workspace), so
    that the lean route can keep them without a copy of its own; False for anything else
    (views of the workspace, which the next solve would overwrite)."""
    if ext is None:
        return False
    try:
        sol = ext.solution
        out = []
        for name in ("x", "y"):
            a, b = getattr(sol, name), getattr(sol, name)
            out.append(type(a) is np.ndarray and a.dtype == np.float64 and a.flags.owndata
                       and a.ndim == 1 and not np.shares_memory(a, b))
        return all(out)
    except Exception:  # noqa: BLE001 - another layout: copy
        return False


def _warm(warm_start):
    """``(x, y)`` from a :class:`~lcp_basal.solvers.base.WarmStart` (or ``None``)."""
    if warm_start is None:
        return None, None
    return warm_start.z, warm_start.y


_STATUS = MappingProxyType({
    "solved": (Status.SOLVED, ""),
    "solved inaccurate": (Status.FAILED, "OSQP: solved inaccurate (tolerances not reached)"),
    "primal infeasible": (Status.NO_SOLUTION, "OSQP certified primal infeasibility"),
    "dual infeasible": (Status.NO_SOLUTION, "OSQP certified dual infeasibility (the QP is "
                        "unbounded below, so it has no minimiser and the LCP no solution)"),
    "maximum iterations reached": (Status.MAX_ITERATIONS, "OSQP: maximum iterations reached"),
})


@dataclass(frozen=True)
class OSQP(Solver):
    """OSQP on a QP, or on the QP view of a symmetric PSD LCP / MLCP / box MCP.

    Parameters
    ----------
    tol : float
        Natural-map residual (of the original problem) that a SOLVED result must meet;
        OSQP's own status is downgraded to FAILED when it does not.
    eps_abs, eps_rel : float
        OSQP's absolute and relative termination tolerances.
    eps_prim_inf, eps_dual_inf : float
        OSQP's infeasibility-certificate tolerances.
    max_iter : int
        ADMM iteration limit.
    polish : bool
        Solution polishing (an active-set refinement; OSQP's ``polishing``).
    polish_refine_iter : int
        Iterative-refinement steps of the polishing.
    warm_starting : bool
        Start from the previous solution of a re-used workspace (OSQP's own setting of that
        name; a starting point is the ``warm_start`` argument of ``solve``).
    rho, sigma, alpha : float
        ADMM parameters.
    adaptive_rho : bool
    adaptive_rho_interval : int
        ADMM iterations between rho updates (OSQP 1.x default 50; 0: OSQP's automatic choice
        from the setup time, ``adaptive_rho_fraction``).
    adaptive_rho_tolerance : float
        Factor by which the estimated rho must differ from the current one to trigger an
        update (and a refactorisation; OSQP's default 5).
    scaling : int
        Ruiz equilibration iterations.
    time_limit : float
        Seconds (0: none).
    reuse : bool
        Cache the workspace per problem structure and update it (see the module docstring).
    """

    name = "osqp"
    accepts = (QP, LCP, MLCP, LinearMCP)
    #: ADMM / interior-point answers, even polished, reliably reach 1e-6 on the verdict's
    #: scaled residual (:mod:`lcp_basal.verdict`), not VERDICT_TOL
    tol: float = 1e-6
    eps_abs: float = 1e-9
    eps_rel: float = 1e-9
    eps_prim_inf: float = 1e-7
    eps_dual_inf: float = 1e-7
    max_iter: int = 20_000
    polish: bool = True
    polish_refine_iter: int = 10
    warm_starting: bool = True
    rho: float = 0.1
    sigma: float = 1e-6
    alpha: float = 1.6
    adaptive_rho: bool = True
    adaptive_rho_interval: int = 50
    adaptive_rho_tolerance: float = 5.0
    scaling: int = 10
    time_limit: float = 0.0
    reuse: bool = True

    def __post_init__(self):
        super().__post_init__()
        for k in ("tol", "eps_prim_inf", "eps_dual_inf", "rho", "sigma"):
            if not getattr(self, k) > 0:
                raise SettingError(f"OSQP.{k} = {getattr(self, k)!r} must be > 0")
        for k in ("eps_abs", "eps_rel", "time_limit"):
            if not getattr(self, k) >= 0:
                raise SettingError(f"OSQP.{k} = {getattr(self, k)!r} must be >= 0")
        if not 0 < self.alpha < 2:
            raise SettingError(f"OSQP.alpha = {self.alpha!r} must be in (0, 2)")
        if not self.adaptive_rho_tolerance >= 1.0:
            raise SettingError(f"OSQP.adaptive_rho_tolerance = {self.adaptive_rho_tolerance!r} "
                               "must be >= 1 (a ratio of rho values)")
        for k, least in (("max_iter", 1), ("polish_refine_iter", 0), ("scaling", 0),
                         ("adaptive_rho_interval", 0)):
            v = getattr(self, k)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= least):
                raise SettingError(f"OSQP.{k} = {v!r} must be an integer >= {least}")

    def settings(self) -> dict:
        """The OSQP settings dictionary (OSQP 1.x names)."""
        return dict(verbose=False, eps_abs=self.eps_abs, eps_rel=self.eps_rel,
                    eps_prim_inf=self.eps_prim_inf, eps_dual_inf=self.eps_dual_inf,
                    max_iter=self.max_iter, polishing=self.polish,
                    polish_refine_iter=self.polish_refine_iter, warm_starting=self.warm_starting,
                    rho=self.rho, sigma=self.sigma, alpha=self.alpha,
                    adaptive_rho=self.adaptive_rho,
                    adaptive_rho_interval=self.adaptive_rho_interval,
                    adaptive_rho_tolerance=self.adaptive_rho_tolerance, scaling=self.scaling,
                    time_limit=self.time_limit if self.time_limit > 0 else 1e10)

    def _solve(self, problem, warm_start, session) -> Solution:
        if self.reuse and getattr(problem, "osqp_pattern", None) is not None \
                and isinstance(problem, QP):
            return self._lean_solve(problem, warm_start, session)
        import scipy.sparse as sp
        osqp = _osqp()
        t0 = time.perf_counter()
        view = qp_view(problem)
        qp = view.problem
        P = sp.triu(sp.csc_matrix(qp.P), format="csc")
        A = sp.csc_matrix(qp.A)
        P.sort_indices()
        A.sort_indices()
        key = (self, _pattern_hash(P), _pattern_hash(A))
        workspaces = session.store.setdefault("osqp_workspaces", OrderedDict())
        ws = workspaces.get(key) if self.reuse else None
        try:
            return self._osqp_solve(osqp, problem, view, qp, P, A, key, workspaces, ws,
                                    warm_start, t0, session)
        except Exception as exc:  # noqa: BLE001 - OSQP raises OSQPException/ValueError on data
            # it cannot take (singular KKT at 1e100, ...): a failure of this solve, not a crash
            return Solution(z=np.full(problem.n, np.nan), status=Status.FAILED,
                            message=f"OSQP raised {type(exc).__name__}: {exc}",
                            setup_time=time.perf_counter() - t0)

    def _osqp_solve(self, osqp, problem, view, qp, P, A, key, workspaces, ws, warm_start, t0,
                    session):
        with _quiet(session):
            if ws is None:
                solver = osqp.OSQP()
                solver.setup(P, qp.q, A, qp.l, qp.u, **self.settings())
                ws = {"solver": solver, "Px": P.data.copy(), "Ax": A.data.copy()}
                how = "setup"
                if self.reuse:
                    workspaces[key] = ws
                    if len(workspaces) > _WORKSPACES_MAX:
                        workspaces.popitem(last=False)
            else:
                workspaces.move_to_end(key)
                solver = ws["solver"]
                upd = {"q": qp.q, "l": qp.l, "u": qp.u}
                how = "update vectors"
                if not np.array_equal(P.data, ws["Px"]):
                    upd["Px"], ws["Px"] = P.data, P.data.copy()
                    how = "update matrices"
                if not np.array_equal(A.data, ws["Ax"]):
                    upd["Ax"], ws["Ax"] = A.data, A.data.copy()
                    how = "update matrices"
                solver.update(**upd)
            x0, y0 = _warm(warm_start)
            if x0 is None and qp.x0 is not None:
                x0, y0 = qp.x0, qp.y0
            if x0 is not None and np.size(x0) == qp.n:
                y0 = y0 if y0 is not None and np.size(y0) == qp.m else None
                solver.warm_start(x=np.asarray(x0, dtype=float),
                                  y=None if y0 is None else np.asarray(y0, dtype=float))
            t1 = time.perf_counter()
            res = solver.solve(raise_error=False)
        t2 = time.perf_counter()
        info_raw = res.info
        status, message = _STATUS.get(info_raw.status,
                                      (Status.FAILED, f"OSQP status {info_raw.status!r}"))
        x = np.asarray(res.x, dtype=float)
        y = np.asarray(res.y, dtype=float)
        if status is not Status.SOLVED:
            x = np.where(np.isfinite(x), x, np.nan)
        z, info = view.lift(x)
        info.update({"y": y} if isinstance(problem, QP) else {"qp_dual": y})
        info.update(backend_status=info_raw.status, workspace=how,
                    polish_status=int(getattr(info_raw, "status_polish", 0)),
                    osqp_setup_time=float(info_raw.setup_time),
                    osqp_solve_time=float(info_raw.solve_time))
        if status is Status.SOLVED:
            message = f"OSQP solved ({how})"
        return Solution(z=z, status=status, message=message, iterations=int(info_raw.iter),
                        setup_time=t1 - t0, solve_time=t2 - t1, info=info)

    def _lean_solve(self, qp, warm_start, session) -> Solution:
        """The lean route of the module docstring: one workspace per pattern, vectors (and
        changed matrix values) updated in place, the extension object called directly."""
        clock = time.perf_counter
        t0 = clock()
        # a session serves its own solver's settings; another instance's get their own key
        # (hashing a frozen dataclass of 22 fields costs a microsecond per solve)
        key = ("osqp_lean", qp.osqp_pattern) + (() if session.solver is self else (self,))
        store = session.store
        if PENDING in store:
            # OSQP's answer to this very QP, solved on this workspace by a chunk of steps that
            # left the rest of the step to the per-step path (take_pending)
            answer = take_pending(session, key, qp)
            if isinstance(answer, Exception):
                return _lean_failure(answer, qp.n, 0.0)
            if answer is not None:
                return _lean_solution(*answer)
        ws = store.get(key)
        try:
            with _quiet(session):
                if ws is None:
                    ws = self._lean_setup(qp)
                    store[key] = ws
                    how = "setup"
                else:
                    how = self._lean_update(ws, qp)
                solver, ext = ws["solver"], ws["ext"]
                x0 = None if warm_start is None else warm_start.z
                if x0 is None and qp.x0 is not None:
                    x0, y0 = qp.x0, qp.y0
                elif x0 is not None:
                    y0 = warm_start.y
                if x0 is not None and np.size(x0) == qp.n:
                    y0 = y0 if y0 is not None and np.size(y0) == qp.m else None
                    solver.warm_start(x=np.asarray(x0, dtype=float),
                                      y=None if y0 is None else np.asarray(y0, dtype=float))
                t1 = clock()
                if ext is not None:
                    ext.solve()
                    info, sol = ext.info, ext.solution
                else:  # pragma: no cover - an osqp without the extension object
                    res = solver.solve(raise_error=False)
                    info, sol = res.info, res
                # copies: the extension's buffers are overwritten by the next solve (unless
                # its solution already hands out fresh float arrays, seen at setup)
                if ws["fresh"]:
                    x, y = sol.x, sol.y
                else:
                    x = np.array(sol.x, dtype=float)
                    y = np.array(sol.y, dtype=float)
            t2 = clock()
        except Exception as exc:  # noqa: BLE001 - as in the generic route
            return _lean_failure(exc, qp.n, clock() - t0)
        return _lean_solution(x, y, info.status, int(info.iter), int(info.status_polish),
                              float(info.setup_time), float(info.solve_time), how, t1 - t0,
                              t2 - t1)

    def _lean_setup(self, qp) -> dict:
        osqp = _osqp()
        P, A = qp.osqp_csc()
        solver = osqp.OSQP()
        solver.setup(P, qp.q, A, qp.l, qp.u, **self.settings())
        ext = getattr(solver, "_solver", None)
        if not all(hasattr(ext, a) for a in ("update_data_vec", "update_data_mat", "solve",
                                              "solution", "info")):
            ext = None  # pragma: no cover - another osqp layout: the public API
        # the bytes of the data last sent (what _lean_update compares)
        return {"solver": solver, "ext": ext, "fresh": _fresh_solution(ext),
                "Pb": qp.osqp_Px.tobytes(),
                "Ab": qp.osqp_Ax.tobytes(), "lb": qp.l.tobytes(), "ub": qp.u.tobytes(),
                "inf": float(solver.constant("OSQP_INFTY"))}

    @staticmethod
    def _lean_update(ws, qp) -> str:
        """Update the workspace ``ws`` to ``qp``'s data (:func:`lean_send`); returns what was
        updated."""
        if ws["ext"] is None:  # pragma: no cover - the public API
            Pb, Ab = qp.osqp_Px.tobytes(), qp.osqp_Ax.tobytes()
            upd = {"q": qp.q, "l": qp.l, "u": qp.u}
            if Pb != ws["Pb"]:
                upd["Px"] = qp.osqp_Px
            if Ab != ws["Ab"]:
                upd["Ax"] = qp.osqp_Ax
            ws["solver"].update(**upd)
            ws["Pb"], ws["Ab"], ws["lb"], ws["ub"] = Pb, Ab, qp.l.tobytes(), qp.u.tobytes()
            return "update matrices" if "Px" in upd or "Ax" in upd else "update vectors"
        return lean_send(ws, qp.q, qp.l, qp.u, qp.osqp_Px, qp.osqp_Ax)


def lean_send(ws, q, l, u, Px, Ax, l_clipped=None, u_clipped=None) -> str:
    """Send a lean QP's data to the workspace ``ws`` (its extension object); returns what was
    updated (``"update vectors"`` or ``"update matrices"``). The one sending code of the lean
    route, for a step (:meth:`OSQP._lean_update`) and for a chunk of the lagged moving grid's
    steps (:mod:`lcp_basal_formulations._lagged_chunks`), so that both leave OSQP's workspace
    in the same state.

    What changed is found by comparing the data's bytes with the last ones sent (equal bytes,
    equal numbers; a -0.0 for a 0.0 only costs an update): a bound vector that did not change
    is not sent (``None``: OSQP keeps its own, already scaled), nor are matrix values. Infinite
    bounds are clipped to ``OSQP_INFTY``, as ``OSQP.update`` does (``l_clipped``,
    ``u_clipped``: the caller's clipped copies, the same numbers as ``np.maximum(l, -inf)``
    and ``np.minimum(u, inf)``). In a run, the array comparisons and the clipping of both
    bounds cost 1.6 gtsv floors a step at N = 200, the bytes 0.3."""
    ext = ws["ext"]
    Pb, Ab = Px.tobytes(), Ax.tobytes()
    newP, newA = Pb != ws["Pb"], Ab != ws["Ab"]
    lb, ub = l.tobytes(), u.tobytes()
    newl, newu = lb != ws["lb"], ub != ws["ub"]
    if newl:
        l_send = np.maximum(l, -ws["inf"]) if l_clipped is None else l_clipped
    if newu:
        u_send = np.minimum(u, ws["inf"]) if u_clipped is None else u_clipped
    ext.update_data_vec(q=q, l=l_send if newl else None, u=u_send if newu else None)
    if newP or newA:
        ext.update_data_mat(P_x=Px if newP else None, P_i=None, A_x=Ax if newA else None,
                            A_i=None)
    ws["Pb"], ws["Ab"], ws["lb"], ws["ub"] = Pb, Ab, lb, ub
    return "update matrices" if newP or newA else "update vectors"


#: ``session.store`` key of an answer a chunk of steps left for the per-step path (one at most)
PENDING = "osqp_lean_pending"


def leave_pending(session, key, q, l, u, Px, Ax, answer) -> None:
    """Leave OSQP's ``answer`` to a lean QP with the data ``q, l, u, Px, Ax`` (solved on the
    workspace ``session.store[key]`` by a chunk of steps: ``lcp_basal_formulations.
    _lagged_chunks``) for the per-step path, which then takes the same step: its solve of a QP
    with these very bytes returns this answer instead of solving it a second time on a
    workspace that has already moved past it (the per-step route solves each step's QP once;
    so does the chunked one). ``answer`` is the argument tuple of :func:`_lean_solution`, or
    the exception OSQP raised (the solve then fails as the lean route's does). Only
    the next lean solve of the session can take it (any lean solve removes it), and a session's
    discard forgets it."""
    session.store[PENDING] = (key, (q.tobytes(), l.tobytes(), u.tobytes(), Px.tobytes(),
                                    Ax.tobytes()), answer)


def take_pending(session, key, qp):
    """The answer :func:`leave_pending` left, when ``qp`` is that QP on that workspace (the
    same bytes), else None; removes it either way."""
    left = session.store.pop(PENDING, None)
    if left is None or left[0] != key:
        return None
    data = (qp.q.tobytes(), qp.l.tobytes(), qp.u.tobytes(), qp.osqp_Px.tobytes(),
            qp.osqp_Ax.tobytes())
    return left[2] if left[1] == data else None


def _lean_solution(x, y, backend, iters, polish, setup, solve, how, t_setup, t_solve):
    """The lean route's Solution of OSQP's answer ``x, y`` (status ``backend``)."""
    status, message = _STATUS.get(backend, (Status.FAILED, f"OSQP status {backend!r}"))
    if status is Status.SOLVED:
        message = f"OSQP solved ({how}, lean route)"
    else:
        x = np.where(np.isfinite(x), x, np.nan)
    # (new_solution: the Solution without the frozen dataclass's per-field __init__)
    return new_solution(x, status, message, iters, t_setup, t_solve, None,
                        {"y": y, "backend_status": backend, "workspace": how,
                         "polish_status": polish, "osqp_setup_time": setup,
                         "osqp_solve_time": solve}, None)


def _lean_failure(exc, n, t_setup):
    """The Solution of a lean solve that raised (OSQP refuses data it cannot take: a
    failure of this solve, not a crash)."""
    return Solution(z=np.full(n, np.nan), status=Status.FAILED,
                    message=f"OSQP raised {type(exc).__name__}: {exc}", setup_time=t_setup)
