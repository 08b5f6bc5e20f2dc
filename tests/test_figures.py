"""The paper's figures (lcp_basal.figures, the notebooks, ``lcp-basal figures``) in quick mode.

Every key number printed beside a figure is asserted here, at the coarse resolution of quick
mode (the tolerances say what that resolution reaches; the full-mode values are in
notebooks/README.md). The simulations are cached per process, so the modules, the CLI and
the notebooks share them.
"""

import csv
import os
import runpy
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lcp_basal.figures import (FIGURES, OUT_ENV, QUICK_ENV, KeyTable, Row, fig2, fig3, fig4,
                               hysteresis, notebook_args, short_time)
from lcp_basal.figures.experiments import steady_max_shear_rate, steady_scales

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"


@pytest.fixture(scope="module")
def f2():
    return fig2.compute(quick=True)


@pytest.fixture(scope="module")
def f3():
    return fig3.compute(quick=True)


@pytest.fixture(scope="module")
def f4():
    return fig4.compute(quick=True)


@pytest.fixture(scope="module")
def st():
    return short_time.compute(quick=True)


@pytest.fixture(scope="module")
def loop():
    return hysteresis.compute(quick=True)


# --------------------------------------------------------------------------------------------
# figure 2: Parez transients


def test_fig2_stopping_times_t_d_and_t_a(f2):
    t = f2.table
    # the analytic values quoted in the paper's setting (series solution)
    assert t["t_d"].reference == pytest.approx(1.097, abs=5e-4)
    assert t["t_a"].reference == pytest.approx(6.162, abs=5e-4)
    dt = fig2.RESOLUTION[True]["stop"].dt
    # before t_d the thickness is constant and the series exact: t_d to within one step
    assert abs(t["t_d"].model - t["t_d"].reference) < dt
    assert t["t_a"].model == pytest.approx(t["t_a"].reference, rel=2e-3)
    # (5.22) is an approximation: the thickness midway is within 1 %
    assert t["stop_h_mid"].model == pytest.approx(t["stop_h_mid"].reference, rel=1e-2)


def test_fig2_dots_on_the_lines(f2):
    t = f2.table
    # exact stages: the coarse quick grid stays within 0.5 % of the velocity scale
    for key in ("fragile_gap", "brittle_gap_entrain", "brittle_gap_floor", "stop_gap_bypass"):
        assert t[key].model < 5e-3, key
    # detrainment: the approximation's profile shape is frozen at t_d, not exact (section 5.3)
    assert 1e-3 < t["stop_gap_detrain"].model < 2e-2
    assert t["fragile_us_40"].rel_diff == pytest.approx(0.0, abs=5e-3)
    assert t["brittle_us_20"].rel_diff == pytest.approx(0.0, abs=1.5e-2)
    assert t["brittle_h_20"].rel_diff == pytest.approx(0.0, abs=1e-2)


def test_fig2_brittle_front_reaches_the_floor_at_33_s(f2):
    row = f2.table["brittle_t_floor"]
    assert row.reference == pytest.approx(33.33, abs=0.01)
    assert abs(row.model - row.reference) <= fig2.RESOLUTION[True]["start"].dt


def test_fig2_analytic_lines_follow_the_stages(f2):
    stop = f2.rows["stop"].analytic
    y = np.linspace(0.0, stop.H, 50)
    # continuous at t_d (series -> self-similar approximation) and zero after arrest
    before, after = stop.u(y, stop.t_d), stop.u(y, stop.t_d + 1e-9)
    assert np.max(np.abs(after - before)) < 1e-6 * np.max(before)
    assert np.all(stop.u(y, stop.t_a + 0.1) == 0.0)
    brittle = f2.rows["brittle"].analytic
    y = np.linspace(0.0, brittle.H, 50)
    a, b = brittle.u(y, brittle.t_floor), brittle.u(y, brittle.t_floor + 1e-9)
    assert np.max(np.abs(a - b)) < 1e-3 * np.max(a)  # series at t = 0 (200 modes)


