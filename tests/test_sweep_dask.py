"""The sweep on Dask distributed (issue 16): a real ``LocalCluster`` of two worker processes, no
mock. Members computed on the cluster are the same runs as separate ``simulate`` calls, bit for
bit; an unreachable scheduler is refused in one line before any member runs."""

import logging
import os

import numpy as np
import pytest

import lcp_basal
from lcp_basal.bench.cases import event_times
from lcp_basal.errors import SettingError
from lcp_basal.result import Result
from lcp_basal.scene import builtin_scene, scene_from_dict

distributed = pytest.importorskip("distributed")
xr = pytest.importorskip("xarray")

SHORT = dict(t_end=4.0, dt=0.1, cells=20)
PARAMS = {"floor.H": [5.0, 9.6], "initial.theta_deg": [16.0, 17.0]}


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None,
                                  scheduler_kwargs={"dashboard_address": ":0"},
                                  silence_logs=logging.ERROR) as c:
        yield c


def _member(values):
    doc = builtin_scene("parez-stop").to_dict()
    for key, v in values.items():
        table, field = key.split(".")
        doc[table][field] = v
    return scene_from_dict(doc)


def test_members_on_a_dask_cluster_equal_separate_simulate_calls(cluster, tmp_path):
    out = tmp_path / "sw"
    ds = lcp_basal.sweep("parez-stop", PARAMS, scheduler=cluster.scheduler_address, out=out,
                         progress=False, **SHORT)
    assert ds.h_final.dims == ("floor.H", "initial.theta_deg")
    assert (ds.status.values == "complete").all()
    for H in PARAMS["floor.H"]:
        for th in PARAMS["initial.theta_deg"]:
            m = ds.sel({"floor.H": H, "initial.theta_deg": th})
            ref = lcp_basal.simulate(_member({"floor.H": H, "initial.theta_deg": th}), **SHORT)
            got = Result.open(out / "members" / str(m.member_key.values))
            for name in ("t", "h", "surface_velocity", "discharge", "basal_shear_rate",
                         "residual", "iterations"):
                np.testing.assert_array_equal(getattr(got, name), getattr(ref, name))
            np.testing.assert_array_equal(got.profiles[-1].u, ref.profiles[-1].u)
            assert float(m.h_final) == ref.h[-1]
            np.testing.assert_equal(float(m.t_d), event_times(ref)["t_d"])
    # computed in the cluster's worker processes, not here
    pids = {line.split()[3] for line in (out / "journal.log").read_text().splitlines()}
    assert pids and f"pid={os.getpid()}" not in pids
    # the same sweep on local processes gives the same dataset (timings aside)
    local = lcp_basal.sweep("parez-stop", PARAMS, workers=2, progress=False, **SHORT)
    xr.testing.assert_identical(local.drop_vars(["cpu_time", "wall_time"]),
                                ds.drop_vars(["cpu_time", "wall_time"]))


def test_an_unreachable_scheduler_is_refused_before_any_member_runs(tmp_path):
    out = tmp_path / "sw"
    with pytest.raises(SettingError, match=r"cannot reach the Dask scheduler at "
                                           r"'tcp://127.0.0.1:9' within 1 s") as info:
        lcp_basal.sweep("parez-stop", {"floor.H": [5.0]}, scheduler="tcp://127.0.0.1:9",
                        connect_timeout=1.0, out=out, **SHORT)
    assert "\n" not in str(info.value)
    assert not out.exists()


def test_engine_dask_without_an_address_starts_its_own_local_cluster():
    ds = lcp_basal.sweep("parez-stop", {"floor.H": [5.0, 9.6]}, engine="dask", workers=1,
                         progress=False, **SHORT)
    ref = lcp_basal.simulate(_member({"floor.H": 9.6}), **SHORT)
    assert float(ds.h_final.sel({"floor.H": 9.6})) == ref.h[-1]
    assert float(ds.max_surface_velocity.sel({"floor.H": 9.6})) == ref.surface_velocity.max()
