"""The project's own capability table: which built-in (formulation, solver) pairs are expected to
work, and which are known gaps.

The table is written down, not discovered: the test suite and the benchmark take their pairs
from here, so a pair that starts refusing fails a test instead of dropping out silently, and an
installed third-party plugin does not join the project's own suite (``lcp-basal list`` still
probes every installed pair, third-party ones included, and shows a pair as working only when its
probe step passes the core's verdict).

``None`` as the solver means "no solver": a formulation that integrates its own steps.
"""

from __future__ import annotations

__all__ = ["WORKS", "PAIRS", "expected_pairs", "known_gaps"]

#: The marker of a pair that is expected to work on every built-in scene.
WORKS = "works"

#: ``(formulation, solver) -> WORKS`` or the reason the pair is a known gap (tests mark those
#: as strict xfails, so a gap that closes is noticed).
PAIRS: dict[tuple[str, str | None], str] = {
    ("moving_grid", "enumeration"): WORKS,
    ("moving_grid", "casadi_newton"): WORKS,
    ("moving_grid", "josephy"): WORKS,
    ("moving_grid_linear", "enumeration"): WORKS,
    ("moving_grid_linear", "lemke"): WORKS,
    ("moving_grid_linear", "casadi_newton"): WORKS,
    ("moving_grid_linear", "osqp"): WORKS,
    ("moving_grid_linear", "cvxpy"): WORKS,
    ("moving_grid_linear", "qpsolvers"): WORKS,
    ("fixed_grid", "osqp"): WORKS,
    ("fixed_grid", "cvxpy"): WORKS,
    ("fixed_grid", "qpsolvers"): WORKS,
    ("fixed_grid", "casadi_newton"): WORKS,
    ("fixed_grid", "lemke"): (
        "lemke ray-terminates by pivot round-off on the floor-bound steps of "
        "parez-fragile-start (KKT LCPs of ~100-170 variables, t = 0.03-0.05 s at 32 cells, "
        "dt = 0.01 s): a false 'no solution' that the core's verdict rejects; pivot_tol and "
        "refactor_every only move the failure, and its solves cost 0.6-1.2 s each"),
    ("regularized", None): WORKS,
}


def expected_pairs(include_solverless: bool = False) -> list[tuple[str, str | None]]:
    """The pairs marked :data:`WORKS` (solver-less formulations only when asked)."""
    return [p for p, v in PAIRS.items() if v == WORKS and (include_solverless or p[1] is not None)]


def known_gaps() -> dict[tuple[str, str | None], str]:
    """The pairs that are known not to work, with the reason."""
    return {p: v for p, v in PAIRS.items() if v != WORKS}
