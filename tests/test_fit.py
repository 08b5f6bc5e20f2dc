"""Calibration (lcp_basal.fit): synthetic recovery on Trento-like and Columbia-like scenes at
the paper's sampling (30 ms bins, 2 % noise), honest uncertainties, identifiability, the
observation operators against closed forms, and clean refusals of bad input."""

import math
import subprocess
import sys

import numpy as np
import pytest

import lcp_basal
from lcp_basal import IdentifiabilityWarning, SettingError
from lcp_basal.fit import (Observations, Series, experiment_quantities, fit, read_observations,
                           synthetic_observations)
from lcp_basal.scene import builtin_scene_names, get_scene, load_scene

QUANTITIES = ("h", "surface_velocity", "discharge", "max_shear_rate")
RUN = dict(dt=0.02, cells=40)


def _data(scene, t_end, seed, noise=0.02, quantities=QUANTITIES):
    """Observations of ``scene`` by the experiment operator at the centres of 30 ms bins."""
    times = np.arange(0.015, t_end, 0.03)
    res = lcp_basal.simulate(scene, t_end=t_end, save_times=list(times), progress=False, **RUN)
    return synthetic_observations(res, times, quantities, noise=noise, seed=seed)


def _trento(t_end=1.0):
    return get_scene("trento-brittle-start"), t_end


# ---------------------------------------------------------------------------------------------
# the observation operators
def test_experiment_quantities_on_the_bagnold_profile():
    # u = U (1 - (y/h)^(3/2)): the top 2 mm bin averages to U (1 - (dz/h)^1.5 / 2.5), the bin
    # profile's integral is the profile's, the 2 % depth lies past the last bin centre above h
    h, U, dz = 0.02, 1.0, 2e-3
    y = np.linspace(0.0, h, 2001)
    u = U * (1 - (y / h) ** 1.5)
    got = experiment_quantities(y, u, dz)
    assert got["surface_velocity"] == pytest.approx(U * (1 - (dz / h) ** 1.5 / 2.5), rel=1e-6)
    assert got["discharge"] == pytest.approx(0.6 * U * h, rel=2e-3)     # ∫ = 3/5 U h
    assert h - dz / 2 < got["h"] < h + dz
    # the rates between bin centres approach U 1.5 / h at the base (the top decile sits there)
    assert 0.8 * 1.5 * U / h < got["max_shear_rate"] < 1.5 * U / h
    # continuous in the state: a 0.1 % thicker layer moves every quantity by about 0.1 %
    y2 = np.linspace(0.0, 1.001 * h, 2001)
    got2 = experiment_quantities(y2, U * (1 - (y2 / (1.001 * h)) ** 1.5), dz)
    for k in got:
        assert abs(got2[k] - got[k]) <= 3e-3 * abs(got[k]), k


def test_at_rest_every_quantity_is_zero():
    assert experiment_quantities(np.array([0.0]), np.array([0.0])) == {
        "h": 0.0, "surface_velocity": 0.0, "discharge": 0.0, "max_shear_rate": 0.0}


def test_scene_to_toml_round_trips(tmp_path):
    for name in builtin_scene_names():
        s = get_scene(name)
        f = tmp_path / f"{name}.toml"
        f.write_text(s.to_toml())
        assert load_scene(f) == s, name


# ---------------------------------------------------------------------------------------------
# synthetic recovery
def test_trento_like_recovery_from_30_percent_off():
    scene, t_end = _trento()
    obs = _data(scene, t_end, seed=3)
    # 30 % off: chi up, and the erosion resistance's excess over tan_phi_c (0.15) up: 30 % of
    # tan_phi_e itself leaves the physical range both ways (below tan_phi_c = 0.55, or above
    # tan theta = 0.88, where the bed does not erode at all)
    start = {"grains.chi": 0.34 * 1.3, "bed.tan_phi_e": 0.55 + 0.15 * 1.3}
    fr = fit(scene, obs, ["grains.chi", "bed.tan_phi_e"], start=start, t_end=t_end,
             engine="serial", **RUN)
    assert fr.success and fr.identifiable
    assert fr.values["grains.chi"] == pytest.approx(0.34, rel=0.03)
    assert fr.values["bed.tan_phi_e"] == pytest.approx(0.70, rel=0.03)
    # the fast two-realisation version of the coverage study (the -m slow test runs 20): the
    # truth within 3 sigma of each estimate, and a misfit consistent with the noise
    for seed, f in ((3, fr), (4, None)):
        f = f or fit(scene, _data(scene, t_end, seed=seed), ["grains.chi", "bed.tan_phi_e"],
                     start=start, t_end=t_end, engine="serial", **RUN)
        for k, truth in (("grains.chi", 0.34), ("bed.tan_phi_e", 0.70)):
            assert abs(f.values[k] - truth) < 3 * f.stderr[k], (seed, k, f.values, f.stderr)
        assert 0.6 < f.reduced_chi2 < 1.5
    assert fr.simulations <= 3 * fr.iterations + 3


