"""Chunks of moving_grid_linear's fixed steps with the lean OSQP route
(formulations/_lagged_chunks.py, MovingGridLinear.fixed_chunks): the answers are those of the
per-step route to the bit -- every recorded number, mode, status, OSQP's iterations and the
saved profiles -- on the benchmark's five cases at N = 200 and on scenes that start from rest,
reach the floor, stop, have walls, change their inclination, stream to disk, are interrupted,
fail the verdict mid-chunk, or have steps the lag does not define (reversed flow, the lag
check's warnings and refusals), which the per-step path takes with OSQP's answer from the chunk.
No timing is asserted (lcp_basal.bench.compiled measures it)."""

import dataclasses
import os
import signal
import warnings

import numpy as np
import pytest

import lcp_basal
from lcp_basal import Grains, Walls
from lcp_basal.errors import ConvergenceError, Interrupted, ValidityWarning
from lcp_basal.result import Result
from lcp_basal.scene import InitialState
from same_run import assert_same_steps

pytest.importorskip("numba", reason="numba is not installed: chunks need compiled kernels")

from lcp_basal_formulations import _lagged_chunks as lc  # noqa: E402
from lcp_basal_formulations.moving_grid_linear import MovingGridLinear  # noqa: E402


def assert_same(a, b):
    assert a.success == b.success and a.message == b.message, (a.message, b.message)
    assert_same_steps(a, b)


@pytest.fixture
def spy(monkeypatch):
    """Counts the chunks taken (``(j0, j1, steps, reason)``)."""
    calls = []
    take = lc.LaggedChunks.take

    def counted(self, state, times, j0, j1):
        block = take(self, state, times, j0, j1)
        calls.append((j0, j1, block.n, block.reason))
        return block

    monkeypatch.setattr(lc.LaggedChunks, "take", counted)
    return calls


def runs(scene, options=None, **kw):
    """The per-step run and the chunked one (and the warnings each raised)."""
    kw.setdefault("progress", False)
    out = []
    for chunked in (False, True):
        with warnings.catch_warnings(record=True) as record:
            warnings.simplefilter("always")
            res = lcp_basal.simulate(scene, "moving_grid_linear", "osqp",
                                     formulation_options={**(options or {}),
                                                          "chunked": chunked}, **kw)
        out.append((res, [str(w.message) for w in record
                          if issubclass(w.category, ValidityWarning)]))
    (slow, w_slow), (fast, w_fast) = out
    assert w_slow == w_fast
    return slow, fast


def chunked_steps(spy):
    return sum(c[2] for c in spy if c[3] != "rejected")


def test_the_five_benchmark_cases_at_200_cells(spy):
    from lcp_basal.bench.cases import cases
    for case in cases(False):
        spy.clear()
        slow, fast = runs(case.get_scene(), cells=200, dt=case.dt0, t_end=case.t_end,
                          save_times=case.times)
        assert fast.success, (case.key, fast.message)
        assert_same(slow, fast)
        # the chunks took nearly every step (the per-step path: the start from rest and the
        # steps before the run's OSQP workspace exists)
        assert chunked_steps(spy) >= 0.95 * fast.status.size - 4, (case.key, spy[:4])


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
    # (the per-step path: the start from rest and the steps before the OSQP workspace exists)
    assert chunked_steps(spy) >= 0.9 * fast.status.size - 4, (chunked_steps(spy), spy[:4])


def test_an_inclination_that_varies_within_chunks():
    sc = lcp_basal.get_scene("columbia-decelerating")
    th = sc.protocol.schedule[0][1]
    proto = lcp_basal.Protocol.steps([(0.0, th), (0.1, th + 0.8, 0.25), (0.6, th - 0.3)])
    slow, fast = runs(dataclasses.replace(sc, protocol=proto), cells=40, t_end=1.0,
                      save_times=(0.33,))
    assert_same(slow, fast)


