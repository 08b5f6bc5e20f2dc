"""Parameter sweeps (issue 16): labelled results, the sweep engine on local processes, refusals
before any member runs, resumable output (a real SIGINT), and the ``lcp-basal sweep`` command.

The Dask engine is tested in ``tests/test_sweep_dask.py``. Members are short runs (tens of
steps on 20-40 cells); what is checked is that a member is the same run as a separate
``simulate`` call (bit for bit), that derived quantities agree with the analytic references
of DESIGN.md section 2 where there is one, and that the files behave.
"""

import json
import math
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import lcp_basal
from lcp_basal.bench.cases import similarity_of, stopping_of
from lcp_basal.errors import LcpBasalError, OutputError, SceneError, SettingError
from lcp_basal.result import Result
from lcp_basal.scene import builtin_scene, scene_from_dict

xr = pytest.importorskip("xarray")

#: short fixed-step settings of parez-stop (floor-bound flow at 17 deg, then theta = 0)
STOP = dict(t_end=8.0, dt=0.1, cells=30)


# ---------------------------------------------------------------------------------------------
# Result.to_xarray


def test_to_xarray_of_an_in_memory_result_has_the_run_with_units_and_settings():
    res = lcp_basal.simulate("parez-stop", t_end=2.0, dt=0.1, cells=20)
    ds = res.to_xarray()
    assert ds.t.attrs["units"] == "s" and ds.h.attrs["units"] == "m"
    assert ds.surface_velocity.attrs["units"] == "m s-1"
    assert ds.h.dims == ("t",) and ds.u.dims == ("t_save", "point")
    assert {"y", "eta", "h_save", "t"} <= set(ds.coords)
    np.testing.assert_array_equal(ds.t.values, res.t)
    np.testing.assert_array_equal(ds.h.values, res.h)
    np.testing.assert_array_equal(ds.surface_velocity.values, res.surface_velocity)
    # statistics of step k sit at t[k]; index 0 is the placeholder
    np.testing.assert_array_equal(ds.residual.values[1:], res.residual)
    names = ds.mode.attrs["flag_meanings"].split()
    assert [names[c] for c in ds.mode.values] == list(res.mode)
    last = res.profiles[-1]
    n = int(ds.n_points.values[-1])
    np.testing.assert_array_equal(ds.u.values[-1, :n], last.u)
    np.testing.assert_array_equal(ds.y.values[-1, :n], last.y)
    # the scene and the plugins' settings travel with the data
    assert scene_from_dict(json.loads(ds.attrs["scene_json"])) == res.scene
    assert ds.attrs["formulation"] == "moving_grid" and ds.attrs["solver"] == "enumeration"
    assert "cells=20" in ds.attrs["formulation_settings"]
    assert json.loads(ds.attrs["settings_json"])["dt"] == 0.1
    assert ds.attrs["outcome"] == "complete" and ds.attrs["success"] == 1


def test_to_xarray_is_the_layout_of_the_streamed_file(tmp_path):
    """The same run in memory and streamed to result.nc: same variables, dimensions, units and
    attribute names, and the same numbers (the timings aside)."""
    mem = lcp_basal.simulate("parez-stop", t_end=2.0, dt=0.1, cells=20).to_xarray()
    on_disk = lcp_basal.simulate("parez-stop", t_end=2.0, dt=0.1, cells=20,
                                 out=tmp_path / "o")
    with on_disk.to_xarray() as disk:
        assert set(disk.variables) == set(mem.variables)
        assert dict(disk.sizes) == dict(mem.sizes)
        assert set(disk.attrs) == set(mem.attrs)
        for name in disk.variables:
            assert disk[name].dims == mem[name].dims
            a, b = disk[name].attrs, mem[name].attrs
            assert set(a) == set(b) and all(np.array_equal(a[k], b[k]) for k in a), name
            if name not in ("setup_time", "solve_time"):
                np.testing.assert_array_equal(disk[name].values, mem[name].values)
        # and what it writes opens again with xarray
        disk.to_netcdf(tmp_path / "copy.nc", engine="h5netcdf")
    with xr.open_dataset(tmp_path / "copy.nc", engine="h5netcdf") as back:
        np.testing.assert_array_equal(back.h.values, mem.h.values)
        assert back.h.attrs["units"] == "m"


def test_to_xarray_keeps_the_located_events_of_an_adaptive_run():
    res = lcp_basal.simulate("parez-stop", t_end=8.0, cells=30, rtol=1e-3)
    events = json.loads(res.to_xarray().attrs["events_json"])
    assert [(e["before"], e["after"]) for e in events] == [("floor", "detrain"),
                                                           ("detrain", "rest")]
    assert events[0]["t"] == res.events[0].t