def test_columbia_like_recovery_of_chi_and_tan_phi_c():
    # Columbia's bed is fragile: the paper corrects tan_phi_c there (and sets chi)
    scene = get_scene("columbia-fragile-start")
    obs = _data(scene, 0.8, seed=5)
    fr = fit(scene, obs, ["grains.chi", "grains.tan_phi_c"],
             start={"grains.chi": 0.517 * 0.7, "grains.tan_phi_c": 0.352 * 0.7}, t_end=0.8,
             engine="serial", **RUN)
    assert fr.identifiable
    assert fr.values["grains.chi"] == pytest.approx(0.517, rel=0.03)
    assert fr.values["grains.tan_phi_c"] == pytest.approx(0.352, rel=0.03)


@pytest.mark.slow
def test_one_sigma_intervals_cover_the_truth_in_20_realisations():
    scene, t_end = _trento()
    start = {"grains.chi": 0.34 * 1.3, "bed.tan_phi_e": 0.55 + 0.15 * 1.3}
    hits = {"grains.chi": 0, "bed.tan_phi_e": 0}
    for seed in range(20):
        fr = fit(scene, _data(scene, t_end, seed=100 + seed), ["grains.chi", "bed.tan_phi_e"],
                 start=start, t_end=t_end, engine="serial", **RUN)
        for k, truth in (("grains.chi", 0.34), ("bed.tan_phi_e", 0.70)):
            hits[k] += abs(fr.values[k] - truth) <= fr.stderr[k]
    assert all(h >= 12 for h in hits.values()), hits


# ---------------------------------------------------------------------------------------------
# identifiability
def _stopping_brittle():
    # parez-stop (floor-bound steady flow, then theta = 0) over a brittle bed: the bypass and
    # detrainment stages never entrain, so tan_phi_e does not enter the data at all
    doc = get_scene("parez-stop").to_dict()
    doc["bed"] = {"kind": "brittle", "tan_phi_e": 0.4}
    return lcp_basal.scene_from_dict(doc)


def test_an_unidentifiable_parameter_is_reported_not_estimated():
    scene = _stopping_brittle()
    times = np.arange(0.5, 6.0, 0.5)
    res = lcp_basal.simulate(scene, t_end=6.0, dt=0.05, cells=40, save_times=list(times),
                             progress=False)
    obs = synthetic_observations(res, times, ("h", "surface_velocity"), seed=1)
    with pytest.warns(IdentifiabilityWarning, match="not every parameter is identifiable"):
        fr = fit(scene, obs, ["grains.chi", "bed.tan_phi_e"], t_end=6.0, dt=0.05, cells=40,
                 engine="serial")
    assert not fr.identifiable
    assert not math.isfinite(fr.stderr["bed.tan_phi_e"]) or \
        fr.stderr["bed.tan_phi_e"] > fr.values["bed.tan_phi_e"]
    ok = [c for c in fr.combinations if c["identifiable"]]
    assert len(ok) == 1 and abs(ok[0]["weights"]["grains.chi"]) > 0.99   # chi alone is


def test_tan_phi_e_on_a_fragile_bed_is_refused_as_unidentifiable():
    obs = Observations((Series("h", np.array([0.1]), np.array([0.01]), np.array([1e-4])),))
    with pytest.raises(SettingError, match="fragile.*not identifiable"):
        fit("columbia-fragile-start", obs, ["bed.tan_phi_e"])


