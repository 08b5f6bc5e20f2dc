"""Adaptive time stepping (``simulate(..., rtol=...)``, :mod:`lcp_basal.stepping`).

Every accuracy check is against the analytic ladder of DESIGN.md section 2 (the similarity
solution (5.16)-(5.18), the series solution (5.3)-(5.6) and its ``t_d``), with the tolerance
stated; orders are observed from the error against the number of solves.
"""

import math
import warnings

import numpy as np
import pytest

import lcp_basal
from lcp_basal import ConvergenceError, SceneError, SettingError, scales
from lcp_basal.bench.cases import series_of
from lcp_basal.bench.cases import similarity_of as similarity
from lcp_basal.bench.cases import stopping_of as stopping
from lcp_basal.scene import builtin_scene, scene_from_dict

PAREZ = builtin_scene("parez-brittle-start")
FRAGILE = builtin_scene("parez-fragile-start")
STOP = builtin_scene("parez-stop")


def sim_error(res, t):
    sim = similarity(res.scene)
    return max(abs(res.at("h", t) / sim.h(t) - 1.0),
               abs(res.at("surface_velocity", t) / sim.surface_velocity(t) - 1.0))


def order(errors, costs):
    """Observed order of the error against the cost (least squares in log-log)."""
    return -np.polyfit(np.log(costs), np.log(errors), 1)[0]


# ------------------------------------------------------------------------------------------
# accuracy and order against the closed forms


def test_similarity_second_order_in_cost():
    errs, costs = [], []
    for rtol in (1e-4, 1e-5, 1e-6):
        res = lcp_basal.simulate(PAREZ, t_end=10.0, rtol=rtol, cells=1600, save_times=())
        assert res.success
        errs.append(abs(res.h[-1] / similarity(PAREZ).h(10.0) - 1.0))
        costs.append(res.solves.sum())
    # the error falls with the tolerance (1.3-1.7 rtol here) and as cost^-2: measured 1.88
    # over this range, 1.98 from 1e-4 to 1e-7 (the u(0) error stops at the grid's ~1e-6)
    assert errs[-1] < 3e-6
    assert order(errs, costs) >= 1.85, (errs, costs)


def test_similarity_reaches_1e_6():
    """Acceptance: relative error in h and in the surface velocity at 10 s <= 1e-6 (the
    spatial error of u(0) is ~3e-6 at N = 800, hence N = 3200)."""
    res = lcp_basal.simulate(PAREZ, t_end=10.0, rtol=1e-7, cells=3200, save_times=())
    assert sim_error(res, 10.0) <= 1e-6


def test_first_step_error_is_gone():
    """With fixed steps the first step from rest is 1.74 times the similarity thickness at any
    dt (the error at 2 s does not fall below a dt-independent share); the graded adaptive start
    leaves an error at 2 s that falls in proportion to rtol."""
    sim = similarity(PAREZ)
    for dt in (0.1, 0.01):
        res = lcp_basal.simulate(PAREZ, t_end=2 * dt, dt=dt, cells=200, save_times=())
        assert res.h[1] / sim.h(dt) == pytest.approx(1.74, abs=0.02)
    e = {}
    for rtol in (1e-4, 1e-6):
        res = lcp_basal.simulate(PAREZ, t_end=2.0, rtol=rtol, cells=800, save_times=())
        e[rtol] = sim_error(res, 2.0)
        # the first step's error is within the absolute tolerance of the scene's length
        L = scales.reference_thickness(PAREZ)
        assert abs(res.h[1] - sim.h(res.t[1])) <= 2.0 * rtol * L
    assert e[1e-6] < e[1e-4] / 30.0, e


