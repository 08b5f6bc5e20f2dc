"""Input checks and structural tests of problem data (shapes, finiteness, symmetry, convexity).

Every check raises :class:`~lcp_basal.errors.ProblemDataError` (an
:class:`~lcp_basal.errors.LcpBasalError`) with a message that names the offending value, what
is valid and the fix; nothing here lets a NaN, an inf in a matrix or a silently broadcast vector
reach a solver.
"""

from __future__ import annotations

import numbers as _numbers

import numpy as np

from ..errors import ProblemDataError, UnsupportedProblem

__all__ = ["STRUCTURE_RTOL", "SCHUR_MAX_COND", "asymmetry", "lambda_min_sym", "is_symmetric",
           "is_monotone"]

#: Relative tolerance of the structural checks (symmetry, positive semidefiniteness).
STRUCTURE_RTOL = 1e-10
#: Condition number above which an equality block counts as singular for a Schur complement.
SCHUR_MAX_COND = 1e12
#: Problems with at most this many variables plus rows are assembled densely (KKT systems).
SMALL = 64


def numbers(v, name: str, what: str = "an array") -> np.ndarray:
    """``v`` as a float ndarray, refusing what is not real numbers.

    ``None``, strings, complex values, booleans and objects that are not numbers raise
    :class:`ProblemDataError` (numpy alone would read ``"1"`` as 1.0, ``None`` as NaN and drop
    the imaginary part of a complex number).
    """
    if type(v) is np.ndarray and v.dtype == np.float64:
        return v            # already real numbers: nothing to convert or refuse
    if v is None:
        raise ProblemDataError(f"{name} is required: pass {what} of numbers, not None")
    if isinstance(v, (str, bytes)):
        raise ProblemDataError(f"{name} = {v!r} is text; pass {what} of numbers")
    try:
        a = np.asarray(v)
    except (TypeError, ValueError) as exc:
        raise ProblemDataError(f"{name} must be {what} of numbers: {exc}") from None
    kind = a.dtype.kind
    if kind == "O":
        bad = [x for x in a.flat if not isinstance(x, _numbers.Real)
               or isinstance(x, (bool, np.bool_))][:1]
        if bad:
            bad = bad[0]
            raise ProblemDataError(f"{name} must be {what} of numbers, but it holds "
                                   f"{bad!r} ({type(bad).__name__}); replace it by a number")
    elif kind not in "iuf":
        why = {"c": "complex", "b": "boolean", "U": "text", "S": "text"}.get(kind, a.dtype.name)
        raise ProblemDataError(f"{name} must be {what} of real numbers, got {why} values")
    try:
        return a.astype(float, copy=False)
    except (TypeError, ValueError) as exc:
        raise ProblemDataError(f"{name} must be {what} of numbers: {exc}") from None


def matrix(M, name: str, shape=None):
    """``M`` as a finite float ndarray or scipy CSR matrix, with a shape check (a scalar is a
    1x1 matrix)."""
    if type(M) is not np.ndarray and issparse(M):
        import scipy.sparse as sp
        if M.dtype.kind not in "iuf":
            raise ProblemDataError(f"{name} must be a matrix of real numbers, got a sparse "
                                   f"matrix of dtype {M.dtype.name}")
        M = sp.csr_matrix(M, dtype=float)
        data = M.data
    else:
        M = numbers(M, name, "a matrix")
        if M.ndim == 0:
            M = M.reshape(1, 1)
        data = M
    if M.ndim != 2:
        raise ProblemDataError(f"{name} must be a 2-D matrix, got an array of shape {M.shape}")
    if not np.isfinite(data).all():
        bad = int(np.size(data) - np.count_nonzero(np.isfinite(data)))
        raise ProblemDataError(f"{name} has {bad} entries that are NaN or infinite; every "
                               "entry of a matrix must be a finite number")
    if shape is not None and M.shape != tuple(shape):
        raise ProblemDataError(f"{name} has shape {M.shape}, expected {tuple(shape)}")
    if type(M) is np.ndarray and not M.flags.writeable:
        # the compiled kernels (pivots, residual) are typed for writeable arrays: numba types a
        # read-only one differently and would refuse it; nothing writes to M, a copy is safe
        M = M.copy()
    return M


