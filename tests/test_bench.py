"""The benchmark (issues 6 and 14): its measuring machinery, the regularized baseline, the
adaptive work-precision paths, and a smoke test of ``lcp-basal bench --quick``."""

import csv
import math

import numpy as np
import pytest

import lcp_basal
import lcp_basal.capabilities
from lcp_basal.bench import floor as floor_mod
from lcp_basal.bench.cases import (CASES, cases, event_times, located_event_times, similarity_of,
                                   values)
from lcp_basal.bench.profiles import shgeom
from lcp_basal.bench.scaling import slope
from lcp_basal.bench.tables import cost_at_error, observed_order


# --------------------------------------------------------------------------------------------
# the floor and the ratios


def test_floor_is_a_positive_median_between_its_quartiles():
    f = floor_mod.measure_floor(200, repeats=21, batch=20)
    assert f.N == 200 and f.repeats == 21 and f.batch == 20
    assert 0.0 < f.q1 <= f.median <= f.q3
    assert f.median < 1e-3  # one tridiagonal solve of 200 unknowns, not milliseconds


def test_floor_is_cached_and_ratios_divide_by_it():
    floor_mod.clear()
    fake = floor_mod.Floor(N=123, median=2e-6, q1=1e-6, q3=3e-6, repeats=1, batch=1)
    floor_mod.remember([fake])
    assert floor_mod.floor(123) == 2e-6
    np.testing.assert_allclose(floor_mod.ratio([2e-6, 1e-5], 123), [1.0, 5.0])
    assert floor_mod.measured()[123] is fake
    floor_mod.clear()
    assert 123 not in floor_mod.measured()


def test_floor_grows_with_N():
    small = floor_mod.measure_floor(50, repeats=21, batch=50).median
    large = floor_mod.measure_floor(50_000, repeats=5, batch=2).median
    assert large > 20 * small


def test_floor_refuses_a_size_below_two():
    with pytest.raises(ValueError, match="N = 1 must be >= 2"):
        floor_mod.measure_floor(1)


def test_shifted_geometric_mean():
    assert shgeom([0.0, 0.0]) == pytest.approx(0.0, abs=1e-12)
    assert shgeom([10.0, 40.0]) == pytest.approx(math.sqrt(20 * 50) - 10)
    assert shgeom([3.0], shift=1.0) == pytest.approx(3.0)
    with pytest.raises(ValueError, match="negative"):
        shgeom([-1.0])


def test_loglog_slope_and_cost_at_error():
    N = np.array([1e3, 1e4, 1e5])
    assert slope(N, 2e-9 * N) == pytest.approx(1.0)
    assert slope(N, 1e-12 * N ** 1.5, 1e3) == pytest.approx(1.5)
    assert math.isnan(slope(N[:2], N[:2]))
    path = [(1.0, 1e-1), (4.0, 1e-2), (16.0, 1e-3)]
    assert cost_at_error(path, 1e-2) == (pytest.approx(4.0), "interpolated")
    cpu, how = cost_at_error(path, math.sqrt(1e-1 * 1e-2))  # half-way in log error
    assert how == "interpolated" and cpu == pytest.approx(2.0)
    assert cost_at_error(path, 1.0) == (1.0, "at most")
    assert cost_at_error(path, 1e-6)[1] == "not reached"


def test_event_times_of_a_stopping_run_are_inside_their_steps():
    res = lcp_basal.simulate("parez-stop", t_end=7.0, dt=0.02, cells=50, save_times=[],
                             progress=False)
    ev = event_times(res)
    k_d = int(np.flatnonzero(res.mode == "detrain")[0])
    k_a = int(np.flatnonzero(res.mode == "rest")[0])
    assert res.t[k_d - 1] <= ev["t_d"] <= res.t[k_d]
    assert res.t[k_a - 1] <= ev["t_a"] <= res.t[k_a]
    assert ev["t_d"] == pytest.approx(1.0968, rel=0.03)  # the series value, within a step
    assert ev["t_a"] == pytest.approx(6.1617, rel=0.01)


