r"""casadi_newton in one call per step: the whole semismooth Newton iteration in one CasADi
Function, compiled to C when a compiler is there (issue 15).

What the Function computes
--------------------------
For a :class:`~lcp_basal.problems.ParametricMCP` ``lb <= z <= ub ⊥ F(z, p)`` (its ``F_p``
traced once with SX symbols) the Function ``newton(z0, p, lb, ub, psi_stop) -> (z, psi, it)`` runs
at most ``K`` iterations of the semismooth Newton method of
:mod:`lcp_basal.solvers.casadi_newton` with Fischer--Burmeister and Billups' box extension (the
same ``Phi``, the same element ``diag(Da) + diag(Db) F'`` of the generalized Jacobian, the kink
element ``1 - 1/sqrt(2)``):

* ``F'`` is the Jacobian the problem states when it has one (``F_jac_p(z, p) -> (F, F')``
  for symbols, traced with ``F`` so that the two share their nodes: the moving grid's step,
  ``jacobian="auto"``), else CasADi's AD of ``F``. At N = 200 the moving grid's stated
  ``F'`` costs about 3 900 instructions where the AD made 10 500 (the momentum rows depend
  on ``h`` through both rates ``e`` and ``d``: two dense columns, each a forward sweep
  through the whole ``F``); the answers agree to round-off (``tests/test_casadi_onecall.py``);
* the direction solves ``J d = -Phi`` by a block elimination written in SX when ``J`` is a
  tridiagonal block bordered by ``m <= 4`` rows and columns (the moving grid's momentum rows
  and its rates): a Thomas sweep with one right-hand side per border column and ``-Phi``, an
  ``m x m`` Schur complement, a back-substitution -- ``O(N)`` operations where CasADi's
  symbolic sparse QR of the same ``J`` makes 380 000; a border column that is the negation of
  another in the block's rows (the moving grid's ``d`` of its ``e``: only ``e - d`` enters
  the momentum rows) is not swept, its solution is the negation (to the bit: IEEE negation
  commutes with the sweep); any other pattern takes CasADi's ``solve``. With the stated
  ``F'`` an iteration (``Phi``, ``J``, the direction, the full step) has 18 700 instructions
  at N = 200 (25 600 with AD), plus 5 900 for ``psi`` at a trial point;
* an Armijo search on ``psi = 1/2 ||Phi||^2``: the full step first, and only when it is
  refused (a switch of the generated code) the lengths ``1/2, ..., 2^-(L-1)``, the longest
  that decreases enough winning, or none (the iterate stays);
* an iteration that leaves ``psi`` no lower (a root to round-off, or a stall), or below
  ``psi_stop``, ends the iteration: the remaining ones are skipped by a switch, so ``K`` is an
  upper bound, not a cost (3-4 iterations from the moving grid's starting point);
* ``psi`` at the returned point is the Function's residual output, ``it`` the iterations
  taken (the one that found no decrease included).

The iteration is one Function called ``K`` times, so the code (and the compile time) is that of
one iteration. The solver judges nothing from ``psi``: it computes the problem's verdict
residual once, and falls back to the Python iteration of :mod:`lcp_basal.solvers.casadi_newton`
(with its watchdog, LM and gradient directions and the problem's restarts) when the one call
did not reach ``tol``; the core's verdict then judges as for every solver.

Compilation and its cache
-------------------------
With a C compiler (``cc`` on the path, or ``$CC``) the Function is generated as C
(:class:`casadi.CodeGenerator`), compiled once (``-O1``: 5.8-6.5 s at N = 200, about 1 s at
N = 16) into a shared library, and called through :mod:`ctypes` on numpy buffers the run owns
(:class:`_Direct`; a ``casadi.Function`` call converts its inputs and outputs to DM, 100-130 us
at N = 200, more than the iteration), with :func:`casadi.external` as the fallback. The library
is cached on disk under ``$LCP_BASAL_CACHE/casadi`` (default ``~/.cache/lcp_basal/casadi``),
named by a hash of the structure's key, CasADi's version and the sources of the module that
writes ``F`` and of this one (:func:`_library_key`), so later runs and processes load it in
milliseconds without tracing; :func:`build` reports the generation and compile times. Without
a compiler the same Function runs in CasADi's virtual machine (built in 0.03-0.1 s at N = 16-200),
evaluated on bound buffers (:class:`_Buffered`: CasADi's :meth:`casadi.Function.buffer`, no DM
conversion); ``compile="cached"`` loads a library the cache already holds and otherwise runs
the virtual machine, never compiling (on 174 steps of three scenes at N = 200 the two gave
bit-identical answers). Nothing here is module state: the loaded Function and its buffers
live in the caller's session store.

Chunks of fixed steps
---------------------
The moving grid's time loop can take consecutive fixed steps without a Python object per step
(:mod:`lcp_basal_formulations._moving_grid_newton`, through ``MovingGrid.fixed_chunks``): it
gets this Function from the solver's session (``CasadiNewton.one_call_function``), stages its
inputs in the same buffers and, for the compiled library, calls it from numba at the address
:class:`_Direct` exposes (``addresses``), so a whole chunk is one compiled call; the answers
are the per-step route's to the bit.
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


class _Staged:
    """The inputs of one call copied into the buffers the Function reads (bounds clipped to
    +-_BIG), and its answer read back: shared by the two ways of calling it below."""

    def _stage(self, z0, p, lb, ub, psi_stop):
        self.z0[:] = z0
        self.p[:] = p
        np.maximum(lb, -_BIG, out=self.lb)
        np.minimum(ub, _BIG, out=self.ub)
        self.stop[0] = psi_stop

    def _answer(self):
        return self.z.copy(), float(self.psi[0]), int(self.count[0])


class _Direct(_Staged):
    """The compiled Function called through ctypes on numpy buffers it owns (no CasADi DM
    conversion: the crossing costs 1-2 us instead of the 100-130 us of a ``casadi.Function``
    call with these four inputs at N = 200). The buffers and the work vectors are this
    object's, and it lives in one run's session, so two runs never share them."""

    def __init__(self, library: str, n: int, npar: int):
        import ctypes
        lib = ctypes.CDLL(library)
        fn = lib.lcp_basal_newton
        ci = ctypes.c_longlong
        if lib.lcp_basal_newton_casadi_int_size() != ctypes.sizeof(ci):
            raise OSError("casadi_int is not a 64-bit integer in this library")
        sz = [ci() for _ in range(4)]
        lib.lcp_basal_newton_work(*[ctypes.byref(x) for x in sz])
        n_arg, n_res, n_iw, n_w = (x.value for x in sz)
        DP = ctypes.POINTER(ctypes.c_double)
        self.z0, self.p = np.zeros(n), np.zeros(npar)
        self.lb, self.ub, self.stop = np.zeros(n), np.zeros(n), np.zeros(1)
        self.z, self.psi, self.count = np.zeros(n), np.zeros(1), np.zeros(1)
        self.iw = np.zeros(max(n_iw, 1), dtype=np.int64)
        self.w = np.zeros(max(n_w, 1))
        self._arg = (DP * n_arg)(*[a.ctypes.data_as(DP) for a in (self.z0, self.p, self.lb,
                                                                  self.ub, self.stop)])
        self._res = (DP * n_res)(*[a.ctypes.data_as(DP) for a in (self.z, self.psi,
                                                                  self.count)])
        fn.argtypes = [ctypes.POINTER(DP), ctypes.POINTER(DP), ctypes.c_void_p,
                       ctypes.c_void_p, ctypes.c_int]
        fn.restype = ctypes.c_int
        self._fn, self._lib = fn, lib
        self._iwp, self._wp = self.iw.ctypes.data, self.w.ctypes.data
        #: ``(function, arg, res, iw, w)`` as addresses, for a compiled caller (the moving
        #: grid's chunks of fixed steps call the function from numba on these same buffers)
        self.addresses = np.array((ctypes.cast(fn, ctypes.c_void_p).value,
                                   ctypes.addressof(self._arg), ctypes.addressof(self._res),
                                   self._iwp, self._wp), dtype=np.int64)

    def __call__(self, z0, p, lb, ub, psi_stop):
        self._stage(z0, p, lb, ub, psi_stop)
        if self._fn(self._arg, self._res, self._iwp, self._wp, 0) != 0:
            raise RuntimeError("the compiled Newton function returned an error")
        return self._answer()


class _Buffered(_Staged):
    """A ``casadi.Function`` (the virtual machine's, or :func:`casadi.external`'s) evaluated on
    numpy buffers it owns through CasADi's :meth:`casadi.Function.buffer`: the arguments and
    results are bound once as memory views, so a call converts nothing (a plain call converts
    its four vector inputs and two outputs to and from DM, 100-130 us at N = 200). Like
    :class:`_Direct`, it lives in one run's session."""

    def __init__(self, function, n: int, npar: int):
        self.z0, self.p = np.zeros(n), np.zeros(npar)
        self.lb, self.ub, self.stop = np.zeros(n), np.zeros(n), np.zeros(1)
        self.z, self.psi, self.count = np.zeros(n), np.zeros(1), np.zeros(1)
        buf, self._eval = function.buffer()
        for i, a in enumerate((self.z0, self.p, self.lb, self.ub, self.stop)):
            buf.set_arg(i, memoryview(a))
        for i, a in enumerate((self.z, self.psi, self.count)):
            buf.set_res(i, memoryview(a))
        self._buf = buf  # the views are bound to it: keep it alive with the arrays

    def __call__(self, z0, p, lb, ub, psi_stop):
        self._stage(z0, p, lb, ub, psi_stop)
        self._eval()
        return self._answer()