def test_chunks_end_at_the_save_times_and_at_the_length_limit(spy, monkeypatch):
    from lcp_basal import stepping
    monkeypatch.setattr(stepping, "CHUNK_STEPS", 50)
    slow, fast = runs("parez-stop", cells=32, save_times=(0.5, 1.0, 1.234))
    assert_same(slow, fast)
    assert max(j1 - j0 for j0, j1, _, _ in spy) <= 50
    assert [p.t for p in fast.profiles] == [p.t for p in slow.profiles]


def test_streamed_chunked_run_equals_the_per_step_run(tmp_path):
    slow, _ = runs("parez-brittle-start", cells=32, t_end=2.0)
    fast = lcp_basal.simulate("parez-brittle-start", "moving_grid_linear", "osqp", cells=32,
                              t_end=2.0, progress=False, out=tmp_path / "o")
    assert fast.path is not None
    assert_same(slow, fast)
    assert_same(slow, Result.open(tmp_path / "o"))


def test_a_rejected_step_is_redone_the_per_step_way(spy):
    """A verdict tolerance the run cannot meet after a while (OSQP unpolished, so that a later
    step's residual exceeds every earlier one): the chunk's steps before the first rejected
    one are kept, the loop's re-take to just before it returns them, and the per-step path
    takes that step with OSQP's answer from the chunk and fails it with the same message,
    diagnostics and partial result."""
    opts = {"polish": False, "eps_abs": 1e-7, "eps_rel": 1e-7}
    kw = dict(cells=40, progress=False)
    ref = lcp_basal.simulate("parez-stop", "moving_grid_linear", "osqp", solver_options=opts,
                             **kw)
    res = np.where(np.asarray(ref.solves) > 0, np.asarray(ref.residual), 0.0)
    top = np.maximum.accumulate(res)
    k = next(j for j in range(20, res.size) if res[j] > 1.5 * top[j - 1])
    tol = 0.5 * (res[k] + top[k - 1])
    outs = []
    for chunked in (False, True):
        with pytest.raises(ConvergenceError) as ei:
            lcp_basal.simulate("parez-stop", "moving_grid_linear", "osqp",
                               solver_options={**opts, "tol": tol},
                               formulation_options={"chunked": chunked}, **kw)
        outs.append(ei.value)
    assert str(outs[0]) == str(outs[1]) and "exceeds tol" in str(outs[1])
    assert outs[0].diagnostics == outs[1].diagnostics
    assert_same(outs[0].partial, outs[1].partial)
    assert outs[1].partial.status.size == k
    # the chunk ran to the rejected step and was re-taken from the same state to just before it
    assert any(a[0] == b[0] and b[1] - b[0] == a[2] - 1 and a[3] == "rejected"
               for a, b in zip(spy, spy[1:])), spy


def test_an_interrupt_stops_at_the_end_of_a_chunk(monkeypatch, tmp_path):
    take = lc.LaggedChunks.take
    sent = []

    def interrupting(self, state, times, j0, j1):
        block = take(self, state, times, j0, j1)
        if not sent and block.n:
            sent.append(block.n)
            os.kill(os.getpid(), signal.SIGINT)
        return block

    monkeypatch.setattr(lc.LaggedChunks, "take", interrupting)
    with pytest.raises(Interrupted, match=r"interrupted by SIGINT at t = 0.5 s") as ei:
        lcp_basal.simulate("parez-stop", "moving_grid_linear", "osqp", cells=32,
                           progress=False, save_times=(0.5,), handle_signals=True,
                           out=tmp_path / "o")
    p = ei.value.partial
    ref = lcp_basal.simulate("parez-stop", "moving_grid_linear", "osqp", cells=32,
                             progress=False, t_end=0.5, save_times=(),
                             formulation_options={"chunked": False})
    assert p.t[-1] == 0.5 and p.status.size == ref.status.size
    np.testing.assert_array_equal(p.h, ref.h)
    np.testing.assert_array_equal(p.iterations, ref.iterations)
    np.testing.assert_array_equal(p.profiles[-1].u, ref.profiles[-1].u)


