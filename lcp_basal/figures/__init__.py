"""Reproductions of the model panels of Capart (2023): figures 2, 3(d-f), 4 and the section 4 loop.

Each figure is one module with ``compute(quick)`` (simulations, analytic solutions and a
:class:`~lcp_basal.figures.table.KeyTable` of key numbers), ``plot(data, path)`` and
``make(out, quick)`` (both, writing ``<name>.png``, ``<name>.csv`` and ``<name>.md`` into
``out``). ``quick=True`` uses coarse steps and grids, for tests and CI.
"""
