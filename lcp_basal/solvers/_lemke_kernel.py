"""The pivoting kernel of :class:`lcp_basal.solvers.lemke.Lemke`: one function body, compiled by
numba when it is importable and run by plain Python otherwise.

:func:`lemke_kernel` is the whole of Lemke's pivoting on ``0 <= z ⊥ M z + q >= 0`` (the
lexicographic ratio test, the pivot tolerance, the covering vector, the periodic
refactorisation; the method is described in :mod:`lcp_basal.solvers.lemke`). It is written
once. The few primitives it calls (:func:`_column`, :func:`_pivot`, :func:`_candidates`,
:func:`_lexmin`, :func:`_refactor`, :func:`_natural`) are written twice, with the same
arithmetic: as whole-array numpy operations for the Python path, and as loops
(``numba.extending.overload``) for the compiled path, where loops are what is fast;
:func:`_basic_z` and :func:`default_limit` have one body for both. The two paths therefore
make the same pivots and give the same answer to round-off (the order of the sums in a
matrix-vector product differs: BLAS there, a fixed order here); ``tests/test_lemke_compiled.py``
checks it.

The polish (:func:`polish`, numpy around one linear solve) runs after the kernel, and only
when the kernel says so (:data:`POLISH`: the basic solution is not at round-off). After the
compiled pivots its solve is compiled too (:func:`_lu_polish`, a loop LU of its own, not
LAPACK: LAPACK's threaded solve stalls on a machine whose cores are busy, and LAPACK in numba
would double the compile time); after the Python pivots it is LAPACK's, through numpy.

State
-----
The basis inverse is kept **transposed**, ``BT = (B^-1)'`` (C order), so that every inner loop
of the compiled path runs over contiguous memory: the entering column ``B^-1 C_e`` is a sum of
rows of ``BT`` (rows with a zero weight skipped: a sparse ``M`` costs its non-zeros), a pivot
is one axpy per row of ``BT`` (rows whose pivot-row entry is zero skipped), and the
lexicographic test reads rows of ``BT`` (columns of ``B^-1``).

Compilation
-----------
:func:`get` returns the kernel for ``"numba"`` or ``"python"``; the compiled one is built on
the first call in a process (numba's on-disk cache, ``cache=True``, makes later processes load
it instead of compiling it; when no cache directory is writable numba refuses to cache and the
kernel is compiled without a cache, silently). :func:`compile_stats` reports how long that took
and whether the cache served it. Nothing here keeps state between solves other than the
compiled code itself.
"""

from __future__ import annotations

import numpy as np

from .. import _compiled
from ..problems._linear_kernel import linear_residuals

__all__ = ["SOLVED", "TRIVIAL", "MAX_ITER", "RAY", "SINGULAR", "POLISH", "lemke_kernel",
           "polish", "default_limit", "get", "numba_available", "compile_stats",
           "ROUNDOFF_SKIP", "MAX_PIVOTS_CAP"]

#: Exit codes of :func:`lemke_kernel`.
SOLVED, TRIVIAL, MAX_ITER, RAY, SINGULAR, POLISH = 0, 1, 2, 3, 4, 5

#: The cap of the default pivot limit (quantecon's default ``max_iter``).
MAX_PIVOTS_CAP = 10**6

#: The basic solution is polished only when its scaled natural-map residual (each row relative
#: to the size of its terms, as the verdict scales it) exceeds this many ulps: below, it is
#: already at round-off and a direct solve cannot improve it.
ROUNDOFF_SKIP = 16.0 * np.finfo(float).eps


# ---------------------------------------------------------------------------------------------
# primitives: the numpy form (the Python path); the loop form is registered for numba below
def _column(BT, M, d, n, e, col):
    """``col = B^-1 C[:, e]``, the tableau column of variable ``e`` (``w_e``, ``z_{e-n}`` or
    ``z0``); the columns of ``C`` are ``e_i``, ``-M[:, j]`` and ``-d``."""
    if e < n:
        col[:] = BT[e]
    elif e < 2 * n:
        col[:] = -(M[:, e - n] @ BT)
    else:
        col[:] = -(d @ BT)


def _pivot(BT, b, col, r):
    """Pivot on row ``r`` of ``col`` (in place). Zeroes ``col[r]``."""
    piv = col[r]
    BT[:, r] /= piv
    b[r] /= piv
    col[r] = 0.0
    BT -= np.outer(BT[:, r], col)
    b -= col * b[r]


