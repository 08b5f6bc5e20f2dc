"""Chunks of fixed steps: the time loop hands the compiled moving-grid route runs of
consecutive steps (lcp_basal.stepping.FixedSteps, MovingGrid.fixed_chunks), and the answers are
those of the per-step compiled route to the bit -- every recorded number, mode, status and
saved profile -- on scenes that start from rest (brittle and fragile), reach the floor, stop,
have walls, or change their inclination. The numpy reference agrees to round-off
(tests/test_moving_grid_kernel.py runs it against the default, chunked, route). No timing is
asserted (the benchmark measures it)."""

import dataclasses
import os
import signal

import numpy as np
import pytest

import lcp_basal
from lcp_basal.errors import ConvergenceError, Interrupted, SettingError
from lcp_basal.result import Result
from lcp_basal.stepping import time_grid
from same_run import assert_same_steps

pytest.importorskip("numba", reason="numba is not installed: chunks need compiled kernels")

from lcp_basal_formulations import moving_grid as mg  # noqa: E402
from lcp_basal_formulations.moving_grid import MovingGrid  # noqa: E402


def assert_same(a, b):
    assert a.success == b.success and a.message == b.message, (a.message, b.message)
    assert_same_steps(a, b)


@pytest.fixture
def spy(monkeypatch):
    """Counts the chunks taken and the steps they took (``calls``: ``(j0, j1, steps)``)."""
    calls = []
    take = mg._Chunks.take

    def counted(self, state, times, j0, j1):
        block = take(self, state, times, j0, j1)
        calls.append((j0, j1, block.n))
        return block

    monkeypatch.setattr(mg._Chunks, "take", counted)
    return calls


def runs(scene, **kw):
    """The per-step compiled run and the chunked one."""
    kw.setdefault("progress", False)
    slow = lcp_basal.simulate(scene, "moving_grid", "enumeration",
                              formulation_options={"kernel": "numba", "chunked": False}, **kw)
    fast = lcp_basal.simulate(scene, "moving_grid", "enumeration",
                              formulation_options={"kernel": "numba"}, **kw)
    return slow, fast


def ramped(name):
    """A scene whose inclination ramps up and then steps down (theta(t) varies within
    chunks; the chunks end at the breakpoints)."""
    sc = lcp_basal.get_scene(name)
    th = sc.protocol.schedule[0][1]
    proto = lcp_basal.Protocol.steps([(0.0, th), (0.1, th + 0.8, 0.25), (0.6, th - 0.3)])
    return dataclasses.replace(sc, protocol=proto)


@pytest.mark.parametrize("scene, kw", [
    ("parez-brittle-start", dict(cells=48, t_end=3.0)),       # brittle start, floor contact
    ("columbia-fragile-start", dict(cells=48, t_end=1.0)),    # fragile start, walls
    ("parez-fragile-start", dict(cells=40, t_end=1.0)),       # fragile jump onto the floor
    ("parez-stop", dict(cells=40)),                           # detrains, arrests, rests
    ("columbia-decelerating", dict(cells=64)),                # walls, bypass and detrain
    ("trento-brittle-start", dict(cells=40, t_end=2.0)),
])
def test_chunked_runs_equal_per_step_runs_bitwise(spy, scene, kw):
    slow, fast = runs(scene, **kw)
    assert fast.success
    assert_same(slow, fast)
    chunked = sum(c[2] for c in spy)
    # the chunks took (nearly) every step; the per-step route took the starts from rest and
    # the steps the compiled search leaves to the Python search
    assert chunked >= 0.9 * fast.status.size, (chunked, fast.status.size)


def test_an_inclination_that_varies_within_chunks(spy):
    sc = ramped("columbia-decelerating")
    slow, fast = runs(sc, cells=40, t_end=1.0, save_times=(0.33,))
    assert_same(slow, fast)
    times = time_grid(1.0, sc.run.dt, (0.1, 0.35, 0.6, 0.33))
    marks = {int(np.argmin(np.abs(times - s))) for s in (0.1, 0.35, 0.6, 0.33, 1.0)}
    # every chunk ends at or before the next landmark: no chunk spans a breakpoint
    for j0, j1, _ in spy:
        nxt = min(m for m in marks if m >= j0)
        assert j1 - 1 <= nxt


def test_chunks_end_at_the_save_times_and_at_the_length_limit(spy, monkeypatch):
    from lcp_basal import stepping
    monkeypatch.setattr(stepping, "CHUNK_STEPS", 50)
    slow, fast = runs("parez-stop", cells=32, save_times=(0.5, 1.0, 1.234))
    assert_same(slow, fast)
    assert max(j1 - j0 for j0, j1, _ in spy) <= 50
    ends = {j0 + n - 1 for j0, _, n in spy}
    t = fast.t
    for s in (0.5, 1.0, 1.234):
        assert int(np.argmin(np.abs(t - s))) in ends
    assert [p.t for p in fast.profiles] == [p.t for p in slow.profiles]


def test_streamed_chunked_run_equals_the_per_step_run(tmp_path):
    slow, _ = runs("parez-brittle-start", cells=32, t_end=2.0)
    fast = lcp_basal.simulate("parez-brittle-start", cells=32, t_end=2.0, progress=False,
                              formulation_options={"kernel": "numba"}, out=tmp_path / "o")
    assert fast.path is not None
    assert_same(slow, fast)
    assert_same(slow, Result.open(tmp_path / "o"))


