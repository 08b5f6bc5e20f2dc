"""The thin lane of solve_lcp (lcp_basal._thin_lane) is invisible in results: against the
general path (the same Lemke settings passed as an instance, which the lane never takes) it
gives bit-identical z and the same status, message, residuals, iterations and info, on the
Siconos set and on seeded random instances (solvable, degenerate, ray-terminating, infeasible,
trivial, polished); bad input gets the general path's errors. No timing assertions."""

from pathlib import Path

import numpy as np
import pytest

import lcp_basal
from lcp_basal import _thin_lane, api, registry
from lcp_basal.errors import ConvergenceError, ProblemDataError
from lcp_basal.problems import LCP
from lcp_basal.solvers import _lemke_kernel as K
from lcp_basal.solvers.base import Status
from lcp_basal.solvers.lemke import Lemke

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
LCP_FILES = sorted((DATA / "lcp").glob("*.dat")) if DATA.is_dir() else []
needs_data = pytest.mark.skipif(not LCP_FILES, reason=f"Siconos data folder {DATA / 'lcp'} "
                                "is absent: the lane is compared on random instances only")


@pytest.fixture(scope="module", autouse=True)
def lane():
    pytest.importorskip("numba", reason="numba is not installed: the lane never runs (the "
                        "general path is tested everywhere else)")
    lane, kind = _thin_lane.LANE.get()
    assert kind == "numba"
    return lane


def general(M, q, **settings):
    """The general path: a Solver instance is never taken by the lane."""
    return lcp_basal.solve_lcp(M, q, solver=Lemke(**settings))


def assert_same(a, b):
    assert np.array_equal(a.z, b.z) and a.z.dtype == b.z.dtype      # bit for bit (no NaN)
    assert a.status is b.status
    assert a.message == b.message
    assert a.residuals == b.residuals                                # all five, exactly
    assert a.iterations == b.iterations
    assert a.info == b.info and list(a.info) == list(b.info)
    assert a.tol == b.tol


def exit_code(M, q):
    fn, _ = K.get("numba")
    return int(fn(M, q, np.empty(0), 1e-10, 1e-9, 0, 0, np.empty(q.size),
                  np.empty(q.size, dtype=np.int64))[0])


def thin(M, q):
    sol = _thin_lane.solve(M, q)
    assert sol is not None, "the lane stepped aside"
    return sol


@needs_data
@pytest.mark.parametrize("path", LCP_FILES, ids=lambda p: p.stem)
def test_siconos_instances_give_the_general_paths_results(path):
    from lcp_basal.bench.generic import instances
    M, q = next((M, q) for name, M, q in instances(quick=True) if name == path.stem)
    a, b = thin(M, q), general(M, q)
    assert_same(a, b)
    assert_same(lcp_basal.solve_lcp(M, q), b)
    if path.stem in ("lcp_CPS_3", "lcp_Pang_isolated_sol_perturbed"):
        assert a.status is not Status.SOLVED
    else:
        assert a.status is Status.SOLVED and a.residuals.scaled <= a.tol