# --------------------------------------------------------------------------------------------
# adaptive paths (issue 14)


def test_adaptive_cells_keep_the_spatial_error_below_half_the_tolerance():
    from lcp_basal.bench.sweep import SPATIAL_C, SPATIAL_P, adaptive_cells
    got = [adaptive_cells(r) for r in (1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8)]
    assert got == [50, 50, 200, 800, 6400, 25600, 25600]  # the last one capped
    for rtol in (1e-3, 1e-4, 1e-5, 1e-6, 1e-7):
        N = adaptive_cells(rtol)
        assert SPATIAL_C * N ** -SPATIAL_P <= 0.5 * rtol < SPATIAL_C * (N / 2) ** -SPATIAL_P
    assert adaptive_cells(1e-4, n_max=100) == 100


def test_observed_order_is_the_slope_over_the_last_points_above_the_floor():
    pts = [(c, 3.0 * c ** -2.0) for c in (1.0, 2.0, 4.0, 8.0)]
    assert observed_order(pts) == pytest.approx(2.0)
    # a pre-asymptotic first point does not count; points at the reference floor neither
    pts = [(0.5, 1e-1)] + pts + [(16.0, 1e-9)]
    assert observed_order(pts, floor=1e-6) == pytest.approx(2.0)
    assert math.isnan(observed_order(pts[:1]))


def test_an_adaptive_run_records_its_rtol_and_its_solves():
    from lcp_basal.bench.pairs import adaptive_pairs, adaptive_spec
    from lcp_basal.bench.references import reference
    from lcp_basal.bench.runner import run
    assert ("regularized", None) not in adaptive_pairs(
        lcp_basal.capabilities.expected_pairs(include_solverless=True))
    case = next(c for c in cases(quick=True) if c.key == "similarity")
    ref = {"values": {k: v for k, v in reference(case, quick=True)["values"].items()}}
    rec = run(adaptive_spec("moving_grid", "enumeration", 1e-3), case, 50, 0.1, ref,
              sweep="adaptive")
    assert rec.ok and rec.settings == "adaptive" and rec.rtol == 1e-3
    assert math.isnan(rec.dt) and rec.expected_steps == 0
    assert rec.solves >= 3 * rec.steps > 0 and rec.step_time.size == rec.solves
    assert rec.cost_ratio > 1 and 0 < rec.error < 1e-2
    assert rec.row()["rtol"] == 1e-3 and rec.extra["events"][0]["kind"] == "start"


def test_the_quick_adaptive_path_runs_the_rtol_prefix_with_growing_grids():
    from lcp_basal.bench.references import references
    from lcp_basal.bench.sweep import Budget, adaptive_paths
    case_list = tuple(c for c in cases(quick=True) if c.key in ("similarity", "stop"))
    refs = references(case_list, quick=True)
    recs = adaptive_paths([("moving_grid", "enumeration"), ("regularized", None)], case_list,
                          refs, Budget(math.inf, {}), quick=True)
    assert [(r.case, r.rtol, r.N) for r in recs] == [
        (c.key, t, n) for c in case_list for t, n in ((1e-2, 50), (1e-3, 50), (1e-4, 200))]
    assert all(r.ok and r.sweep == "adaptive" and r.settings == "adaptive" for r in recs)
    sim = [r.error for r in recs if r.case == "similarity"]
    assert sim[2] < sim[0] < 2e-2
    # the stop case's t_d and t_a come from the located switches
    for r in (r for r in recs if r.case == "stop"):
        switches = [e for e in r.extra["events"] if e["kind"] == "switch"]
        assert any(e["before"] == "floor" for e in switches)
        assert any(e["after"] == "rest" for e in switches)
        assert set(r.error_parts) == {"t_d", "t_a"}