# --------------------------------------------------------------------------------------------
# figures 3 and 4: the section 6 runs


def test_fig4_fragile_jump_to_half_h_c(f4):
    assert f4.table["fragile_h0"].model == pytest.approx(0.5, rel=1e-3)
    # the plotted run's first step is above h_c/2 (sqrt(dt) growth after the jump)
    assert 0.5 < f4.table["fragile_h_first"].model < 0.65


def test_columbia_start_approaches_h_c(f3, f4):
    t3 = f3.table
    assert 0.95 < t3["fragile_h_1tc"].model < t3["fragile_h_1.5tc"].model < 1.0
    assert t3["fragile_h_1.5tc"].model == pytest.approx(1.0, abs=0.02)
    _, res, scales = f4.cases["fragile"]
    assert np.all(np.diff(res.h[1:]) >= 0.0)
    for q in fig4.QUANTITIES:
        assert f4.table[f"fragile_{q}_end"].model == pytest.approx(1.0, abs=2e-3), q
    assert 1.0 < f4.table["fragile_t99"].model < 2.0
    assert t3["fragile_gamma_b"].model < 1e-9


def test_trento_start_approaches_h_e_not_h_c(f3, f4):
    t3 = f3.table
    assert t3["brittle_h_1.5tc"].model == pytest.approx(1.0, abs=0.03)
    assert t3["brittle_gamma_b"].model < 1e-9     # gamma_b = gamma_max(h) all along
    scene, res, scales = f4.cases["brittle"]
    assert f4.table["brittle_h_end"].reference == pytest.approx(scene.h_e(0) / scene.h_c(0))
    for q in fig4.QUANTITIES:
        row = f4.table[f"brittle_{q}_end"]
        assert row.model == pytest.approx(row.reference, rel=2e-3), q
    assert f4.table["brittle_h_end"].model < 0.55   # far below the critical-base depth
    # the similarity solution is the short-time asymptote, bent by wall friction later
    assert 0.85 < f4.table["brittle_h_sim_0.02tc"].model < 1.0
    assert f4.table["brittle_h_sim_0.1tc"].model < f4.table["brittle_h_sim_0.02tc"].model


def test_columbia_deceleration_approaches_the_new_h_c(f3, f4):
    assert 1.0 < f3.table["decelerating_h_1.5tc"].model < 1.03
    _, res, _ = f4.cases["decelerating"]
    assert res.mode[1] == "detrain" and np.all(np.diff(res.h) <= 1e-15)
    for q in fig4.QUANTITIES:
        assert f4.table[f"decelerating_{q}_end"].model == pytest.approx(1.0, abs=2e-3), q


def test_normalisation_is_the_critical_base_steady_state(f4):
    scene, _, scales = f4.cases["fragile"]
    assert scales.h == pytest.approx(scene.h_c(0.0))
    assert scales.t_c == pytest.approx(scene.t_c(0.0))
    assert scales.state.gamma_b == pytest.approx(0.0, abs=1e-9)
    # max shear rate 2 Gamma / (3 sqrt 3) at eta = 1/3 when gamma_b = 0
    assert scales.max_shear_rate == pytest.approx(2 * scales.state.Gamma / 3 ** 1.5)
    eta = np.linspace(0.0, 1.0, 200001)
    for G, gb in ((2.0, 0.0), (2.0, 1.5), (1.0, 5.0)):
        brute = np.max(np.sqrt(eta) * (G * (1 - eta) + gb))
        assert steady_max_shear_rate(G, gb) == pytest.approx(brute, rel=1e-8)


def test_every_stationary_depth_has_the_critical_max_shear_rate(f4):
    """Why figure 4(d) red tends to 1 although h stays at h_e (see notebooks/fig4...)."""
    scene, _, scales = f4.cases["brittle"]
    for h in np.linspace(scene.h_e(0.0), scene.h_c(0.0), 4):
        assert steady_scales(scene, h).max_shear_rate == pytest.approx(scales.max_shear_rate,
                                                                       rel=1e-12)