# ------------------------------------------------------------------------------------------
# steps the lag does not define, or the lag check flags: the per-step path takes them with
# OSQP's answer from the chunk, and reports them as it does

TRENTO = lcp_basal.builtin_scene("trento-brittle-start")


@pytest.mark.parametrize("scene, kw, stop", [
    # the lag far beyond the viscous time (issue 11 item 8): one warning, then no checks
    (TRENTO.replace(grains=Grains(TRENTO.tan_phi_c, 1e2, TRENTO.grains.D)),
     dict(cells=16, t_end=0.5, dt=0.01), None),
    (TRENTO.replace(walls=Walls(1e-4, 0.3)), dict(cells=16, t_end=0.5, dt=0.01), None),
    # the a-posteriori estimate flags a fragile sawtooth at 0.2-0.3 s
    (lcp_basal.builtin_scene("columbia-decelerating").replace(
        grains=Grains(lcp_basal.builtin_scene("columbia-decelerating").tan_phi_c, 10.0,
                      lcp_basal.builtin_scene("columbia-decelerating").grains.D)),
     dict(cells=32, t_end=0.4), lc.LAGGED),
    # a floor-bound fragile layer lowered from 25 to 6 deg: the lagged profile of its arrest
    # step reverses the flow (taken fully implicitly)
    (lcp_basal.Scene(
        grains=Grains(0.25, 0.25, 0.0625), bed=lcp_basal.Bed("fragile"),
        protocol=lcp_basal.Protocol(((0.0, 5.0, 0.0), (0.0546875, 25.0, 0.0),
                                     (0.453125, 6.0, 0.0))),
        initial=InitialState("rest"), floor=lcp_basal.Floor(1.0),
        run=lcp_basal.RunSettings(t_end=1.0, dt=0.01, cells=32, save_times=(0.3, 0.6))), {},
     lc.REVERSED),
    # the stress suite's fragile bed with walls tilted 20 -> 27 -> 35 deg (a reversed profile)
    (lcp_basal.Scene(
        grains=Grains(0.5625, 1.0, 0.0625), bed=lcp_basal.Bed("fragile"),
        protocol=lcp_basal.Protocol(((0.0, 20.0, 0.0), (0.25, 27.0, 0.0),
                                     (0.5, 35.0, 0.03125))),
        initial=InitialState("rest"), walls=Walls(0.5, 0.5),
        run=lcp_basal.RunSettings(t_end=1.0, dt=0.01, cells=32, save_times=(0.3, 0.6))), {},
     lc.REVERSED),
])
def test_steps_the_lag_does_not_define_or_flags(spy, scene, kw, stop):
    """(The first two flag their first lagged step, which the per-step path takes: the run's
    OSQP workspace does not exist yet; after the run's one warning nothing is checked.)"""
    slow, fast = runs(scene, **kw)
    assert_same(slow, fast)
    if stop is not None:
        assert any(c[3] == lc.REASONS[stop] for c in spy), spy
    assert chunked_steps(spy) > 0.5 * fast.status.size


@pytest.mark.parametrize("on_invalid", ["raise", "ignore"])
def test_on_invalid_raise_and_ignore(on_invalid):
    scene = TRENTO.replace(grains=Grains(TRENTO.tan_phi_c, 1e4, TRENTO.grains.D))
    kw = dict(cells=16, t_end=0.5, dt=0.01, progress=False)
    if on_invalid == "ignore":
        slow, fast = runs(scene, {"on_invalid": "ignore"}, **kw)
        assert_same(slow, fast)
        return
    outs = []
    for chunked in (False, True):
        with pytest.raises(ConvergenceError, match="times the viscous time") as ei:
            lcp_basal.simulate(scene, "moving_grid_linear", "osqp",
                               formulation_options={"on_invalid": "raise", "chunked": chunked},
                               **kw)
        outs.append(ei.value)
    assert str(outs[0]) == str(outs[1]) and outs[0].diagnostics == outs[1].diagnostics