def random_instances():
    """Seeded instances of every kind the lane meets: (kind, M, q)."""
    rng = np.random.default_rng(20261215)
    out = []
    for n in (1, 2, 3, 5, 8, 13, 21, 34):
        for rep in range(3):
            A, S = rng.standard_normal((n, n)), rng.standard_normal((n, n))
            P = A @ A.T / n + (S - S.T) / np.sqrt(n) + 0.1 * np.eye(n)
            out.append(("P-matrix", P, rng.standard_normal(n)))
            B = rng.standard_normal((n, max(n // 2, 1)))
            psd = B @ B.T / n
            z = np.where(rng.random(n) < 0.5, rng.random(n), 0.0)
            w = np.where(z == 0, rng.random(n), 0.0)
            out.append(("PSD solvable", psd, w - psd @ z))
            # infeasible: M z + q >= 0 has no z >= 0 (a negated PSD row sum): ray, certified
            out.append(("PSD infeasible", np.zeros((n, n)), -np.abs(rng.standard_normal(n))
                        - 0.1))
            out.append(("negative (ray, not certifiable)", -np.abs(A) - np.eye(n),
                        -np.abs(rng.standard_normal(n)) - 0.1))
            # degenerate: integer data, repeated entries, zeros in q (ties in the ratio test)
            D = rng.integers(-1, 3, size=(n, n)).astype(float) + 2.0 * np.eye(n)
            qd = rng.choice([-2.0, -1.0, 0.0, 0.0, 1.0], size=n)
            out.append(("degenerate", D, qd))
            out.append(("trivial q >= 0", P, np.abs(rng.standard_normal(n))))
            # badly scaled rows: a basic solution away from round-off, polished
            s = 10.0 ** rng.uniform(-6, 6, size=n)
            out.append(("scaled P-matrix", s[:, None] * P, s * rng.standard_normal(n)))
    for n in (2, 6, 10):
        M = np.triu(2.0 * np.ones((n, n)), 1) + np.eye(n)
        out.append(("Murty", M, -np.array([2.0 ** (n + 1) - 2.0 ** i for i in range(1, n + 1)])))
    return out


RANDOM = random_instances()


def test_random_instances_give_the_general_paths_results():
    statuses, codes = set(), set()
    for kind, M, q in RANDOM:
        for layout in (np.ascontiguousarray, np.asfortranarray):
            Ml = layout(M)
            a, b = thin(Ml, q), general(Ml, q)
            assert_same(a, b)
            statuses.add(a.status)
            codes.add(exit_code(Ml, q))
    # the instances reach every way out of the lane (else this test would prove less)
    assert {Status.SOLVED, Status.NO_SOLUTION, Status.FAILED} <= statuses
    assert {K.SOLVED, K.POLISH, K.TRIVIAL, K.RAY} <= codes, codes


def test_a_rejected_claim_reads_as_on_the_general_path(monkeypatch):
    """The verdict's rule, not the solver's: with a tolerance no answer meets, a clean exit of
    the kernel is rejected, with the general path's message and info["claimed"]."""
    lane = _thin_lane.LANE.get()[0]
    strict = Lemke(tol=1e-300)
    monkeypatch.setattr(_thin_lane.LANE, "_compiled", lane._replace(lemke=strict, tol=1e-300))
    M, q = np.array([[2.0, 1.0], [1.0, 2.0]]), np.array([-5.0, -6.0])
    a = thin(M, q)
    b = lcp_basal.solve_lcp(M, q, solver=strict)
    assert a.status is Status.REJECTED and a.info["claimed"] == "solved"
    assert_same(a, b)


def test_solve_lcp_takes_the_lane_only_for_the_defaults(monkeypatch):
    calls = []
    real = _thin_lane.solve

    def spy(M, q, solver="lemke"):
        sol = real(M, q, solver)
        calls.append(sol is not None)
        return sol

    monkeypatch.setattr(api._thin_lane, "solve", spy)
    M, q = np.array([[2.0, 1.0], [1.0, 2.0]]), np.array([-5.0, -6.0])
    lcp_basal.solve_lcp(M, q)
    lcp_basal.solve_lcp(M, q, solver="lemke")
    assert calls == [True, True]
    for kwargs in (dict(tie_tol=1e-8), dict(x0=[0.0, 0.0]), dict(warm_start=[1.0, 1.0]),
                   dict(solver=Lemke), dict(solver="enumeration")):
        sol = lcp_basal.solve_lcp(M, q, **kwargs)
        assert sol.status is Status.SOLVED
    lcp_basal.solve_lcp(M.tolist(), q)              # not an ndarray
    assert calls == [True, True]


def test_throw_raises_the_general_paths_error():
    M, q = np.zeros((2, 2)), np.array([-1.0, -1.0])
    with pytest.raises(ConvergenceError) as thin_err:
        lcp_basal.solve_lcp(M, q, throw=True)
    with pytest.raises(ConvergenceError) as gen_err:
        lcp_basal.solve(LCP(M, q), "lemke", throw=True, tie_tol=1e-9)
    assert str(thin_err.value) == str(gen_err.value)
    assert "did not solve the LCP: the problem has no solution" in str(thin_err.value)


BAD = [
    ("NaN in M", np.array([[np.nan, 0.0], [0.0, 1.0]]), np.array([-1.0, 1.0]),
     r"M has 1 entries that are NaN or infinite"),
    ("inf in q", np.eye(2), np.array([-np.inf, 1.0]), r"q has infinite entries"),
    ("NaN in q", np.eye(2), np.array([np.nan, 1.0]), r"q has NaN entries"),
    ("not square", np.ones((2, 3)), np.array([-1.0, 1.0]), r"M must be square"),
    ("q too short", np.eye(3), np.array([-1.0, 1.0]), r"q has 2 entries, expected 3"),
    ("empty", np.zeros((0, 0)), np.zeros(0), r"no variables \(n = 0\)"),
    ("complex", np.eye(2, dtype=complex), np.array([-1.0, 1.0]), r"complex values"),
]


@pytest.mark.parametrize("what, M, q, match", BAD, ids=[b[0] for b in BAD])
def test_bad_input_gets_the_general_paths_message(what, M, q, match):
    assert _thin_lane.solve(M, q) is None                      # the lane steps aside
    with pytest.raises(ProblemDataError, match=match) as thin_err:
        lcp_basal.solve_lcp(M, q)
    with pytest.raises(ProblemDataError) as gen_err:
        general(M, q)
    assert str(thin_err.value) == str(gen_err.value)


def test_input_the_lane_does_not_take_is_solved_the_general_way():
    M, q = np.array([[2.0, 1.0], [1.0, 2.0]]), np.array([-5.0, -6.0])
    ro = M.copy()
    ro.flags.writeable = False
    strided = np.array([-5.0, 0.0, -6.0])[::2]
    for Mx, qx in ((M.astype(np.int64), q), (M, q.reshape(2, 1)), (M, strided), (ro, q),
                   (M.astype(np.float32), q)):
        assert _thin_lane.solve(Mx, qx) is None
        assert_same(lcp_basal.solve_lcp(Mx, qx), general(Mx, qx))


def test_the_lane_steps_aside_for_another_class_named_lemke(monkeypatch):
    class Other(Lemke):
        name = "lemke"

    real = registry.load
    monkeypatch.setattr(_thin_lane, "_load",
                        lambda group, spec: Other if spec == "lemke" else real(group, spec))
    assert _thin_lane.solve(np.eye(2), np.array([-1.0, 1.0])) is None


def test_without_numba_solve_lcp_takes_the_general_path(monkeypatch):
    monkeypatch.setattr(_thin_lane.LANE, "get", lambda kind="auto": (None, "python"))
    M, q = np.array([[2.0, 1.0], [1.0, 2.0]]), np.array([-5.0, -6.0])
    assert _thin_lane.solve(M, q) is None
    sol = lcp_basal.solve_lcp(M, q)
    assert sol.status is Status.SOLVED and sol.setup_time > 0.0     # the general path's timer


def test_compile_stats_are_reported():
    s = _thin_lane.compile_stats()
    assert s["numba"] and s["seconds"] > 0 and isinstance(s["cache_hit"], bool)


def test_the_cache_key_follows_the_kernels_sources(tmp_path):
    """numba checks only the lane's own file for changes; the fingerprint of the two kernels'
    sources is in the closure, so an edited kernel gives another key (no stale copy)."""
    from lcp_basal.problems import _linear_kernel
    a = _thin_lane._fingerprint(K, _linear_kernel)
    fake = tmp_path / "k.py"
    fake.write_text(Path(K.__file__).read_text() + "\n# edited\n")

    class Edited:
        __file__ = str(fake)

    assert a is not None and _thin_lane._fingerprint(Edited, _linear_kernel) != a
    lane = _thin_lane.LANE.get()[0]
    assert a in [c.cell_contents for c in lane.fn.py_func.__closure__]
