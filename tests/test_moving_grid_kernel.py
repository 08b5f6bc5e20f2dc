"""The compiled exact route of moving_grid + enumeration against its numpy reference.

The kernels (:mod:`lcp_basal_formulations._moving_grid_kernel`) compute the reduced map
``g(h)``, the momentum solution, the core's residuals and the read's profile in compiled loops;
the numpy reference (``MovingGridStep`` with ``kernels=None``: LAPACK ``gtsv``, the
``_Equations`` methods, ``box_residuals``) stays the definition. They must agree to round-off at
random states of every structure (walls or not, floor or not, brittle or fragile, from rest or
not). Tolerances (stated per check) are relative to the size of the compared quantity's terms
(the tridiagonal solves differ: Thomas without pivoting against gtsv with pivoting). No timing
is asserted (speed is measured in ``lcp-basal bench``).
"""

import math

import numpy as np
import pytest

import lcp_basal
from lcp_basal.errors import SettingError, SolverUnavailable
from lcp_basal.problems import residuals as core_residuals
from lcp_basal.solvers import enumeration as enum_mod
from lcp_basal_formulations import _moving_grid_kernel as K
from lcp_basal_formulations.moving_grid import MovingGrid, MovingGridStep
from lcp_basal import _compiled


@pytest.fixture(scope="module")
def kernels():
    pytest.importorskip("numba", reason="numba is not installed: only the numpy path exists")
    k = K.get("numba")
    assert k is not None
    return k


def random_step(rng, *, fragile, floor, from_rest, walls, kernels=None, N=None):
    """A MovingGridStep with random (valid) numbers for the given structure, twice: with the
    compiled kernels and without (the numpy reference), on the same numbers."""
    N = int(rng.integers(8, 300)) if N is None else N
    tpc = rng.uniform(0.2, 0.6)
    tpe = tpc if fragile else tpc + rng.uniform(1e-3, 0.3)
    tt = rng.uniform(0.0, 1.5 * tpe)
    theta = math.atan(tt)
    h_n = 0.0 if from_rest else 10.0 ** rng.uniform(-3, 0)
    v_n = np.zeros(N) if from_rest else rng.uniform(0.0, 2.0, N) * (1 - np.arange(N) / N)
    dt = 10.0 ** rng.uniform(-4, -1)
    H = (h_n if h_n > 0 else 0.01) * rng.uniform(1.0, 5.0) if floor else None
    scale = max(h_n, 1e-3)
    kw = dict(tan_theta=tt, g_perp=9.81 * math.cos(theta), tan_phi_c=tpc, tan_phi_e=tpe,
              chi=rng.uniform(0.3, 2.0), D=10.0 ** rng.uniform(-3, -1),
              wall=rng.uniform(0.5, 10.0) if walls else 0.0, H=H, h_scale=scale,
              h_arrest=1e-3 * scale)
    return (MovingGridStep(v_n, h_n, dt, kernels=kernels, **kw),
            MovingGridStep(v_n, h_n, dt, **kw))


STRUCTURES = [dict(fragile=f, floor=fl, from_rest=r, walls=w)
              for f in (False, True) for fl in (False, True) for r in (False, True)
              for w in (False, True)]
IDS = ["{}{}{}{}".format("fragile" if s["fragile"] else "brittle", "-floor" if s["floor"] else "",
                         "-rest" if s["from_rest"] else "", "-walls" if s["walls"] else "")
       for s in STRUCTURES]