def test_a_short_path_point_is_repeated_and_takes_the_median_time():
    from lcp_basal.bench.runner import Record
    from lcp_basal.bench.sweep import _point

    class Fake:
        def __init__(self, times):
            self.times = list(times)

        def run(self, spec, case, N, dt, reference, sweep):
            t = self.times.pop(0)
            return Record("c", "f", "s", "adaptive", N, dt, sweep, ok=True, cpu_time=t,
                          wall_time=t, error=1e-3)

    rec = _point(Fake([0.3, 0.1, 0.2]), None, None, 50, 0.1, {}, "adaptive", 3)
    assert rec.cpu_time == 0.2 and rec.repeats == 3 and rec.extra["cpu_times"] == [0.3, 0.1, 0.2]
    rec = _point(Fake([2.0]), None, None, 50, 0.1, {}, "adaptive", 3)  # long: measured once
    assert rec.cpu_time == 2.0 and rec.repeats == 1


def test_the_stop_case_of_an_adaptive_run_reads_the_located_switches():
    from types import SimpleNamespace
    from lcp_basal.stepping import Event
    case = next(c for c in CASES if c.key == "stop")
    # events, not the steps: the steps alone would put t_d and t_a elsewhere
    fake = SimpleNamespace(
        adaptive=True, t=np.array([0.0, 1.0, 1.2, 6.0, 6.3]),
        mode=np.array(["floor", "floor", "detrain", "detrain", "rest"], dtype=object),
        events=(Event(0.0, "inclination", "floor", "floor"),
                Event(1.1, "switch", "floor", "detrain", 1e-3),
                Event(6.2, "switch", "detrain", "rest", 1e-3)))
    assert values(case, fake) == {"t_d": 1.1, "t_a": 6.2}
    fake.events = fake.events[:1]
    assert all(math.isnan(v) for v in values(case, fake).values())
    res = lcp_basal.simulate("parez-stop", t_end=7.0, cells=50, rtol=1e-3, save_times=[],
                             progress=False)
    ev = located_event_times(res)
    assert values(case, res) == ev
    assert ev["t_d"] == pytest.approx(1.0968, rel=0.01)  # the series value
    assert ev["t_a"] == pytest.approx(6.1617, rel=0.01)


# --------------------------------------------------------------------------------------------
# the regularized baseline


def _regularized(scene, t_end, cells, epsilon, rtol, dt=0.5, **kw):
    return lcp_basal.simulate(scene, "regularized", None, t_end=t_end, dt=dt, cells=cells,
                              save_times=[], progress=False,
                              formulation_options=dict(epsilon=epsilon, rtol=rtol, atol=rtol),
                              **kw)


def test_regularized_matches_the_similarity_solution_to_a_tenth_of_a_percent():
    """N = 100, epsilon = 1e-5 (g/D)^(1/2), rtol = 1e-6: h and u(0) at t = 10 s within 1e-3."""
    scene = lcp_basal.builtin_scene("parez-brittle-start")
    sim = similarity_of(scene)
    res = _regularized(scene, 10.0, 100, 1e-5, 1e-6)
    assert res.success and res.formulation == "regularized" and res.solver == "none"
    assert res.h[-1] == pytest.approx(sim.h(10.0), rel=1e-3)
    assert res.surface_velocity[-1] == pytest.approx(sim.surface_velocity(10.0), rel=1e-3)
    assert set(res.mode[1:]) == {"entrain"}
    # no complementarity problem is ever posed: every step is taken by the formulation
    assert np.all(res.iterations == 0) and np.all(res.solve_time == 0.0)


def test_regularized_converges_as_the_regularisation_vanishes():
    scene = lcp_basal.builtin_scene("parez-brittle-start")
    sim = similarity_of(scene)
    errs = [abs(_regularized(scene, 5.0, 100, eps, 1e-6).h[-1] / sim.h(5.0) - 1)
            for eps in (1e-3, 1e-4, 1e-5)]
    assert errs[0] > 5 * errs[1] > 25 * errs[2]