def test_fig4_similarity_curves(f4):
    t, h = f4.similarity["h"]
    _, us = f4.similarity["surface_velocity"]
    _, q = f4.similarity["discharge"]
    _, g = f4.similarity["max_shear_rate"]
    _, _, scales = f4.cases["brittle"]
    k = slice(1, None)
    ratio_q = q[k] * scales.discharge / (h[k] * scales.h * us[k] * scales.surface_velocity)
    ratio_g = (g[k] * scales.max_shear_rate * h[k] * scales.h
               / (us[k] * scales.surface_velocity))
    np.testing.assert_allclose(ratio_q, 0.6, rtol=1e-12)
    np.testing.assert_allclose(ratio_g, 1.5, rtol=1e-12)


# --------------------------------------------------------------------------------------------
# short-time power laws


def test_short_time_power_laws_within_2_percent(st):
    for w in short_time.WINDOWS[:3]:        # t / t_c up to 1e-3
        for q, (expo, _, _) in short_time.EXPONENTS.items():
            assert st.slopes[(w, q)] == pytest.approx(expo, rel=0.02), (w, q)
    # and they converge to the exponents as t -> 0
    for q, (expo, _, _) in short_time.EXPONENTS.items():
        errs = [abs(st.slopes[(w, q)] / expo - 1.0) for w in short_time.WINDOWS]
        assert errs[0] < 1e-3 and errs == sorted(errs), q


def test_short_time_wall_friction_bends_the_laws_later(st):
    w = short_time.WINDOWS[-1]              # t / t_c in [0.01, 0.1]
    assert st.slopes[(w, "h")] < 0.9 * 2.0 / 3.0


def test_short_time_control_without_walls_is_exact(st):
    for q, (expo, _, _) in short_time.EXPONENTS.items():
        assert st.control[q] == pytest.approx(expo, rel=1e-3), q


def test_fit_slope():
    t = np.geomspace(1e-3, 1.0, 30)
    assert short_time.fit_slope(t, 3.0 * t ** 1.7, 1e-2, 1e-1) == pytest.approx(1.7)
    with pytest.raises(ValueError, match="fewer than 3 samples"):
        short_time.fit_slope(t, t, 2.0, 3.0)


# --------------------------------------------------------------------------------------------
# the hysteresis loop


def test_hysteresis_climbs_the_entrainment_locus(loop):
    t = loop.table
    assert t["tan_start"].model == pytest.approx(t["tan_start"].reference, abs=1e-3)
    assert t["entrain_dev_up"].model < 0.05
    assert t["h_top_ramp"].model < t["h_top"].model      # lags the rising locus
    assert t["h_top"].model == pytest.approx(t["h_top"].reference, rel=1e-6)


def test_hysteresis_bypasses_at_constant_h(loop):
    t = loop.table
    assert t["bypass_h_range"].model <= 1e-12
    assert "bypass" in t["bypass_h_range"].note
    res = loop.result
    down = res.t > hysteresis.T_DOWN_START
    k_top = int(np.argmax(down))
    k_d = int(np.argmax(down & (res.mode == "detrain")))
    assert set(res.mode[k_top + 1:k_d]) == {"bypass"}
    assert set(hysteresis.bound_labels(loop)[k_top + 1:k_d]) == {"bypass"}


def test_hysteresis_detrains_along_h_c_to_arrest(loop):
    t = loop.table
    # later than the quasi-steady meeting point (deceleration keeps gamma_b > 0), but close
    assert t["tan_detrain"].model < t["tan_detrain"].reference
    assert t["tan_detrain"].model == pytest.approx(t["tan_detrain"].reference, rel=2e-3)
    assert t["detrain_dev"].model < 1e-2
    assert t["detrain_modes"].model == 1.0
    assert t["tan_arrest"].model == pytest.approx(t["tan_arrest"].reference, abs=1e-3)
    assert loop.result.h[-1] == 0.0


# --------------------------------------------------------------------------------------------
# files, CLI, notebooks