# ---------------------------------------------------------------------------------------------
# the sweep: members are separate simulate calls


def _member_scene(name, values):
    """The member's scene built independently of the sweep: the base TOML layout with the
    values set by hand."""
    doc = builtin_scene(name).to_dict()
    for key, v in values.items():
        table, field = key.split(".")
        doc[table][field] = v
    return scene_from_dict(doc)


def test_grid_members_equal_separate_simulate_calls_bit_for_bit(tmp_path):
    from lcp_basal.bench.cases import event_times
    params = {"initial.theta_deg": [15.0, 17.0], "floor.H": [5.0, 9.6]}
    ds = lcp_basal.sweep("parez-stop", params, workers=2, out=tmp_path / "sw", progress=False,
                         **STOP)
    assert ds.h_final.dims == ("initial.theta_deg", "floor.H")
    assert ds["floor.H"].attrs["units"] == "m" and ds.t_d.attrs["units"] == "s"
    assert (ds.status.values == "complete").all() and ds.success.values.all()
    for th in params["initial.theta_deg"]:
        for H in params["floor.H"]:
            m = ds.sel({"initial.theta_deg": th, "floor.H": H})
            ref = lcp_basal.simulate(_member_scene("parez-stop", {"initial.theta_deg": th,
                                                                  "floor.H": H}), **STOP)
            got = Result.open(tmp_path / "sw" / "members" / str(m.member_key.values))
            for name in ("t", "h", "surface_velocity", "basal_shear_rate", "residual"):
                np.testing.assert_array_equal(getattr(got, name), getattr(ref, name))
            assert list(got.mode) == list(ref.mode)
            assert float(m.h_final) == ref.h[-1]
            assert float(m.max_surface_velocity) == ref.surface_velocity.max()
            ev = event_times(ref)
            assert float(m.t_d) == ev["t_d"] and float(m.t_a) == ev["t_a"]
            assert float(m.t_floor) == 0.0  # starts floor-bound
    # t_d against the series solution (DESIGN 2: exact before t_d); first order in dt = 0.1 s
    scene = _member_scene("parez-stop", {"initial.theta_deg": 17.0, "floor.H": 9.6})
    t_d = float(ds.t_d.sel({"initial.theta_deg": 17.0, "floor.H": 9.6}))
    assert t_d == pytest.approx(stopping_of(scene).t_d, rel=0.03)
    # the dataset on disk is the one returned
    with xr.open_dataset(tmp_path / "sw" / "sweep.nc", engine="h5netcdf") as disk:
        np.testing.assert_array_equal(disk.h_final.values, ds.h_final.values)
        assert disk["initial.theta_deg"].attrs["units"] == "degree"
        assert list(disk.status.values.ravel()) == ["complete"] * 4


def test_zip_sweep_and_the_time_to_the_floor_against_the_similarity_solution():
    params = {"floor.H": [4.0, 9.6], "run.t_end": [15.0, 40.0]}
    # adaptive steps: the located switch into floor; fixed steps: extrapolated in the step
    ds = lcp_basal.sweep("parez-brittle-start", params, mode="zip", engine="serial", rtol=1e-4,
                         cells=30, progress=False)
    fixed = lcp_basal.sweep("parez-brittle-start", params, mode="zip", engine="serial",
                            dt=0.05, cells=30, progress=False)
    assert ds.h_final.dims == ("member",)
    assert list(ds["floor.H"].values) == [4.0, 9.6] and ds["run.t_end"].attrs["units"] == "s"
    for k, H in enumerate(params["floor.H"]):
        scene = _member_scene("parez-brittle-start", {"floor.H": H})
        exact = similarity_of(scene).time_to_reach(H)   # (5.18) solved for h = H
        assert float(ds.t_floor[k]) == pytest.approx(exact, rel=1e-3)
        assert float(fixed.t_floor[k]) == pytest.approx(exact, rel=1e-2)
        assert float(ds.h_final[k]) == H and str(ds.final_mode.values[k]) == "floor"
    # h ~ t^(2/3) before the floor: t_floor scales as H^(3/2)
    ratio = float(ds.t_floor[1] / ds.t_floor[0])
    assert ratio == pytest.approx((9.6 / 4.0) ** 1.5, rel=0.01)


# ---------------------------------------------------------------------------------------------
# refusals before any member runs; members that cannot run or fail


