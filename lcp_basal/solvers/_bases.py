r"""Complementary bases of a small linear box MCP, solved a level at a time with batched LAPACK.

The ``enumeration`` solver's method for linear problems (described in
:mod:`lcp_basal.solvers.enumeration`): every component is at its lower bound, at its upper bound
or interior (``F_i = 0``), bases are tried with the fewest interior components first, in the
order of :func:`itertools.combinations` and :func:`itertools.product`, and the first accepted
basis is the answer. Here all the bases with ``k`` interior components (a *level*) are posed and
solved together -- one stacked equilibration, one batched singular-value test, one batched
``solve`` -- instead of one LAPACK call chain per basis, and the regular bases are tried before
the singular ones (see :func:`enumerate_bases`): a 9-variable LCP with 282 singular bases among
its 512 (``lcp_enum_fails``) took 0.48-0.58 s one by one, each singular basis a linear program.

Per basis, with interior set ``I``, bound set ``B`` and ``z_B`` at the chosen bounds:
``M_II z_I = -(q_I + M_IB z_B)``, equilibrated by its row maxima ``r`` and then column maxima
``c`` (``A = M_II / r / c``); the basis is *singular* when a row or column is zero or the
2-norm reciprocal condition ``s_min/s_max`` of ``A`` is below ``singular_rcond``, and is then
decided by a linear feasibility problem (``feasible``, HiGHS), in order, as before. It is
accepted when ``z`` is within ``feas_tol (1 + |z|)`` of its bounds and each bound component's
``w = M z + q`` has the sign of its bound within ``feas_tol`` times the row's size
(``max(1, |q_i|, (|M||z|)_i)``, the verdict's row scale).
"""

from __future__ import annotations

import itertools

import numpy as np

__all__ = ["enumerate_bases"]


def _levels(states, n):
    """Per number of interior components ``k``: the bases of that level, in the one-by-one
    order, as ``(I, choice)`` arrays (``I``: (B, k) interior indices; ``choice``: (B, n) with
    -1/+1 at the bound components and 0 at the interior ones)."""
    optional = [i for i in range(n) if 0 in states[i] and len(states[i]) > 1]
    always = [i for i in range(n) if states[i] == (0,)]
    for k in range(len(optional) + 1):
        Is, choices = [], []
        for inner in itertools.combinations(optional, k):
            I = sorted(always + list(inner))
            inside = set(I)
            Bset = [i for i in range(n) if i not in inside]
            bound_choices = [tuple(s for s in states[i] if s != 0) for i in Bset]
            for choice in itertools.product(*bound_choices):
                c = np.zeros(n, dtype=np.int8)
                c[Bset] = choice
                Is.append(I)
                choices.append(c)
        yield (np.array(Is, dtype=np.intp).reshape(len(Is), len(always) + k),
               np.array(choices, dtype=np.int8).reshape(len(choices), n))


def _accepted(M, q, lb, ub, z, choice, feas_tol):
    """Which rows of ``z`` (B, n) pass the bound and sign checks (module docstring)."""
    tz = feas_tol * (1.0 + np.abs(z))
    ok = ~np.any((z < lb - tz) | (z > ub + tz), axis=1)
    w = z @ M.T + q
    scale = np.maximum(np.maximum(1.0, np.abs(q)), np.abs(z) @ np.abs(M).T)
    tw = feas_tol * scale
    ok &= ~np.any(((choice < 0) & (w < -tw)) | ((choice > 0) & (w > tw)), axis=1)
    return ok


def _solve_level(M, q, lb, ub, I, choice, singular_rcond):
    """``(z, singular)`` of every basis of a level: ``z`` (B, n) with the interior components
    solved where the basis is regular, ``singular`` (B,) the bases that are not."""
    nb, k = I.shape
    # the bound components at their bounds, the interior ones 0 for now
    z = np.where(choice < 0, lb, np.where(choice > 0, ub, 0.0))
    sing = np.zeros(nb, dtype=bool)
    if k:
        A = M[I[:, :, None], I[:, None, :]]                       # (B, k, k)
        rhs = -(q[I] + np.einsum("bkn,bn->bk", M[I], z))          # M_IB z_B (z_I = 0 here)
        r = np.abs(A).max(axis=2)
        r1 = np.where(r > 0, r, 1.0)
        c = np.abs(A / r1[:, :, None]).max(axis=1)
        c1 = np.where(c > 0, c, 1.0)
        As = A / r1[:, :, None] / c1[:, None, :]
        s = np.linalg.svd(As, compute_uv=False)
        with np.errstate(divide="ignore", invalid="ignore"):
            rc = s[:, -1] / s[:, 0]
        sing = np.any(r == 0, axis=1) | np.any(c == 0, axis=1) | ~(rc >= singular_rcond)
        good = ~sing
        if good.any():
            y = np.linalg.solve(As[good], (rhs[good] / r1[good])[:, :, None])[:, :, 0]
            z[np.flatnonzero(good)[:, None], I[good]] = y / c1[good]
    return z, sing


def enumerate_bases(M, q, lb, ub, states, feas_tol, singular_rcond, feasible):
    """The first accepted basis: ``(z, index, singular, interior)``, or ``(None, tried,
    singular, None)`` when no basis is accepted (``index``: its place in the enumeration order,
    1-based; ``singular``: the singular bases met before it, or in all).

    Regular bases are tried first, level by level, in the enumeration order; only when none is
    accepted are the singular ones decided, by ``feasible`` (a linear program each), in the same
    order. The search is complete either way; the regular-first order spares a linear program
    per singular basis when a regular basis solves the problem (``lcp_enum_fails``: 282 of its
    512 bases are singular).

    Parameters
    ----------
    M : (n, n) ndarray; q, lb, ub : (n,) ndarray
        The box MCP ``lb <= z <= ub ⊥ M z + q``.
    states : list of tuples
        Per component, the states it may take (-1 at lb, +1 at ub, 0 interior), as the solver
        sets them up (a fixed component is always at its bound, a free one always interior).
    feas_tol, singular_rcond : float
        The solver's settings (module docstring).
    feasible : callable
        ``feasible(M, q, lb, ub, I, Bset, choice, zB) -> z_I or None`` for a singular basis.
    """
    n = q.size
    offset = 0
    deferred = []           # (offset of the level, I, choice, z, singular) of every level
    for I, choice in _levels(states, n):
        z, sing = _solve_level(M, q, lb, ub, I, choice, singular_rcond)
        ok = np.zeros(sing.size, dtype=bool)
        if (~sing).any():
            ok[~sing] = _accepted(M, q, lb, ub, z[~sing], choice[~sing], feas_tol)
        singular_before = sum(int(d[4].sum()) for d in deferred)
        if ok.any():
            b = int(np.argmax(ok))
            return (np.clip(z[b], lb, ub), offset + b + 1,
                    singular_before + int(sing[:b].sum()), I[b].tolist())
        deferred.append((offset, I, choice, z, sing))
        offset += sing.size
    singular = sum(int(d[4].sum()) for d in deferred)
    for off, I, choice, z, sing in deferred:
        for b in np.flatnonzero(sing):
            Ib, Bset = I[b], np.flatnonzero(choice[b] != 0)
            zI = feasible(M, q, lb, ub, Ib, Bset, choice[b, Bset].astype(int), z[b, Bset])
            if zI is None:
                continue
            zb = z[b].copy()
            zb[Ib] = zI
            if _accepted(M, q, lb, ub, zb[None, :], choice[b][None, :], feas_tol)[0]:
                return np.clip(zb, lb, ub), off + b + 1, singular, Ib.tolist()
    return None, offset, singular, None