def test_series_second_order_in_cost():
    ser = series_of(FRAGILE)
    errs, costs = [], []
    for rtol in (1e-4, 1e-5, 1e-6):
        res = lcp_basal.simulate(FRAGILE, t_end=5.0, rtol=rtol, cells=200, save_times=(5.0,))
        errs.append(abs(res.at("surface_velocity", 5.0) / ser.surface_velocity(5.0) - 1.0))
        costs.append(res.solves.sum())
        assert [e.kind for e in res.events][:1] == ["start"]
    assert errs[-1] < 2e-6
    assert order(errs, costs) >= 1.8, (errs, costs)


def test_stopping_t_d_located_to_1e_5():
    """Acceptance: t_d within 1e-5 relative of the series value at rtol = 1e-7 (the series is
    exact before t_d: h is constant), located as an event, not read off the steps."""
    res = lcp_basal.simulate(STOP, t_end=7.0, rtol=1e-7, cells=400, save_times=())
    switches = [e for e in res.events if e.kind == "switch"]
    assert [(e.before, e.after) for e in switches] == [("floor", "detrain"),
                                                       ("detrain", "rest")]
    t_d = switches[0].t
    assert abs(t_d / stopping(STOP).t_d - 1.0) <= 1e-5
    assert switches[0].uncertainty <= 1e-7 * 7.0
    # the arrest agrees with the stopping approximation (5.22) to its own accuracy (~1e-3)
    t_a = switches[1].t
    assert abs(t_a / stopping(STOP).t_a - 1.0) < 2e-3
    # the flow is at rest from the arrest on, exactly
    after = res.t > t_a + switches[1].uncertainty
    assert np.all(res.h[after] == 0.0) and np.all(res.mode[after] == "rest")


@pytest.mark.slow
def test_stopping_t_a_against_a_converged_fixed_step_reference():
    """t_a at rtol = 1e-7 against fixed steps Richardson-extrapolated (the benchmark's
    converged reference, independent of the adaptive code)."""
    from lcp_basal.bench.cases import event_times
    ta = {}
    for dt in (0.002, 0.001):
        r = lcp_basal.simulate(STOP, t_end=7.0, dt=dt, cells=400, save_times=())
        ta[dt] = event_times(r)["t_a"]
    ref = 2.0 * ta[0.001] - ta[0.002]
    res = lcp_basal.simulate(STOP, t_end=7.0, rtol=1e-7, cells=400, save_times=())
    t_a = [e for e in res.events if e.after == "rest"][0].t
    assert abs(t_a / ref - 1.0) <= 1e-5 + abs(ta[0.001] - ta[0.002]) / ref


def steep_scene(ratio=50.0):
    """Parez's brittle start over its floor with (tan theta - tan phi_e)/(tan phi_e -
    tan phi_c) = ``ratio``: the first fixed step from rest is ~10 times too thick."""
    tt, tc = math.tan(math.radians(17.0)), 0.26
    te = (tt + ratio * tc) / (ratio + 1.0)
    d = PAREZ.to_dict()
    d["name"], d["bed"]["tan_phi_e"] = "steep", te
    sc = scene_from_dict(d)
    t_floor = similarity(sc).time_to_reach(sc.H)
    d["run"].update(t_end=2.0 * t_floor, dt=t_floor / 10.0, save_times=[])
    return scene_from_dict(d), t_floor


def test_steep_brittle_start_floor_contact_within_1_percent():
    scene, t_floor = steep_scene(50.0)
    fixed = lcp_basal.simulate(scene, dt=t_floor / 100.0, cells=200)
    k = int(np.flatnonzero(fixed.mode == "floor")[0])
    assert fixed.t[k] < 0.75 * t_floor  # 30 % early with fixed steps
    res = lcp_basal.simulate(scene, rtol=1e-3, cells=200)
    contact = [e for e in res.events if e.after == "floor"]
    assert len(contact) == 1 and contact[0].before == "entrain"
    assert abs(contact[0].t / t_floor - 1.0) < 0.01
    assert res.events[0].kind == "start" and res.events[0].after == "entrain"


# ------------------------------------------------------------------------------------------
# every posing formulation, the events, the results