@pytest.mark.parametrize("structure", STRUCTURES, ids=IDS)
def test_compiled_maps_and_residuals_equal_the_numpy_reference(kernels, structure):
    rng = np.random.default_rng(abs(hash(tuple(structure.values()))) % 2**32)
    for trial in range(6):
        fast, ref = random_step(rng, kernels=kernels, **structure)
        assert fast.compiled and not ref.compiled
        k, P, Kg, vn, S = fast.bind({})
        base = max(ref.h_n, ref.h_scale)
        for h in base * 10.0 ** rng.uniform(-1, 0.7, 3):
            v = ref.solve_momentum(h)
            # the momentum solution: Thomas (forward sweep + one back-substitution) against
            # gtsv, to 1e-11 of the largest velocity (both are backward stable on this
            # M-matrix; the difference is their round-off)
            z_fast, z_ref = fast.packed(h, swept=False), ref.pack(v, h)
            vmax = max(np.abs(v).max(), fast.U * 1e-3)
            assert np.max(np.abs(z_fast[:fast.N] - z_ref[:ref.N])) * ref.U <= 1e-11 * vmax
            # the basal shear rate, from the forward sweep's v_{N-1} alone, to 1e-9 of the
            # shear-rate scale max(|gamma_b|, gamma_max, |u_0|/h) (g is a difference of two
            # terms of that size, each carrying the solve's round-off)
            gb_ref = ref.basal_shear_rate(v, h)
            gb_fast = k.shear(P, Kg, vn, k.forward(P, Kg, vn, S, h), h)
            gscale = max(abs(gb_ref), ref.gamma_max(h), abs(v[0]) / h, 1e-300)
            assert abs(gb_fast - gb_ref) <= 1e-9 * gscale
            assert k.reduced(P, Kg, vn, S, h, True) == pytest.approx(
                gb_fast - ref.gamma_max(h), rel=1e-14, abs=1e-14 * gscale)
            # the rates' tail: the same formulas on the same h (the floor multiplier through
            # gamma_b, hence to the same 1e-9)
            tail = ref.N
            np.testing.assert_allclose(z_fast[tail:], z_ref[tail:], rtol=1e-9,
                                       atol=1e-9 * np.abs(z_ref[tail:]).max() + 1e-300)
            # the core's residuals: at the momentum solution (round-off level, where the
            # allowance decides: compared absolutely, to 1e-9 of the verdict's scale) and at
            # perturbed points (O(1e-3 .. 1) residuals: to 1e-9 relative)
            for scale in (0.0, 1e-6, 1e-3, 0.3):
                z = z_ref * (1.0 + scale * rng.standard_normal(z_ref.size))
                a, b = fast.residuals(z), ref.residuals(z)
                for name in ("natural", "feasibility", "complementarity", "equations",
                             "scaled"):
                    x, y = getattr(a, name), getattr(b, name)
                    assert x == pytest.approx(y, rel=1e-9, abs=1e-9 * (scale > 0) + 1e-10), \
                        (trial, h, scale, name, x, y)


def test_residuals_of_unusable_answers(kernels):
    rng = np.random.default_rng(3)
    fast, ref = random_step(rng, fragile=False, floor=True, from_rest=False, walls=True,
                            kernels=kernels)
    z = ref.pack(ref.solve_momentum(ref.h_n), ref.h_n)
    z[3] = np.nan
    assert fast.residuals(z).scaled == ref.residuals(z).scaled == math.inf
    from lcp_basal.errors import ProblemDataError
    with pytest.raises(ProblemDataError, match="entries"):
        fast.residuals(z[:-1])


def test_the_kernel_round_off_allowance_is_the_core_s():
    assert K.ROUNDOFF_ULPS == core_residuals.ROUNDOFF_ULPS


SCENES = ["trento-brittle-start", "parez-fragile-start", "parez-stop",
          "columbia-decelerating", "parez-brittle-start", "columbia-fragile-start"]


@pytest.mark.parametrize("scene", SCENES)
def test_compiled_runs_equal_numpy_runs(kernels, scene):
    """Whole runs (N = 64, the scene's dt, a quarter of its duration): the same modes and
    evaluations per step (but on 1 % of the steps), h and the surface velocity to 1e-11 relative (round-off, carried
    over the steps), every step judged by the core."""
    sc = lcp_basal.get_scene(scene)
    kw = dict(cells=64, t_end=sc.run.t_end / 4, progress=False)
    a = lcp_basal.simulate(sc, "moving_grid", formulation_options={"kernel": "python"}, **kw)
    b = lcp_basal.simulate(sc, "moving_grid", formulation_options={"kernel": "numba"}, **kw)
    assert a.success and b.success
    assert list(a.mode) == list(b.mode)
    # the same searches, but round-off can move a stagnating secant search by an evaluation
    # (or send it to the bracketing, whose evaluations then add to the compiled attempt's)
    differ = a.iterations != b.iterations
    assert differ.mean() <= 0.01, np.flatnonzero(differ)
    assert np.max(np.abs(a.h - b.h)) <= 1e-11 * np.abs(a.h).max()
    us = np.abs(a.surface_velocity).max()
    assert np.max(np.abs(a.surface_velocity - b.surface_velocity)) <= 1e-11 * us
    assert np.nanmax(b.residual) <= 1e-9


