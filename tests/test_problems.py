"""Problem classes and the exactness of their conversions, on random small instances.

The reference solver here is the enumeration of complementary bases (exact), so that a
conversion is checked against the mathematics and not against the solver being converted for.
"""

import numpy as np
import pytest
import scipy.sparse as sp

from lcp_basal.errors import UnsupportedProblem
from lcp_basal.problems import (LCP, MCP, MLCP, QP, LinearMCP, ParametricMCP, ReducedLCP,
                                lcp_view, mcp_view, qp_view)
from lcp_basal.solvers.enumeration import Enumeration

EXACT = Enumeration()
SEEDS = range(8)


def _psd(rng, n, rank=None):
    B = rng.standard_normal((rank or n, n))
    return B.T @ B + (0 if rank else 0.1) * np.eye(n)


def _planted_q(rng, M):
    """``q`` making ``LCP(M, q)`` solvable: ``q = w0 - M z0`` with complementary ``z0, w0``."""
    n = M.shape[0]
    mask = rng.random(n) < 0.5
    z0 = np.where(mask, rng.random(n), 0.0)
    w0 = np.where(mask, 0.0, rng.random(n))
    return w0 - M @ z0


def _solve(problem):
    sol = EXACT.solve(problem)
    assert sol.status.ok, sol.message
    return sol.z


@pytest.mark.parametrize("seed", SEEDS)
def test_psd_lcp_solution_is_the_qp_optimum(seed):
    rng = np.random.default_rng(seed)
    n = 5
    M = _psd(rng, n, rank=3 if seed % 2 else None)      # also singular PSD
    lcp = LCP(M, _planted_q(rng, M))
    z = _solve(lcp)
    qp = lcp.as_qp()
    w = lcp.w(z)
    # the LCP solution with the multiplier y = -w satisfies the QP's KKT conditions exactly
    assert qp.residuals(z, -w).natural < 1e-12
    # and (convexity) no feasible point is better
    trial = np.maximum(z + 0.3 * rng.standard_normal((200, n)), 0.0)
    assert all(qp.objective(t) >= qp.objective(z) - 1e-12 for t in trial)
    # the QP's own KKT system, solved exactly, gives back an LCP solution
    x, y = qp.split_kkt(_solve(qp.as_mlcp()))
    assert lcp.residuals(x).natural < 1e-10
    assert abs(qp.objective(x) - qp.objective(z)) < 1e-10
    # and the round trip QP -> LCP is the identity
    back = qp.as_lcp()
    assert np.array_equal(np.asarray(back.M.toarray() if sp.issparse(back.M) else back.M), M)


@pytest.mark.parametrize("seed", SEEDS)
def test_schur_complement_solution_solves_the_mlcp(seed):
    rng = np.random.default_rng(100 + seed)
    nf, nc = 3, 4
    M = rng.standard_normal((nf + nc, nf + nc)) + 3 * np.eye(nf + nc)
    mlcp = MLCP(M, rng.standard_normal(nf + nc), n_free=nf)
    red = mlcp.as_lcp("schur")
    assert isinstance(red, ReducedLCP) and red.n == nc and red.parent is mlcp
    A, B, C, D, a, b = mlcp.blocks()
    assert np.allclose(red.M, B - D @ np.linalg.solve(A, C))
    v = _solve(red)
    assert mlcp.residuals(red.lift(v)).natural < 1e-11
    # the MLCP solved directly has the same v when the reduced LCP is a P-matrix one
    if np.all(np.linalg.eigvals(red.M + red.M.T) > 0):
        assert np.allclose(_solve(mlcp)[nf:], v, atol=1e-10)


@pytest.mark.parametrize("seed", SEEDS)
def test_split_reduction_of_an_mlcp_and_of_a_box_mcp(seed):
    rng = np.random.default_rng(200 + seed)
    n = 4
    M = _psd(rng, n) + 0.5 * (lambda K: K - K.T)(rng.standard_normal((n, n)))   # monotone
    q = rng.standard_normal(n)
    mlcp = MLCP(M, q, n_free=2)
    red = mlcp.as_lcp("split")
    assert red.n == 2 * 2 + 2
    assert mlcp.residuals(red.lift(_solve(red))).natural < 1e-10
    lb = np.array([-1.0, 0.0, -np.inf, -np.inf])
    ub = np.array([1.0, np.inf, 0.5, np.inf])
    box = LinearMCP(M, q, lb, ub)
    rbox = box.as_lcp()
    assert rbox.n == 1 + 1 + 1 + 2 + 1                # boxed gets an extra r; free splits
    assert box.residuals(rbox.lift(_solve(rbox))).natural < 1e-10
    assert box.residuals(_solve(box)).natural < 1e-12


