"""casadi_newton's one-call path (issue 15): the whole Newton iteration in one CasADi Function,
compiled when a C compiler is found, against the Python iteration and against the exact step of
moving_grid/enumeration, at states of real runs (brittle and fragile beds, walls, floor, the
start from rest)."""

import numpy as np
import pytest

import lcp_basal
from lcp_basal import registry
from lcp_basal.errors import SettingError
from lcp_basal.solvers import _casadi_onecall as onecall
from lcp_basal_formulations.moving_grid import MovingGrid

N = 16  # small grids compile in about a second


@pytest.fixture(autouse=True)
def _private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("LCP_BASAL_CACHE", str(tmp_path))


def _states(scene_name, steps=8, dt=0.01):
    """``(scene, state, t)`` after 0..steps-1 exact steps."""
    scene = lcp_basal.builtin_scene(scene_name)
    form = MovingGrid(cells=N)
    enum = registry.solver("enumeration")
    state, t, out = form.initial_state(scene), 0.0, []
    for _ in range(steps):
        out.append((scene, state, t))
        posed = form.pose(scene, state, t + dt, dt)
        if posed is None:
            break
        state = form.read(scene, state, posed, enum.solve(posed), t + dt)
        t += dt
    return form, out


@pytest.mark.parametrize("scene_name", ["trento-brittle-start", "columbia-decelerating",
                                        "parez-stop"])
@pytest.mark.parametrize("mode", ["auto", "vm"])
def test_one_call_equals_the_python_iteration_and_the_exact_step(scene_name, mode):
    form, states = _states(scene_name)
    one = registry.solver("casadi_newton", one_call=mode)
    py = registry.solver("casadi_newton")
    enum = registry.solver("enumeration")
    s1, s2 = one.prepare(), py.prepare()
    used = 0
    for scene, state, t in states:
        posed = form.pose(scene, state, t + 0.01, 0.01)
        if posed is None:
            continue
        a, b, c = one.solve(posed, None, s1), py.solve(posed, None, s2), enum.solve(posed)
        assert a.status.ok and b.status.ok and c.status.ok
        used += bool(a.info.get("one_call"))
        ha, hb, hc = (posed.unpack(x.z)[1] for x in (a, b, c))
        scale = max(posed.h_n, hc, posed.h_scale)
        # each answer meets the verdict's tol = 1e-9 (the thickness change is judged relative
        # to the layer): they agree to a few tol
        assert abs(ha - hc) <= 1e-8 * scale and abs(ha - hb) <= 1e-8 * scale
    assert used >= len(states) - 1  # the one call answered (almost) every step


def test_a_one_call_that_does_not_converge_falls_back_to_the_python_iteration():
    form, states = _states("trento-brittle-start", steps=3)
    scene, state, t = states[-1]
    posed = form.pose(scene, state, t + 0.01, 0.01)
    solver = registry.solver("casadi_newton", one_call="vm", one_call_iterations=1,
                             one_call_steps=1)
    sol = solver.solve(posed)
    assert sol.status.ok and not sol.info.get("one_call")
    assert sol.iterations > 1


def test_compiled_library_is_cached_on_disk(tmp_path):
    if onecall.compiler() is None:
        pytest.skip("no C compiler: the one call runs in CasADi's virtual machine")
    form, states = _states("trento-brittle-start", steps=2)
    scene, state, t = states[-1]
    posed = form.pose(scene, state, t + 0.01, 0.01)
    first = onecall.build(posed, iterations=2, steps=2)
    again = onecall.build(posed, iterations=2, steps=2)
    assert first.compiled and not first.cached and first.compile_time > 0
    assert again.cached and again.compile_time == 0.0
    assert list(onecall.cache_dir().glob("newton_*.so"))
    za, _, ia = first(posed.x0, posed.p, posed.lb, posed.ub)
    zb, _, ib = again(posed.x0, posed.p, posed.lb, posed.ub)
    assert 1 <= ia == ib <= 2
    np.testing.assert_array_equal(za, zb)


def test_one_call_setting_is_checked():
    with pytest.raises(SettingError, match="one_call = 'yes'; choose one of"):
        registry.solver("casadi_newton", one_call="yes")
    with pytest.raises(SettingError, match="one_call_iterations = 0 must be a positive"):
        registry.solver("casadi_newton", one_call_iterations=0)


