"""Solver backends, one module each; the seam is :class:`lcp_basal.solvers.base.Solver`."""

from .base import Solution, Solver, Status

__all__ = ["Solution", "Solver", "Status"]