def test_regularized_fragile_start_follows_the_series_solution():
    from lcp_basal.bench.cases import series_of
    scene = lcp_basal.builtin_scene("parez-fragile-start")
    res = _regularized(scene, 5.0, 100, 1e-6, 1e-7)  # error dominated by epsilon: 5e-3 at 1e-5
    assert np.all(res.h[1:] == scene.H) and set(res.mode[1:]) == {"floor"}
    assert res.surface_velocity[-1] == pytest.approx(series_of(scene).surface_velocity(5.0),
                                                     rel=2e-3)


def test_regularized_bed_below_threshold_stays_exactly_at_rest():
    base = lcp_basal.builtin_scene("trento-brittle-start")
    scene = base.replace(protocol=lcp_basal.Protocol.constant(33.0))
    res = _regularized(scene, 1.0, 50, 1e-4, 1e-5, dt=0.1)
    assert np.all(res.h == 0.0) and np.all(res.mode == "rest")


def test_regularized_settings_are_checked():
    from lcp_basal_formulations.regularized import Regularized
    with pytest.raises(ValueError, match="epsilon = 0"):
        Regularized(epsilon=0)
    with pytest.raises(ValueError, match="cells = 2 must be an integer >= 4"):
        Regularized(cells=2)


# --------------------------------------------------------------------------------------------
# lcp-basal bench --quick