def _candidates(col, pivot_tol, rows):
    """The rows where ``col > pivot_tol * max|col|`` into ``rows``; returns their number."""
    thr = pivot_tol * max(float(np.max(np.abs(col))), 1e-300)
    idx = np.flatnonzero(col > thr)
    rows[:idx.size] = idx
    return idx.size


def _lexmin(rows, k, b, BT, denom, tie_tol, q, cand, vals):
    """The row of ``rows[:k]`` minimising ``[b_i, (B^-1)_i] / denom_i`` lexicographically.

    Values within ``tie_tol`` times the size of the minimising row's terms of the minimum are
    ties, so round-off never decides between rows that are tied in exact arithmetic. The size
    is per column: for ``b = B^-1 q`` it is ``(|B^-1| |q|)_i / denom_i`` (the terms that make
    ``b_i``, whatever the units of ``q``: data of size 1e-9 are not all tied); for a column of
    ``B^-1`` it is ``max|(B^-1)_i| / denom_i``. It is that of the minimising row, not of the
    largest candidate: a row with ``b_i = 1e12`` (``q = [1e11, -6]``) would otherwise make every
    other row a tie and the choice arbitrary. Among rows still tied after every column, the
    first is taken. ``cand`` and ``vals`` are scratch space.
    """
    if k == 1:
        return int(rows[0])
    c = rows[:k].copy()
    dn = denom[c]
    vals = b[c] / dn
    i = int(np.argmin(vals))
    width = float(np.abs(BT[:, c[i]]) @ np.abs(q)) / dn[i]
    keep = vals <= vals[i] + tie_tol * max(width, 1e-300)
    c, dn = c[keep], dn[keep]
    j = 0
    while c.size > 1 and j < BT.shape[0]:
        vals = BT[j, c] / dn
        i = int(np.argmin(vals))
        width = float(np.max(np.abs(BT[:, c[i]]))) / dn[i]
        keep = vals <= vals[i] + tie_tol * max(width, 1e-300)
        c, dn = c[keep], dn[keep]
        j += 1
    return int(c[0])


def _refactor(M, d, basis, q, BT, b):
    """``BT = (B^-1)'`` and ``b = B^-1 q`` recomputed from the basis; False if ``B`` is
    numerically singular (LAPACK finds a zero pivot)."""
    n = q.size
    CT = np.concatenate((np.eye(n), -M.T, -d.reshape(1, n)))
    try:
        inv = np.linalg.inv(CT[basis])
    except np.linalg.LinAlgError:
        return False
    BT[:, :] = inv
    b[:] = q @ BT
    return True


#: The compiled refactorisation inverts the basis by a loop LU (Gaussian elimination with
#: partial pivoting) up to this size, and by LAPACK above it: at small n LAPACK's call (the
#: copies, the workspace query, the allocations of numba's ``inv``) costs more than the
#: arithmetic (measured: numba's ``inv`` 2.3 us against 1.0 us for the whole refactorisation
#: at n = 12, 67-78 us against 58 us at n = 64).
_LOOP_LU_MAX = 64


def _lu_inverse(A, X):
    """``X = A^-1`` by Gaussian elimination with partial pivoting, ``A`` overwritten; False if
    a pivot is exactly zero (``A`` singular). Compiled path only (the Python path's
    :func:`_refactor` calls LAPACK through numpy)."""
    raise NotImplementedError("compiled path only")   # pragma: no cover


# ---------------------------------------------------------------------------------------------
# one body for both paths
def _basic_z(basis, b, n, z):
    """The ``z`` part of the basic solution (clipped at 0), into ``z``."""
    for i in range(n):
        z[i] = 0.0
    for i in range(n):
        v = basis[i]
        if n <= v < 2 * n:
            z[v - n] = max(b[i], 0.0)


def _natural(M, q, x):
    """``max|x - max(x - (Mx + q), 0)|`` and the verdict's scaled form of it (each row divided
    by ``max(1, |q_i|, (|M||x|)_i)``)."""
    w = M @ x + q
    r = np.abs(x - np.maximum(x - w, 0.0))
    s = np.maximum(np.maximum(np.abs(q), 1.0), np.abs(M) @ np.abs(x))
    return float(np.max(r)), float(np.max(r / s))