def test_a_build_that_fails_is_warned_once_and_the_python_iteration_solves(monkeypatch):
    form, states = _states("trento-brittle-start", steps=3)
    scene, state, t = states[-1]

    def broken(*a, **k):
        raise OSError("compiler exploded")

    monkeypatch.setattr(onecall, "build", broken)
    solver = registry.solver("casadi_newton", one_call="auto")
    session = solver.prepare()
    with pytest.warns(RuntimeWarning, match="could not build the Newton function.*exploded"):
        a = solver.solve(form.pose(scene, state, t + 0.01, 0.01), None, session)
    b = solver.solve(form.pose(scene, state, t + 0.01, 0.01), None, session)  # no new warning
    assert a.status.ok and b.status.ok and not a.info.get("one_call")


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_one_call_at_random_states_equals_the_python_iteration_and_enumeration(seed):
    """Random states: a run's profile scaled by 0.5-1.5 with smooth noise, its thickness by
    0.8-1.2 (every step mode can come out: entrain, detrain, bypass)."""
    from dataclasses import replace
    rng = np.random.default_rng(seed)
    form, states = _states("trento-brittle-start", steps=6)
    one, py = registry.solver("casadi_newton", one_call="vm"), registry.solver("casadi_newton")
    enum = registry.solver("enumeration")
    s1 = one.prepare()
    for scene, state, t in states[2:]:
        u = state.u * rng.uniform(0.5, 1.5)
        u[:-1] *= 1.0 + 0.1 * np.sin(np.linspace(0, rng.uniform(1, 6), u.size - 1))
        st = replace(state, u=u, h=state.h * rng.uniform(0.8, 1.2))
        posed = form.pose(scene, st, t + 0.01, 0.01)
        a, b, c = one.solve(posed, None, s1), py.solve(posed), enum.solve(posed)
        assert a.status.ok and b.status.ok and c.status.ok
        ha, hb, hc = (posed.unpack(x.z)[1] for x in (a, b, c))
        scale = max(posed.h_n, hc, posed.h_scale)
        assert abs(ha - hc) <= 1e-8 * scale and abs(ha - hb) <= 1e-8 * scale


def test_identical_one_call_runs_are_bit_identical():
    kw = dict(t_end=0.05, dt=0.01, cells=N, save_times=[], progress=False,
              solver_options={"one_call": "auto"})
    a = lcp_basal.simulate("trento-brittle-start", "moving_grid", "casadi_newton", **kw)
    lcp_basal.simulate("columbia-decelerating", "moving_grid", "casadi_newton", **kw)
    b = lcp_basal.simulate("trento-brittle-start", "moving_grid", "casadi_newton", **kw)
    np.testing.assert_array_equal(a.h, b.h)
    np.testing.assert_array_equal(a.surface_velocity, b.surface_velocity)


@pytest.mark.parametrize("compile", ["no", "yes"])
def test_the_zero_copy_call_equals_a_plain_casadi_call(compile):
    """The call on bound buffers (ctypes on the compiled library, CasADi's buffers on the
    virtual machine) returns what a plain ``casadi.Function`` call returns, to the bit, and
    its answers are copies (a later call does not overwrite an earlier answer)."""
    from dataclasses import replace
    if compile == "yes" and onecall.compiler() is None:
        pytest.skip("no C compiler: the one call runs in CasADi's virtual machine")
    form, states = _states("columbia-decelerating", steps=3)
    scene, state, t = states[-1]
    posed = form.pose(scene, state, t + 0.01, 0.01)
    built = onecall.build(posed, iterations=3, steps=2, compile=compile)
    assert built.direct is not None and built.compiled == (compile == "yes")
    plain = replace(built, direct=None)
    za, pa, ia = built(posed.x0, posed.p, posed.lb, posed.ub)
    zb, pb, ib = plain(posed.x0, posed.p, posed.lb, posed.ub)
    np.testing.assert_array_equal(za, zb)
    assert pa == pb and pa < 1e-20 and ia == ib
    kept = za.copy()
    zc, _, _ = built(np.zeros(posed.n), posed.p, posed.lb, posed.ub)
    np.testing.assert_array_equal(za, kept)
    assert not np.array_equal(zc, za)