@dataclass
class OneCall:
    """A built one-call Newton Function and what building it cost.

    Attributes
    ----------
    function : casadi.Function
        ``newton(z0, p, lb, ub, psi_stop) -> (z, psi, iterations)``.
    compiled : bool
        True when it runs as compiled C.
    generate_time, compile_time : float
        Seconds spent tracing and generating, and compiling (0 when loaded from the cache).
    cached : bool
        The compiled library came from the disk cache.
    iterations, steps : int
        ``K`` and ``L`` (see the module docstring).
    library : str or None
        The compiled library's path.
    jacobian : str
        Where ``F'`` came from: ``"stated"`` (the problem's ``F_jac_p``) or ``"casadi AD"``.
    direct : callable or None
        The zero-copy route of a call: :class:`_Direct` (ctypes on the compiled library) or
        :class:`_Buffered` (CasADi's buffers on the virtual machine's Function); None: a plain
        ``casadi.Function`` call.
    """

    function: object
    compiled: bool
    generate_time: float
    compile_time: float
    cached: bool
    iterations: int
    steps: int
    library: str | None = None
    direct: object = None
    jacobian: str = "casadi AD"

    def __call__(self, z0, p, lb, ub, psi_stop=0.0):
        """``(z, psi, iterations)`` from ``z0``, stopping once ``psi <= psi_stop`` (or no
        longer decreasing; ``iterations``: those taken, the last one included): on zero-copy
        buffers (``direct``) when there are, else a CasADi call."""
        if self.direct is not None:
            return self.direct(z0, p, lb, ub, psi_stop)
        out = self.function(z0, p, np.maximum(lb, -_BIG), np.minimum(ub, _BIG), psi_stop)
        return np.asarray(out[0]).reshape(-1), float(out[1]), int(out[2])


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
    # right-hand sides of the sweep: the m border columns and rhs_v; a column whose entries
    # are the negations of an earlier one's (the moving grid's e and d enter its momentum rows
    # only as e - d) is not swept: its solution is the negation
    cols = [[J[i, N + j] for i in range(N)] for j in range(m)]
    neg = {}
    for j in range(m):
        for k in range(j):
            if k not in neg and all(_negates(cols[j][i], cols[k][i]) for i in range(N)):
                neg[j] = k
                break
    swept = [j for j in range(m) if j not in neg]
    B = [[cols[j][i] for j in swept] + [rhs[i]] for i in range(N)]
    ms = len(swept)
    cp = [None] * N
    dp = [None] * N
    den = diag[0]
    cp[0] = upper[0] / den
    dp[0] = [b / den for b in B[0]]
    for i in range(1, N):
        den = diag[i] - lower[i] * cp[i - 1]
        cp[i] = upper[i] / den
        dp[i] = [(B[i][k] - lower[i] * dp[i - 1][k]) / den for k in range(ms + 1)]
    Y = [None] * N
    Y[N - 1] = dp[N - 1]
    for i in range(N - 2, -1, -1):
        Y[i] = [dp[i][k] - cp[i] * Y[i + 1][k] for k in range(ms + 1)]
    if neg:   # back to the m columns and rhs_v, negated columns included
        Y = [[(-row[swept.index(neg[j])] if j in neg else row[swept.index(j)])
              for j in range(m)] + [row[ms]] for row in Y]
    Ymat = ca.vertcat(*[ca.horzcat(*row) for row in Y])   # N x (m + 1)
    R = J[N:, :N]
    Bm = J[N:, N:]
    RY = ca.mtimes(R, Ymat)
    S = Bm - RY[:, :m]
    g = rhs[N:] - RY[:, m]
    dr = ca.solve(S, g)
    dv = Ymat[:, m] - ca.mtimes(Ymat[:, :m], dr)
    return ca.vertcat(dv, dr)


