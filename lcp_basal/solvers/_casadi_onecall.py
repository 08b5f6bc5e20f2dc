r"""casadi_newton in one call per step: the whole semismooth Newton iteration in one CasADi
Function, compiled to C when a compiler is there (issue 15).

What the Function computes
--------------------------
For a :class:`~lcp_basal.problems.ParametricMCP` ``lb <= z <= ub ⊥ F(z, p)`` (its ``F_p``
traced once with SX symbols) the Function ``newton(z0, p, lb, ub) -> (z, psi)`` runs ``K``
iterations of the semismooth Newton method of :mod:`lcp_basal.solvers.casadi_newton` with
Fischer--Burmeister and Billups' box extension (the same ``Phi``, the same element
``diag(Da) + diag(Db) F'`` of the generalized Jacobian, the kink element ``1 - 1/sqrt(2)``):

* the direction solves ``J d = -Phi`` by a block elimination written in SX when ``J`` is a
  tridiagonal block bordered by ``m`` rows and columns (the moving grid's momentum rows and its
  rates): a Thomas sweep with ``m + 1`` right-hand sides, an ``m x m`` Schur complement, a
  back-substitution -- ``O(N)`` operations where CasADi's symbolic sparse QR of the same
  ``J`` makes 380 000 (N = 200); any other pattern takes CasADi's ``solve``;
* an Armijo search over the fixed step lengths ``1, 1/2, ..., 2^-(L-1)`` on
  ``psi = 1/2 ||Phi||^2`` takes the longest that decreases enough, or none (the iterate stays);
* at a root ``d = 0``, so the remaining iterations keep it: ``K`` is an upper bound, not a cost
  to tune per step;
* ``psi`` at the returned point is the Function's residual output.

The iterations are one SX step Function accumulated ``K`` times (``mapaccum``), so the code
(and the compile time) is that of one iteration. The solver judges nothing from ``psi``: it
computes the problem's verdict residual once, and falls back to the Python iteration of
:mod:`lcp_basal.solvers.casadi_newton` (with its watchdog, LM and gradient directions and the
problem's restarts) when the one call did not reach ``tol``; the core's verdict then judges as
for every solver.

Compilation and its cache
-------------------------
With a C compiler (``cc`` on the path, or ``$CC``) the Function is generated as C
(:class:`casadi.CodeGenerator`), compiled once into a shared library and loaded with
:func:`casadi.external`. The library is cached on disk under ``$LCP_BASAL_CACHE`` (default
``~/.cache/lcp_basal/casadi``), named by a hash of the generated source, so later runs and
processes load it in milliseconds; :func:`build` reports the generation and compile times.
Without a compiler the same Function runs in CasADi's virtual machine. Nothing here is module
state: the loaded Function lives in the caller's session store.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["OneCall", "build", "cache_dir", "compiler"]

_KINK = 1.0 - 1.0 / np.sqrt(2.0)
#: Finite stand-in for an infinite bound inside the generated code (the box kinds are fixed by
#: the structure, so an infinite bound is never used in arithmetic)
_BIG = 1e300


def cache_dir() -> Path:
    """Where compiled Functions are kept (``$LCP_BASAL_CACHE/casadi``, default
    ``~/.cache/lcp_basal/casadi``)."""
    root = os.environ.get("LCP_BASAL_CACHE")
    base = Path(root) if root else Path.home() / ".cache" / "lcp_basal"
    return base / "casadi"


def compiler() -> str | None:
    """The C compiler used (``$CC`` or ``cc``/``gcc`` on the path), or None."""
    for c in (os.environ.get("CC"), "cc", "gcc"):
        if c and shutil.which(c):
            return shutil.which(c)
    return None


@dataclass
class OneCall:
    """A built one-call Newton Function and what building it cost.

    Attributes
    ----------
    function : casadi.Function
        ``newton(z0, p, lb, ub) -> (z, psi)``.
    compiled : bool
        True when it runs as compiled C.
    generate_time, compile_time : float
        Seconds spent tracing and generating, and compiling (0 when loaded from the cache).
    cached : bool
        The compiled library came from the disk cache.
    iterations, steps : int
        ``K`` and ``L`` (see the module docstring).
    """

    function: object
    compiled: bool
    generate_time: float
    compile_time: float
    cached: bool
    iterations: int
    steps: int

    def __call__(self, z0, p, lb, ub):
        out = self.function(z0, p, np.maximum(lb, -_BIG), np.minimum(ub, _BIG))
        return np.asarray(out[0]).reshape(-1), float(out[1])


def _fb(ca, a, b):
    """Fischer--Burmeister value and partials, with the kink element at ``a = b = 0``."""
    r = ca.sqrt(a * a + b * b)
    kink = r == 0
    rr = ca.if_else(kink, 1.0, r)
    return a + b - r, ca.if_else(kink, _KINK, 1.0 - a / rr), ca.if_else(kink, _KINK, 1.0 - b / rr)


def _phi(ca, kinds, z, Fz, lb, ub):
    """``Phi, Da, Db`` as :meth:`lcp_basal.solvers.casadi_newton.Box.phi` (merit ``fb``)."""
    Phi, Da, Db = [], [], []
    for i, kind in enumerate(kinds):
        zi, Fi = z[i], Fz[i]
        if kind == "free":
            v, a, b = Fi, 0.0, 1.0
        elif kind == "fixed":
            v, a, b = zi - lb[i], 1.0, 0.0
        elif kind == "lo":
            v, a, b = _fb(ca, zi - lb[i], Fi)
        elif kind == "hi":
            v, a, b = _fb(ca, ub[i] - zi, -Fi)
            v = -v
        else:  # both
            c, cA, cB = _fb(ca, ub[i] - zi, -Fi)
            v, a, b = _fb(ca, zi - lb[i], -c)
            a, b = a + b * cA, b * cB
        Phi.append(v), Da.append(a), Db.append(b)
    return ca.vertcat(*Phi), ca.vertcat(*Da), ca.vertcat(*Db)


def _bordered(pattern, n):
    """The size ``N`` of a leading tridiagonal block of the sparsity ``pattern`` (``(row,
    col)`` pairs of an ``n x n`` matrix) bordered by ``n - N <= 4`` rows and columns, or
    None."""
    rows, cols = pattern
    for m in range(1, 5):
        N = n - m
        if N < 2:
            return None
        lead = (rows < N) & (cols < N)
        if np.all(np.abs(rows[lead] - cols[lead]) <= 1):
            return N
    return None


def _solve_bordered(ca, J, rhs, N, n):
    """``J^{-1} rhs`` for ``J = [[T, C], [R, B]]``, ``T`` (N x N) tridiagonal (see the module
    docstring): Thomas on ``[C | rhs_v]``, Schur complement, back-substitution."""
    m = n - N
    lower = [J[i, i - 1] if i > 0 else 0.0 for i in range(N)]
    diag = [J[i, i] for i in range(N)]
    upper = [J[i, i + 1] if i < N - 1 else 0.0 for i in range(N)]
    # right-hand sides of the sweep: the m border columns and rhs_v
    B = [[J[i, N + j] for j in range(m)] + [rhs[i]] for i in range(N)]
    cp = [None] * N
    dp = [None] * N
    den = diag[0]
    cp[0] = upper[0] / den
    dp[0] = [b / den for b in B[0]]
    for i in range(1, N):
        den = diag[i] - lower[i] * cp[i - 1]
        cp[i] = upper[i] / den
        dp[i] = [(B[i][k] - lower[i] * dp[i - 1][k]) / den for k in range(m + 1)]
    Y = [None] * N
    Y[N - 1] = dp[N - 1]
    for i in range(N - 2, -1, -1):
        Y[i] = [dp[i][k] - cp[i] * Y[i + 1][k] for k in range(m + 1)]
    Ymat = ca.vertcat(*[ca.horzcat(*row) for row in Y])   # N x (m + 1)
    R = J[N:, :N]
    Bm = J[N:, N:]
    RY = ca.mtimes(R, Ymat)
    S = Bm - RY[:, :m]
    g = rhs[N:] - RY[:, m]
    dr = ca.solve(S, g)
    dv = Ymat[:, m] - ca.mtimes(Ymat[:, :m], dr)
    return ca.vertcat(dv, dr)


def _kinds(lb, ub):
    out = []
    for lo, hi in zip(np.asarray(lb), np.asarray(ub)):
        flo, fhi = np.isfinite(lo), np.isfinite(hi)
        if flo and fhi and lo == hi:
            out.append("fixed")
        elif flo and fhi:
            out.append("both")
        elif flo:
            out.append("lo")
        elif fhi:
            out.append("hi")
        else:
            out.append("free")
    return tuple(out)


def key_of(problem, iterations: int, steps: int):
    """The session/cache key of ``problem``'s one-call Function (its structure, sizes, box
    kinds and the iteration counts)."""
    return ("casadi_onecall", problem.structure, problem.n, problem.p.size,
            _kinds(problem.lb, problem.ub), iterations, steps)


def build(problem, iterations: int = 12, steps: int = 6, sigma: float = 1e-4,
          compile: str = "auto") -> OneCall:
    """The one-call Newton Function of ``problem``'s structure (module docstring).

    Parameters
    ----------
    problem : ParametricMCP
    iterations, steps : int
        ``K`` Newton iterations and ``L`` Armijo step lengths.
    sigma : float
        Armijo constant.
    compile : {"auto", "yes", "no"}
        Compile to C ("auto": when a compiler is found).
    """
    import casadi as ca
    t0 = time.perf_counter()
    n, npar = problem.n, problem.p.size
    kinds = _kinds(problem.lb, problem.ub)
    z, p = ca.SX.sym("z", n), ca.SX.sym("p", npar)
    lb, ub = ca.SX.sym("lb", n), ca.SX.sym("ub", n)
    Fz = ca.SX(problem.F_p(z, p))
    JF = ca.jacobian(Fz, z)
    Phi, Da, Db = _phi(ca, kinds, z, Fz, lb, ub)
    J = ca.diag(Da) + ca.mtimes(ca.diag(Db), JF)
    J = ca.sparsify(J)
    rows, cols = J.sparsity().get_triplet()
    N = _bordered((np.asarray(rows), np.asarray(cols)), n)
    d = _solve_bordered(ca, J, -Phi, N, n) if N is not None else ca.solve(J, -Phi)
    psi = 0.5 * ca.dot(Phi, Phi)
    slope = -2.0 * psi  # grad psi . d = Phi' J d = -|Phi|^2 for the Newton direction
    phi_only = ca.Function("phi", [z, p, lb, ub], [Phi])
    z_next = z
    for j in reversed(range(steps)):  # the longest admissible step wins
        t = 0.5 ** j
        zt = z + t * d
        Pt = phi_only(zt, p, lb, ub)
        psit = 0.5 * ca.dot(Pt, Pt)
        ok = ca.logic_and(psit <= psi + sigma * t * slope, psit == psit)  # psit == psit: not NaN
        z_next = ca.if_else(ok, zt, z_next)
    opts = {"print_in": False, "print_out": False, "print_time": False}
    step = ca.Function("newton_step", [z, p, lb, ub], [z_next], opts)
    acc = step.mapaccum("newton_iterations", iterations)
    zm, pm = ca.MX.sym("z0", n), ca.MX.sym("p", npar)
    lbm, ubm = ca.MX.sym("lb", n), ca.MX.sym("ub", n)
    traj = acc(zm, ca.repmat(pm, 1, iterations), ca.repmat(lbm, 1, iterations),
               ca.repmat(ubm, 1, iterations))
    zK = traj[:, iterations - 1]
    PK = phi_only(zK, pm, lbm, ubm)
    newton = ca.Function("lcp_basal_newton", [zm, pm, lbm, ubm], [zK, 0.5 * ca.dot(PK, PK)],
                         opts)
    gen = time.perf_counter() - t0
    cc = compiler() if compile != "no" else None
    if compile == "yes" and cc is None:
        from ..errors import SolverUnavailable
        raise SolverUnavailable("casadi_newton one_call='jit' needs a C compiler (cc or gcc "
                                "on the path, or $CC); use one_call='vm' or 'off'")
    if cc is None:
        return OneCall(newton, False, gen, 0.0, False, iterations, steps)
    t1 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator("lcp_basal_newton.c", {"with_header": False})
        cg.add(newton)
        cg.generate(tmp + os.sep)
        src = Path(tmp, "lcp_basal_newton.c").read_bytes()
        digest = hashlib.sha256(src + ca.__version__.encode()).hexdigest()[:24]
        where = cache_dir()
        so = where / f"newton_{digest}.so"
        cached = so.exists()
        if not cached:
            where.mkdir(parents=True, exist_ok=True)
            part = where / f".newton_{digest}.{os.getpid()}.so"
            subprocess.run([cc, "-O1", "-shared", "-fPIC", "-o", str(part),
                            str(Path(tmp, "lcp_basal_newton.c")), "-lm"], check=True,
                           capture_output=True, timeout=600)
            os.replace(part, so)  # atomic: a concurrent run sees a whole library or none
        gen += time.perf_counter() - t1 if cached else 0.0
    comp = 0.0 if cached else time.perf_counter() - t1
    fun = ca.external("lcp_basal_newton", str(so))
    return OneCall(fun, True, gen, comp, cached, iterations, steps)
