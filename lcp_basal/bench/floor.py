"""The cost floor: one LAPACK tridiagonal solve (``gtsv``) of the same size (DESIGN.md section 5).

Every cost of the benchmark is reported as a multiple of this floor, measured in the same
process just before it is used, so that the ratios survive a noisy shared machine better than
absolute times do. The floor is the call the formulations themselves make,
``scipy.linalg.lapack.dgtsv(dl, d, du, b)`` on a diagonally dominant system of size ``N`` with
the default (copying) arguments: a fixed cost of the call (argument checks, copies) that
dominates for ``N`` below about a hundred, then the ``O(N)`` elimination.

Timing: ``batch`` calls are timed together with :func:`time.perf_counter` (which makes the timer's
own resolution negligible) and the median over ``repeats`` batches is kept, together with the
inter-quartile range.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

__all__ = ["Floor", "measure_floor", "floor", "ratio", "measured", "remember", "clear"]

_CACHE: dict[int, "Floor"] = {}


@dataclass(frozen=True)
class Floor:
    """One floor measurement.

    Attributes
    ----------
    N : int
        System size.
    median, q1, q3 : float
        Median and quartiles of the time of one ``dgtsv`` call [s].
    repeats, batch : int
        Number of timed batches and calls per batch.
    """

    N: int
    median: float
    q1: float
    q3: float
    repeats: int
    batch: int


def _system(N: int):
    rng = np.random.default_rng(N)
    dl = -rng.uniform(0.5, 1.0, N - 1)
    du = -rng.uniform(0.5, 1.0, N - 1)
    d = 2.5 + rng.uniform(0.0, 1.0, N)
    b = rng.standard_normal(N)
    return dl, d, du, b


def measure_floor(N: int, repeats: int | None = None, batch: int | None = None) -> Floor:
    """Time one ``dgtsv`` solve of size ``N`` (median of ``repeats`` batches of ``batch``
    calls; defaults scale with ``N`` so that a measurement takes about 0.1-0.3 s)."""
    from scipy.linalg import lapack
    N = int(N)
    if N < 2:
        raise ValueError(f"floor N = {N} must be >= 2")
    if batch is None:
        batch = int(min(max(20000 // N, 1), 200))
    if repeats is None:
        repeats = 101 if N <= 20000 else 31
    dl, d, du, b = _system(N)
    gtsv = lapack.dgtsv
    for _ in range(3):  # warm the call path and the caches
        gtsv(dl, d, du, b)
    times = np.empty(repeats)
    for r in range(repeats):
        t0 = time.perf_counter()
        for _ in range(batch):
            gtsv(dl, d, du, b)
        times[r] = (time.perf_counter() - t0) / batch
    q1, med, q3 = np.percentile(times, [25, 50, 75])
    return Floor(N=N, median=float(med), q1=float(q1), q3=float(q3), repeats=repeats,
                 batch=batch)


def floor(N: int) -> float:
    """The floor of size ``N`` [s], measured on first use in this process and cached."""
    N = int(N)
    if N not in _CACHE:
        _CACHE[N] = measure_floor(N)
    return _CACHE[N].median


def ratio(seconds, N: int):
    """``seconds`` as a multiple of the floor of size ``N``."""
    return np.asarray(seconds, dtype=float) / floor(N)


def measured() -> dict:
    """The floors measured so far, by ``N``."""
    return dict(sorted(_CACHE.items()))


def remember(floors) -> None:
    """Use these :class:`Floor` measurements (e.g. all taken at the start of a benchmark)."""
    for f in floors:
        _CACHE[f.N] = f


def clear() -> None:
    """Forget the cached floors (to re-measure them, e.g. after the machine's load changed)."""
    _CACHE.clear()