# ------------------------------------------------------------------------------------------
# who takes chunks, and the answer a chunk leaves for the per-step path


def test_who_takes_chunks():
    sc = lcp_basal.get_scene("parez-stop")
    osqp = lcp_basal.registry.solver("osqp")
    session = osqp.prepare()
    assert MovingGridLinear(cells=16).fixed_chunks(sc, osqp, session) is not None
    # the numpy reference, chunks off, no workspace reuse, another solver
    assert MovingGridLinear(cells=16, kernel="python").fixed_chunks(sc, osqp, session) is None
    assert MovingGridLinear(cells=16, chunked=False).fixed_chunks(sc, osqp, session) is None
    no_reuse = lcp_basal.registry.solver("osqp", reuse=False)
    assert MovingGridLinear(cells=16).fixed_chunks(sc, no_reuse, session) is None
    enum = lcp_basal.registry.solver("enumeration")
    assert MovingGridLinear(cells=16).fixed_chunks(sc, enum, enum.prepare()) is None

    # a subclass that changes how a step is read (or checked) must see every step
    @dataclasses.dataclass(frozen=True)
    class Reading(MovingGridLinear):
        def read(self, scene, state, problem, solution, t_new):
            return super().read(scene, state, problem, solution, t_new)

    assert Reading(cells=16).fixed_chunks(sc, osqp, session) is None


def test_a_left_answer_serves_only_the_same_qp_once():
    """osqp_.leave_pending / take_pending: the per-step path's next lean solve gets the
    chunk's answer only for a QP with the same bytes on the same workspace, and only once."""
    from lcp_basal.solvers import osqp_
    from lcp_basal_formulations.moving_grid_linear import MovingGridLinearStep
    osqp = lcp_basal.registry.solver("osqp")
    session = osqp.prepare()
    key = ("osqp_lean", MovingGridLinearStep.osqp_pattern)
    qp = lcp_basal.problems.QP(np.eye(2), np.array([1.0, -1.0]), np.eye(2), np.zeros(2),
                               np.full(2, np.inf))
    qp.osqp_Px, qp.osqp_Ax = np.array([1.0, 0.0, 1.0]), np.array([1.0, 1.0])
    answer = (np.array([0.0, 1.0]), np.zeros(2), "solved", 7, 1, 0.0, 0.0, "update vectors",
              0.0, 0.0)
    osqp_.leave_pending(session, key, qp.q, qp.l, qp.u, qp.osqp_Px, qp.osqp_Ax, answer)
    assert osqp_.take_pending(session, key + ("other",), qp) is None   # another workspace
    assert osqp_.PENDING not in session.store                          # ... and it is gone
    osqp_.leave_pending(session, key, qp.q + 1.0, qp.l, qp.u, qp.osqp_Px, qp.osqp_Ax, answer)
    assert osqp_.take_pending(session, key, qp) is None                # other data
    osqp_.leave_pending(session, key, qp.q, qp.l, qp.u, qp.osqp_Px, qp.osqp_Ax, answer)
    assert osqp_.take_pending(session, key, qp) is answer
    assert osqp_.take_pending(session, key, qp) is None                # once
    osqp_.leave_pending(session, key, qp.q, qp.l, qp.u, qp.osqp_Px, qp.osqp_Ax, answer)
    session.discard()
    assert osqp_.take_pending(session, key, qp) is None                # a discard forgets it


