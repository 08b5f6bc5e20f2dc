"""Solver state lives in per-run sessions: identical runs are bit-identical in any order, and
no solver module keeps mutable state at module level (issue 11, item 6)."""

import ast
import pathlib

import numpy as np
import pytest

import lcp_basal
from lcp_basal import capabilities

SOLVERS_DIR = pathlib.Path(lcp_basal.__file__).parent / "solvers"


def _run(f, s):
    return lcp_basal.simulate("columbia-decelerating", f, s, t_end=0.1, dt=0.01, cells=32,
                              save_times=[], progress=False)


@pytest.mark.parametrize("pair", capabilities.expected_pairs(),
                         ids=[f"{f}/{s}" for f, s in capabilities.expected_pairs()])
def test_identical_runs_are_bit_identical_whatever_ran_before(pair):
    f, s = pair
    first = _run(f, s)
    # other pairs in between must not change the answer (a module-global cache did: 1.4e-8 in h
    # for fixed_grid/osqp after another osqp run with the same sparsity pattern)
    for other in (("moving_grid_linear", "osqp"), ("fixed_grid", "osqp"),
                  ("moving_grid", "casadi_newton")):
        if other != pair:
            _run(*other)
    second = _run(f, s)
    for name in ("h", "surface_velocity", "discharge", "basal_shear_rate", "e", "d"):
        np.testing.assert_array_equal(getattr(first, name), getattr(second, name), err_msg=name)
    assert list(first.mode) == list(second.mode)


def _module_level_mutables(path):
    """Names bound at module level to a mutable container (dict, list, set, OrderedDict, ...)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    bad = []
    for node in tree.body:
        targets, value = [], None
        if isinstance(node, ast.Assign):
            targets, value = node.targets, node.value
        elif isinstance(node, ast.AnnAssign) and node.value is not None:
            targets, value = [node.target], node.value
        mutable = isinstance(value, (ast.Dict, ast.List, ast.Set, ast.DictComp, ast.ListComp,
                                     ast.SetComp))
        if isinstance(value, ast.Call):
            fn = value.func
            name = fn.attr if isinstance(fn, ast.Attribute) else getattr(fn, "id", "")
            mutable = name in {"dict", "list", "set", "OrderedDict", "defaultdict", "deque"}
        if mutable:
            bad += [t.id for t in targets if isinstance(t, ast.Name) and t.id != "__all__"]
        # caches on functions are state too
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            for dec in getattr(node, "decorator_list", []):
                src = ast.unparse(dec)
                if "lru_cache" in src or src.endswith("cache"):
                    bad.append(f"@{src} {node.name}")
    return bad


#: Process-wide caches of compiled code allowed at module level (not solver state: they hold
#: nothing of a problem or a run). None today: compiled kernels are lcp_basal._compiled.Kernel
#: instances, whose compiled and Python paths agree (tests/test_lemke_compiled.py,
#: tests/test_residual_kernel.py).
CODE_CACHES: dict = {}


def test_no_module_global_mutable_state_in_solvers():
    found = {p.name: [n for n in _module_level_mutables(p) if n not in CODE_CACHES.get(p.name, ())]
             for p in sorted(SOLVERS_DIR.glob("*.py"))}
    # read-only lookup tables are MappingProxyType (or tuples); anything mutable is state
    assert all(not v for v in found.values()), found


def test_a_session_keeps_workspaces_and_a_fresh_solve_keeps_nothing():
    from lcp_basal.problems import LCP
    from lcp_basal import registry
    osqp = registry.solver("osqp")
    M = np.array([[4.0, 1.0], [1.0, 3.0]])
    a = osqp.solve(LCP(M, [-1.0, 2.0]))
    b = osqp.solve(LCP(M, [1.0, -2.0]))
    assert a.info["workspace"] == b.info["workspace"] == "setup"   # nothing shared
    session = osqp.prepare()
    osqp.solve(LCP(M, [-1.0, 2.0]), session=session)
    c = osqp.solve(LCP(M, [1.0, -2.0]), session=session)
    assert c.info["workspace"] == "update vectors" and session.solves == 2
