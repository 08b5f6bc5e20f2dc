"""Work-precision benchmark of every (formulation, solver, settings) triple (issue 6).

``lcp-basal bench [--quick] [--out DIR]`` runs :func:`run`. The modules, one idea each:

=================  ===============================================================
``floor``          the cost floor: one LAPACK ``gtsv`` solve of the same size
``cases``          scenes with known answers and how a run's error is measured
``references``     analytic references, else converged high-resolution runs
``pairs``          the benchmarked triples, accuracy levels, the baseline's knobs
``instrument``     formulation wrappers: step timing, time budget, warm-start variants
``runner``         one measured run
``sweep``          work-precision paths, accuracy levels, cost repeats, warm starts
``profiles``       qpbenchmark-style success rates, shifted geometric means, profiles
``scaling``        per-step cost versus N from 50 to 1e5, fitted slopes
``breakdown``      where a step's time goes
``tables``         the tables and the targets; ``report`` the Markdown report
``plots``          the figures; ``suite`` runs everything and writes the files
=================  ===============================================================

Costs are multiples of the floor measured in the same process; timing on a shared machine is
noisy, so the tables give medians and ratios, not absolute times.
"""

from .suite import run

__all__ = ["run"]
