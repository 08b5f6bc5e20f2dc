"""The one-pass residual of dense linear problems (lcp_basal.problems._linear_kernel) gives the
numbers of the general definition (residuals.box_residuals with the linear verdict scales), on
the compiled and the Python path, at random states of every kind of row."""

import numpy as np
import pytest

from lcp_basal.problems import LCP, MLCP, LinearMCP
from lcp_basal.problems._linear_kernel import KERNEL, linear_residuals
from lcp_basal.problems.residuals import box_residuals, linear_scales

FIELDS = ("natural", "feasibility", "complementarity", "equations", "scaled")
# "python" is numpy's form of the definition: checked here against the reference too, since
# it is what runs without numba
KINDS = ["python"] + (["numba"] if KERNEL.get("auto")[1] == "numba" else [])


def _reference(M, q, z, lb, ub):
    Fz = M @ z + q
    s = linear_scales(M, q, z)
    return box_residuals(z, Fz, lb, ub, s, s)


def _state(seed, n):
    """A box MCP with lower-bounded, upper-bounded, boxed and free rows, and a candidate ``z``
    that is partly feasible, partly not, with magnitudes over six decades."""
    rng = np.random.default_rng(seed)
    M = rng.standard_normal((n, n)) * 10.0 ** rng.uniform(-3, 3, (n, 1))
    if seed % 2:
        M = np.asfortranarray(M)                 # the Siconos reader's layout
    q = rng.standard_normal(n) * 10.0 ** rng.uniform(-3, 3, n)
    kind = rng.integers(0, 4, n)
    lb = np.where(kind == 0, 0.0, np.where(kind == 2, -1.0, -np.inf))
    ub = np.where(kind == 1, 2.0, np.where(kind == 2, 1.0, np.inf))
    z = rng.standard_normal(n) * 10.0 ** rng.uniform(-2, 2, n)
    return M, q, z, lb, ub


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("seed", range(12))
def test_equals_the_general_definition_at_random_states(kind, seed):
    n = (1, 2, 3, 7, 20, 60)[seed % 6]
    M, q, z, lb, ub = _state(seed, n)
    got = linear_residuals(M, q, z, lb, ub, kernel=kind)
    ref = _reference(M, q, z, lb, ub)
    # the only difference is the order of the sums in M z (BLAS there, j = 0..n-1 here): a few
    # ulps of the row's terms, |M||z| + |q|, in each F_i
    size = float(np.max(np.abs(M) @ np.abs(z) + np.abs(q)))
    Fz = M @ z + q
    for f in FIELDS:
        a, b = getattr(got, f), getattr(ref, f)
        scale = {"scaled": 1.0, "complementarity": size * float(np.max(np.abs(z)) + 3.0)}.get(
            f, size)
        assert abs(a - b) <= 1e-13 * scale, (f, a, b)
    assert got.feasibility == ref.feasibility           # no sum involved: exact
    assert np.isfinite(Fz).all()


@pytest.mark.parametrize("kind", KINDS)
def test_a_solution_has_zero_residual_and_non_finite_answers_are_inf(kind):
    M = np.array([[2.0, 1.0], [1.0, 2.0]])
    q = np.array([-5.0, -6.0])
    z = np.linalg.solve(M, -q)          # (4/3, 7/3): both rows interior, F = 0
    lb, ub = np.zeros(2), np.full(2, np.inf)
    r = linear_residuals(M, q, z, lb, ub, kernel=kind)
    assert r.scaled <= 4 * np.finfo(float).eps and r.feasibility == 0.0
    for bad in (np.array([np.nan, 1.0]), np.array([1.0, np.inf])):
        r = linear_residuals(M, q, bad, lb, ub, kernel=kind)
        assert all(getattr(r, f) == np.inf for f in FIELDS)
    huge = np.array([1e308, 1e308])     # finite z whose F overflows
    r = linear_residuals(M, q, huge, lb, ub, kernel=kind)
    assert all(getattr(r, f) == np.inf for f in FIELDS)


def test_the_problems_use_it_and_subclasses_with_other_scales_do_not():
    M, q, z, lb, ub = _state(3, 5)
    mcp = LinearMCP(M, q, lb, ub)
    ref = _reference(mcp.M, mcp.q, z, mcp.lb, mcp.ub)
    assert mcp.residuals(z).scaled == pytest.approx(ref.scaled, rel=1e-12, abs=1e-15)
    lcp = LCP(M, q)
    ref = _reference(lcp.M, lcp.q, z, np.zeros(5), np.full(5, np.inf))
    assert lcp.residuals(z).scaled == pytest.approx(ref.scaled, rel=1e-12, abs=1e-15)
    mlcp = MLCP(M, q, 2)
    m = mlcp.as_mcp()
    assert mlcp.residuals(z).scaled == pytest.approx(
        _reference(m.M, m.q, z, m.lb, m.ub).scaled, rel=1e-12, abs=1e-15)

    class Absolute(LinearMCP):          # a plugin's own scales must be honoured
        def verdict_scales(self, z, Fz):
            return 1.0, 1.0

    a = Absolute(M, q, lb, ub)
    Fz = a.M @ z + a.q
    assert a.residuals(z).scaled == box_residuals(z, Fz, a.lb, a.ub, 1.0, 1.0).scaled


def test_the_kernel_compiles_where_numba_is_installed():
    # a compile failure falls back to numpy silently but for a warning: catch it here
    pytest.importorskip("numba", reason="numba not installed: the numpy path is the verdict's")
    fn, name = KERNEL.get("numba")
    assert name == "numba"
    assert fn(np.eye(1), np.array([-1.0]), np.array([1.0]), np.zeros(0), np.zeros(0)) == (
        0.0, 0.0, 0.0, 0.0, 0.0)