def test_cached_loads_a_compiled_library_and_never_compiles():
    """``one_call="cached"`` runs the virtual machine while the disk cache has no library for
    the structure (it compiles nothing), and loads the library once an explicit ``"jit"`` run
    has compiled it; both answers pass the verdict and are the same bits."""
    form, states = _states("trento-brittle-start", steps=3)
    scene, state, t = states[-1]
    default = registry.solver("casadi_newton", one_call="cached")
    assert registry.solver("casadi_newton").one_call == "off"
    a = default.solve(form.pose(scene, state, t + 0.01, 0.01))
    assert a.status.ok and a.info["one_call"] and not a.info["one_call_compiled"]
    assert not list(onecall.cache_dir().glob("newton_*.so"))   # nothing was compiled
    if onecall.compiler() is None:
        pytest.skip("no C compiler: nothing to cache")
    j = registry.solver("casadi_newton", one_call="jit").solve(form.pose(scene, state,
                                                                          t + 0.01, 0.01))
    assert j.info["one_call_compiled"] and not j.info["one_call_cached"]
    b = default.solve(form.pose(scene, state, t + 0.01, 0.01))
    assert b.status.ok and b.info["one_call_compiled"] and b.info["one_call_cached"]
    np.testing.assert_array_equal(a.z, b.z)
    np.testing.assert_array_equal(j.z, b.z)


def test_the_one_call_start_is_the_generic_starting_point():
    """The one call's own start (no class tests, no np.clip) is the generic starting point of
    the solvers' base for an MCP: the warm start when usable (else skipped), then x0, then
    zeros, projected on the box."""
    from lcp_basal.solvers.base import WarmStart, starting_point
    from lcp_basal.solvers.casadi_newton import _mcp_start
    form, states = _states("parez-stop", steps=4)
    scene, state, t = states[-1]
    posed = form.pose(scene, state, t + 0.01, 0.01)
    far = np.full(posed.n, 1e6)   # outside the box in the bounded rates
    nan = posed.x0.copy()
    nan[0] = np.nan
    for warm in (None, WarmStart(z=far), WarmStart(z=nan), WarmStart(z=np.ones(3)),
                 WarmStart(z=-far)):
        np.testing.assert_array_equal(_mcp_start(posed, warm), starting_point(posed, posed,
                                                                              warm))
    posed._x0, posed.h_guess = None, None   # no x0: zeros on the box
    np.testing.assert_array_equal(_mcp_start(posed, None), starting_point(posed, posed, None))


# -- chunks of fixed steps (formulations/_moving_grid_newton.py) ---------------------------------
def _ramped(name):
    """A scene whose inclination ramps up and then steps down within the run."""
    import dataclasses
    sc = lcp_basal.get_scene(name)
    th = sc.protocol.schedule[0][1]
    proto = lcp_basal.Protocol.steps([(0.0, th), (0.1, th + 0.8, 0.25), (0.6, th - 0.3)])
    return dataclasses.replace(sc, protocol=proto)


@pytest.fixture
def chunk_spy(monkeypatch):
    """The chunks the one-call runner took: ``(j0, j1, steps, reason)``."""
    pytest.importorskip("numba", reason="numba is not installed: chunks need compiled kernels")
    from lcp_basal_formulations import _moving_grid_newton as mn
    calls = []
    take = mn.NewtonChunks.take

    def counted(self, state, times, j0, j1):
        block = take(self, state, times, j0, j1)
        calls.append((j0, j1, block.n, block.reason))
        return block

    monkeypatch.setattr(mn.NewtonChunks, "take", counted)
    return calls


def _one_call_runs(scene, mode, **kw):
    """The per-step one-call run and the chunked one (the default)."""
    kw = dict(dict(cells=N, progress=False, solver_options={"one_call": mode}), **kw)
    slow = lcp_basal.simulate(scene, "moving_grid", "casadi_newton",
                              formulation_options={"chunked": False}, **kw)
    fast = lcp_basal.simulate(scene, "moving_grid", "casadi_newton", **kw)
    return slow, fast


@pytest.mark.parametrize("mode", ["vm", "jit"])
@pytest.mark.parametrize("scene, kw", [
    ("parez-brittle-start", dict(t_end=3.0)),       # brittle start, floor contact
    ("columbia-fragile-start", dict(t_end=1.0)),    # fragile bed (a free rate), walls
    ("parez-stop", dict()),                         # detrains, arrests, rests; Python steps
    ("columbia-decelerating", dict(t_end=1.0)),
    ("ramped", dict(t_end=1.0)),                    # theta(t) changes within chunks
])
def test_one_call_chunks_equal_the_per_step_one_call_bitwise(chunk_spy, mode, scene, kw):
    """The chunked one-call route (the loop hands the runner consecutive fixed steps) records
    every number, mode, status and saved profile of the per-step one-call route to the bit;
    the steps it leaves (starts from rest, one calls above tol) are the per-step route's."""
    from same_run import assert_same_steps
    if mode == "jit" and onecall.compiler() is None:
        pytest.skip("no C compiler: the jit chunks call a compiled library")
    sc = _ramped("trento-brittle-start") if scene == "ramped" else scene
    slow, fast = _one_call_runs(sc, mode, **kw)
    assert fast.success and slow.success
    assert fast.message == slow.message
    assert_same_steps(slow, fast)
    taken = sum(c[2] for c in chunk_spy)
    assert taken >= 0.8 * fast.status.size, chunk_spy[:5]


