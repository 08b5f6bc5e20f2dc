"""Results survive (issue 12): the output place is checked before the first step, the run streams
into result.nc inside an atomic, locked directory, interrupts keep what was computed, and no result
is destroyed unasked. Each failure the issue reported is a regression test here; the CLI tests run
real processes (``python -m lcp_basal.cli``) and real signals."""

import csv
import glob
import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

import lcp_basal
from lcp_basal import output
from lcp_basal.errors import ConvergenceError, Interrupted, OutputError
from lcp_basal.problems import ThicknessStep
from lcp_basal.result import Result
from lcp_basal.solvers.base import Solution, Solver, Status

xr = pytest.importorskip("xarray")

#: A run long enough to interrupt (50 000 steps of the default scene, minutes of work).
LONG = ("--t-end", "100", "--dt", "0.002", "--no-progress")
#: A short complete run (20 steps).
SHORT = ("--t-end", "2", "--dt", "0.1", "--no-progress")


def cli(*args, **kw):
    return subprocess.run([sys.executable, "-m", "lcp_basal.cli", *args], capture_output=True,
                          text=True, **kw)


def popen(*args, cwd=None):
    return subprocess.Popen([sys.executable, "-m", "lcp_basal.cli", *args], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_for_stream(proc, out: Path, timeout=60.0) -> Path:
    """Wait until the run's temporary directory holds its netCDF file and a chunk or two of
    steps has been computed."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        found = glob.glob(f"{out}.tmp-*/result.nc")
        if found:
            time.sleep(0.5)  # some steps into the run
            return Path(found[0]).parent
        if proc.poll() is not None:
            raise AssertionError(f"the run ended before streaming: {proc.communicate()}")
        time.sleep(0.02)
    proc.kill()
    raise AssertionError("the run never created its temporary output")


def digest(directory: Path) -> dict:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(Path(directory).iterdir())}


def leftovers(out: Path) -> list:
    return sorted(glob.glob(f"{out}.tmp-*") + glob.glob(f"{out}.lock"))


def unwritable_place(tmp_path) -> Path:
    """A place nobody can create a directory in: sysfs refuses even root; otherwise a
    read-only directory."""
    if os.geteuid() == 0:
        if not os.path.isdir("/sys/kernel"):
            pytest.skip("no sysfs to stand for an unwritable place as root")
        return Path("/sys/lcp-basal-test-out")
    ro = tmp_path / "readonly"
    ro.mkdir()
    ro.chmod(0o500)
    return ro / "out"


# ---------------------------------------------------------------------------------------------
# refused before the first step


@pytest.mark.parametrize("case", ["existing file", "under a file", "unwritable"])
def test_bad_out_is_refused_before_the_first_step(tmp_path, case):
    if case == "existing file":
        out = tmp_path / "taken"
        out.write_text("not a directory")
        match = "is an existing file, not a directory"
    elif case == "under a file":
        (tmp_path / "file").write_text("x")
        out = tmp_path / "file" / "sub" / "out"
        match = "is a file, not a directory"
    else:
        out = unwritable_place(tmp_path)
        match = "cannot write into"
    t0 = time.monotonic()
    # the old code ran the whole (minutes-long) simulation first, then raised a traceback
    proc = cli("run", *LONG, "--out", str(out), timeout=45)
    assert time.monotonic() - t0 < 45
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""
    assert proc.stderr.count("\n") == 1 and match in proc.stderr, proc.stderr
    if case != "unwritable":
        assert leftovers(out) == []


def test_api_refuses_a_bad_out_before_building_anything(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(OutputError, match="is an existing file"):
        lcp_basal.simulate("parez-brittle-start", t_end=100.0, dt=1e-3, out=tmp_path / "f")
    assert isinstance(OutputError("x"), lcp_basal.LcpBasalError)


def test_an_earlier_result_is_kept_unless_force(tmp_path):
    out = tmp_path / "out"
    assert cli("run", *SHORT, "--out", str(out)).returncode == 0
    before = digest(out)
    proc = cli("run", "--t-end", "1", "--dt", "0.05", "--out", str(out))
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "already holds a result (complete, 20 steps of parez-brittle-start)" in proc.stderr
    assert "--force" in proc.stderr
    assert digest(out) == before and leftovers(out) == []
    proc = cli("run", "--t-end", "1", "--dt", "0.05", "--out", str(out), "--force")
    assert proc.returncode == 0, proc.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["steps"] == 20 and s["settings"]["dt"] == 0.05 and s["outcome"] == "complete"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # nothing left behind


def test_force_never_replaces_a_directory_that_is_not_a_result(tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("my notes")
    proc = cli("run", *SHORT, "--out", str(out), "--force")
    assert proc.returncode == 2 and "not an lcp-basal result (notes.txt)" in proc.stderr
    assert (out / "notes.txt").read_text() == "my notes"


# ---------------------------------------------------------------------------------------------
# a failed run


_calls = {"n": 0}


@dataclass(frozen=True)
class FailsAtThird(Solver):
    """Solves exactly (enumeration) twice, then gives up."""

    name = "fails_at_third"
    accepts = (ThicknessStep,)

    def _solve(self, problem, warm_start, session):
        from lcp_basal.solvers.enumeration import Enumeration
        _calls["n"] += 1
        if _calls["n"] >= 3:
            return Solution(z=np.full(problem.n, np.nan), status=Status.MAX_ITERATIONS,
                            message="gave up on purpose", iterations=7)
        return Enumeration()._solve(problem, warm_start, session)


def test_a_failed_run_does_not_replace_a_complete_one(tmp_path):
    out = tmp_path / "out"
    good = lcp_basal.simulate("parez-brittle-start", t_end=1.0, dt=0.1, out=out)
    assert good.complete and good.path == out
    before = digest(out)
    _calls["n"] = 0
    with pytest.raises(ConvergenceError, match="partial result is in .*out.partial-") as ei:
        lcp_basal.simulate("parez-brittle-start", solver=FailsAtThird, t_end=1.0, dt=0.1,
                           out=out, force=True)
    assert digest(out) == before
    partial = ei.value.partial
    assert partial.path.name.startswith("out.partial-") and partial.path.parent == tmp_path
    assert not partial.success and not partial.complete
    assert partial.outcome == "failed at t = 0.3 s" and partial.t.size == 3
    with xr.open_dataset(partial.path / "result.nc", engine="h5netcdf") as ds:
        assert ds.attrs["outcome"] == "failed at t = 0.3 s" and ds.attrs["complete"] == 0
        assert ds.sizes["t"] == 3
    s = json.loads((partial.path / "summary.json").read_text())
    assert s["outcome"] == "failed at t = 0.3 s" and s["complete"] is False
    assert leftovers(out) == []


def test_a_failed_run_into_a_free_place_is_written_there_marked_failed(tmp_path):
    _calls["n"] = 0
    res = lcp_basal.simulate("parez-brittle-start", solver=FailsAtThird, t_end=1.0, dt=0.1,
                             out=tmp_path / "o", throw=False)
    assert res.path == tmp_path / "o" and res.outcome.startswith("failed")
    assert Result.open(tmp_path / "o").message == res.message


# ---------------------------------------------------------------------------------------------
# interrupts


@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_stops_the_run_and_keeps_a_valid_partial_result(tmp_path, sig, code):
    out = tmp_path / "out"
    proc = popen("run", *LONG, "--out", str(out))
    wait_for_stream(proc, out)
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == code, stderr
    assert stdout == "" and "Traceback" not in stderr
    assert stderr.count("\n") == 1, stderr  # one line
    assert f"interrupted by {sig.name} at t = " in stderr and str(out) in stderr
    with xr.open_dataset(out / "result.nc", engine="h5netcdf") as ds:
        assert ds.attrs["outcome"].startswith("interrupted at t = ")
        assert ds.attrs["outcome"].endswith(f"by {sig.name}") and ds.attrs["complete"] == 0
        n = ds.sizes["t"]
        assert 1 < n < 50_001
        assert np.all(np.diff(ds.t.values) > 0) and np.all(np.isfinite(ds.h.values))
        assert np.all(ds.status.values[1:] == ds.status.attrs["flag_meanings"].split().index(
            "solved"))
        assert ds.t_save.values[-1] == ds.t.values[-1]  # the last state is saved
    s = json.loads((out / "summary.json").read_text())
    assert s["steps"] == n - 1 and s["complete"] is False and not s["success"]
    with open(out / "timeseries.csv", newline="") as fh:
        assert len(list(csv.reader(fh))) == n + 1
    assert leftovers(out) == []


def test_interrupting_a_rerun_keeps_the_earlier_complete_result(tmp_path):
    out = tmp_path / "out"
    assert cli("run", *SHORT, "--out", str(out)).returncode == 0
    before = digest(out)
    proc = popen("run", *LONG, "--out", str(out), "--force")
    wait_for_stream(proc, out)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert digest(out) == before
    partial = glob.glob(f"{out}.partial-*")
    assert len(partial) == 1 and partial[0] in stderr
    assert Result.open(partial[0]).outcome.startswith("interrupted at t = ")
    assert Result.open(out).complete


def test_a_killed_rerun_leaves_the_earlier_result_and_no_stale_lock(tmp_path):
    out = tmp_path / "out"
    assert cli("run", *SHORT, "--out", str(out)).returncode == 0
    before = digest(out)
    proc = popen("run", *LONG, "--out", str(out), "--force")
    tmp = wait_for_stream(proc, out)
    proc.kill()  # SIGKILL: no handler runs
    proc.communicate(timeout=60)
    assert digest(out) == before and tmp.is_dir()
    # the kernel dropped the lock with the process: the next run is not blocked
    res = lcp_basal.simulate("parez-brittle-start", t_end=0.5, dt=0.1, out=out, force=True)
    assert res.path == out and json.loads((out / "summary.json").read_text())["steps"] == 5


@dataclass(frozen=True)
class _SignalsAtThird(Solver):
    """Enumeration that sends this process SIGINT during its third solve."""

    name = "signals_at_third"
    accepts = (ThicknessStep,)

    def _solve(self, problem, warm_start, session):
        from lcp_basal.solvers.enumeration import Enumeration
        _calls["n"] += 1
        if _calls["n"] == 3:
            os.kill(os.getpid(), signal.SIGINT)
        return Enumeration()._solve(problem, warm_start, session)


@pytest.mark.parametrize("streamed", [False, True])
def test_api_raises_interrupted_with_the_partial_result_and_restores_handlers(tmp_path,
                                                                              streamed):
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    _calls["n"] = 0
    out = tmp_path / "o" if streamed else None
    with pytest.raises(Interrupted, match="interrupted by SIGINT at t = 0.3 s after 3 of 10") \
            as ei:
        lcp_basal.simulate("parez-brittle-start", solver=_SignalsAtThird, t_end=1.0, dt=0.1,
                           handle_signals=True, out=out)
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before
    exc = ei.value
    assert exc.signal == signal.SIGINT and isinstance(exc, lcp_basal.LcpBasalError)
    p = exc.partial
    assert p.t.size == 4 and p.status.size == 3 and not p.success and not p.complete
    assert p.outcome == "interrupted at t = 0.3 s by SIGINT"
    assert (p.path is not None) == streamed
    ref = lcp_basal.simulate("parez-brittle-start", t_end=0.3, dt=0.1)
    assert np.array_equal(p.h, ref.h) and np.array_equal(p.profiles[-1].u, ref.profiles[-1].u)


def test_without_handle_signals_the_library_leaves_the_signals_alone(tmp_path):
    _calls["n"] = 0
    with pytest.raises(KeyboardInterrupt) as ei:
        lcp_basal.simulate("parez-brittle-start", solver=_SignalsAtThird, t_end=1.0, dt=0.1,
                           out=tmp_path / "o")
    # Python's own handler raised mid-step; the steps done are saved all the same
    assert "the 2 steps done are saved in" in "".join(getattr(ei.value, "__notes__", [""]))
    assert Result.open(tmp_path / "o").outcome.startswith("interrupted at t = 0.2 s")


# ---------------------------------------------------------------------------------------------
# two runs, one --out


def test_the_lock_refuses_a_second_run_at_once(tmp_path):
    out = tmp_path / "out"
    with output.RunDirectory(out):
        proc = cli("run", *SHORT, "--out", str(out))
    assert proc.returncode == 2
    assert f"another lcp-basal run (pid {os.getpid()}) is writing" in proc.stderr
    assert not out.exists() and leftovers(out) == []


def test_two_concurrent_runs_on_one_out_cannot_mix(tmp_path):
    out = tmp_path / "out"
    runs = {"0.005": None, "0.004": None}  # 400 and 500 steps of a few ms each
    procs = {dt: popen("run", "--t-end", "2", "--dt", dt, "--out", str(out), "--force",
                       "--no-progress") for dt in runs}
    res = {dt: p.communicate(timeout=120) + (p.returncode,) for dt, p in procs.items()}
    codes = sorted(r[2] for r in res.values())
    assert codes in ([0, 0], [0, 2]), res
    if codes == [0, 2]:
        loser = next(r for r in res.values() if r[2] == 2)
        assert "another lcp-basal run" in loser[1] and "is writing" in loser[1]
    s = json.loads((out / "summary.json").read_text())
    dt = s["settings"]["dt"]
    assert str(dt) in runs and s["steps"] == round(2 / dt) and s["complete"]
    with open(out / "timeseries.csv", newline="") as fh:
        rows = list(csv.reader(fh))[1:]
    with xr.open_dataset(out / "result.nc", engine="h5netcdf") as ds:
        assert ds.sizes["t"] == len(rows) == s["steps"] + 1
        assert [float(r[0]) for r in rows] == ds.t.values.tolist()
        assert [float(r[1]) for r in rows] == ds.h.values.tolist()
        assert ds.attrs["dt"] == dt
    assert leftovers(out) == []


# ---------------------------------------------------------------------------------------------
# the file


def test_xarray_opens_the_stream_with_coordinates_units_and_attributes(tmp_path):
    res = lcp_basal.simulate("columbia-decelerating", t_end=0.5, dt=0.01, cells=20,
                             out=tmp_path / "o")
    mem = lcp_basal.simulate("columbia-decelerating", t_end=0.5, dt=0.01, cells=20)
    with xr.open_dataset(tmp_path / "o" / "result.nc", engine="h5netcdf") as ds:
        assert ds.t.dims == ("t",) and ds.t.attrs["units"] == "s" and "t" in ds.coords
        for name, units in (("h", "m"), ("surface_velocity", "m s-1"), ("discharge", "m2 s-1"),
                            ("basal_shear_rate", "s-1"), ("residual", "1")):
            assert ds[name].dims == ("t",) and ds[name].attrs["units"] == units
            assert ds[name].attrs["long_name"]
        assert ds.u.dims == ("t_save", "point") and {"y", "eta", "h_save"} <= set(ds.u.coords)
        assert ds.u.attrs["units"] == "m s-1" and ds.t_save.attrs["units"] == "s"
        np.testing.assert_array_equal(ds.h.values, mem.h)  # bit-identical to the memory run
        np.testing.assert_array_equal(ds.residual.values[1:], mem.residual)
        np.testing.assert_array_equal(ds.iterations.values[1:], mem.iterations)
        meanings = ds.mode.attrs["flag_meanings"].split()
        assert [meanings[c] for c in ds.mode.values] == mem.mode.tolist()
        status = ds.status.attrs["flag_meanings"].split()
        assert [status[c] for c in ds.status.values[1:]] == mem.status.tolist()
        assert ds.t_save.size == len(mem.profiles) == 4 + 2  # 4 saves < 0.5 s, t = 0, end
        k = ds.sizes["t_save"] - 1
        n = int(ds.n_points[k])
        np.testing.assert_array_equal(ds.u.values[k, :n], mem.profiles[-1].u)
        np.testing.assert_allclose(ds.eta.values[k, :n], np.linspace(0, 1, 21), atol=1e-15)
        a = ds.attrs
        assert a["scene"] == "columbia-decelerating" and a["formulation"] == "moving_grid"
        assert a["solver"] == "enumeration" and a["outcome"] == "complete"
        assert a["dt"] == 0.01 and a["t_end"] == 0.5 and "MovingGrid(cells=20" in \
            a["formulation_settings"]
        assert json.loads(a["scene_json"])["grains"]["tan_phi_c"] == 0.352
    # the Result reads the same numbers back
    for k in ("t", "h", "mode", "status", "residual", "solves", "e", "d"):
        assert np.array_equal(getattr(res, k), getattr(mem, k)), k
    assert res.summary()["mode_counts"] == mem.summary()["mode_counts"]
    assert res.at("h", 0.25) == mem.at("h", 0.25)
    assert np.array_equal(res.profile(0.24).u, mem.profile(0.24).u)
    assert res.steps_ok.all() and Result.open(tmp_path / "o").solver == "enumeration"


def test_a_dimension_resize_that_misses_variables_is_made_good(tmp_path, monkeypatch):
    """The CI failure of session 6: in a Dask worker h5netcdf's ``resize_dimension`` left one
    column at length 0 ("Can't broadcast (41,) -> (0,)"). Here it resizes nothing at all but
    the dimension scale; the stream still writes every column and profile, equal to the run."""
    import h5netcdf
    real = h5netcdf.File.resize_dimension

    def scale_only(self, dim, size):  # resize the dimension scale, none of its variables
        self._h5file[dim].resize((size,)) if dim in self._h5file else real(self, dim, size)

    mem = lcp_basal.simulate("columbia-decelerating", t_end=0.5, dt=0.01, cells=20)
    monkeypatch.setattr(h5netcdf.File, "resize_dimension", scale_only)
    path = output.write_result(mem, tmp_path / "r.nc")
    monkeypatch.undo()
    with xr.open_dataset(path, engine="h5netcdf") as ds:
        np.testing.assert_array_equal(ds.h.values, mem.h)
        np.testing.assert_array_equal(ds.residual.values[1:], mem.residual)
        k = ds.sizes["t_save"] - 1
        np.testing.assert_array_equal(ds.u.values[k, :int(ds.n_points[k])], mem.profiles[-1].u)


def test_result_write_is_atomic_and_keeps_an_earlier_result(tmp_path):
    res = lcp_basal.simulate("parez-brittle-start", t_end=1.0, dt=0.1)
    paths = res.write(tmp_path / "w")
    assert set(paths) == {"netcdf", "timeseries", "summary", "thickness", "surface_velocity",
                          "profiles"}
    assert all(p.parent == tmp_path / "w" and p.is_file() for p in paths.values())
    with pytest.raises(OutputError, match="already holds a result"):
        res.write(tmp_path / "w")
    back = Result.open(tmp_path / "w")
    assert np.array_equal(back.h, res.h) and back.mode.tolist() == res.mode.tolist()
    res.write(tmp_path / "w", force=True)


def test_the_profile_plot_draws_a_bounded_number_of_profiles(tmp_path, monkeypatch):
    from lcp_basal import plotting
    from lcp_basal.result import ProfileSequence
    save = np.linspace(0.002, 1.0, 500)
    res = lcp_basal.simulate("columbia-decelerating", t_end=1.0, dt=0.002, cells=8,
                             save_times=save)
    assert len(res.profiles) == 501  # the data keep every one
    taken = []
    real = ProfileSequence.take
    monkeypatch.setattr(ProfileSequence, "take",
                        lambda self, idx: taken.append(len(idx)) or real(self, idx))
    plotting.plot_result(res, tmp_path)
    assert taken == [plotting.MAX_PROFILES]
    assert (tmp_path / "profiles.png").stat().st_size > 10_000


def test_import_lcp_basal_imports_no_file_backend():
    code = ("import sys, lcp_basal, lcp_basal.output, lcp_basal.result; "
            "bad = [m for m in ('h5netcdf', 'h5py', 'xarray', 'pandas') if m in sys.modules]; "
            "print(bad); sys.exit(1 if bad else 0)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