def _negates(a, b) -> bool:
    """True when the SX scalar ``a`` is the node ``-b`` (or both are zero)."""
    import casadi as ca
    if a.is_zero() and b.is_zero():
        return True
    return a.is_op(ca.OP_NEG) and ca.is_equal(a.dep(0), b, 1)


#: Codes of the box kinds (``_kind_codes``)
_KIND_NAMES = ("free", "lo", "hi", "both", "fixed")


def _kind_codes(lb, ub) -> np.ndarray:
    """Per component 0 free, 1 lower bound only, 2 upper only, 3 both, 4 fixed (vectorised:
    the key of every solve is built from it)."""
    lo, hi = np.isfinite(lb), np.isfinite(ub)
    code = lo.astype(np.int8) + 2 * hi.astype(np.int8)
    code[lo & hi & (lb == ub)] = 4
    return code


def _kinds(lb, ub):
    return tuple(_KIND_NAMES[c] for c in _kind_codes(np.asarray(lb), np.asarray(ub)))


def key_of(problem, iterations: int, steps: int):
    """The session/cache key of ``problem``'s one-call Function (its structure, sizes, box
    kinds and the iteration counts)."""
    return ("casadi_onecall", problem.structure, problem.n, problem.p.size,
            _kind_codes(problem.lb, problem.ub).tobytes(), iterations, steps)