def test_a_one_call_above_tol_leaves_the_step_to_the_python_iteration(chunk_spy):
    """With one Newton iteration and one step length the one call rarely meets tol: the chunks
    stop there, the per-step route's Python iteration takes the step, and the run is the
    per-step run's to the bit."""
    from same_run import assert_same_steps
    kw = dict(t_end=0.2, solver_options={"one_call": "vm", "one_call_iterations": 1,
                                         "one_call_steps": 1})
    slow, fast = _one_call_runs("columbia-decelerating", "vm", **kw)
    assert fast.success
    assert_same_steps(slow, fast)
    assert any(c[3] == "one call above tol" for c in chunk_spy)


def test_one_call_chunks_are_offered_only_for_the_one_call_settings():
    pytest.importorskip("numba", reason="numba is not installed: chunks need compiled kernels")
    from lcp_basal_formulations._moving_grid_newton import NewtonChunks
    sc = lcp_basal.get_scene("columbia-decelerating")
    form = MovingGrid(cells=N)
    for opts, chunked in (({"one_call": "vm"}, True), ({"one_call": "cached"}, True),
                          ({}, False), ({"one_call": "vm", "merit": "min"}, False),
                          ({"one_call": "vm", "jacobian": "fd"}, False)):
        s = registry.solver("casadi_newton", **opts)
        got = form.fixed_chunks(sc, s, s.prepare())
        assert isinstance(got, NewtonChunks) == chunked, opts
    s = registry.solver("casadi_newton", one_call="vm")
    assert MovingGrid(cells=N, chunked=False).fixed_chunks(sc, s, s.prepare()) is None
    assert MovingGrid(cells=N, kernel="python").fixed_chunks(sc, s, s.prepare()) is None


def test_identical_chunked_one_call_runs_are_bit_identical_in_any_order():
    from same_run import assert_same_steps
    pytest.importorskip("numba", reason="numba is not installed: chunks need compiled kernels")
    kw = dict(t_end=0.5, dt=0.01, cells=N, progress=False, solver_options={"one_call": "vm"})
    a = lcp_basal.simulate("parez-stop", "moving_grid", "casadi_newton", **kw)
    lcp_basal.simulate("columbia-decelerating", "moving_grid", "casadi_newton", **kw)
    b = lcp_basal.simulate("parez-stop", "moving_grid", "casadi_newton", **kw)
    assert_same_steps(a, b)


# -- the Jacobian the moving grid states (MovingGridStep.F_jac_p) ----------------------------------
def _structure_ids():
    from test_newton_moving_grid import STRUCTURES
    return STRUCTURES, ["{}{}{}{}".format("fragile" if s["fragile"] else "brittle",
                                          "-floor" if s["floor"] else "",
                                          "-rest" if s["from_rest"] else "",
                                          "-walls" if s["walls"] else "") for s in STRUCTURES]


@pytest.mark.parametrize("structure", _structure_ids()[0], ids=_structure_ids()[1])
def test_the_stated_jacobian_equals_casadi_ad_at_random_states(structure):
    """At random steps of every structure and random z (rates of either sign, so h also meets
    the h_arrest clamp) the stated F' equals CasADi's AD of F to 1e-12 of each row's largest
    entry, with the same sparsity, and its F is the traced F to the bit."""
    import casadi as ca
    from test_newton_moving_grid import random_step
    from lcp_basal_formulations.moving_grid import _symbolic_residual
    rng = np.random.default_rng(abs(hash(tuple(structure.values()))) % 2 ** 32 + 11)
    for _ in range(3):
        step = random_step(rng, **structure)
        zs, ps = ca.SX.sym("z", step.n), ca.SX.sym("p", step.p.size)
        F = ca.SX(_symbolic_residual(step.structure)(zs, ps))
        Fs, Js = step.F_jac_p(zs, ps)
        ad = ca.Function("ad", [zs, ps], [F, ca.jacobian(F, zs)])
        st = ca.Function("stated", [zs, ps], [Fs, Js])
        assert ca.jacobian(F, zs).sparsity() == ca.SX(Js).sparsity()
        for _ in range(5):
            z = rng.standard_normal(step.n)
            z[step.N:] = rng.uniform(-2.0, 2.0, step.n - step.N)
            Fa, Ja = (np.array(x) for x in ad(z, step.p))
            Fb, Jb = (np.array(x) for x in st(z, step.p))
            np.testing.assert_array_equal(Fa, Fb)
            size = np.abs(Ja).max(axis=1, keepdims=True)
            assert np.all(np.abs(Jb - Ja) <= 1e-12 * size)


