"""Parameter sweeps (issue 16): labelled results, the sweep engine on local processes, refusals
before any member runs, resumable output (a real SIGINT), and the ``lcp-basal sweep`` command.

The Dask engine is tested in ``tests/test_sweep_dask.py``. Members are short runs (tens of
steps on 20-40 cells); what is checked is that a member is the same run as a separate
``simulate`` call (bit for bit), that derived quantities agree with the analytic references
of DESIGN.md section 2 where there is one, and that the files behave.
"""

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import lcp_basal
from lcp_basal.bench.cases import similarity_of, stopping_of
from lcp_basal.errors import Interrupted, LcpBasalError, OutputError, SceneError, SettingError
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
