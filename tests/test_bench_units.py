"""The benchmark on the sweep engine (issue 16): its units run in worker processes give the
records the serial sweeps give, in the serial order."""

import os

import pytest

from lcp_basal.bench import sweep as sw
from lcp_basal.bench import units
from lcp_basal.bench.cases import cases
from lcp_basal.bench.references import references
from lcp_basal.bench.suite import QUICK, run

PAIRS = [("moving_grid", "enumeration"), ("moving_grid_linear", "osqp")]
#: budgets no run comes near, so that which runs complete does not depend on the machine's load
ROOMY = dict(QUICK, run_budget=120.0, pair_budgets={k: 600.0 for k in QUICK["pair_budgets"]},
             case_budgets={})
#: what a run computes (its times and the floor are measurements, and differ between runs)
COMPUTED = ("case", "formulation", "solver", "settings", "N", "dt", "sweep", "ok", "message",
            "error", "steps", "solves", "solver_steps", "max_residual", "rtol", "level")


def _computed(records):
    return [tuple(str(r.row()[k]) for k in COMPUTED) for r in records]


@pytest.fixture(scope="module")
def setting():
    case_list = tuple(c for c in cases(True) if c.key in ("similarity", "stop"))
    return case_list, references(case_list, True)


def test_the_plan_has_one_unit_per_pair_and_sweep_and_the_baseline_per_case(setting):
    case_list, refs = setting
    plan = units.plan(("path", "cost", "warm", "level", "generic"), PAIRS, case_list, True,
                      QUICK, refs)
    got = sorted((u["kind"], str(u["pair"]), tuple(u["cases"])) for u in plan)
    keys = ("similarity", "stop")
    want = sorted([("path", str(p), keys) for p in PAIRS]
                  + [("path", "baseline", (k,)) for k in keys]
                  + [("cost", str(p), keys) for p in PAIRS] + [("cost", "baseline", keys)]
                  + [("warm", str(p), keys) for p in PAIRS]
                  + [("level", str(p), keys) for p in PAIRS]
                  + [("generic", "None", keys)])
    assert got == want
    assert len({u["key"] for u in plan}) == len(plan)
    assert plan[0]["kind"] == "generic"   # the sections of unknown length go first


def test_units_on_two_workers_give_the_serial_sweeps_records_in_their_order(setting):
    case_list, refs = setting
    sweeps = ("level", "cost", "path")
    plan = units.plan(sweeps, PAIRS, case_list, True, ROOMY, refs)
    outs = units.execute(plan, workers=2)
    assert {o["pid"] for o in outs.values()}.isdisjoint({os.getpid()})  # ran in the workers
    got = units.order([outs[u["key"]] for u in plan], sweeps, PAIRS, case_list)
    # the serial benchmark: the sweep functions over all pairs, one budget for all
    budget = sw.Budget(ROOMY["run_budget"], ROOMY["pair_budgets"], ROOMY["case_budgets"])
    want = (sw.levels(PAIRS, case_list, refs, budget, quick=True)
            + sw.cost_runs(PAIRS, case_list, refs, budget, repeats=ROOMY["repeats"])
            + sw.work_precision(PAIRS, case_list, refs, budget, quick=True,
                                repeats=ROOMY["repeats"]))
    assert all(r.ok for r in want if r.formulation != "regularized")
    assert _computed(got) == _computed(want)
    # and in this process, one unit after the other: the same again
    serial = units.execute(plan, workers=1)
    assert {o["pid"] for o in serial.values()} == {os.getpid()}
    again = units.order([serial[u["key"]] for u in plan], sweeps, PAIRS, case_list)
    assert _computed(again) == _computed(want)


def test_every_cost_ratio_is_a_step_time_over_the_floor_timed_in_the_units_process(setting):
    case_list, refs = setting
    plan = units.plan(("cost",), PAIRS[:1], case_list[:1], True, ROOMY, refs)
    outs = units.execute(plan, workers=2)
    recs = [r for o in outs.values() for r in o["records"]]
    assert recs and all(r.ok and r.cost_ratio == pytest.approx(r.step_time_median / r.floor)
                        for r in recs)


def test_a_failing_unit_is_an_error_not_a_hole():
    bad = [{"kind": "nonsense", "pair": None, "key": "x", "quick": True, "cases": []},
           {"kind": "nonsense", "pair": None, "key": "y", "quick": True, "cases": []}]
    with pytest.raises(RuntimeError, match=r"benchmark unit x failed \(and 1 more\): "
                                           "ValueError: unknown unit kind 'nonsense'"):
        units.execute(bad, workers=2)


def test_bench_refuses_a_bad_worker_count(tmp_path):
    from lcp_basal.errors import SettingError
    with pytest.raises(SettingError, match="workers = 0 must be a positive integer"):
        run(tmp_path / "b", quick=True, workers=0, sweeps=())
