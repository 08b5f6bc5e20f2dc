"""What is benchmarked: (formulation, solver, settings) triples and their accuracy levels.

The pairs are the expected-working pairs of the project's capability table
(:mod:`lcp_basal.capabilities`; an installed third-party plugin is not benchmarked unless it is
added there), plus the ``regularized`` baseline (which takes its own steps with ``solve_ivp``). Settings are named as in qpbenchmark:

``default``
    the solver's own defaults (what a user gets);
``low``, ``mid``, ``high``
    accuracy levels ``1e-3, 1e-6, 1e-9``: the level is the verdict tolerance (the core's scaled
    natural-map residual, :mod:`lcp_basal.verdict`) a step must reach to count as a success, and
    each solver's tolerances are set to it (:data:`LEVEL_OPTIONS`).

``adaptive``
    the solver's defaults with error-controlled adaptive steps (``simulate(..., rtol=...)``,
    :mod:`lcp_basal.stepping`); the tolerance is the spec's ``rtol`` (:func:`adaptive_spec`).

The ``regularized`` baseline has no per-step residual; its accuracy knobs are the grid, the
regularisation and the integrator tolerance, refined together along the sweep
(:data:`REGULARIZED_PATH`). It takes its own steps (``solve_ivp``, BDF) and refuses ``rtol``,
so it has no adaptive path: its path is the comparison for both kinds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["Spec", "LEVELS", "LEVEL_OPTIONS", "REGULARIZED_PATH", "pairs", "level_spec",
           "baseline_spec", "adaptive_spec", "adaptive_pairs"]

#: Accuracy levels (the verdict tolerance a step must meet: lcp_basal.verdict).
LEVELS = {"low": 1e-3, "mid": 1e-6, "high": 1e-9}


def _enumeration(tol):
    # rtol is on the new thickness; the natural-map residual can be much larger (measured: up
    # to 110 rtol, on late steps of the similarity case at rtol = 1e-5), hence the factor
    return {"rtol": max(1e-3 * tol, 4e-15), "tol": tol}


def _lemke(tol):
    return {"tol": tol}


def _casadi(tol):
    return {"tol": tol}


def _osqp(tol):
    return {"eps_abs": tol, "eps_rel": tol, "tol": tol}


def _cvxpy(tol):
    return {"eps": tol, "tol": tol}


def _josephy(tol):
    return {"tol": tol}


def _qpsolvers(tol):
    # the backends' own eps defaults are set to reach the verdict (qpsolvers_._DEFAULT_EPS)
    return {"tol": tol}


#: Solver options that implement an accuracy level ``tol``.
LEVEL_OPTIONS = {"enumeration": _enumeration, "lemke": _lemke, "casadi_newton": _casadi,
                 "osqp": _osqp, "cvxpy": _cvxpy, "josephy": _josephy,
                 "qpsolvers": _qpsolvers}

#: The baseline's joint refinement (epsilon, rtol = atol) along the sweep: the k-th point of a
#: work-precision path (whose k-th grid it shares) uses the k-th entry. The sixth is the
#: baseline's own extra point (:data:`lcp_basal.bench.sweep.BASELINE_EXTRA`), so that the
#: adaptive paths, which go below 1e-4, have a comparison there (series: 1.5e-4 at the fifth
#: point, 3.0e-5 at the sixth, measured).
REGULARIZED_PATH = ((1e-3, 1e-4), (1e-4, 1e-5), (1e-5, 1e-6), (1e-6, 1e-7), (1e-7, 1e-8),
                    (1e-8, 1e-9))


@dataclass(frozen=True)
class Spec:
    """One benchmarked configuration.

    Attributes
    ----------
    formulation, solver : str
        Registered names (``solver`` is ``"solve_ivp"`` for the baseline).
    settings : str
        ``default``, ``low``, ``mid``, ``high`` or a variant name (``cold``, ``no-reuse``,
        ``warm-prev``) for the warm-start study.
    level : float or None
        The accuracy level a step must reach (``None``: the solver's own ``tol``).
    solver_options, formulation_options : dict
        Passed to :func:`lcp_basal.simulate`.
    variant : str
        ``""``, or how the formulation is wrapped: ``cold`` (no hints from the previous step),
        ``warm-prev`` (the previous step's solution as the starting point).
    rtol : float or None
        ``None``: fixed steps ``dt``; else the run takes error-controlled adaptive steps with
        this tolerance (``atol = rtol``, the default of :func:`lcp_basal.simulate`).
    """

    formulation: str
    solver: str
    settings: str = "default"
    level: float | None = None
    solver_options: dict = field(default_factory=dict, hash=False, compare=False)
    formulation_options: dict = field(default_factory=dict, hash=False, compare=False)
    variant: str = ""
    rtol: float | None = None

    @property
    def pair(self) -> str:
        """``formulation/solver``."""
        return f"{self.formulation}/{self.solver}"

    @property
    def label(self) -> str:
        """``formulation/solver [settings]`` (``[adaptive rtol=...]`` for adaptive steps)."""
        if self.adaptive:
            return f"{self.pair} [{self.settings} rtol={self.rtol:g}]"
        return f"{self.pair} [{self.settings}]"

    @property
    def adaptive(self) -> bool:
        """True for a run with error-controlled adaptive steps."""
        return self.rtol is not None

    @property
    def baseline(self) -> bool:
        """True for the ``regularized`` baseline."""
        return self.formulation == "regularized"


def pairs(probe: bool = True) -> tuple[list, list]:
    """``(working, refused)``: the capability table's expected pairs, and the other installed
    class-fitting pairs with the reason they are not benchmarked (the table's known gap, or
    the probe's refusal), without the baseline."""
    from lcp_basal import capabilities, registry
    working = capabilities.expected_pairs()
    gaps = capabilities.known_gaps()
    refused = [(f, s, why) for (f, s), why in gaps.items() if s is not None]
    listed = set(working) | set(gaps)
    for f, s, verdict in registry.working_pairs(probe=probe):
        if s is None or (f, s) in listed:
            continue
        refused.append((f, s, verdict if verdict != "ok" else
                        "not in the capability table (lcp_basal.capabilities)"))
    return working, refused


def level_spec(formulation: str, solver: str, settings: str) -> Spec:
    """The spec of a pair at an accuracy level (or ``default``)."""
    if settings == "default":
        return Spec(formulation, solver, "default")
    tol = LEVELS[settings]
    return Spec(formulation, solver, settings, tol, LEVEL_OPTIONS[solver](tol), {})


def baseline_spec(k: int) -> Spec:
    """The ``regularized`` baseline at point ``k`` of its refinement path."""
    eps, tol = REGULARIZED_PATH[min(k, len(REGULARIZED_PATH) - 1)]
    return Spec("regularized", "solve_ivp", f"eps={eps:g}, rtol={tol:g}", None, {},
                {"epsilon": eps, "rtol": tol, "atol": tol})


def adaptive_spec(formulation: str, solver: str, rtol: float) -> Spec:
    """The spec of a pair at default solver settings with adaptive steps of tolerance ``rtol``."""
    return Spec(formulation, solver, "adaptive", None, {}, {}, "", float(rtol))


def adaptive_pairs(pair_list) -> list:
    """The pairs of ``pair_list`` whose formulation takes adaptive steps (it poses its steps to
    a solver and does not refuse ``rtol``: every ``moving_grid``, ``moving_grid_linear`` and
    ``fixed_grid`` pair; not ``regularized``)."""
    from lcp_basal import registry
    out = []
    for f, s in pair_list:
        if s is None:
            continue
        cls = registry.load(registry.FORMULATION_GROUP, f)
        if getattr(cls, "poses", ()) and not getattr(cls, "adaptive_unsupported", ""):
            out.append((f, s))
    return out