def polish(M, q, z, basis, kernel="python"):
    """The polish of a solution (after :data:`POLISH`): with ``alpha`` the basic ``z``, solve
    ``M[alpha, alpha] z_alpha = -q_alpha`` directly (plus one refinement step) and keep it when
    it lowers the natural-map residual. ``kernel="numba"`` (the compiled pivots' polish) solves
    by the compiled :func:`_lu_polish`, otherwise by LAPACK through numpy."""
    n = q.size
    if kernel == "numba":   # no BLAS on the compiled path (see _lu_polish): the core's
        def natural(x):     # compiled residual, whose natural map is _natural's
            return linear_residuals(M, q, x, kernel="numba").natural
    else:
        def natural(x):
            return _natural(M, q, x)[0]
    nat_z = natural(z)
    sel = (basis >= n) & (basis < 2 * n)
    alpha = np.sort(basis[sel] - n)
    if alpha.size == 0:
        return z
    Ma = M[np.ix_(alpha, alpha)]
    qa = q[alpha]
    if kernel == "numba":
        za = np.empty(alpha.size)
        if not POLISH_KERNEL.get("numba")[0](Ma, qa, za):
            return z
    else:
        try:
            za = np.linalg.solve(Ma, -qa)
            za += np.linalg.solve(Ma, -qa - Ma @ za)      # one refinement step
        except np.linalg.LinAlgError:
            return z
    zp = np.zeros(n)
    zp[alpha] = za
    if natural(zp) < nat_z:
        return zp
    return z


def _lu_polish(A, qa, za):
    """``za = A^-1 (-qa)`` plus one refinement step, by Gaussian elimination with partial
    pivoting (``A`` is not changed); False if a pivot is exactly zero (``A`` singular, where
    LAPACK's ``gesv`` raises). Compiled (:data:`POLISH_KERNEL`): LAPACK's threaded
    factorisation of the same matrix, on a machine whose cores are busy, waited 190 ms per
    solve at m = 150 (random PSD n = 300) against 0.3 ms on one thread."""
    m = qa.shape[0]
    LU = A.copy()
    piv = np.empty(m, dtype=np.int64)
    for k in range(m):
        p = k
        amax = abs(LU[k, k])
        for i in range(k + 1, m):
            a = abs(LU[i, k])
            if a > amax:
                amax, p = a, i
        if not amax > 0.0:
            return False
        piv[k] = p
        if p != k:
            for c in range(m):
                LU[k, c], LU[p, c] = LU[p, c], LU[k, c]
        pv = LU[k, k]
        for i in range(k + 1, m):
            f = LU[i, k] / pv
            LU[i, k] = f
            if f != 0.0:
                for c in range(k + 1, m):
                    LU[i, c] -= f * LU[k, c]
    rhs = np.empty(m)
    for i in range(m):
        za[i] = 0.0
        rhs[i] = -qa[i]
    for step in range(2):           # the solve, then one refinement step
        if step == 1:
            for i in range(m):
                r = -qa[i]
                for j in range(m):
                    r -= A[i, j] * za[j]
                rhs[i] = r
        for k in range(m):
            p = piv[k]
            if p != k:
                rhs[k], rhs[p] = rhs[p], rhs[k]
        for i in range(m):
            r = rhs[i]
            for j in range(i):
                r -= LU[i, j] * rhs[j]
            rhs[i] = r
        for i in range(m - 1, -1, -1):
            r = rhs[i]
            for j in range(i + 1, m):
                r -= LU[i, j] * rhs[j]
            rhs[i] = r / LU[i, i]
        for i in range(m):
            za[i] += rhs[i]
    return True


def default_limit(n):
    """``min(n 2^(n-1) + 1, 10^6)``: the number of almost-complementary bases plus one, which
    bounds Lemke's pivots in exact arithmetic (no basis repeats), capped at 10^6."""
    if n >= 40:
        return MAX_PIVOTS_CAP
    return min(n * 2 ** max(n - 1, 0) + 1, MAX_PIVOTS_CAP)


