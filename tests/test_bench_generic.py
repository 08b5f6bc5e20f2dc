"""The generic-solver section of the benchmark (lcp_basal.bench.generic): instances, the
independent residual, and the summary's shifted geometric means. No timing assertions."""

import math

import numpy as np
import pytest

from lcp_basal.bench import generic


def test_murty_instance_is_murtys_example():
    M, q = generic.murty(4)
    assert np.array_equal(M, [[1, 2, 2, 2], [0, 1, 2, 2], [0, 0, 1, 2], [0, 0, 0, 1]])
    assert np.array_equal(q, [-30.0, -28.0, -24.0, -16.0])
    import lcp_basal
    for n in (4, 6, 8):
        sol = lcp_basal.solve_lcp(*generic.murty(n), solver="lemke")
        assert generic.residual(*generic.murty(n), sol.z) < 1e-12
        assert sol.iterations >= 2 ** (n - 1)  # exponential, as the example is built to be


def test_random_psd_instance_is_psd_and_solvable():
    M, q = generic.random_psd(40)
    assert np.allclose(M, M.T) and np.linalg.eigvalsh(M).min() > -1e-10
    import lcp_basal
    sol = lcp_basal.solve_lcp(M, q, solver="lemke")
    assert generic.residual(M, q, sol.z) < 1e-9


def test_residual_is_independent_of_the_solver():
    M, q = np.eye(2), np.array([-1.0, 2.0])
    assert generic.residual(M, q, np.array([1.0, 0.0])) == 0.0
    assert generic.residual(M, q, np.array([0.5, 0.0])) == pytest.approx(0.25)
    assert generic.residual(M, q, np.array([np.nan, 0.0])) == math.inf


def test_summary_counts_failures_at_the_time_limit():
    rows = [{"instance": "a", "solver": "lemke", "success": True, "time_units": 10.0},
            {"instance": "b", "solver": "lemke", "success": True, "time_units": 30.0},
            {"instance": "a", "solver": "x", "success": True, "time_units": 20.0},
            {"instance": "b", "solver": "x", "success": False, "time_units": 1.0}]
    s = {r["solver"]: r for r in generic.summary(rows)}
    assert s["lemke"]["success_rate"] == 1.0 and s["x"]["success_rate"] == 0.5
    # shifted geometric mean, shift 10: sqrt((10+10)(30+10)) - 10
    assert s["lemke"]["sgm_units"] == pytest.approx(math.sqrt(20 * 40) - 10)
    assert s["x"]["sgm_units"] == pytest.approx(math.sqrt(30 * (generic.FAIL_UNITS + 10)) - 10)
    # on the one instance both solve: 20 against 10 units
    assert s["x"]["common_with_lemke"] == 1 and s["x"]["ratio_to_lemke"] == pytest.approx(2.0)


def test_a_quick_run_on_two_tiny_instances(monkeypatch):
    monkeypatch.setattr(generic, "instances",
                        lambda quick: [("murty_4", *generic.murty(4)),
                                       ("psd_6", *generic.random_psd(6))])
    rows, summ = generic.run(quick=True)
    lemke = [r for r in rows if r["solver"] == "lemke"]
    assert len(lemke) == 2 and all(r["success"] for r in lemke)
    assert all(r["time_units"] > 0 for r in rows)
    # osqp is only asked about the symmetric PSD instance
    assert {r["instance"] for r in rows if r["solver"] == "osqp"} == {"psd_6"}


def test_siconos_summary_compares_with_lemke_on_the_siconos_instances_only():
    rows = [{"instance": "lcp_a", "solver": "lemke", "success": True, "time_units": 10.0,
             "time_s": 2e-6},
            {"instance": "lcp_b", "solver": "lemke", "success": True, "time_units": 30.0,
             "time_s": 4e-6},
            {"instance": "murty_8", "solver": "lemke", "success": True, "time_units": 1e4,
             "time_s": 1.0},
            {"instance": "lcp_a", "solver": "peer", "success": True, "time_units": 20.0,
             "time_s": 3e-6},
            {"instance": "lcp_b", "solver": "peer", "success": False, "time_units": 1.0,
             "time_s": 1e-6},
            {"instance": "random_P_50", "solver": "peer", "success": True, "time_units": 1.0,
             "time_s": 1e-6}]
    s = {r["solver"]: r for r in generic.siconos_summary(rows)}
    assert s["lemke"]["tried"] == 2 and s["lemke"]["solved"] == 2      # murty_8 left out
    assert s["lemke"]["sgm_units"] == pytest.approx(math.sqrt(20 * 40) - 10)
    assert s["peer"]["tried"] == 2 and s["peer"]["solved"] == 1
    # common: lcp_a only, 20 against 10 units, 3 us against 2 us
    assert s["peer"]["common_with_lemke"] == 1
    assert s["peer"]["ratio_to_lemke"] == pytest.approx(2.0)
    assert s["peer"]["median_us"] == pytest.approx(3.0)
    assert s["peer"]["lemke_median_us"] == pytest.approx(2.0)
    assert generic.siconos_summary([r for r in rows if r["solver"] == "peer"]) == []


def test_every_solver_gets_the_same_c_ordered_arrays(monkeypatch):
    seen = []

    def spy_solvers():
        def solve(M, q):
            seen.append((M.flags.c_contiguous, q.flags.c_contiguous))
            return np.zeros(q.size)
        return [("spy", lambda M: True, solve)]

    monkeypatch.setattr(generic, "solvers", spy_solvers)
    monkeypatch.setattr(generic, "instances",
                        lambda quick: [("f", np.asfortranarray(np.eye(3)), np.ones(3))])
    rows, _ = generic.run(quick=True, repeats=2)
    # one first call (2 x 2) before the clock, then two timed calls on C-ordered copies
    assert seen == [(True, True)] * 3 and len(rows) == 1 and rows[0]["success"]