def vector(v, name: str, n: int, fill: float | None = None, finite: bool = True,
           allow_inf: int = 0) -> np.ndarray:
    """``v`` as a float vector of length ``n`` (a scalar is broadcast; a vector of another
    length is refused, never broadcast). ``allow_inf``: +1 allows ``+inf``, -1 ``-inf``
    (bounds); NaN is never allowed."""
    if v is None:
        if fill is None:
            raise ProblemDataError(f"{name} is required")
        return np.full(n, fill)
    a = numbers(v, name, "a vector")
    if a.ndim == 0:
        a = np.full(n, float(a))
    elif a.ndim != 1 and not (a.ndim == 2 and 1 in a.shape):
        raise ProblemDataError(f"{name} must be a vector of length {n}, got an array of shape "
                               f"{a.shape}")
    a = a.reshape(-1)
    if a.size != n:
        raise ProblemDataError(f"{name} has {a.size} entries, expected {n} (pass a scalar to "
                               "fill every entry, or a vector of the right length)")
    if np.isfinite(a).all():
        return a.copy()     # only a vector with NaN or inf needs the checks below
    if np.any(np.isnan(a)):
        raise ProblemDataError(f"{name} has NaN entries (at {np.flatnonzero(np.isnan(a))[:5]}"
                               "); every entry must be a number")
    if finite:
        ok = np.isfinite(a) | ((allow_inf > 0) & np.isposinf(a)) | ((allow_inf < 0)
                                                                     & np.isneginf(a))
        if not np.all(ok):
            raise ProblemDataError(
                f"{name} has infinite entries (at {np.flatnonzero(~ok)[:5]}); "
                + ("only bounds may be infinite" if not allow_inf else
                   f"{name} may be {'+' if allow_inf > 0 else '-'}inf only"))
    return a.copy()


def bounds(lb, ub, n: int, names=("lb", "ub"), what: str = "component") -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds of length ``n``: no NaN, ``lb < +inf``, ``ub > -inf``,
    ``lb <= ub``."""
    lo = vector(lb, names[0], n, finite=False)
    hi = vector(ub, names[1], n, finite=False)
    if np.any(np.isposinf(lo)) or np.any(np.isneginf(hi)):
        raise ProblemDataError(f"{names[0]} = +inf or {names[1]} = -inf leaves no admissible "
                               "value; a lower bound must be < +inf and an upper bound > -inf")
    if np.any(lo > hi):
        i = int(np.argmax(lo > hi))
        raise ProblemDataError(f"{what} {i}: {names[0]} = {lo[i]} > {names[1]} = {hi[i]}; "
                               f"need {names[0]} <= {names[1]}")
    return lo, hi


def box(lb, ub, x0=None, names=("lb", "ub")) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of a box MCP whose size follows from the data: ``n`` is the length of ``x0`` or
    of a bound that is a vector (they must agree), or 1 when all of them are scalars; a
    *scalar* bound (a 0-d value) fills every component, a vector of another length is refused.
    Then as :func:`bounds`."""
    sizes = {}
    for name, v in ((names[0], lb), (names[1], ub), ("x0", x0)):
        if v is None:
            continue
        a = numbers(v, name, "a vector")
        if a.ndim > 0:
            sizes[name] = a.size
    if len(set(sizes.values())) > 1:
        given = ", ".join(f"{k} has {v}" for k, v in sizes.items())
        raise ProblemDataError(f"the sizes disagree: {given} entries; every vector must have "
                               "the problem's n entries (a scalar bound fills every component)")
    n = next(iter(sizes.values()), 1)
    return bounds(lb, ub, n, names=names)


#: Largest ``n`` for which :func:`require_psd` decides convexity by a dense factorisation
#: (cheaper sufficient tests run at any size).
PSD_DENSE_MAX = 2000