@pytest.mark.parametrize("pair", [("moving_grid", "enumeration"), ("moving_grid", "josephy"),
                                  ("moving_grid_linear", "enumeration"),
                                  ("moving_grid_linear", "osqp"), ("fixed_grid", "osqp")])
def test_every_posing_formulation_runs_adaptively(pair):
    """Each formulation that poses steps runs with rtol, its steps pass the verdict, and it
    agrees with moving_grid/enumeration to its own discretisation error (the fixed grid's
    front is a staircase of its cells; moving_grid_linear lags its coefficients)."""
    f, s = pair
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", lcp_basal.ValidityWarning)
        res = lcp_basal.simulate(STOP, f, s, t_end=7.0, rtol=1e-3, cells=50, save_times=())
    assert res.success and np.all(res.steps_ok)
    ref = lcp_basal.simulate(STOP, t_end=7.0, rtol=1e-3, cells=50, save_times=())
    sw = {(e.before, e.after): e.t for e in res.events if e.kind == "switch"}
    ref_sw = {(e.before, e.after): e.t for e in ref.events if e.kind == "switch"}
    assert set(sw) == set(ref_sw) == {("floor", "detrain"), ("detrain", "rest")}
    tol = 0.2 if f == "fixed_grid" else 0.01
    for k, t in ref_sw.items():
        assert abs(sw[k] / t - 1.0) < tol, (k, sw[k], t)


def test_regularized_is_refused_with_the_reason():
    with pytest.raises(SettingError, match="solve_ivp"):
        lcp_basal.simulate(STOP, "regularized", t_end=0.1, rtol=1e-3)


@pytest.mark.parametrize("kw, match", [({"rtol": 0.0}, "rtol = 0.0"),
                                       ({"rtol": -1e-3}, "rtol"),
                                       ({"rtol": float("nan")}, "rtol"),
                                       ({"rtol": 1e-3, "atol": 2.0}, "atol = 2.0"),
                                       ({"atol": 1e-3}, "without rtol"),
                                       ({"rtol": True}, "rtol")])
def test_bad_tolerances_are_refused(kw, match):
    with pytest.raises(SceneError, match=match):
        lcp_basal.simulate(STOP, t_end=0.1, **kw)


def test_fixed_steps_unchanged_by_the_adaptive_code():
    """Without rtol the loop takes the fixed grid of steps, exactly (t_k = k dt)."""
    res = lcp_basal.simulate(STOP, t_end=0.5, dt=0.05, cells=20, save_times=())
    assert np.array_equal(res.t, 0.05 * np.arange(11))
    assert res.events == () and not res.adaptive


def test_identical_adaptive_runs_are_bit_identical():
    a = lcp_basal.simulate(STOP, t_end=7.0, rtol=1e-4, cells=40, save_times=(2.0,))
    b = lcp_basal.simulate(STOP, t_end=7.0, rtol=1e-4, cells=40, save_times=(2.0,))
    for name in ("t", "h", "surface_velocity", "basal_shear_rate"):
        assert np.array_equal(getattr(a, name), getattr(b, name))
    assert a.events == b.events


def test_landmarks_and_save_times_are_landed_on():
    scene = builtin_scene("columbia-decelerating")
    bps = scene.protocol.breakpoints()
    res = lcp_basal.simulate(scene, t_end=2.0, rtol=1e-3, cells=40, save_times=(0.3, 1.7))
    for t in (0.3, 1.7, 2.0) + tuple(b for b in bps if b < 2.0):
        assert np.any(res.t == t), t
    assert np.all(np.diff(res.t) > 0.0)
    assert sorted(p.t for p in res.profiles)[1:-1] == [0.3, 1.7]
    assert [e.t for e in res.events if e.kind == "inclination"] == [b for b in bps if b < 2.0]