def lemke_kernel(M, q, d, pivot_tol, tie_tol, refactor_every, max_iter, z, basis):
    """Lemke's method with the lexicographic ratio test on ``0 <= z ⊥ M z + q >= 0``.

    Parameters
    ----------
    M : (n, n) float64 array, C order
    q : (n,) float64 array
    d : (n,) or (0,) float64 array
        The covering vector ``d > 0``; empty: all ones.
    pivot_tol, tie_tol : float
        Entries of the entering column at most ``pivot_tol * max|col|`` count as zero; ratios
        within ``tie_tol`` (relative, :func:`_lexmin`) of the minimum are ties.
    refactor_every : int
        Recompute the basis inverse from the basis after this many pivots; ``<= 0``:
        ``max(50, n)``.
    max_iter : int
        Stop with :data:`MAX_ITER` after this many pivots; ``<= 0``: :func:`default_limit`.
    z : (n,) float64 array
        Output: the solution (:data:`SOLVED`, :data:`POLISH`, :data:`TRIVIAL`), or the last
        basic ``z``.
    basis : (n,) int64 array
        Output: the last basis (``i < n``: ``w_i``; ``n <= i < 2n``: ``z_{i-n}``; ``2n``:
        ``z0``).

    Returns
    -------
    code : int
        :data:`SOLVED` (z0 left the basis; the basic solution is at round-off: its scaled
        natural-map residual is at most :data:`ROUNDOFF_SKIP`), :data:`POLISH` (z0 left the
        basis; :func:`polish` the answer), :data:`TRIVIAL` (``q >= 0``), :data:`MAX_ITER`,
        :data:`RAY` (secondary ray: the entering column has no positive entry),
        :data:`SINGULAR` (a refactorisation found the basis singular).
    pivots : int
    """
    n = q.size
    trivial = True
    for i in range(n):
        basis[i] = i                # (i < n: w_i; n <= i < 2n: z_{i-n}; 2n: z0)
        if not q[i] >= 0.0:
            trivial = False
    if trivial:
        z[:] = 0.0
        return TRIVIAL, 0
    if refactor_every <= 0:
        refactor_every = max(50, n)
    if max_iter <= 0:
        max_iter = default_limit(n)
    # The working arrays in two allocations, not nine (an allocation costs ~40 ns compiled,
    # a tenth of a small problem's whole pivoting): BT, b, col, vals (and d) are views of one
    # float block, rows and cand of one integer block.
    work = np.empty(n * n + 4 * n)
    BT = work[:n * n].reshape((n, n))   # (B^-1)' with w basic: the identity
    BT[:, :] = 0.0
    for i in range(n):
        BT[i, i] = 1.0
    b = work[n * n:n * n + n]
    b[:] = q
    col = work[n * n + n:n * n + 2 * n]
    vals = work[n * n + 2 * n:n * n + 3 * n]
    if d.size == 0:
        d = work[n * n + 3 * n:]
        d[:] = 1.0
    iwork = np.empty(2 * n, dtype=np.int64)
    rows = iwork[:n]
    for i in range(n):
        rows[i] = i
    cand = iwork[n:]
    # columns of C: w_0..w_{n-1}, z_0..z_{n-1}, z0 (index 2n); the system is C x = q
    # first pivot: z0 enters, the row with the lexicographically smallest [q_i, e_i] / d_i
    # leaves (makes every row of [b, B^-1] lexicographically positive)
    r = _lexmin(rows, n, b, BT, d, tie_tol, q, cand, vals)
    entering = 2 * n
    _column(BT, M, d, n, entering, col)
    pivots = 0
    countdown = refactor_every      # pivots to the next refactorisation (no division per pivot)
    while True:
        _pivot(BT, b, col, r)
        leaving = basis[r]
        basis[r] = entering
        pivots += 1
        countdown -= 1
        if countdown == 0:
            countdown = refactor_every
            if not _refactor(M, d, basis, q, BT, b):
                _basic_z(basis, b, n, z)
                return SINGULAR, pivots
        if leaving == 2 * n:
            break
        entering = leaving + n if leaving < n else leaving - n     # the complement enters
        _column(BT, M, d, n, entering, col)
        k = _candidates(col, pivot_tol, rows)
        if k == 0:
            _basic_z(basis, b, n, z)
            return RAY, pivots
        if pivots >= max_iter:
            _basic_z(basis, b, n, z)
            return MAX_ITER, pivots
        r = _lexmin(rows, k, b, BT, col, tie_tol, q, cand, vals)
    _basic_z(basis, b, n, z)
    if _natural(M, q, z)[1] <= ROUNDOFF_SKIP:
        return SOLVED, pivots
    return POLISH, pivots


# ---------------------------------------------------------------------------------------------
# the compiled path (numba is imported on the first compiled solve, never by ``import``)
def numba_available() -> bool:
    """True if numba imports (imports it)."""
    return _compiled.numba() is not None


# numba's ``register_jitable(_nrt=False)`` is what numba's own kernels use for the primitives
# that only index arrays (see lcp_basal._compiled.JIT_NO_ALLOC)
_JIT, _JIT_NO_ALLOC = _compiled.JIT, _compiled.JIT_NO_ALLOC