def require_psd(P, name: str = "P", rtol: float = STRUCTURE_RTOL) -> bool:
    """Raise :class:`ProblemDataError` if the symmetric ``P`` is not positive semidefinite.

    A cheap sufficient test (nonnegative diagonal and diagonal dominance, linear in the
    non-zeros) decides at any size; otherwise, when ``n <= PSD_DENSE_MAX``, a dense Cholesky
    factorisation of ``P + rtol max(1, max|P|) I`` (the smallest eigenvalue is computed only to
    name it in the message). Above that only the necessary tests run (nonnegative diagonal and
    ``P_ii P_jj >= P_ij^2`` on the stored entries). Returns True when convexity was proved.
    """
    import scipy.sparse as sp
    n = P.shape[0]
    if n == 0:
        return True
    top = max(1.0, float(abs(P).max()))
    diag = np.asarray(P.diagonal(), dtype=float)
    if np.any(diag < -rtol * top):
        i = int(np.argmin(diag))
        raise ProblemDataError(
            f"{name} is not positive semidefinite: {name}[{i}, {i}] = {diag[i]:.6g} < 0, so the "
            "QP is not convex; pass a positive semidefinite matrix (for a nonconvex "
            "complementarity problem pose it as an LCP/MLCP for lemke, enumeration or "
            "casadi_newton)")
    off = abs(P) - sp.diags(np.abs(diag)) if issparse(P) else np.abs(P) - np.diag(np.abs(diag))
    if np.all(diag + rtol * top >= np.asarray(off.sum(axis=1)).reshape(-1)):
        return True                               # diagonally dominant: PSD (Gershgorin)
    if n <= PSD_DENSE_MAX:
        D = dense(P)
        try:        # a Cholesky factorisation of P + rtol max|P| I: a tenth of eigvalsh's cost
            np.linalg.cholesky(0.5 * (D + D.T) + (rtol * top) * np.eye(n))
            return True
        except np.linalg.LinAlgError:
            lam = lambda_min_sym(D)     # only to name the eigenvalue (or accept a borderline P)
        if lam < -rtol:
            raise ProblemDataError(
                f"{name} is not positive semidefinite: its smallest eigenvalue is {lam:.3g} "
                f"(relative to max|{name}|), so the QP is not convex; pass a positive "
                "semidefinite matrix (for a nonconvex complementarity problem pose it as an "
                "LCP/MLCP for lemke, enumeration or casadi_newton)")
        return True
    C = sp.coo_matrix(P)
    if np.any(C.data ** 2 > diag[C.row] * diag[C.col] * (1 + 1e-12) + rtol * top ** 2):
        k = int(np.argmax(C.data ** 2 - diag[C.row] * diag[C.col]))
        i, j = int(C.row[k]), int(C.col[k])
        raise ProblemDataError(
            f"{name} is not positive semidefinite: {name}[{i}, {j}]^2 > {name}[{i}, {i}] "
            f"{name}[{j}, {j}], so the QP is not convex; pass a positive semidefinite matrix")
    return False


def dense(M) -> np.ndarray:
    """A dense ndarray of a dense or sparse matrix."""
    return M.toarray() if hasattr(M, "toarray") else np.asarray(M)


def issparse(M) -> bool:
    import scipy.sparse as sp
    return sp.issparse(M)


def asymmetry(M) -> float:
    """``max|M - M'| / max(1, max|M|)`` (0 for a symmetric matrix).

    Sparse matrices stay sparse (linear in their non-zeros: a time step's QP is checked at the
    cost of its size, not of its square).
    """
    if issparse(M):
        if M.nnz == 0:
            return 0.0
        diff = abs(M - M.T)
        top = float(diff.max()) if diff.nnz else 0.0
        return top / max(1.0, float(abs(M).max()))
    D = np.asarray(M)
    if D.size == 0:
        return 0.0
    return float(np.max(np.abs(D - D.T)) / max(1.0, float(np.max(np.abs(D)))))


def lambda_min_sym(M) -> float:
    """Smallest eigenvalue of ``(M + M')/2`` relative to ``max(1, max|M|)``."""
    D = dense(M)
    if D.size == 0:
        return 0.0
    lam = float(np.linalg.eigvalsh(0.5 * (D + D.T))[0])
    return lam / max(1.0, float(np.max(np.abs(D))))


def is_symmetric(M, rtol: float = STRUCTURE_RTOL) -> bool:
    """True if ``M`` is symmetric up to ``rtol`` (relative to its largest entry)."""
    return asymmetry(M) <= rtol


def is_monotone(M, rtol: float = STRUCTURE_RTOL) -> bool:
    """True if ``M + M'`` is positive semidefinite (``z'Mz >= 0`` for all ``z``) up to ``rtol``."""
    return lambda_min_sym(M) >= -rtol


def require_convex_quadratic(M, what: str) -> None:
    """Raise :class:`UnsupportedProblem` unless ``M`` is symmetric positive semidefinite."""
    asym = asymmetry(M)
    if asym > STRUCTURE_RTOL:
        raise UnsupportedProblem(
            f"this {what} has no QP view: M is not symmetric (max|M - M'|/max|M| = {asym:.3g}); "
            "only a symmetric positive semidefinite M makes it the KKT system of a convex QP. "
            "Solvers that take it directly: lemke, enumeration (small n), casadi_newton")
    lam = lambda_min_sym(M)
    if lam < -STRUCTURE_RTOL:
        raise UnsupportedProblem(
            f"this {what} has no QP view: M is symmetric but indefinite (smallest eigenvalue "
            f"{lam:.3g} relative to max|M|), so the QP would be nonconvex. Solvers that take it "
            "directly: lemke, enumeration (small n), casadi_newton")