def test_a_rejected_step_is_redone_the_per_step_way(spy):
    """A verdict tolerance the run cannot meet after a while: the chunk's steps before the
    first rejected one are kept, and the per-step route takes that step and fails it with the
    same message and the same partial result."""
    ref = lcp_basal.simulate("columbia-decelerating", cells=40, progress=False)
    res = np.asarray(ref.residual)
    # a tolerance between the residuals of the early steps and a later one
    k = 1 + int(np.argmax(res[200:] > 1.5 * np.max(res[1:200]))) + 200
    assert res[k - 1] > 1.5 * np.max(res[1:200]) and k > 200
    tol = 0.5 * (res[k - 1] + np.max(res[:k - 1]))
    outs = []
    for chunked in (False, True):
        with pytest.raises(ConvergenceError) as ei:
            lcp_basal.simulate("columbia-decelerating", cells=40, progress=False,
                               solver_options={"tol": tol},
                               formulation_options={"kernel": "numba", "chunked": chunked})
        outs.append(ei.value)
    assert str(outs[0]) == str(outs[1]) and "exceeds tol" in str(outs[1])
    assert outs[0].diagnostics == outs[1].diagnostics
    assert_same(outs[0].partial, outs[1].partial)
    assert outs[1].partial.status.size == k - 1
    # the chunk ran past the rejected step, and was re-run from the same state to just
    # before it
    assert any(a[0] == b[0] and b[1] - b[0] < a[2] for a, b in zip(spy, spy[1:])), spy


def test_an_interrupt_stops_at_the_end_of_a_chunk(monkeypatch, tmp_path):
    take = mg._Chunks.take
    sent = []

    def interrupting(self, state, times, j0, j1):
        block = take(self, state, times, j0, j1)
        if not sent and block.n:
            sent.append(block.n)
            os.kill(os.getpid(), signal.SIGINT)
        return block

    monkeypatch.setattr(mg._Chunks, "take", interrupting)
    with pytest.raises(Interrupted, match=r"interrupted by SIGINT at t = 0.5 s") as ei:
        lcp_basal.simulate("parez-stop", cells=32, progress=False, save_times=(0.5,),
                           handle_signals=True, out=tmp_path / "o")
    p = ei.value.partial
    ref = lcp_basal.simulate("parez-stop", cells=32, progress=False, t_end=0.5,
                             save_times=(), formulation_options={"chunked": False})
    assert p.t[-1] == 0.5 and p.status.size == ref.status.size
    np.testing.assert_array_equal(p.h, ref.h)
    np.testing.assert_array_equal(p.profiles[-1].u, ref.profiles[-1].u)


def test_who_takes_chunks():
    sc = lcp_basal.get_scene("parez-stop")
    enum = lcp_basal.registry.solver("enumeration")
    session = enum.prepare()
    assert MovingGrid(cells=16, kernel="numba").fixed_chunks(sc, enum, session) is not None
    # the numpy reference, chunks off, a solver without the prediction, another solver
    assert MovingGrid(cells=16, kernel="python").fixed_chunks(sc, enum, session) is None
    assert MovingGrid(cells=16, chunked=False).fixed_chunks(sc, enum, session) is None
    no_pred = lcp_basal.registry.solver("enumeration", predict=False)
    assert MovingGrid(cells=16).fixed_chunks(sc, no_pred, session) is None
    newton = lcp_basal.registry.solver("casadi_newton")
    assert MovingGrid(cells=16).fixed_chunks(sc, newton, session) is None

    # a subclass that changes how a step is posed must see every step
    @dataclasses.dataclass(frozen=True)
    class Posing(MovingGrid):
        def pose(self, scene, state, t_new, dt):
            return super().pose(scene, state, t_new, dt)

    assert Posing(cells=16).fixed_chunks(sc, enum, session) is None
    with pytest.raises(SettingError, match="chunked = 'yes' must be True or False"):
        MovingGrid(chunked="yes")


def test_adaptive_steps_take_no_chunks(spy):
    res = lcp_basal.simulate("parez-stop", cells=16, rtol=1e-2, t_end=0.5, progress=False)
    assert res.success and not spy


def test_save_and_landmark_indices_are_the_nearest_grid_times():
    """FixedSteps finds them by bisection; the same indices as argmin |t - s| (ties to the
    first), on random grids with landmarks on, between and off the grid times."""
    from lcp_basal.stepping import _nearest
    rng = np.random.default_rng(7)
    for _ in range(100):
        t = time_grid(rng.uniform(0.5, 3.0), rng.uniform(1e-3, 0.1), rng.uniform(0.0, 3.0, 4))
        pts = [*rng.uniform(1e-9, 3.5, 10), *t[rng.integers(1, t.size, 4)],
               *(0.5 * (t[1:4] + t[:3]))]
        assert _nearest(t, pts) == [int(np.argmin(np.abs(t - p))) for p in pts]
    assert _nearest(t, []) == []


def test_the_benchmark_measures_both_routes_through_simulate():
    """lcp_basal.bench.compiled's exact-loop rows (a smoke test: no timing is asserted, only
    that every case ran both routes and the rows carry what the README reports)."""
    from lcp_basal.bench import compiled
    rows = compiled.loop_rows(quick=True, repeats=1)
    keys = {(r["case"], r["N"]) for r in rows}
    assert {(k, 200) for k in ("similarity", "series", "stop", "trento", "columbia")} <= keys
    for key in keys:
        routes = sorted(r["route"] for r in rows if (r["case"], r["N"]) == key)
        assert routes == ["chunked", "per-step"], key
    assert all(r["ok"] and np.isfinite(r["cost"]) and r["evaluations"] > 0 for r in rows)
    # the slope is a measurement (NaN when the load left fewer than two positive marginal
    # costs): only its presence is checked here
    assert all("slope" in r for r in rows if r["case"] == "scaling")
    t = compiled.target(rows)
    assert t["pair"] == "moving_grid/enumeration" and np.isfinite(t["value"])