def _register_loops(_overload):
    """Register the loop forms of the primitives for numba (once per process)."""
    @_overload(_column, jit_options=dict(_JIT_NO_ALLOC))
    def _column_loops(BT, M, d, n, e, col):
        def impl(BT, M, d, n, e, col):
            if e < n:
                for i in range(n):
                    col[i] = BT[e, i]
            else:
                for i in range(n):
                    col[i] = 0.0
                j = e - n
                for k in range(n):
                    vk = M[k, j] if e < 2 * n else d[k]
                    if vk != 0.0:
                        for i in range(n):
                            col[i] -= vk * BT[k, i]
        return impl

    @_overload(_pivot, jit_options=dict(_JIT_NO_ALLOC))
    def _pivot_loops(BT, b, col, r):
        def impl(BT, b, col, r):
            n = b.size
            piv = col[r]
            b[r] /= piv
            col[r] = 0.0
            br = b[r]
            for i in range(n):
                b[i] -= col[i] * br
            for k in range(n):
                g = BT[k, r] / piv
                BT[k, r] = g
                if g != 0.0:
                    for i in range(n):          # col[r] = 0: BT[k, r] stays g
                        BT[k, i] -= g * col[i]
        return impl

    @_overload(_candidates, jit_options=dict(_JIT_NO_ALLOC))
    def _candidates_loops(col, pivot_tol, rows):
        def impl(col, pivot_tol, rows):
            scale = 0.0
            for i in range(col.size):
                a = abs(col[i])
                if a > scale:
                    scale = a
            thr = pivot_tol * max(scale, 1e-300)
            k = 0
            for i in range(col.size):
                if col[i] > thr:
                    rows[k] = i
                    k += 1
            return k
        return impl

    @_overload(_lexmin, jit_options=dict(_JIT_NO_ALLOC))
    def _lexmin_loops(rows, k, b, BT, denom, tie_tol, q, cand, vals):
        def impl(rows, k, b, BT, denom, tie_tol, q, cand, vals):
            n = b.size
            res = rows[0]
            if k > 1:
                # column -1: b / denom
                ib = rows[0]
                best = b[ib] / denom[ib]
                vals[0] = best
                for t in range(1, k):
                    c = rows[t]
                    v = b[c] / denom[c]
                    vals[t] = v
                    if v < best:
                        best, ib = v, c
                width = 0.0
                for kk in range(n):
                    width += abs(BT[kk, ib]) * abs(q[kk])
                width /= denom[ib]
                thr = best + tie_tol * max(width, 1e-300)
                m = 0
                for t in range(k):
                    if vals[t] <= thr:
                        cand[m] = rows[t]
                        m += 1
                j = 0
                while m > 1 and j < n:      # ties: the columns of B^-1 in turn
                    ib = cand[0]
                    best = BT[j, ib] / denom[ib]
                    vals[0] = best
                    for t in range(1, m):
                        c = cand[t]
                        v = BT[j, c] / denom[c]
                        vals[t] = v
                        if v < best:
                            best, ib = v, c
                    width = 0.0
                    for kk in range(n):
                        width = max(width, abs(BT[kk, ib]))
                    width /= denom[ib]
                    thr = best + tie_tol * max(width, 1e-300)
                    m2 = 0
                    for t in range(m):
                        if vals[t] <= thr:
                            cand[m2] = cand[t]
                            m2 += 1
                    m = m2
                    j += 1
                res = cand[0]
            return res
        return impl

    @_overload(_refactor, jit_options=dict(_JIT))
    def _refactor_loops(M, d, basis, q, BT, b):
        def impl(M, d, basis, q, BT, b):
            n = q.size
            CB = np.zeros((n, n))
            for kk in range(n):
                v = basis[kk]
                if v < n:
                    CB[kk, v] = 1.0
                elif v < 2 * n:
                    for i in range(n):
                        CB[kk, i] = -M[i, v - n]
                else:
                    for i in range(n):
                        CB[kk, i] = -d[i]
            if n > _LOOP_LU_MAX:
                try:
                    inv = np.linalg.inv(CB)
                except Exception:     # singular
                    return False
                for kk in range(n):
                    for i in range(n):
                        BT[kk, i] = inv[kk, i]
            elif not _lu_inverse(CB, BT):
                return False
            for i in range(n):
                b[i] = 0.0
            for kk in range(n):
                qk = q[kk]
                if qk != 0.0:
                    for i in range(n):
                        b[i] += qk * BT[kk, i]
            return True
        return impl

    @_overload(_lu_inverse, jit_options=dict(_JIT_NO_ALLOC))
    def _lu_inverse_loops(A, X):
        def impl(A, X):
            n = A.shape[0]
            for k in range(n):
                for c in range(n):
                    X[k, c] = 0.0
                X[k, k] = 1.0
            for k in range(n):
                p = k
                amax = abs(A[k, k])
                for i in range(k + 1, n):
                    a = abs(A[i, k])
                    if a > amax:
                        amax, p = a, i
                if not amax > 0.0:      # an exact zero pivot: singular (as LAPACK's getrf)
                    return False
                if p != k:
                    for c in range(n):
                        A[k, c], A[p, c] = A[p, c], A[k, c]
                        X[k, c], X[p, c] = X[p, c], X[k, c]
                piv = A[k, k]
                for i in range(k + 1, n):
                    f = A[i, k] / piv
                    if f != 0.0:
                        for c in range(k + 1, n):
                            A[i, c] -= f * A[k, c]
                        for c in range(n):
                            X[i, c] -= f * X[k, c]
            for k in range(n - 1, -1, -1):
                for j in range(k + 1, n):
                    a = A[k, j]
                    if a != 0.0:
                        for c in range(n):
                            X[k, c] -= a * X[j, c]
                piv = A[k, k]
                for c in range(n):
                    X[k, c] /= piv
            return True
        return impl

    @_overload(_basic_z, jit_options=dict(_JIT))
    def _basic_z_same(basis, b, n, z):
        return _basic_z

    @_overload(default_limit, jit_options=dict(_JIT))
    def _default_limit_same(n):
        return default_limit

    @_overload(_natural, jit_options=dict(_JIT_NO_ALLOC))
    def _natural_loops(M, q, x):
        def impl(M, q, x):
            n = q.size
            nat = 0.0
            scaled = 0.0
            for i in range(n):
                w = 0.0
                s = 0.0
                for k in range(n):
                    xk = x[k]
                    if xk != 0.0:
                        w += M[i, k] * xk
                        s += abs(M[i, k]) * abs(xk)
                w += q[i]
                r = abs(x[i] - max(x[i] - w, 0.0))
                nat = max(nat, r)
                scaled = max(scaled, r / max(max(abs(q[i]), 1.0), s))
            return nat, scaled
        return impl



