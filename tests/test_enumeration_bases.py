"""The level-batched basis enumeration (lcp_basal.solvers._bases) returns the basis a plain
one-by-one search returns, on random box MCPs, and decides singular bases only after the
regular ones."""

import itertools

import numpy as np
import pytest

from lcp_basal.problems import LCP, LinearMCP
from lcp_basal.solvers.base import Status
from lcp_basal.solvers.enumeration import Enumeration


def _one_by_one(M, q, lb, ub, tol=1e-10):
    """An independent reference: bases in the documented order (fewest interior first,
    combinations then products), each solved by numpy; the first that satisfies the bounds and
    the signs (to ``tol`` relative) -- regular systems only."""
    n = q.size
    lo, hi = np.isfinite(lb), np.isfinite(ub)
    states = [(0,) if not (lo[i] or hi[i]) else ((-1, 0) if not hi[i] else (1, 0) if not lo[i]
                                                 else (-1, 1, 0)) for i in range(n)]
    optional = [i for i in range(n) if len(states[i]) > 1]
    always = [i for i in range(n) if states[i] == (0,)]
    index = 0
    for k in range(len(optional) + 1):
        for inner in itertools.combinations(optional, k):
            I = sorted(always + list(inner))
            B = [i for i in range(n) if i not in I]
            for choice in itertools.product(*[[s for s in states[i] if s] for i in B]):
                index += 1
                z = np.zeros(n)
                z[B] = [lb[i] if c < 0 else ub[i] for i, c in zip(B, choice)]
                if I:
                    z[I] = np.linalg.solve(M[np.ix_(I, I)], -(q[I] + M[np.ix_(I, B)] @ z[B]))
                w = M @ z + q
                s = np.maximum(np.maximum(1.0, np.abs(q)), np.abs(M) @ np.abs(z))
                if np.any(z < lb - tol * (1 + abs(z))) or np.any(z > ub + tol * (1 + abs(z))):
                    continue
                if all((w[i] >= -tol * s[i]) if c < 0 else (w[i] <= tol * s[i])
                       for i, c in zip(B, choice)):
                    return z, index
    return None, index


@pytest.mark.parametrize("seed", range(16))
def test_the_first_accepted_basis_is_the_one_by_one_search_s(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 7))
    M = rng.standard_normal((n, n)) + (seed % 3) * np.eye(n)    # not always a P-matrix
    q = rng.standard_normal(n) * 3
    kind = rng.integers(0, 4, n)
    lb = np.where(kind == 0, 0.0, np.where(kind == 2, -1.0, -np.inf))
    ub = np.where(kind == 1, 0.5, np.where(kind == 2, 1.0, np.inf))
    lb[kind == 3], ub[kind == 3] = 0.0, np.inf
    ref, index = _one_by_one(M, q, lb, ub)
    sol = Enumeration().solve(LinearMCP(M, q, lb, ub))
    if ref is None:
        assert sol.status is not Status.SOLVED or sol.info["singular_bases"] > 0
        return
    assert sol.status is Status.SOLVED, sol.message
    assert sol.info["bases_tried"] == index
    np.testing.assert_allclose(sol.z, ref, rtol=1e-10, atol=1e-12)


def test_regular_bases_are_tried_before_singular_ones():
    # row 0 of M is zero: every basis with z0 interior is singular. At level 1 the
    # basis {z0 interior} comes first and has solutions (any z0 >= 1, found by the LP); the
    # regular basis {z1 interior} after it solves too (z = (0, 1)) and is the one returned
    M = np.array([[0.0, 0.0], [1.0, 1.0]])
    q = np.array([0.0, -1.0])
    sol = Enumeration().solve(LCP(M, q))
    assert sol.status is Status.SOLVED
    assert sol.info["interior"] == [1] and sol.info["bases_tried"] == 3
    assert sol.info["singular_bases"] == 1
    np.testing.assert_allclose(sol.z, [0.0, 1.0])
    # without a regular solution the singular bases are decided by linear feasibility
    sol = Enumeration().solve(LCP(np.array([[0.0, 0.0], [1.0, 0.0]]), np.array([0.0, -1.0])))
    assert sol.status is Status.SOLVED and sol.z[0] >= 1.0 - 1e-9
    sol = Enumeration().solve(LCP(np.zeros((2, 2)), np.array([0.0, -1.0])))
    assert sol.status is Status.NO_SOLUTION and sol.info["singular_bases"] > 0