@pytest.mark.parametrize("params, kw, exc, match", [
    ({"bed.tan_phi_x": [1.0]}, {}, SettingError, r"unknown sweep parameter 'bed.tan_phi_x'"),
    ({"flor.H": [1.0]}, {}, SettingError, r"unknown sweep parameter 'flor.H'"),
    ({"protocol.theta_deg": [30.0, 95.0]}, {}, SceneError,
     r"'protocol.theta_deg' = 95.0 is refused by the scene: .*outside \[0, 90\)"),
    ({"grains.chi": [1.0, -1.0]}, {}, SceneError, r"'grains.chi' = -1.0 .*must be > 0"),
    ({"grains.chi": ["big"]}, {}, SceneError, r"'grains.chi' = 'big' .*a number is required"),
    ({"floor.H": [1e80]}, {}, SceneError, r"no member of the sweep is well-posed.*floor.H"),
    ({"floor.H": [5.0, 9.6], "grains.chi": [1.5]}, {"mode": "zip"}, SettingError,
     r"as many values; got \{'floor.H': 2, 'grains.chi': 1\}"),
    ({"floor.H": [5.0, 5.0]}, {}, SettingError, r"'floor.H' has the value 5.0 twice"),
    ({"floor.H": [5.0]}, {"formulation": "moving_grd"}, LcpBasalError,
     r"unknown formulation 'moving_grd'"),
    ({"floor.H": [5.0]}, {"dtt": 0.1}, SettingError, r"unknown setting\(s\) \['dtt'\]"),
    ({"floor.H": [5.0]}, {"workers": 0}, SettingError, r"workers = 0 must be a positive"),
    ({"floor.H": [5.0]}, {"dt": 20.0}, SceneError, r"no member .*dt = 20 s .*longer than"),
])
def test_refusals_name_the_key_in_one_line_before_any_member_runs(tmp_path, params, kw, exc,
                                                                    match):
    out = tmp_path / "sw"
    with pytest.raises(exc, match=match) as info:
        lcp_basal.sweep("parez-stop", params, out=out, progress=False, **{**STOP, **kw})
    assert "\n" not in str(info.value)
    assert not out.exists()


def test_an_ill_posed_member_is_recorded_and_the_sweep_goes_on(capsys):
    ds = lcp_basal.sweep("trento-brittle-start", {"bed.tan_phi_e": [0.5, 0.7]},
                         engine="serial", t_end=0.5, dt=0.05, cells=20, progress=True)
    captured = capsys.readouterr()
    assert "member" in captured.err and captured.out == ""   # the bar goes to stderr
    assert list(ds.status.values) == ["ill-posed", "complete"]
    assert "tan_phi_e = 0.5 < grains.tan_phi_c = 0.55" in str(ds.message.values[0])
    assert math.isnan(float(ds.h_final[0])) and not bool(ds.success[0])
    assert float(ds.h_final[1]) > 0.0 and bool(ds.success[1])


def test_a_failed_member_keeps_its_partial_result_and_is_not_run_again(tmp_path):
    out = tmp_path / "sw"
    kw = dict(engine="serial", t_end=0.5, dt=0.05, cells=20, progress=False, out=out,
              solver_options={"tol": 1e-300})   # no step can pass the verdict
    ds = lcp_basal.sweep("trento-brittle-start", {"bed.tan_phi_e": [0.6, 0.7]}, **kw)
    assert list(ds.status.values) == ["failed", "failed"] and not ds.success.values.any()
    assert "verdict" in str(ds.message.values[0])
    partial = Result.open(out / "members" / str(ds.member_key.values[0]))
    assert not partial.success and partial.outcome.startswith("failed")
    lines = (out / "journal.log").read_text().splitlines()
    again = lcp_basal.sweep("trento-brittle-start", {"bed.tan_phi_e": [0.6, 0.7]}, **kw)
    assert (out / "journal.log").read_text().splitlines() == lines
    xr.testing.assert_identical(again, ds)


# ---------------------------------------------------------------------------------------------
# resumable and incremental