@pytest.mark.parametrize("seed", SEEDS)
def test_qp_kkt_mlcp_is_exact(seed):
    rng = np.random.default_rng(300 + seed)
    n, m = 4, 5
    qp = QP(_psd(rng, n), rng.standard_normal(n), rng.standard_normal((m, n)),
            l=[-1.0, -np.inf, 0.2, -0.5, -np.inf], u=[1.0, 0.5, 0.2, np.inf, np.inf])
    kkt = qp.as_mlcp()
    assert kkt.n_free == n + 1 and kkt.n_comp == 2 + 1 + 1   # eq row; lo rows 0, 3; hi 0, 1
    x, y = qp.split_kkt(_solve(kkt))
    assert qp.residuals(x, y).natural < 1e-11
    Ax = qp.A @ x
    assert np.all(Ax >= qp.l - 1e-12) and np.all(Ax <= qp.u + 1e-12)
    assert np.allclose(qp.P @ x + qp.q + qp.A.T @ y, 0.0, atol=1e-11)
    assert np.allclose(qp.split_kkt(qp.kkt_vector(x, y))[1], y)
    # without the dual, the core estimates one from the active rows
    assert qp.residuals(x).natural < 1e-9
    # the Schur route (P positive definite): dual LCP in the multipliers
    view = lcp_view(qp)
    zx, info = view.lift(_solve(view.problem))
    assert info["reduction"] == "schur" and qp.residuals(zx, info["y"]).natural < 1e-10


def test_views_and_one_residual_implementation():
    M, q = np.array([[2.0, 1.0], [1.0, 2.0]]), np.array([-5.0, -6.0])
    lcp = LCP(M, q)
    z = np.array([4 / 3, 7 / 3])
    assert lcp.residuals(z) == lcp.as_mcp().residuals(z) == MCP(lambda v: M @ v + q, [0, 0],
                                                              [np.inf, np.inf]).residuals(z)
    assert mcp_view(lcp).problem is lcp.as_mcp()
    assert isinstance(qp_view(lcp).problem, QP)
    assert lcp.as_mlcp().n_free == 0
    pm = ParametricMCP(lambda v, p: p[0] * v - p[1], 0.0, np.inf, p=[2.0, 1.0])
    assert pm.n == 1 and pm.residuals([0.5]).natural == 0.0
    sparse = LCP(sp.csr_matrix(M), q)
    assert sparse.residuals(z).natural < 1e-15


def test_conversion_refusals_name_the_alternatives():
    with pytest.raises(UnsupportedProblem, match="not symmetric.*lemke, enumeration"):
        LCP([[1.0, 2.0], [0.0, 1.0]], [1.0, 1.0]).as_qp()
    with pytest.raises(UnsupportedProblem, match="indefinite"):
        LCP([[1.0, 2.0], [2.0, 1.0]], [1.0, 1.0]).as_qp()
    singular = MLCP([[1.0, 1.0, 0.0], [1.0, 1.0, 1.0], [0.0, 1.0, 1.0]], [0.0, 0.0, 1.0],
                    n_free=2)
    with pytest.raises(UnsupportedProblem, match="equality block A .2x2. of this MLCP is "
                                                 "singular.*method='split'"):
        singular.as_lcp("schur")
    assert lcp_view(singular).problem.method == "split"
    with pytest.raises(UnsupportedProblem, match="exactly x >= 0"):
        QP(np.eye(2), [1.0, 1.0], np.ones((1, 2)), l=[0.0], u=[1.0]).as_lcp()


