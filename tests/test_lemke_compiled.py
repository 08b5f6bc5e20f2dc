"""lemke's compiled pivoting (numba) against its Python path, the pivot limit, and robustness.

The two paths run one kernel body (:mod:`lcp_basal.solvers._lemke_kernel`); here they must
make the same pivots and give the same answer to round-off. No timing is asserted.
"""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lcp_basal.api import solve_lcp
from lcp_basal.errors import ConvergenceError, SettingError, SolverUnavailable
from lcp_basal.problems import LCP
from lcp_basal.solvers import _lemke_kernel as K
from lcp_basal.solvers.base import Status
from lcp_basal.solvers.lemke import Lemke, default_pivot_limit

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
LCP_FILES = sorted((DATA / "lcp").glob("*.dat")) if DATA.is_dir() else []
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason=f"Siconos data folder {DATA} is absent")

#: What lemke solves with default settings (tests/test_solvers_generic.py: every file but these)
NOT_SOLVED = {"lcp_CPS_3": "bimatrix game, ray termination",
              "lcp_Pang_isolated_sol_perturbed": "infeasible"}


@pytest.fixture(scope="module")
def compiled():
    """The compiled kernel, built (or loaded from numba's cache) once for the module."""
    pytest.importorskip("numba", reason="numba is not installed: only the Python path exists")
    fn, name = K.get("numba")
    assert name == "numba"
    return fn


def murty(n):
    """Murty's example (Siconos lcp_exp_murty2 for n = 6): Lemke makes 2^n pivots."""
    M = np.triu(2.0 * np.ones((n, n)), 1) + np.eye(n)
    q = -np.array([2.0 ** (n + 1) - 2.0 ** i for i in range(1, n + 1)])
    return M, q


def p_matrix(n, seed):
    """M + M' positive definite (so M is a P-matrix), not symmetric."""
    rng = np.random.default_rng(seed)
    A, S = rng.standard_normal((n, n)), rng.standard_normal((n, n))
    return A @ A.T / n + (S - S.T) / np.sqrt(n) + 0.1 * np.eye(n), rng.standard_normal(n)


