"""simulate_batch: K columns stepped together equal K separate simulate runs, to the bit.

The batch takes every column's step in one compiled call with the operations of the compiled
single-column route, so there is no tolerance: every recorded number, the modes and the saved
profiles must be identical. No timing is asserted (the benchmark measures it).
"""

import dataclasses

import numpy as np
import pytest

import lcp_basal
from lcp_basal import simulate, simulate_batch
from lcp_basal.errors import SettingError
from lcp_basal import _compiled
from same_run import assert_same_steps

pytest.importorskip("numba", reason="numba is not installed: the batch needs compiled kernels")


def variant(name, i):
    """A built-in scene with its material changed (chi, D, tan_phi_c scaled with i)."""
    sc = lcp_basal.get_scene(name)
    g = dataclasses.replace(sc.grains, chi=sc.grains.chi * (1 + 0.07 * i),
                            D=sc.grains.D * (1 + 0.03 * i))
    return dataclasses.replace(sc, grains=g)


def assert_same(a, b):
    assert a.success and b.success, (a.message, b.message)
    assert_same_steps(a, b)


def test_a_batch_equals_separate_runs_bitwise():
    """Walls without floor (a steady flow decelerating; a fragile start from rest, whose first
    step takes the ordinary path), a floor without walls (a stop), each with material
    variants: one batch, the same numbers as one simulate per scene."""
    scenes = ([variant("columbia-decelerating", i) for i in range(3)]
              + [variant("columbia-fragile-start", i) for i in range(2)]
              + [variant("parez-stop", i) for i in range(3)])
    kw = dict(t_end=0.6, dt=0.005, cells=40, save_times=(0.3,))
    batch = simulate_batch(scenes, **kw)
    assert len(batch) == len(scenes)
    for sc, b in zip(scenes, batch):
        assert_same(simulate(sc, "moving_grid", "enumeration", progress=False, **kw), b)


def test_brittle_starts_from_rest_and_a_floor():
    scenes = [variant("parez-brittle-start", i) for i in range(2)] + \
             [variant("trento-brittle-start", i) for i in range(2)]
    kw = dict(t_end=1.0, dt=0.05, cells=32, save_times=(0.5,))
    for sc, b in zip(scenes, simulate_batch(scenes, **kw)):
        assert_same(simulate(sc, "moving_grid", "enumeration", progress=False, **kw), b)


def test_scenes_on_different_time_grids_are_refused():
    a = lcp_basal.get_scene("columbia-decelerating")
    b = dataclasses.replace(a, run=dataclasses.replace(a.run, save_times=(0.1234,)))
    with pytest.raises(SettingError, match=r"\[run\] save_times differ.*pass save_times="):
        simulate_batch([a, b], t_end=0.5)
    # a protocol's breakpoint splits a step of one column only: refused as well
    c = dataclasses.replace(a, protocol=lcp_basal.Protocol.steps([(0.0, 25.8), (0.2023, 25.0)]))
    with pytest.raises(SettingError, match="another time grid"):
        simulate_batch([a, c], t_end=0.5, save_times=())


def test_the_batch_needs_the_compiled_kernels(monkeypatch):
    with pytest.raises(SettingError, match="kernel = 'python'.*simulate\\(\\) per scene"):
        simulate_batch(["columbia-decelerating"], kernel="python")
    from lcp_basal.errors import SolverUnavailable
    from lcp_basal_formulations import _moving_grid_kernel as K
    monkeypatch.setattr(K.KERNELS, "_compiled", None)
    monkeypatch.setattr(_compiled, "_MODULE", [None])
    with pytest.raises(SolverUnavailable, match=r"pip install lcp_basal\[numba\]"):
        simulate_batch(["columbia-decelerating"], t_end=0.01)


def test_the_benchmark_section_measures_the_batch():
    """lcp_basal.bench.compiled's batch rows on a tiny batch (a smoke test: no timing is
    asserted, only that the measurement is made and is a positive multiple of the floor)."""
    from lcp_basal.bench import compiled
    (row,) = compiled.batch_rows(quick=True, Ks=(3,), Ns=(16,))
    assert row["ok"] and row["K"] == 3 and row["N"] == 16
    assert row["cost"] > 0 and row["kernel_only"] > 0 and row["whole_call"] >= row["kernel_only"]