def test_a_rerun_skips_finished_members_and_an_extended_grid_computes_only_the_new(tmp_path):
    out = tmp_path / "sw"
    kw = dict(engine="serial", progress=False, out=out, **STOP)
    ds = lcp_basal.sweep("parez-stop", {"floor.H": [5.0, 9.6]}, **kw)
    stamps = {p.name: (p.stat().st_ino, p.stat().st_mtime_ns)
              for p in (out / "members").glob("*/result.nc") for p in [p.parent]}
    assert len(stamps) == 2
    again = lcp_basal.sweep("parez-stop", {"floor.H": [5.0, 9.6]}, **kw)
    xr.testing.assert_identical(again, ds)
    assert len((out / "journal.log").read_text().splitlines()) == 2
    # another sweep into the same directory is refused unless asked for
    with pytest.raises(OutputError, match=r"holds another sweep .*pass --force"):
        lcp_basal.sweep("parez-stop", {"floor.H": [5.0, 7.0, 9.6]}, **kw)
    more = lcp_basal.sweep("parez-stop", {"floor.H": [5.0, 7.0, 9.6]}, force=True, **kw)
    journal = [line.split()[1] for line in (out / "journal.log").read_text().splitlines()]
    assert len(journal) == len(set(journal)) == 3
    assert list(more.member_key.values[[0, 2]]) == list(ds.member_key.values)
    for name, stamp in stamps.items():  # the finished members were not written again
        p = out / "members" / name
        assert (p.stat().st_ino, p.stat().st_mtime_ns) == stamp
    np.testing.assert_array_equal(more.h_final.values[[0, 2]], ds.h_final.values)


def _cli(*args, **kw):
    return subprocess.run([sys.executable, "-m", "lcp_basal.cli", *args], capture_output=True,
                          text=True, **kw)


#: four members of about 0.4 s each on one worker: long enough to interrupt after the
#: first (at most two more are in flight then)
SIGINT_SWEEP = ("sweep", "parez-stop", "--param", "initial.theta_deg=15:17.5:4", "--t-end",
                "8", "--dt", "0.001", "--cells", "40", "--workers", "1", "--no-progress")