def test_make_all_writes_png_and_tables(tmp_path):
    from lcp_basal.figures import make_all
    outs = make_all(tmp_path, quick=True)
    assert sorted(outs) == sorted(FIGURES)
    for name, out in outs.items():
        assert out.png == tmp_path / f"{name}.png" and out.png.stat().st_size > 30_000
        with open(out.csv, newline="") as fh:
            rows = list(csv.DictReader(fh))
        assert [r["key"] for r in rows] == out.table.keys()
        for r, row in zip(rows, out.table.rows):
            assert float(r["model"]) == row.model
        md = out.md.read_text()
        assert md.startswith(f"**{out.table.title}**") and md.count("\n|") == len(rows) + 2


def test_cli_figures_quick(tmp_path, capsys):
    from lcp_basal.cli import main
    assert main(["figures", "--quick", "--out", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    for name in FIGURES:
        assert (tmp_path / f"{name}.png").exists() and f"{name}: " in text
    assert "arrest time t_a" in text


@pytest.mark.parametrize("script", sorted(p.name for p in NOTEBOOKS.glob("*.py")))
def test_notebook_runs_in_quick_mode(script, tmp_path, monkeypatch):
    monkeypatch.setenv(QUICK_ENV, "1")
    monkeypatch.setenv(OUT_ENV, str(tmp_path))
    monkeypatch.setattr(sys, "argv", [script])
    runpy.run_path(str(NOTEBOOKS / script), run_name="__main__")
    assert list(tmp_path.glob("*.png")) and list(tmp_path.glob("*.md"))


def test_notebook_as_a_plain_script(tmp_path):
    proc = subprocess.run([sys.executable, str(NOTEBOOKS / "hysteresis_loop.py"), "--quick",
                           "--out", str(tmp_path)], capture_output=True, text=True,
                          env={k: v for k, v in os.environ.items() if k != QUICK_ENV})
    assert proc.returncode == 0, proc.stderr
    assert "quick mode: True" in proc.stdout and "arrest (h = 0)" in proc.stdout
    assert (tmp_path / "hysteresis.png").exists() and (tmp_path / "hysteresis.csv").exists()


def test_notebook_args(monkeypatch):
    monkeypatch.delenv(QUICK_ENV, raising=False)
    monkeypatch.delenv(OUT_ENV, raising=False)
    assert notebook_args([]) == (False, Path("lcp-basal-figures"))
    assert notebook_args(["--quick", "--out", "x"]) == (True, Path("x"))
    assert notebook_args(["-f", "kernel.json", "--out=y"]) == (False, Path("y"))
    monkeypatch.setenv(QUICK_ENV, "0")
    assert notebook_args([])[0] is False
    monkeypatch.setenv(QUICK_ENV, "yes")
    monkeypatch.setenv(OUT_ENV, "z")
    assert notebook_args([]) == (True, Path("z"))


def test_figures_import_no_matplotlib():
    code = ("import sys, lcp_basal.figures.fig2, lcp_basal.figures.fig3, "
            "lcp_basal.figures.fig4, lcp_basal.figures.short_time, "
            "lcp_basal.figures.hysteresis; assert 'matplotlib' not in sys.modules")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


# --------------------------------------------------------------------------------------------
# the table helper


def test_key_table(tmp_path):
    table = KeyTable("T", (Row("a", "max |x|", 1.5, 1.0, "s", "n|b"),
                           Row("b", "no reference", 2.0), Row("c", "zero ref", 0.25, 0.0)))
    assert table["a"].rel_diff == pytest.approx(0.5)
    assert table["b"].rel_diff is None and table["c"].rel_diff == 0.25
    md = table.to_markdown()
    assert r"max \|x\|" in md and r"n\|b" in md and "+50 %" in md
    assert all(line.count("|") - line.count(r"\|") == 7 for line in md.splitlines()
               if line.startswith("|"))
    csv_path, md_path = table.write(tmp_path / "t")
    assert csv_path.name == "t.csv" and md_path.read_text() == md
    with pytest.raises(KeyError, match="no row 'z' in table 'T'; rows: \\['a', 'b', 'c'\\]"):
        table["z"]