def _prepare(numba):
    from numba.extending import overload
    _register_loops(overload)


def _warmup(fn):
    fn(np.array([[2.0, 1.0], [1.0, 2.0]]), np.array([-5.0, -6.0]), np.ones(2), 1e-10, 1e-9, 50,
       10, np.empty(2), np.empty(2, dtype=np.int64))


# The compiled code of this pure function, per process: a code cache, not solver state -- it
# holds nothing of any problem or run and changes no result (tests/test_lemke_compiled.py checks
# the compiled and Python paths agree pivot for pivot). One signature: M of any layout (C, or
# Fortran as the Siconos reader makes it; the kernel reads M element by element), the vectors
# contiguous.
KERNEL = _compiled.Kernel(
    "the Lemke pivoting kernel", lemke_kernel,
    "Tuple((int64, int64))(float64[:, :], float64[::1], float64[::1], float64, float64, int64, "
    "int64, float64[::1], int64[::1])", _warmup, prepare=_prepare, owner="lemke")


def _warmup_polish(fn):
    fn(np.array([[2.0, 1.0], [1.0, 2.0]]), np.array([-5.0, -6.0]), np.empty(2))


#: The compiled solve of the polish (a code cache, like :data:`KERNEL`), compiled on the first
#: polish of a compiled solve.
POLISH_KERNEL = _compiled.Kernel(
    "the Lemke polish solve", _lu_polish, "boolean(float64[:, ::1], float64[::1], float64[::1])",
    _warmup_polish, owner="lemke")


def get(kind: str = "auto"):
    """``(kernel, name)``: the compiled kernel for ``"numba"`` (``ImportError`` without
    numba), the Python one for ``"python"``, the compiled one when numba imports for
    ``"auto"`` (:meth:`lcp_basal._compiled.Kernel.get`)."""
    return KERNEL.get(kind)


def compile_stats() -> dict:
    """How the compiled kernel was obtained in this process (:meth:`~lcp_basal._compiled.
    Kernel.stats`): ``seconds``, ``cache``, ``cache_hit``, ``cache_path``, ``numba``; empty
    before the first compiled solve."""
    return KERNEL.stats()
