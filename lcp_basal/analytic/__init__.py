"""Reference solutions of Capart (2023): the verification ladder of DESIGN.md section 2.

* :mod:`~lcp_basal.analytic.stationary` -- the stationary family (4.1)-(4.2) and the loci
  ``h_e``, ``h_c``;
* :mod:`~lcp_basal.analytic.series` -- constant-thickness transients (5.1)-(5.6) (with the
  2/5 erratum of (5.3));
* :mod:`~lcp_basal.analytic.similarity` -- brittle start from rest (5.16)-(5.18) (with the
  erratum of (5.18));
* :mod:`~lcp_basal.analytic.stopping` -- the stopping approximation of section 5.3, (5.22)
  (with ``h(t_d)`` for the paper's ``h(0)``).

Everything is SI, ``y`` is the depth below the free surface and ``eta = y/h``.
"""

from lcp_basal.analytic.series import (SeriesSolution, eigenfunction, eigenfunction_mean,
                                       eigenfunction_norm, eigenfunction_slope_at_base,
                                       eigenvalues, particular_solution)
from lcp_basal.analytic.similarity import SimilaritySolution
from lcp_basal.analytic.stationary import (StationaryState, loci, stationary_profile,
                                           stationary_state)
from lcp_basal.analytic.stopping import StoppingApproximation

__all__ = [
    "stationary_profile", "stationary_state", "StationaryState", "loci",
    "eigenvalues", "eigenfunction", "eigenfunction_norm", "eigenfunction_slope_at_base",
    "eigenfunction_mean", "particular_solution", "SeriesSolution",
    "SimilaritySolution",
    "StoppingApproximation",
]