def test_constructors_check_their_data():
    with pytest.raises(ValueError, match="must be square"):
        LCP(np.ones((2, 3)), [1.0, 1.0])
    with pytest.raises(ValueError, match="q has 3 entries, expected 2"):
        LCP(np.eye(2), [1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="n_free = 5 must be an integer in"):
        MLCP(np.eye(2), [1.0, 1.0], n_free=5)
    with pytest.raises(ValueError, match="P must be symmetric"):
        QP([[1.0, 1.0], [0.0, 1.0]], [0.0, 0.0])
    with pytest.raises(ValueError, match=r"row 0: l = 1.0 > u = 0.0"):
        QP(np.eye(1), [0.0], [[1.0]], l=[1.0], u=[0.0])
    with pytest.raises(ValueError, match="A has 3 columns, expected n = 2"):
        QP(np.eye(2), [0.0, 0.0], np.ones((1, 3)))


# --------------------------------------------------------------------------------------------
# small problems are assembled densely: the same numbers as the sparse assembly

def _random_qp(rng, n=5, m=4, sparse=True):
    G = rng.standard_normal((n, n))
    P = G @ G.T
    P[:, 0] = P[0, :] = 0.0  # singular P
    A = rng.standard_normal((m, n))
    l = np.array([-1.0, -np.inf, 0.5, 0.2])[:m]
    u = np.array([1.0, 2.0, np.inf, 0.2])[:m]
    if sparse:
        P, A = sp.csr_matrix(P), sp.csr_matrix(A)
    return QP(P, rng.standard_normal(n), A, l, u)


def test_small_kkt_polish_and_box_reduction_match_the_sparse_assembly(monkeypatch):
    import lcp_basal.problems.checks as problems
    rng = np.random.default_rng(3)
    qp = _random_qp(rng)
    mcp = LinearMCP(sp.csr_matrix(qp.P + sp.identity(5)), rng.standard_normal(5),
                    [0.0, -np.inf, -1.0, 2.0, -np.inf], [np.inf, 1.0, 1.0, 2.0, np.inf])
    x, y = rng.standard_normal(5), rng.standard_normal(4)
    dense = (qp.as_mlcp(), qp.polish(x, y), mcp.as_lcp())
    monkeypatch.setattr(problems, "SMALL", 0)
    qp2 = _random_qp(np.random.default_rng(3))
    sparse = (qp2.as_mlcp(), qp2.polish(x, y), mcp.as_lcp())
    assert isinstance(dense[0].M, np.ndarray) and sp.issparse(sparse[0].M)
    np.testing.assert_allclose(dense[0].M, sparse[0].M.toarray(), rtol=0, atol=0)
    np.testing.assert_array_equal(dense[0].q, sparse[0].q)
    for a, b in zip(dense[1], sparse[1]):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(dense[2].M, sparse[2].M.toarray(), rtol=0, atol=1e-15)
    np.testing.assert_allclose(dense[2].q, sparse[2].q, rtol=0, atol=1e-15)
    s = rng.random(dense[2].q.size)
    np.testing.assert_allclose(dense[2].lift(s), sparse[2].lift(s), rtol=0, atol=1e-15)


@pytest.mark.parametrize("sparse", [False, True])
@pytest.mark.parametrize("small", [64, 0])
def test_qp_residuals_are_its_kkt_mlcp_residuals(sparse, small, monkeypatch):
    """QP.residuals computes the KKT-MLCP's residuals (by products above the small-problem
    size); the assembled MLCP agrees."""
    import lcp_basal.problems.checks as problems
    monkeypatch.setattr(problems, "SMALL", small)
    rng = np.random.default_rng(11)
    for _ in range(5):
        qp = _random_qp(rng, sparse=sparse)
        for x, y in ((rng.standard_normal(5), rng.standard_normal(4)),
                     (np.zeros(5), np.zeros(4)), (rng.standard_normal(5), None)):
            got = qp.residuals(x, y)
            yy = qp.estimate_dual(x) if y is None else y
            ref = qp.as_mlcp().residuals(qp.kkt_vector(x, yy))
            for k in ("natural", "feasibility", "complementarity", "equations", "scaled"):
                assert getattr(got, k) == pytest.approx(getattr(ref, k), rel=1e-12, abs=1e-14)


def test_the_mcp_view_of_an_lcp_equals_the_checked_constructor():
    """LCP.as_mcp() builds its LinearMCP from the LCP's already-checked data without checking
    it again; it must be the same problem the constructor builds."""
    from lcp_basal.problems import LCP, LinearMCP
    M, q = np.array([[2.0, 1.0], [0.5, 3.0]]), np.array([-1.0, 2.0])
    a = LCP(M, q, x0=[0.5, 0.0]).as_mcp()
    b = LinearMCP(M, q, 0.0, np.inf, x0=[0.5, 0.0])
    assert set(vars(a)) == set(vars(b))
    for k in ("M", "q", "lb", "ub", "x0"):
        assert np.array_equal(getattr(a, k), getattr(b, k)) and \
            getattr(a, k).dtype == getattr(b, k).dtype
    z = np.array([0.5, 0.0])
    assert np.array_equal(a.F(z), b.F(z))
    assert a.residuals(z).scaled == b.residuals(z).scaled