def _library_key(problem, iterations, steps, sigma, jacobian="auto") -> str:
    """The disk-cache name of ``problem``'s compiled Function: a hash of its key
    (:func:`key_of`), the Armijo constant, CasADi's version and the source of the module that
    writes ``F`` and of this one -- so an edit of the equations (or of this code) compiles
    afresh, and an unchanged structure loads without tracing."""
    import inspect
    import casadi as ca
    h = hashlib.sha256(repr((key_of(problem, iterations, steps), sigma, jacobian,
                             ca.__version__, _FORMAT)).encode())
    for obj in (type(problem), build):
        try:
            h.update(Path(inspect.getsourcefile(obj)).read_bytes())
        except (TypeError, OSError):  # no source to hash: never reuse a library
            h.update(str(time.time_ns()).encode())
    return h.hexdigest()[:24]


#: Version of the generated function's layout (part of the cache key)
_FORMAT = 6


def build(problem, iterations: int = 6, steps: int = 3, sigma: float = 1e-4,
          compile: str = "auto", jacobian: str = "auto") -> OneCall:
    """The one-call Newton Function of ``problem``'s structure (module docstring).

    Parameters
    ----------
    problem : ParametricMCP
    iterations, steps : int
        ``K`` Newton iterations and ``L`` Armijo step lengths.
    sigma : float
        Armijo constant.
    compile : {"auto", "yes", "no", "cached"}
        Compile to C ("auto": when a compiler is found); ``"cached"``: load the compiled
        library when the disk cache has it (compiled by an earlier ``"yes"``/``"auto"``
        build, in any process), else the virtual machine -- never compile.
    jacobian : {"auto", "ad"}
        ``F'`` from the problem's own statement when it has one (``F_jac_p(z, p) -> (F,
        F')`` for CasADi symbols, as the moving grid's step), else CasADi's AD of ``F``;
        ``"ad"``: always the AD.
    """
    t0 = time.perf_counter()
    n, npar = problem.n, problem.p.size
    if jacobian == "auto" and getattr(problem, "F_jac_p", None) is None:
        jacobian = "ad"   # (the same library as an explicit "ad")
    source = "stated" if jacobian == "auto" else "casadi AD"
    cc = compiler() if compile in ("auto", "yes") else None
    if compile == "yes" and cc is None:
        from ..errors import SolverUnavailable
        raise SolverUnavailable("casadi_newton one_call='jit' needs a C compiler (cc or gcc "
                                "on the path, or $CC); use one_call='vm' or 'off'")
    if cc is not None or compile == "cached":
        so = cache_dir() / f"newton_{_library_key(problem, iterations, steps, sigma, jacobian)}.so"
        if so.exists():  # compiled before, by this or another run: load it, trace nothing
            return _load(so, n, npar, time.perf_counter() - t0, 0.0, True, iterations, steps,
                         source)
    newton = _function(problem, iterations, steps, sigma, jacobian)
    gen = time.perf_counter() - t0
    if cc is None:
        return OneCall(newton, False, gen, 0.0, False, iterations, steps,
                       direct=_buffered(newton, n, npar), jacobian=source)
    import casadi as ca
    t1 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator("lcp_basal_newton.c", {"with_header": False})
        cg.add(newton)
        cg.generate(tmp + os.sep)
        gen += time.perf_counter() - t1
        t2 = time.perf_counter()
        so.parent.mkdir(parents=True, exist_ok=True)
        part = so.parent / f".{so.stem}.{os.getpid()}.so"
        subprocess.run([cc, "-O1", "-shared", "-fPIC", "-o", str(part),
                        str(Path(tmp, "lcp_basal_newton.c")), "-lm"], check=True,
                       capture_output=True, timeout=600)
        os.replace(part, so)  # atomic: a concurrent run sees a whole library or none
    return _load(so, n, npar, gen, time.perf_counter() - t2, False, iterations, steps, source)