def test_bench_quick_smoke(tmp_path, capsys):
    from lcp_basal.cli import main
    out = tmp_path / "bench"
    assert main(["bench", "--quick", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "bench (quick) done" in printed and "fastest exact pair" in printed
    for name in ("runs.csv", "steps.npz", "floors.csv", "costs.csv", "warm.csv", "profiles.csv",
                 "scaling.csv", "work_precision.csv", "adaptive.csv", "targets.csv",
                 "breakdown.csv",
                 "prediction_agreement.csv", "report.md", "summary.json", "profiles.png", "scaling.png"):
        assert (out / name).stat().st_size > 0, name
    for case in CASES:
        assert (out / f"wp_{case.key}.png").stat().st_size > 5000
    with (out / "runs.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    pairs = {f"{f}/{s}" for f, s in lcp_basal.capabilities.expected_pairs()}
    assert pairs | {"regularized/solve_ivp"} <= {f"{r['formulation']}/{r['solver']}"
                                                 for r in rows}
    # the exact reference pair completes every case, with a finite error and cost ratio
    ref = [r for r in rows if r["formulation"] == "moving_grid" and r["solver"] == "enumeration"
           and r["sweep"] == "path"]
    assert {r["case"] for r in ref} == {c.key for c in CASES}
    assert all(r["ok"] == "True" and 0 < float(r["error"]) < 0.5 and float(r["cost_ratio"]) > 1
               for r in ref)
    # its adaptive path: labelled, carrying rtol (the quick prefix, as far as the budget let it
    # go: a point that did not complete was capped or skipped; the first cases always run, the
    # later ones may find the pair's 1 s budget used up on a loaded machine)
    ad = [r for r in rows if r["formulation"] == "moving_grid" and r["solver"] == "enumeration"
          and r["sweep"] == "adaptive"]
    assert {"similarity", "series"} <= {r["case"] for r in ad if r["ok"] == "True"}
    assert {r["case"] for r in ad} == {c.key for c in CASES}
    assert {float(r["rtol"]) for r in ad} <= {1e-2, 1e-3, 1e-4}
    assert all(r["settings"] == "adaptive" and r["dt"] == "nan" for r in ad)
    assert all(int(r["solves"]) >= 3 * int(r["steps"]) for r in ad if r["ok"] == "True")
    assert all(r["message"].startswith(("capped", "skipped")) for r in ad if r["ok"] != "True")
    assert all(r["rtol"] == "" for r in ref)
    with (out / "work_precision.csv").open() as fh:
        wp = list(csv.DictReader(fh))
    row = next(r for r in wp if r["case"] == "similarity" and r["steps"] == "adaptive"
               and r["pair"] == "moving_grid/enumeration")
    assert int(row["points"]) >= 1 and float(row["best error"]) < 2e-2
    with (out / "profiles.csv").open() as fh:
        prof = list(csv.DictReader(fh))
    assert {p["level"] for p in prof} == {"low", "mid", "high"}
    assert all(0.0 <= float(p["success_rate"]) <= 100.0 for p in prof)
    report = (out / "report.md").read_text()
    for section in ("## Floors", "## Targets (issues 6 and 14)", "## Cost per step at N = 200",
                    "## Warm starts", "## Performance profiles", "## Scaling",
                    "## Work precision", "## Where a step's time goes",
                    "### The predicted start of `enumeration`", "## Adaptive paths (issue 14)"):
        assert section in report


def test_dolan_more_counts_only_the_steps_a_pair_posed():
    """Two pairs on a 4-step case: A posed only steps 0-2 (the bed was at rest after) and was
    fastest on all; B posed all four and was twice as slow on 0-2 and failed step 3. A's curve
    ends at its success rate (1), B's reaches its success rate 0.75 at tau = 2 and stays."""
    from lcp_basal.bench.profiles import dolan_more, profile_table
    from lcp_basal.bench.runner import Record

    def rec(solver, times, posed, status):
        n = len(times)
        return Record("c", "f", solver, "mid", 10, 0.1, "level", expected_steps=4, steps=n,
                      floor=1.0, level=1e-6, solver_time=np.asarray(times, float),
                      residual=np.full(n, 1e-9), status=np.asarray(status, dtype=object),
                      posed=np.asarray(posed, bool))

    a = rec("A", [1.0, 1.0, 1.0, 0.0], [True, True, True, False], ["solved"] * 4)
    b = rec("B", [2.0, 2.0, 2.0, 5.0], [True] * 4, ["solved"] * 3 + ["failed"])
    curves = dolan_more([a, b], "mid", np.array([1.0, 1.5, 2.0, 10.0]))
    np.testing.assert_allclose(curves["f/A"], [1.0, 1.0, 1.0, 1.0])
    np.testing.assert_allclose(curves["f/B"], [0.0, 0.0, 0.75, 0.75])
    rows = {r["pair"]: r for r in profile_table([a, b], {"mid": 1e-6})}
    assert rows["f/A"]["steps"] == 3 and rows["f/A"]["success_rate"] == 100.0
    assert rows["f/B"]["steps"] == 4 and rows["f/B"]["success_rate"] == 75.0


def test_a_marginal_cost_that_drowned_in_noise_is_nan_and_meets_no_target():
    """The chunked routes' rows are differences of two run times: a median <= 0 is noise, not a
    free step (the quick bench once read -66 floors), and reads NaN; a NaN case makes the
    targets' median and worst case NaN, so leaving it out cannot meet a target."""
    from lcp_basal.bench import compiled
    assert compiled._marginal([3.0, 5.0, 4.0]) == 4.0
    assert np.isnan(compiled._marginal([-66.0, 1.0, -2.0])) and np.isnan(compiled._marginal([0.0]))
    rows = [{"section": "osqp-loop", "route": "chunked", "cost": c} for c in (4.0, 5.0)]
    assert [t["met"] for t in compiled.osqp_targets(rows)] == [True, True]
    rows.append({"section": "osqp-loop", "route": "chunked", "cost": np.nan})
    got = compiled.osqp_targets(rows)
    assert [t["met"] for t in got] == [False, False] and all(np.isnan(t["value"]) for t in got)
    newton = [{"section": "newton-loop", "kernel": "jit", "cost": c} for c in (4.0, np.nan)]
    assert [t["met"] for t in compiled.newton_targets(newton)] == [False, False]