def test_one_call_with_the_stated_jacobian_agrees_with_ad_and_enumeration():
    """The one call with the stated F' (the default) and with AD: fewer instructions, the same
    iterations, answers within round-off of each other and within the verdict's tol of the
    exact step; the Solution says which Jacobian."""
    form, states = _states("parez-stop", steps=6)
    enum = registry.solver("enumeration")
    stated = registry.solver("casadi_newton", one_call="vm")
    ad = registry.solver("casadi_newton", one_call="vm", one_call_jacobian="ad")
    s1, s2 = stated.prepare(), ad.prepare()
    for scene, state, t in states[1:]:
        posed = form.pose(scene, state, t + 0.01, 0.01)
        a, b, c = stated.solve(posed, None, s1), ad.solve(posed, None, s2), enum.solve(posed)
        assert a.info["one_call"] and b.info["one_call"]
        assert a.info["jacobian"] == "stated (one call)"
        assert b.info["jacobian"] == "casadi AD (one call)"
        assert a.iterations == b.iterations
        ha, hb, hc = (posed.unpack(x.z)[1] for x in (a, b, c))
        scale = max(posed.h_n, hc, posed.h_scale)
        assert abs(ha - hb) <= 1e-12 * scale and abs(ha - hc) <= 1e-8 * scale
        np.testing.assert_allclose(a.z, b.z, rtol=0, atol=1e-10 * np.abs(b.z).max())
    count = [onecall.build(posed, compile="no", jacobian=j).function.find_function(
        "newton_full").n_instructions() for j in ("auto", "ad")]
    assert count[0] < 0.8 * count[1]
    with pytest.raises(SettingError, match="one_call_jacobian"):
        registry.solver("casadi_newton", one_call_jacobian="given")


def test_a_negated_border_column_is_solved_by_negation_to_the_bit(monkeypatch):
    """The elimination sweeps the d column (the negation of the e column in the momentum rows)
    only once; IEEE negation commutes with the sweep's operations, so the answer is the full
    sweep's to the bit, with fewer instructions."""
    form, states = _states("trento-brittle-start", steps=3)   # brittle: e and d
    scene, state, t = states[-1]
    posed = form.pose(scene, state, t + 0.01, 0.01)
    once = onecall.build(posed, compile="no")
    monkeypatch.setattr(onecall, "_negates", lambda a, b: False)
    twice = onecall.build(posed, compile="no")
    za, pa, ia = once(posed.x0, posed.p, posed.lb, posed.ub)
    zb, pb, ib = twice(posed.x0, posed.p, posed.lb, posed.ub)
    np.testing.assert_array_equal(za, zb)
    assert (pa, ia) == (pb, ib)
    n = [b.function.find_function("newton_full").n_instructions() for b in (once, twice)]
    assert n[0] < n[1]


def test_the_benchmark_measures_the_one_call_through_simulate():
    """lcp_basal.bench.compiled's newton-loop rows and targets (a smoke test: no timing is
    asserted; the quick run: the virtual machine on two cases at N = 200, a few seconds)."""
    pytest.importorskip("numba", reason="numba is not installed: chunks need compiled kernels")
    from lcp_basal.bench import compiled
    rows = compiled.newton_loop_rows(quick=True, repeats=1)
    assert {(r["case"], r["kernel"], r["route"]) for r in rows} == {
        ("trento", "vm", "chunked"), ("columbia", "vm", "chunked")}
    # (one repeat: a cost is positive, or NaN where the load drowned the difference)
    assert all(r["ok"] and r["N"] == 200 and (np.isnan(r["cost"]) or r["cost"] > 0)
               for r in rows)
    t = compiled.newton_targets(rows)
    assert [x["target"].split("(")[1].split(",")[0] for x in t] == ["one_call=vm"] * 2
    assert all(x["pair"] == "moving_grid/casadi_newton" for x in t)