# ---------------------------------------------------------------------------------------------
# bad input
def _csv(tmp_path, text, name="obs.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("text, match", [
    ("t [s],h [m],h_sigma [m]\n0.1,0.01,0.0001\n0.2,nan,0.0001\n", "line 3.*NaN"),
    ("t [s],h [m],h_sigma [m]\n0.2,0.01,0.0001\n0.1,0.01,0.0001\n", "not strictly increasing"),
    ("t [s],h [mm],h_sigma [mm]\n0.1,10,0.1\n", r"\[mm\], expected \[m\].*divide by 1000"),
    ("t [s],h,h_sigma [m]\n0.1,0.01,0.0001\n", "has no unit"),
    ("t [s],h [m]\n0.1,0.01\n", "no uncertainty column"),
    ("t [s],depth [m],depth_sigma [m]\n0.1,0.01,0.0001\n", "unknown column 'depth'"),
    ("t [s],h [m],h_sigma [m]\n0.1,0.01,0\n", "must be > 0"),
    ("t [s],h [m],h_sigma [m]\n0.1,0.01,\n", "empty, NaN"),
])
def test_bad_data_files_are_refused(tmp_path, text, match):
    with pytest.raises(SettingError, match=match):
        read_observations(_csv(tmp_path, text))


def test_a_good_file_reads_and_times_outside_the_run_are_refused(tmp_path):
    p = _csv(tmp_path, "t [s],h [m],h_sigma [m],surface_velocity [m/s],surface_velocity_sigma "
                       "[m/s]\n0.1,0.01,0.0001,0.2,0.004\n0.2,0.012,0.0001,0.3,0.006\n")
    obs = read_observations(p)
    assert [s.name for s in obs.series] == ["h", "surface_velocity"] and obs.size == 4
    with pytest.raises(SettingError, match="after the end of the run"):
        fit("trento-brittle-start", obs, ["grains.chi"], t_end=0.15)


@pytest.mark.parametrize("kw, match", [
    (dict(params=["grains.chii"]), "grains.chii"),
    (dict(params=["grains.chi"], bounds={"grains.chi": (-1.0, 1.0)}), "lower bound.*valid"),
    (dict(params=["bed.tan_phi_e"], bounds={"bed.tan_phi_e": (0.5, 0.8)}),
     "lower bound bed.tan_phi_e = 0.5.*tan_phi_c"),
    (dict(params=["grains.chi"], start={"grains.chi": 2.0}, bounds={"grains.chi": (0.1, 1.0)}),
     "outside its bounds"),
    (dict(params=["grains.chi"], start={"bed.tan_phi_e": 0.7}), "not among params"),
])
def test_bad_parameters_and_bounds_are_refused_before_any_run(kw, match):
    obs = Observations((Series("h", np.array([0.1]), np.array([0.01]), np.array([1e-4])),))
    with pytest.raises((SettingError, lcp_basal.SceneError), match=match):
        fit("trento-brittle-start", obs, **kw)