def test_a_sweep_interrupted_by_sigint_and_rerun_computes_every_member_once(tmp_path):
    out = tmp_path / "sw"
    journal = out / "journal.log"
    proc = subprocess.Popen([sys.executable, "-m", "lcp_basal.cli", *SIGINT_SWEEP, "--out",
                             str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    deadline = time.monotonic() + 120
    while not (journal.is_file() and journal.read_text().strip()):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "no member finished"
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGINT, err
    assert "interrupted by SIGINT after" in err and "rerun the same sweep" in err
    first = journal.read_text().splitlines()
    assert 1 <= len(first) < 4, first
    assert not (out / "sweep.nc").exists()
    assert not list((out / "members").glob(".tmp-*"))   # nothing half-written
    done = _cli(*SIGINT_SWEEP, "--out", str(out))
    assert done.returncode == 0, done.stderr
    assert f"{4 - len(first)} computed now" in done.stdout
    keys = [line.split()[1] for line in journal.read_text().splitlines()]
    assert len(keys) == len(set(keys)) == 4       # every member computed exactly once
    with xr.open_dataset(out / "sweep.nc", engine="h5netcdf") as ds:
        assert ds.sizes["initial.theta_deg"] == 4
        assert (ds.status.values == "complete").all()
        assert sorted(ds.member_key.values) == sorted(keys)


# ---------------------------------------------------------------------------------------------
# the regime map


def test_regime_map_draws_the_loci_of_the_closed_forms(tmp_path):
    from lcp_basal.regime_map import loci_of, plot_regime_map
    ds = lcp_basal.sweep("trento-brittle-start",
                         {"protocol.theta_deg": [38.0, 41.4], "bed.tan_phi_e": [0.6, 0.7]},
                         engine="serial", t_end=1.0, dt=0.05, cells=20, progress=False)
    doc = json.loads(ds.attrs["scene_json"])
    h_e, h_c = loci_of(doc, {"protocol.theta_deg": 41.4, "bed.tan_phi_e": 0.6})
    tt = math.tan(math.radians(41.4))
    assert h_e == pytest.approx((tt - 0.6) * 0.05 / 0.30, rel=1e-12)   # W = 50 mm, mu_w = 0.3
    assert h_c == pytest.approx((tt - 0.55) * 0.05 / 0.30, rel=1e-12)
    assert math.isnan(loci_of(doc, {"protocol.theta_deg": 30.0, "bed.tan_phi_e": 0.7})[0])
    png = plot_regime_map(ds, tmp_path / "map.png")
    assert png.stat().st_size > 20_000
    with pytest.raises(SettingError, match="needs a grid sweep"):
        plot_regime_map(ds.stack(member=ds.status.dims).reset_index("member"), tmp_path / "x")


def test_result_open_of_a_failed_run_is_not_a_success(tmp_path):
    res = lcp_basal.simulate("trento-brittle-start", t_end=0.5, dt=0.05, cells=20,
                             solver_options={"tol": 1e-300}, throw=False, out=tmp_path / "o")
    assert not res.success
    back = Result.open(res.path)
    assert back.success is False and back.outcome.startswith("failed")


def test_cli_sweep_zip_and_its_refusals(tmp_path, capsys):
    from lcp_basal.cli import main
    out = tmp_path / "sw"
    args = ["sweep", "parez-stop", "--param", "floor.H=5.0,9.6", "--param",
            "initial.theta_deg=16,17", "--zip", "--engine", "serial", "--t-end", "4",
            "--dt", "0.1", "--cells", "20", "--no-progress", "--out", str(out)]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "2 members (2 member)" in text and "2 complete; 2 computed now" in text
    with xr.open_dataset(out / "sweep.nc", engine="h5netcdf") as ds:
        assert ds.h_final.dims == ("member",)
        assert list(ds["initial.theta_deg"].values) == [16, 17]
    for bad, match in ((["--param", "bed.tan_phi_x=1"], "unknown sweep parameter 'bed.tan_phi_x'"),
                       (["--param", "floor.H=5", "--param", "floor.H=6"], "given twice"),
                       (["--param", "floor.H"], "must be KEY=V1,V2")):
        assert main(["sweep", "parez-stop", *bad, "--out", str(tmp_path / "x")]) == 2
        err = capsys.readouterr().err
        assert match in err and err.count("\n") == 1
    assert not (tmp_path / "x").exists()
    # a grid with --plot draws the regime map (one parameter: h against it, no loci here)
    grid = ["sweep", "parez-stop", "--param", "floor.H=5.0,9.6", "--engine", "serial",
            "--t-end", "4", "--dt", "0.1", "--cells", "20", "--no-progress", "--plot",
            "--out", str(tmp_path / "g")]
    assert main(grid) == 0
    assert "regime map" in capsys.readouterr().out
    assert (tmp_path / "g" / "regime_map.png").stat().st_size > 10_000


def test_the_hysteresis_width_of_up_down_ramps_is_tan_phi_e_minus_tan_phi_c(tmp_path):
    """Section 4: on a slow ramp up and down a brittle bed starts to flow at tan phi_e and the
    flow arrests at tan phi_c, so the loop is tan phi_e - tan phi_c wide (the notebook
    regime_map.py draws it); measured per member from its own result."""
    from lcp_basal.sweep import member_result
    base = builtin_scene("trento-brittle-start")                # tan phi_c = 0.55
    ramp = base.replace(protocol=lcp_basal.Protocol.steps(
        ((0.0, 28.0, 0.0), (10.0, 41.4, 80.0), (110.0, 27.0, 150.0))))
    out = tmp_path / "loop"
    ds = lcp_basal.sweep(ramp, {"bed.tan_phi_e": [0.6, 0.7]}, mode="zip", engine="serial",
                         t_end=270.0, dt=0.5, cells=40, out=out, progress=False)
    for k, te in enumerate(ds["bed.tan_phi_e"].values):
        res = member_result(out, str(ds.member_key.values[k]))
        onset = res.t[np.argmax(res.h > 0.0)]
        width = math.tan(ramp.protocol.theta(onset)) - math.tan(
            ramp.protocol.theta(float(ds.t_a.values[k])))
        # the ramp moves tan theta by ~0.0017 per step: the width is known to a few steps
        assert width == pytest.approx(te - 0.55, abs=0.004)


def test_batched_members_equal_members_run_one_by_one(tmp_path):
    # 16 members on one worker: batches of 4 (lcp_basal.simulate_batch), bit for bit the
    # members of an unbatched sweep
    from lcp_basal.sweep import member_result
    params = {"protocol.theta_deg": [38, 40, 42, 44], "bed.tan_phi_e": [0.6, 0.65, 0.7, 0.75]}
    kw = dict(t_end=0.3, dt=0.01, cells=16, engine="serial", progress=False)
    a = lcp_basal.sweep("trento-brittle-start", params, out=tmp_path / "a", batch=True, **kw)
    b = lcp_basal.sweep("trento-brittle-start", params, out=tmp_path / "b", batch=False, **kw)
    for name in ("h_final", "h_max", "surface_velocity_final", "max_surface_velocity",
                 "t_floor", "steps", "final_mode", "status"):
        np.testing.assert_array_equal(a[name].values, b[name].values, err_msg=name)
    for key in a.member_key.values.ravel()[:3]:
        ra, rb = member_result(tmp_path / "a", str(key)), member_result(tmp_path / "b", str(key))
        assert "batch" in ra.settings and "batch" not in rb.settings      # it did batch
        for name in ("h", "surface_velocity", "discharge", "basal_shear_rate", "e", "d"):
            np.testing.assert_array_equal(getattr(ra, name), getattr(rb, name), err_msg=name)