def test_the_benchmark_measures_both_routes_through_simulate():
    """lcp_basal.bench.compiled's osqp-loop rows and target (a smoke test: no timing is
    asserted, only that every case ran both routes and the rows carry what the README
    reports)."""
    from lcp_basal.bench import compiled
    rows = compiled.osqp_loop_rows(quick=True, repeats=1)
    assert {r["case"] for r in rows} == {"similarity", "series", "stop", "trento", "columbia"}
    for case in {r["case"] for r in rows}:
        assert sorted(r["route"] for r in rows if r["case"] == case) == ["chunked", "per-step"]
    assert all(r["ok"] and r["N"] == 200 and r["evaluations"] > 0 for r in rows)
    targets = compiled.osqp_targets(rows)
    assert [t["pair"] for t in targets] == ["moving_grid_linear/osqp"] * 2
    # a single repeat of a short second half may drown in the load: NaN (not resolved), never
    # a cost <= 0 (lcp_basal.bench.compiled._marginal)
    assert all(np.isnan(t["value"]) or t["value"] > 0 for t in targets)


def test_what_osqp_raises_in_a_chunk_fails_the_step_as_on_the_per_step_route(monkeypatch):
    """OSQP refusing the data mid-chunk (an exception from the extension's update): the
    per-step path takes that step and fails it with the same message as the lean route."""
    from lcp_basal.solvers import osqp_
    send = osqp_.lean_send
    calls = []

    def refusing(ws, *a, **k):
        calls.append(1)
        if len(calls) == 30:
            raise ValueError("refused for the test")
        return send(ws, *a, **k)

    monkeypatch.setattr(osqp_, "lean_send", refusing)
    outs = []
    for chunked in (False, True):
        calls.clear()
        with pytest.raises(ConvergenceError) as ei:
            lcp_basal.simulate("columbia-decelerating", "moving_grid_linear", "osqp", cells=32,
                               progress=False, formulation_options={"chunked": chunked})
        outs.append(ei.value)
    assert "refused for the test" in str(outs[1]) and str(outs[0]) == str(outs[1])
    assert outs[0].diagnostics == outs[1].diagnostics
    assert_same(outs[0].partial, outs[1].partial)


def _random_scene(rng):
    """A random scene from rest: brittle or fragile bed, walls or not, a floor or not, an
    inclination that changes once (in a step or a ramp)."""
    tpc = rng.uniform(0.2, 0.7)
    fragile = rng.random() < 0.4
    bed = lcp_basal.Bed("fragile") if fragile else \
        lcp_basal.Bed("brittle", tan_phi_e=tpc * rng.uniform(1.01, 1.3))
    th0 = float(np.degrees(np.arctan(tpc)) + rng.uniform(-5, 10))
    th1 = float(np.clip(th0 + rng.uniform(-15, 15), 1.0, 60.0))
    kw = dict(grains=Grains(tpc, float(rng.choice([0.3, 1.0, 3.0])),
                            float(rng.choice([0.01, 0.0625, 0.1]))), bed=bed,
              protocol=lcp_basal.Protocol(((0.0, max(th0, 1.0), 0.0),
                                           (rng.uniform(0.1, 0.6), th1,
                                            float(rng.choice([0.0, 0.05]))))),
              initial=InitialState("rest"),
              run=lcp_basal.RunSettings(t_end=1.0, dt=float(rng.choice([0.005, 0.01, 0.02])),
                                        cells=int(rng.choice([16, 32])), save_times=(0.3,)))
    if fragile or rng.random() < 0.5:   # (a fragile bed needs walls or a floor)
        kw["walls"] = Walls(float(rng.choice([0.05, 0.5])), 0.3)
    if rng.random() < 0.4:
        kw["floor"] = lcp_basal.Floor(float(rng.choice([0.05, 0.3, 1.0])))
    return lcp_basal.Scene(**kw)


@pytest.mark.parametrize("seed", range(8))
def test_random_scenes(seed):
    """(90 such scenes checked by hand when the chunks were written: none differed.)"""
    slow, fast = runs(_random_scene(np.random.default_rng(1000 + seed)), throw=False)
    assert_same(slow, fast)