def psd(n, seed):
    """Symmetric PSD of rank n/2, q from a complementary pair (so a solution exists)."""
    rng = np.random.default_rng(seed)
    B = rng.standard_normal((n, n // 2))
    M = B @ B.T / n
    z = np.where(rng.random(n) < 0.5, rng.random(n), 0.0)
    w = np.where(z == 0, rng.random(n), 0.0)
    return M, w - M @ z


INSTANCES = ([pytest.param(*p_matrix(n, s), id=f"P-matrix-n{n}-seed{s}")
              for n, s in ((3, 0), (8, 1), (20, 2), (40, 3))]
             + [pytest.param(*psd(n, s), id=f"PSD-n{n}-seed{s}")
                for n, s in ((6, 0), (16, 1), (30, 2), (60, 3))]
             + [pytest.param(*murty(10), id="murty-n10")])


def _agree(M, q, **settings):
    a = Lemke(kernel="numba", **settings).solve(LCP(M, q))
    b = Lemke(kernel="python", **settings).solve(LCP(M, q))
    assert (a.info["kernel"], b.info["kernel"]) == ("numba", "python")
    assert a.status is b.status, (a.message, b.message)
    assert a.iterations == b.iterations
    scale = max(1.0, float(np.abs(b.z).max()))
    np.testing.assert_allclose(a.z, b.z, rtol=0, atol=1e-9 * scale)
    return a, b


@pytest.mark.parametrize("M, q", INSTANCES)
def test_compiled_and_python_paths_agree(compiled, M, q):
    a, b = _agree(M, q)
    assert a.status is Status.SOLVED and a.residuals.scaled <= 1e-12


def test_paths_agree_with_other_settings(compiled):
    M, q = p_matrix(30, 7)
    for settings in ({"refactor_every": 3}, {"covering": tuple(np.linspace(1.0, 2.0, 30))},
                     {"tie_tol": 1e-6, "pivot_tol": 1e-8}, {"max_iter": 5}):
        a, _ = _agree(M, q, **settings)
        assert a.status is (Status.MAX_ITERATIONS if "max_iter" in settings else Status.SOLVED)


def test_paths_agree_on_a_ray_and_on_a_sparse_fortran_matrix(compiled):
    # M = [[0, 1], [-1, 0]] is PSD; q = (-1, -1) is infeasible: a certified secondary ray
    a, _ = _agree(np.array([[0.0, 1.0], [-1.0, 0.0]]), np.array([-1.0, -1.0]))
    assert a.status is Status.NO_SOLUTION and "copositive-plus" in a.message
    M, q = p_matrix(12, 4)
    M[np.abs(M) < 0.5] = 0.0
    M += 2.0 * np.eye(12)                                       # still a P-matrix
    a, _ = _agree(np.asfortranarray(M), q)
    assert a.status is Status.SOLVED


def test_default_pivot_limit_scales_with_the_problem():
    assert Lemke().max_iter is None
    assert [default_pivot_limit(n) for n in (1, 2, 3, 10)] == [2, 5, 13, 5121]
    for n in range(1, 17):        # never below Murty's 2^n; in exact arithmetic enough
        assert default_pivot_limit(n) == n * 2 ** (n - 1) + 1 >= 2 ** n
    assert default_pivot_limit(17) == default_pivot_limit(500) == 10**6
    assert Lemke().pivot_limit(16) == 16 * 2**15 + 1
    assert Lemke(max_iter=7).pivot_limit(16) == 7
    with pytest.raises(SettingError, match=r"Lemke.max_iter = 0 must be a positive integer"):
        Lemke(max_iter=0)


@pytest.mark.parametrize("n", [14, 16])
def test_murty_is_solved_with_default_settings(n):
    M, q = murty(n)
    sol = solve_lcp(M, q)
    assert sol.status is Status.SOLVED and sol.iterations == 2**n
    assert np.array_equal(sol.z, np.r_[np.zeros(n - 1), 2.0**n])


def test_the_pivot_limit_says_how_many_pivots_were_made():
    M, q = murty(10)
    sol = solve_lcp(M, q, max_iter=100)
    assert sol.status is Status.MAX_ITERATIONS and sol.iterations == 100
    assert "100 pivots made without reaching a solution (max_iter = 100)" in sol.message
    with pytest.raises(ConvergenceError, match=r"100 pivots made without reaching a solution"):
        solve_lcp(M, q, max_iter=100, throw=True)


def test_the_default_pivot_limit_is_named_when_reached(monkeypatch):
    # no instance reaches min(n 2^(n-1) + 1, 10^6) in exact arithmetic: lower it (the Python
    # path reads the module's function)
    monkeypatch.setattr(K, "default_limit", lambda n: 50)
    sol = Lemke(kernel="python").solve(LCP(*murty(10)))
    assert sol.status is Status.MAX_ITERATIONS and sol.iterations == 50
    assert ("50 pivots made without reaching a solution (the default limit "
            "min(n 2^(n-1) + 1, 10^6) = 50 for n = 10); pass a larger max_iter") in sol.message


def test_kernel_setting_and_missing_numba(monkeypatch):
    with pytest.raises(SettingError, match=r"Lemke.kernel = 'gpu'; choose 'auto'"):
        Lemke(kernel="gpu")
    M, q = p_matrix(5, 0)
    assert Lemke(kernel="python").solve(LCP(M, q)).info["kernel"] == "python"
    from lcp_basal import _compiled
    monkeypatch.setattr(_compiled, "_MODULE", [None])      # as if numba were not installed
    monkeypatch.setattr(K.KERNEL, "_compiled", None)
    sol = Lemke().solve(LCP(M, q))
    assert sol.status is Status.SOLVED and sol.info["kernel"] == "python"
    with pytest.raises(SolverUnavailable, match=r"pip install numba"):
        Lemke(kernel="numba").solve(LCP(M, q))


def test_compile_stats_are_reported(compiled):
    stats = K.compile_stats()
    assert stats["seconds"] > 0 and stats["numba"]
    assert isinstance(stats["cache_hit"], bool)


def test_numba_is_imported_by_the_first_solve_not_by_import():
    # importing the library, posing a problem and configuring a solver never pay numba's
    # import (~0.3 s); the first judged solve does (the compiled linear residual of the verdict,
    # lcp_basal.problems._linear_kernel), whatever the solver's kernel
    code = ("import sys, lcp_basal, lcp_basal.api\n"
            "from lcp_basal.solvers.lemke import Lemke\n"
            "Lemke(); p = lcp_basal.problems.LCP([[1.0]], [-1.0])\n"
            "print('numba' in sys.modules)\n"
            "Lemke(kernel='python').solve(p)\n"
            "print('numba' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["False", str(K.numba_available())], out.stdout + out.stderr


@needs_data
@pytest.mark.parametrize("path", LCP_FILES, ids=lambda p: p.stem)
def test_siconos_instances(path):
    from lcp_basal.siconos import read_siconos
    p = read_siconos(path)
    sol = Lemke().solve(p)                        # default settings, the problem as read
    if K.numba_available():                       # (without numba: the Python path only)
        a, _ = _agree(np.asarray(p.M, dtype=float), p.q)
        assert sol.iterations == a.iterations
    if path.stem in NOT_SOLVED:
        assert sol.status is not Status.SOLVED, NOT_SOLVED[path.stem]
    else:
        assert sol.status is Status.SOLVED, sol.message
        assert sol.residuals.scaled <= sol.tol


def test_the_compiled_refactorisation_inverts_the_basis_and_flags_a_singular_one(compiled):
    """The loop LU of the compiled refactorisation (n <= _LOOP_LU_MAX) against LAPACK through
    numpy, on random bases; an exactly singular basis (two equal z columns) is refused."""
    import numba
    K.get("numba")              # the loop forms are registered with the first compile

    @numba.njit
    def refactor(M, d, basis, q, BT, b):
        return K._refactor(M, d, basis, q, BT, b)

    rng = np.random.default_rng(7)
    for n in (1, 3, 12, K._LOOP_LU_MAX, K._LOOP_LU_MAX + 5):
        M, q, d = rng.standard_normal((n, n)), rng.standard_normal(n), rng.random(n) + 0.5
        basis = rng.permutation(2 * n + 1)[:n].astype(np.int64)
        BT, b = np.empty((n, n)), np.empty(n)
        assert refactor(M, d, basis, q, BT, b)
        CT = np.concatenate((np.eye(n), -M.T, -d.reshape(1, n)))
        inv = np.linalg.inv(CT[basis])
        assert np.allclose(BT, inv, rtol=0, atol=1e-9 * np.abs(inv).max()), n
        assert np.allclose(b, q @ inv, rtol=0, atol=1e-9 * np.abs(q @ inv).max() + 1e-12)
    M = np.ones((4, 4))                        # z_0 and z_1 have the same column
    basis = np.array([4, 5, 2, 3], dtype=np.int64)
    assert not refactor(M, np.ones(4), basis, np.ones(4), np.empty((4, 4)), np.empty(4))


def test_the_compiled_polish_solve_matches_lapack_and_refuses_a_singular_block(compiled):
    """The polish of a compiled solve (K._lu_polish, a loop LU plus one refinement step)
    against LAPACK through numpy; an exactly singular block leaves the answer unpolished."""
    fn, name = K.POLISH_KERNEL.get("numba")
    assert name == "numba"
    rng = np.random.default_rng(11)
    for m in (1, 2, 7, 60, 150):
        A = rng.standard_normal((m, m)) + 0.1 * np.eye(m)
        qa = rng.standard_normal(m)
        za = np.empty(m)
        assert fn(A, qa, za)
        ref = np.linalg.solve(A, -qa)
        cond = np.linalg.cond(A)
        assert np.allclose(za, ref, rtol=0, atol=1e-13 * cond * max(1.0, np.abs(ref).max()))
    S = np.ones((3, 3))
    assert not fn(S, np.ones(3), np.empty(3))
    # through polish: an LCP whose basic solution is polished gives the same answer both ways
    M, q = np.diag([1e-8, 1.0, 1e6]), np.array([-1.0, -2.0, -3.0])
    z, basis = np.array([1e8, 2.0, 3e-6]) * (1 + 1e-9), np.array([3, 4, 5])
    a = K.polish(M, q, z, basis, "numba")
    b = K.polish(M, q, z, basis, "python")
    assert np.allclose(a, b, rtol=1e-15, atol=0) and np.allclose(M @ a + q, 0, atol=1e-9)