def test_events_and_step_sizes_are_in_the_result_files(tmp_path):
    res = lcp_basal.simulate(STOP, t_end=7.0, rtol=1e-4, cells=40, save_times=(),
                             out=tmp_path / "run")
    assert (tmp_path / "run" / "step_size.png").is_file()
    back = lcp_basal.Result.open(tmp_path / "run")
    assert back.events == res.events and len(back.events) == 2
    assert np.array_equal(back.step_size, np.diff(back.t))
    assert back.settings["rtol"] == 1e-4 and back.settings["atol"] == 1e-4
    import json
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert [e["after"] for e in summary["events"]] == ["detrain", "rest"]
    import xarray as xr
    with xr.open_dataset(tmp_path / "run" / "result.nc", engine="h5netcdf") as ds:
        assert json.loads(ds.attrs["events_json"])[0]["before"] == "floor"
        assert ds.attrs["rtol"] == 1e-4


# ------------------------------------------------------------------------------------------
# robustness


def test_step_size_collapse_is_a_typed_error(install_plugins):
    """A solver that never succeeds: the step shrinks, and the run stops with a
    ConvergenceError that says the step collapsed and why, after a bounded number of tries."""
    install_plugins(("always_fails", "fake_plugins:AlwaysFails"))
    with pytest.raises(ConvergenceError, match="collapsed") as info:
        lcp_basal.simulate(STOP, solver="always_fails", t_end=1.0, rtol=1e-3, cells=20)
    assert "the last attempt failed" in str(info.value)
    partial = info.value.partial
    assert partial is not None and not partial.success and partial.t.size == 1


def test_max_steps_bounds_an_adaptive_run():
    with pytest.raises(ConvergenceError, match="max_steps = 5"):
        lcp_basal.simulate(STOP, t_end=7.0, rtol=1e-6, cells=20, max_steps=5)


def test_cli_runs_adaptively_and_prints_the_events(tmp_path, capsys):
    from lcp_basal.cli import main
    rc = main(["run", "parez-stop", "--t-end", "7", "--rtol", "1e-4", "--cells", "30",
               "--out", str(tmp_path / "a"), "--no-progress"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "switch floor -> detrain" in out and "switch detrain -> rest" in out
    assert (tmp_path / "a" / "step_size.png").is_file()


def test_cli_refuses_a_bad_rtol_with_exit_2(tmp_path, capsys):
    from lcp_basal.cli import main
    rc = main(["run", "parez-stop", "--rtol", "2", "--out", str(tmp_path / "b")])
    err = capsys.readouterr().err
    assert rc == 2 and "rtol = 2.0 must be a number in [1e-10, 0.5]" in err
    assert "Traceback" not in err


def test_a_long_step_to_a_spurious_arrest_is_not_taken():
    """A long step can have two solutions, a detrainment and an arrest: josephy found the
    arrest at t = 5.13 s where the flow stops at 6.16 s; an arrest is now taken only when the
    two half steps to it arrest too."""
    ref = lcp_basal.simulate(STOP, t_end=7.0, rtol=1e-2, cells=50, save_times=())
    res = lcp_basal.simulate(STOP, solver="josephy", t_end=7.0, rtol=1e-2, cells=50,
                             save_times=())
    t_a = [e.t for e in res.events if e.after == "rest"]
    t_ref = [e.t for e in ref.events if e.after == "rest"]
    assert len(t_a) == len(t_ref) == 1
    assert abs(t_a[0] / t_ref[0] - 1.0) < 0.01


def test_an_adaptive_run_shorter_than_the_scenes_dt_is_not_refused():
    """With rtol the scene's dt is only the first step tried: a run shorter than it runs (with
    fixed steps the same t_end is refused: dt > t_end)."""
    res = lcp_basal.simulate(STOP, t_end=0.001, rtol=1e-3, cells=20, save_times=())
    assert res.success and res.t[-1] == 0.001
    with pytest.raises(SceneError, match="longer than t_end"):
        lcp_basal.simulate(STOP, t_end=0.001, cells=20, save_times=())