def test_the_fitted_scene_runs_and_the_files_are_written(tmp_path):
    scene, t_end = _trento(0.3)
    obs = _data(scene, t_end, seed=7, quantities=("h", "surface_velocity"))
    fr = fit(scene, obs, ["grains.chi"], start={"grains.chi": 0.3}, t_end=t_end,
             engine="serial", **RUN)
    paths = fr.write(tmp_path / "fit")
    assert all(p.exists() for p in paths.values())
    assert load_scene(paths["scene"]).grains.chi == pytest.approx(fr.values["grains.chi"])
    with pytest.raises(lcp_basal.OutputError, match="exists"):
        fr.write(tmp_path / "fit")
    out = subprocess.run([sys.executable, "-m", "lcp_basal.cli", "run", str(paths["scene"]),
                          "--t-end", "0.05", "--cells", "16", "--out", str(tmp_path / "run")],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr


def test_parallel_sensitivities_equal_serial_ones():
    # the Jacobian's runs on two worker processes give the serial fit bit for bit
    scene, t_end = _trento(0.4)
    obs = _data(scene, t_end, seed=8, quantities=("h", "surface_velocity"))
    kw = dict(start={"grains.chi": 0.3, "bed.tan_phi_e": 0.72}, t_end=t_end, max_nfev=3, **RUN)
    params = ["grains.chi", "bed.tan_phi_e"]    # two perturbed runs per Jacobian: a batch
    a = fit(scene, obs, params, engine="serial", **kw)
    b = fit(scene, obs, params, engine="processes", workers=2, **kw)
    assert a.values == b.values and a.stderr == b.stderr
    np.testing.assert_array_equal(a.model, b.model)


def test_profiles_alone_identify_chi_and_the_exact_operator_works():
    scene, t_end = _trento(0.6)
    times = [0.2, 0.4, 0.6]
    res = lcp_basal.simulate(scene, t_end=t_end, save_times=times, progress=False, **RUN)
    depths = np.linspace(0.0, 0.008, 9)
    obs = synthetic_observations(res, [], (), profile_times=times, profile_depths=depths,
                                 seed=2, operator="exact")
    fr = fit(scene, obs, ["grains.chi"], start={"grains.chi": 0.34 * 1.3}, t_end=t_end,
             operator="exact", engine="serial", **RUN)
    assert fr.identifiable
    assert fr.values["grains.chi"] == pytest.approx(0.34, rel=0.03)
    assert abs(fr.values["grains.chi"] - 0.34) < 3 * fr.stderr["grains.chi"]


def test_the_command_line_fits_and_refuses_bad_files_in_one_line(tmp_path, capsys):
    from lcp_basal.cli import main
    scene, t_end = _trento(0.3)
    obs = _data(scene, t_end, seed=9, quantities=("h", "surface_velocity"))
    h, us = obs.series
    lines = ["t [s],h [m],h_sigma [m],surface_velocity [m/s],surface_velocity_sigma [m/s]"]
    lines += [",".join(repr(float(v)) for v in (t, a, b, c, d))
              for t, a, b, c, d in zip(h.t, h.value, h.sigma, us.value, us.sigma)]
    data = _csv(tmp_path, "\n".join(lines) + "\n")
    args = ["fit", "trento-brittle-start", str(data), "--param", "grains.chi", "--start",
            "grains.chi=0.4", "--t-end", str(t_end), "--dt", "0.02", "--cells", "40", "--out",
            str(tmp_path / "out")]
    assert main(args) == 0
    assert "grains.chi" in capsys.readouterr().out
    assert (tmp_path / "out" / "fitted.toml").exists()
    bad = _csv(tmp_path, "t [s],h [cm],h_sigma [cm]\n0.1,1.0,0.01\n", "bad.csv")
    args[2] = str(bad)
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "[cm], expected [m]" in err


def test_netcdf_observations_read_with_units_and_wrong_units_are_refused(tmp_path):
    import xarray as xr
    t = np.array([0.1, 0.2, 0.3])
    ds = xr.Dataset(
        {"h": ("t", [0.010, 0.012, 0.013], {"units": "m"}),
         "h_sigma": ("t", [1e-4, 1e-4, 1e-4], {"units": "m"}),
         "u": (("t_profile", "y"), [[0.5, 0.3, np.nan]], {"units": "m/s"}),
         "u_sigma": (("t_profile", "y"), [[0.01, 0.01, np.nan]], {"units": "m/s"})},
        coords={"t": ("t", t, {"units": "s"}), "t_profile": ("t_profile", [0.2], {"units": "s"}),
                "y": ("y", [0.0, 0.002, 0.004], {"units": "m"})})
    path = tmp_path / "obs.nc"
    ds.to_netcdf(path, engine="h5netcdf")
    obs = read_observations(path)
    assert [s.name for s in obs.series] == ["h"] and len(obs.profiles) == 1
    np.testing.assert_array_equal(obs.profiles[0].y, [0.0, 0.002])     # the padding dropped
    assert obs.size == 5
    ds["h"].attrs["units"] = "cm"
    ds.to_netcdf(tmp_path / "bad.nc", engine="h5netcdf")
    with pytest.raises(SettingError, match=r"\[cm\], expected \[m\]"):
        read_observations(tmp_path / "bad.nc")
