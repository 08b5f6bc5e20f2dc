"""The comparison of two runs that must be bit-identical (the batched and chunked routes
against separate per-step runs: tests/test_batch.py, tests/test_chunks.py)."""

import numpy as np

#: The per-step arrays of a Result compared bit for bit.
FIELDS = ("t", "h", "surface_velocity", "discharge", "basal_shear_rate", "max_shear_rate",
          "e", "d", "residual", "complementarity", "iterations", "solves")


def assert_same_steps(a, b):
    """Every per-step array, mode and status, and every saved profile of ``a`` and ``b`` equal
    bit for bit (their success and message are the caller's to compare)."""
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert list(a.mode) == list(b.mode) and list(a.status) == list(b.status)
    assert len(a.profiles) == len(b.profiles)
    for p, q in zip(a.profiles, b.profiles):
        assert p.t == q.t and p.h == q.h
        np.testing.assert_array_equal(p.u, q.u)
        np.testing.assert_array_equal(p.y, q.y)