def _load(so: Path, n, npar, gen, comp, cached, iterations, steps, source) -> OneCall:
    import casadi as ca
    fun = ca.external("lcp_basal_newton", str(so))
    try:
        direct = _Direct(str(so), n, npar)
    except (OSError, AttributeError):  # no ctypes route on this platform: CasADi's buffers
        direct = _buffered(fun, n, npar)
    return OneCall(fun, True, gen, comp, cached, iterations, steps, library=str(so),
                   direct=direct, jacobian=source)


def _buffered(function, n: int, npar: int):
    """:class:`_Buffered` on ``function``, or None where this CasADi has no
    :meth:`casadi.Function.buffer` (then :class:`OneCall` calls the Function)."""
    try:
        return _Buffered(function, n, npar)
    except (AttributeError, TypeError, RuntimeError):
        return None


def _function(problem, iterations, steps, sigma, jacobian="auto"):
    """The CasADi Function ``newton(z0, p, lb, ub, psi_stop) -> (z, psi, iterations)``
    (module docstring)."""
    import casadi as ca
    n, npar = problem.n, problem.p.size
    kinds = _kinds(problem.lb, problem.ub)
    z, p = ca.SX.sym("z", n), ca.SX.sym("p", npar)
    lb, ub = ca.SX.sym("lb", n), ca.SX.sym("ub", n)
    stated = getattr(problem, "F_jac_p", None) if jacobian == "auto" else None
    if stated is not None:   # F and the Jacobian the problem states (one trace: shared nodes)
        Fz, JF = stated(z, p)
        Fz, JF = ca.SX(Fz), ca.SX(JF)
    else:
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
    opts = {"print_in": False, "print_out": False, "print_time": False}
    phi_only = ca.Function("phi", [z, p, lb, ub], [Phi])

    def merit(x):
        Px = phi_only(x, p, lb, ub)
        return 0.5 * ca.dot(Px, Px)

    def armijo(psit, t):
        return ca.logic_and(psit <= psi + sigma * t * slope, psit == psit)  # == : not NaN

    # the full Newton step; the shorter steps are evaluated only when it is refused (a
    # switch of the generated code: most iterations take the full step)
    psi1 = merit(z + d)
    full = ca.Function("newton_full", [z, p, lb, ub], [z + d, psi1, armijo(psi1, 1.0), d, psi],
                       opts)
    z1, s1, dS, s0 = ca.SX.sym("z1", n), ca.SX.sym("psi1"), ca.SX.sym("d", n), ca.SX.sym("psi")
    take = ca.Function("newton_take", [z1, s1, z, dS, s0, p, lb, ub], [z1, s1], opts)
    zb, sb = z, s0  # no admissible step: the iterate stays (and the iteration ends)
    for j in reversed(range(1, steps)):  # the longest admissible step wins
        t = 0.5 ** j
        zt = z + t * dS
        st = merit(zt)
        ok = ca.logic_and(st <= s0 - sigma * t * 2.0 * s0, st == st)
        zb, sb = ca.if_else(ok, zt, zb), ca.if_else(ok, st, sb)
    back = ca.Function("newton_back", [z1, s1, z, dS, s0, p, lb, ub], [zb, sb], opts)
    search = ca.Function.if_else("newton_search", take, back, opts)
    # one iteration, and whether it ends the iteration: psi no longer decreasing (a root to
    # round-off, or a stall) or below psi_stop; the rest are skipped by a switch
    zM, psiM, doneM = ca.MX.sym("z", n), ca.MX.sym("psi"), ca.MX.sym("done")
    pM, lbM, ubM, stopM = (ca.MX.sym("p", npar), ca.MX.sym("lb", n), ca.MX.sym("ub", n),
                           ca.MX.sym("psi_stop"))
    zt1, pt1, ok1, dM, p0 = full(zM, pM, lbM, ubM)
    zn, pn = search(ok1, zt1, pt1, zM, dM, p0, pM, lbM, ubM)
    ins = [zM, psiM, doneM, pM, lbM, ubM, stopM]
    step = ca.Function("newton_step", ins, [zn, pn, ca.logic_or(pn >= psiM, pn <= stopM)],
                       opts)
    skip = ca.Function("newton_skip", ins, [zM, psiM, doneM], opts)
    iterate = ca.Function.if_else("newton_iteration", skip, step, opts)
    zm, pm = ca.MX.sym("z0", n), ca.MX.sym("p", npar)
    lbm, ubm, stopm = ca.MX.sym("lb", n), ca.MX.sym("ub", n), ca.MX.sym("psi_stop")
    Pm = phi_only(zm, pm, lbm, ubm)
    zk = zm
    psik = 0.5 * ca.dot(Pm, Pm)
    dk = psik <= stopm
    count = 0  # the iterations taken: those entered before the switch says done
    for _ in range(iterations):
        count = count + (1 - dk)
        zk, psik, dk = iterate(dk, zk, psik, dk, pm, lbm, ubm, stopm)
    return ca.Function("lcp_basal_newton", [zm, pm, lbm, ubm, stopm], [zk, psik, count], opts)