def test_compiled_route_keeps_its_buffers_in_the_session(kernels):
    sc = lcp_basal.get_scene("columbia-decelerating")
    form = MovingGrid(cells=32)
    state = form.initial_state(sc)
    step = form.pose(sc, state, 0.005, 0.005)
    solver = lcp_basal.registry.solver("enumeration")
    session = solver.prepare()
    first = solver.solve(step, None, session)
    # from a steady state the last rate is 0: no prediction, the Python search decides
    assert first.status.ok and first.info["kernel"] == "python"
    assert ("moving_grid.workspace", 32) in session.store
    ws = session.store[("moving_grid.workspace", 32)]
    state1 = form.read(sc, state, step, first, 0.005)
    step = form.pose(sc, state1, 0.01, 0.005)
    sol = solver.solve(step, None, session)
    assert sol.status.ok and sol.info["mode"] == "detrain" and sol.info["kernel"] == "numba"
    assert session.store[("moving_grid.workspace", 32)] is ws      # the same buffers
    # the same step solved without a session (a private workspace): the same answer
    again = form.pose(sc, state1, 0.01, 0.005)
    np.testing.assert_array_equal(solver.solve(again).z, sol.z)


def test_python_path_and_missing_compiler(monkeypatch):
    """kernel='python' runs the numpy reference; without numba, 'auto' does the same and
    'numba' is refused with the install hint."""
    sc = lcp_basal.get_scene("columbia-decelerating")
    form = MovingGrid(cells=16, kernel="python")
    step = form.pose(sc, form.initial_state(sc), 0.005, 0.005)
    assert not step.compiled
    monkeypatch.setattr(K.KERNELS, "_compiled", None)
    monkeypatch.setattr(_compiled, "_MODULE", [None])
    auto = MovingGrid(cells=16)
    step = auto.pose(sc, auto.initial_state(sc), 0.005, 0.005)
    assert not step.compiled
    r = lcp_basal.simulate(sc, auto, t_end=0.05, progress=False)
    assert r.success
    with pytest.raises(SolverUnavailable, match=r"pip install lcp_basal\[numba\]"):
        lcp_basal.simulate(sc, MovingGrid(cells=16, kernel="numba"), t_end=0.05,
                           progress=False)


def test_kernel_setting_is_checked():
    with pytest.raises(SettingError, match="kernel = 'fast'.*'auto'.*'numba'.*'python'"):
        MovingGrid(kernel="fast")


def test_compile_time_is_reported(kernels):
    stats = K.compile_stats()
    assert stats["seconds"] > 0 and stats["numba"] and isinstance(stats["cache_hit"], bool)


def test_round_off_stagnation_keeps_a_point_past_the_sign_change():
    """A noisy r(h) need not change sign where |r| is smallest: the nearest point past the
    sign change is kept when it lies in the best point's round-off band, else the bracketing
    search decides (None)."""
    hn, band = 1.0, enum_mod._ROUNDOFF
    assert enum_mod._stagnated(hn, 0.9, None) is None
    assert enum_mod._stagnated(hn, 0.9, 0.8) == 0.9           # far beyond the best point
    near = 0.9 * (1 + band)                                    # far nearer h_n, in the band
    assert enum_mod._stagnated(hn, 0.9, near) == near
    assert enum_mod._stagnated(hn, 0.9, 0.95) is None          # far nearer h_n, outside it


#: Module-level code caches allowed in the kernel module: none (its compiled namespace is the
#: lcp_basal._compiled.Kernel instance KERNELS, which holds nothing of a problem or a run).
KERNEL_CODE_CACHES: set = set()


def test_no_module_state_in_the_kernel_module_and_the_batch():
    """The rule of tests/test_sessions.py for the solvers, applied to the kernel module and
    simulate_batch: no module-level mutable state but the listed code caches (the buffers of
    a run live in its session or its batch call)."""
    import pathlib
    from test_sessions import _module_level_mutables
    import lcp_basal.batch as batch
    found = [n for n in _module_level_mutables(pathlib.Path(K.__file__))
             if n not in KERNEL_CODE_CACHES]
    found += _module_level_mutables(pathlib.Path(batch.__file__))
    assert not found, found
