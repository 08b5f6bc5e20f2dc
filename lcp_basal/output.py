"""Where a run's results go: one netCDF file streamed as the run goes, inside an output
directory that is written atomically and locked.

Why netCDF4 through h5netcdf
----------------------------
A run is a few labelled arrays that grow by one row per step. netCDF4 (HDF5 underneath) holds
them in **one file**, each variable with its units and long name and the run's settings as
attributes, and can **append along an unlimited dimension** (``t``, ``t_save``), so the loop writes
a chunk every few thousand steps instead of keeping the run in memory. Every tool research users
have reads it: ``xarray.open_dataset(path, engine="h5netcdf")``, netCDF4-python, ``ncdump``,
ParaView, MATLAB's ``ncread``. h5netcdf writes it through h5py without the netCDF-C library.
Zarr would also append, but a zarr store is a directory of many small files (one per chunk),
awkward to copy, mail or attach; a CSV has no units, no profiles and no place for attributes.

The file (``result.nc``)
------------------------
Dimensions ``t`` (instants: steps + 1), ``t_save`` (saved profiles), ``point`` (points of a
profile; unlimited too, as a fixed-grid profile gains points when the layer thickens).

* on ``t``: the physical series ``h, surface_velocity, discharge, basal_shear_rate,
  max_shear_rate, e, d`` and ``mode``, and the solver statistics ``status, iterations, residual,
  complementarity, setup_time, solve_time, solves`` of the step ending at ``t`` (placeholders at
  ``t = 0``: NaN, 0, ``status = initial``). ``mode`` and ``status`` are int8 codes with CF
  ``flag_values`` / ``flag_meanings`` attributes;
* on ``t_save``: ``h_save`` and ``n_points``; on ``(t_save, point)``: ``y`` [m], ``eta = y/h``
  and ``u`` [m/s], NaN past ``n_points`` (for the moving grids every row of ``eta`` is the same
  grid ``j/N``);
* attributes: ``scene``, ``scene_json`` (the scene in the TOML layout), ``formulation``,
  ``solver``, ``formulation_settings``, ``solver_settings``, ``tol``, ``t_end``, ``dt``,
  ``settings_json``, ``outcome`` (``running`` while the run writes, then ``complete``,
  ``interrupted at t = ...`` or ``failed at t = ...``), ``complete``, ``success``, ``message``.

The directory
-------------
A run writes into ``OUT.tmp-<pid>-<random>`` next to ``OUT`` and renames it into place when it
ends, so ``OUT`` is never half-written. A complete run replaces an earlier result only with
``force``; a failed or interrupted run never replaces one: it goes to ``OUT`` if that is free, else
to ``OUT.partial-<stamp>`` next to it. Two runs on one ``OUT`` are kept apart by a lock on
``OUT.lock``: ``flock`` rather than an ``O_CREAT|O_EXCL`` file, because the kernel drops an flock
when its process dies (even by SIGKILL), so there is never a stale lock to guess about; the
second run is refused at once. (POSIX only: ``fcntl``.)
"""

from __future__ import annotations

import json
import math
import os
import secrets
import shutil
import time
from pathlib import Path

import numpy as np

from .errors import OutputError
from .result import _CODE, COLUMNS, INITIAL_RECORD, RESULT_FILES, Codes, StepBuffer

__all__ = ["RunDirectory", "Stream", "write_result", "CHUNK"]

#: Steps per chunk of the ``t`` variables (and of the in-memory buffer of a stream).
CHUNK = 8192
#: Longest time the file may lag behind the run [s]: a slow run flushes before its chunk fills.
FLUSH_SECONDS = 5.0
#: Profiles buffered before they are written.
PROFILE_CHUNK = 64


class Stream:
    """Writes a run into one netCDF4 file as it goes.

    Parameters
    ----------
    path : path
        The file to create.
    attrs : dict
        Global attributes (the run's settings); values are str, int or float.
    codes : dict of Codes, optional
        The label tables of ``mode`` and ``status`` (fresh ones by default).
    chunk : int
        Steps buffered in memory between writes (also the HDF5 chunk length).
    """

    def __init__(self, path, *, attrs: dict, codes=None, chunk: int = CHUNK,
                 flush_seconds: float = FLUSH_SECONDS):
        import h5netcdf
        self.path = Path(path)
        self.buffer = StepBuffer(chunk, grow=False, codes=codes)
        self._flush_seconds = flush_seconds
        self._last_flush = time.monotonic()
        self._profiles = []
        self._n = self._n_save = self._width = 0
        import h5py
        try:
            # The HDF5 file is opened here and handed to h5netcdf, so that the columns can be
            # grown and written through h5py's own datasets (see :meth:`_grow`).
            self._h5 = h5py.File(self.path, "w", track_order=True)
        except OSError as exc:
            raise OutputError(f"cannot create {self.path}: {exc}") from None
        try:
            self._f = f = h5netcdf.File(self._h5, "w")
        except BaseException:
            self._h5.close()
            raise
        f.dimensions = {"t": None, "t_save": None, "point": None}
        for name, (kind, units, long_name) in COLUMNS.items():
            dtype = {"phys": "f8", "stat": "f8", "int": "i8", "code": "i1"}[kind]
            v = f.create_variable(name, ("t",), dtype, chunks=(chunk,))
            v.attrs["units"] = units
            v.attrs["long_name"] = long_name
        for name, units, long_name in (
                ("t_save", "s", "time of the saved profile"),
                ("h_save", "m", "flow thickness at the saved profile"),
                ("n_points", "1", "points of the saved profile (the rest of its row is NaN)")):
            dtype = "i8" if name == "n_points" else "f8"
            v = f.create_variable(name, ("t_save",), dtype, chunks=(PROFILE_CHUNK,))
            v.attrs.update(units=units, long_name=long_name)
        for name, units, long_name in (
                ("y", "m", "depth below the free surface"),
                ("eta", "1", "normalised depth y/h"),
                ("u", "m s-1", "velocity")):
            v = f.create_variable(name, ("t_save", "point"), "f8",
                                  chunks=(min(PROFILE_CHUNK, 8), 1024), fillvalue=np.nan)
            v.attrs.update(units=units, long_name=long_name)
        f["u"].attrs["coordinates"] = "y eta h_save"
        self._write_codes()
        f.attrs["outcome"] = "running"
        f.attrs["complete"] = np.int8(0)
        for k, v in attrs.items():
            f.attrs[k] = v
        f.flush()

    # ------------------------------------------------------------------ writing
    def append(self, state, record=INITIAL_RECORD) -> None:
        """Record ``state`` and its step's statistics; write a chunk when due."""
        self.buffer.append(state, record)
        if self.buffer.full or time.monotonic() - self._last_flush > self._flush_seconds:
            self.flush()

    def extend(self, block) -> None:
        """Record the steps of a :class:`lcp_basal.stepping.StepBlock` (consecutive steps taken
        in one chunk), writing chunks when due as :meth:`append` does."""
        a = 0
        while a < block.n:
            b = min(block.n, a + self.buffer.capacity - self.buffer.n)
            self.buffer.extend(block, a, b)
            a = b
            if self.buffer.full or time.monotonic() - self._last_flush > self._flush_seconds:
                self.flush()

    def profile(self, state) -> None:
        """Save the profile of ``state`` (written with the next chunk)."""
        self._profiles.append((float(state.t), float(state.h), np.array(state.y, dtype=float),
                               np.array(state.u, dtype=float)))
        if len(self._profiles) >= PROFILE_CHUNK:
            self.flush()

    def write_columns(self, cols: dict) -> None:
        """Append whole columns (codes as int8 in this stream's tables); see :meth:`flush`."""
        m = int(cols["t"].size)
        if not m:
            return
        a, b = self._n, self._n + m
        self._grow("t", COLUMNS, b)
        for name in COLUMNS:
            self._h5[name][a:b] = cols[name]
        self._n = b

    def _grow(self, dim, names, size, axis=0) -> None:
        """Resize the unlimited dimension ``dim`` and each of the variables ``names`` along it
        (their axis ``axis``) to ``size``, and check that every one of them has that length.

        h5netcdf's ``resize_dimension`` resizes the variables it finds in the dimension scale's
        ``REFERENCE_LIST``; once, in a Dask worker in CI, one column kept length 0 after it
        ("Can't broadcast (41,) -> (0,)"), which was never reproduced. Each variable is
        therefore resized by name as well, and a length that still differs is an
        :class:`~lcp_basal.errors.OutputError` naming the variable, not a broadcast error from
        inside h5py.
        """
        self._f.resize_dimension(dim, size)
        for name in names:
            ds = self._h5[name]
            if ds.shape[axis] != size:
                ds.resize(size, axis=axis)
            if ds.shape[axis] != size:
                raise OutputError(f"{self.path}: variable {name!r} has length "
                                  f"{ds.shape[axis]} along {dim!r} after resizing it to {size}")

    def write_profiles(self, rows) -> None:
        """Append profiles ``(t, h, y, u)``."""
        if not rows:
            return
        f = self._f
        width = max(r[2].size for r in rows)
        if width > self._width:
            self._grow("point", ("y", "eta", "u"), width, axis=1)
            self._width = width
        a, b = self._n_save, self._n_save + len(rows)
        self._grow("t_save", ("t_save", "h_save", "n_points", "y", "eta", "u"), b)
        Y = np.full((len(rows), width), np.nan)
        U = np.full((len(rows), width), np.nan)
        for i, (_, _, y, u) in enumerate(rows):
            Y[i, :y.size], U[i, :u.size] = y, u
        h = np.array([r[1] for r in rows])
        with np.errstate(invalid="ignore", divide="ignore"):
            E = np.where(h[:, None] > 0, Y / np.where(h > 0, h, 1.0)[:, None], np.nan)
        f["t_save"][a:b] = [r[0] for r in rows]
        f["h_save"][a:b] = h
        f["n_points"][a:b] = [r[2].size for r in rows]
        f["y"][a:b, :width] = Y
        f["eta"][a:b, :width] = E
        f["u"][a:b, :width] = U
        self._n_save = b

    def flush(self) -> None:
        """Write the buffered steps and profiles and flush the file to disk."""
        if self.buffer.n:
            self.write_columns(self.buffer.columns())
            self.buffer.clear()
        self.write_profiles(self._profiles)
        self._profiles = []
        if any(c.changed for c in self.buffer.codes.values()):
            self._write_codes()
        self._f.flush()
        self._last_flush = time.monotonic()

    def _write_codes(self):
        for name in _CODE:
            c = self.buffer.codes[name]
            self._f[name].attrs["flag_values"] = np.arange(len(c.names), dtype=np.int8)
            self._f[name].attrs["flag_meanings"] = " ".join(c.names)
            c.changed = False

    def close(self, *, outcome: str, success: bool, message: str, events=()) -> None:
        """Write what is buffered, record how the run ended (and the run's events, as JSON in
        the attribute ``events_json``), and close the file."""
        if self._f is None:
            return
        try:
            self.flush()
            self._f.attrs["outcome"] = outcome
            self._f.attrs["complete"] = np.int8(outcome == "complete")
            self._f.attrs["success"] = np.int8(bool(success))
            self._f.attrs["message"] = message
            self._f.attrs["events_json"] = json.dumps([e.to_dict() for e in events])
        finally:
            try:
                self._f.close()
            finally:
                # h5netcdf does not close a file it was handed
                self._h5.close()
                self._f = None


def _number(x) -> float:
    """A float attribute (NaN for a setting that does not apply: dt of an adaptive run)."""
    return math.nan if x is None else float(x)


def run_attributes(scene, formulation, solver, settings: dict) -> dict:
    """The global attributes of a run's file."""
    from . import __version__
    tol = settings.get("tol")
    return {
        "title": f"lcp_basal run of scene {getattr(scene, 'name', scene)}",
        "source": f"lcp_basal {__version__}",
        "history": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()) + " created by lcp_basal",
        "scene": str(getattr(scene, "name", scene)),
        "scene_json": json.dumps(scene.to_dict() if hasattr(scene, "to_dict") else {}),
        "formulation": str(formulation),
        "solver": str(solver),
        "formulation_settings": str(settings.get("formulation", "")),
        "solver_settings": str(settings.get("solver", "")),
        "tol": math.nan if tol is None else float(tol),
        "t_end": float(settings.get("t_end", math.nan)),
        "dt": _number(settings.get("dt")),
        "rtol": _number(settings.get("rtol")),
        "atol": _number(settings.get("atol")),
        "settings_json": json.dumps(settings),
    }


def write_result(result, path) -> Path:
    """Write an in-memory :class:`~lcp_basal.result.Result` as a netCDF file at ``path``."""
    store = result.store
    codes = {k: Codes(store.codes(k)) for k in _CODE}
    s = Stream(path, attrs=run_attributes(result.scene, result.formulation, result.solver,
                                          result.settings), codes=codes)
    try:
        for c in store.chunks(tuple(COLUMNS)):
            s.write_columns(c)
        rows = []
        for p in result.profiles:
            rows.append((p.t, p.h, np.asarray(p.y, float), np.asarray(p.u, float)))
            if len(rows) >= PROFILE_CHUNK:
                s.write_profiles(rows)
                rows = []
        s.write_profiles(rows)
    finally:
        s.close(outcome=result.outcome, success=result.success, message=result.message,
                events=result.events)
    return Path(path)


# ---------------------------------------------------------------------------------------------
# the directory


def _describe(directory: Path) -> str:
    """How the result in ``directory`` ended, from its summary (for messages)."""
    try:
        s = json.loads((directory / "summary.json").read_text(encoding="utf-8"))
        return f"{s.get('outcome', 'complete' if s.get('success') else 'failed')}, " \
               f"{s.get('steps', '?')} steps of {s.get('scene', '?')}"
    except (OSError, ValueError):
        return "an lcp-basal result"


def check_place(target: Path, force: bool) -> None:
    """Refuse, with :class:`OutputError`, an output directory that cannot be used."""
    if target.exists() or target.is_symlink():
        if not target.is_dir():
            raise OutputError(f"cannot write the result to {str(target)!r}: it is an existing "
                              "file, not a directory; choose another output directory (--out)")
        try:
            entries = sorted(os.listdir(target))
        except OSError as exc:
            raise OutputError(f"cannot use {str(target)!r} as the output directory: "
                              f"{exc.strerror}") from None
        if entries:
            foreign = [e for e in entries if e not in RESULT_FILES]
            if foreign:
                shown = ", ".join(foreign[:3]) + (", ..." if len(foreign) > 3 else "")
                raise OutputError(
                    f"{str(target)!r} is a directory holding files that are not an lcp-basal "
                    f"result ({shown}); refusing to write there (--force replaces only an "
                    "earlier result); choose another output directory (--out)")
            if not force:
                raise OutputError(
                    f"{str(target)!r} already holds a result ({_describe(target)}); it is kept: "
                    "pass --force (force=True) to replace it, or choose another output "
                    "directory (--out)")
        return
    p = target.parent
    while not (p.exists() or p.is_symlink()) and p != p.parent:
        p = p.parent
    if not p.is_dir():
        raise OutputError(f"cannot create the output directory {str(target)!r}: {str(p)!r} is a "
                          "file, not a directory; choose another output directory (--out)")


class _Lock:
    """An exclusive ``flock`` on ``path``, refused at once when another process holds it."""

    def __init__(self, path: Path, target: Path):
        import fcntl
        self.path = path
        while True:
            try:
                fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
            except OSError as exc:
                raise OutputError(f"cannot write into {str(path.parent)!r} (creating the lock "
                                  f"{path.name}): {exc.strerror}; choose another output "
                                  "directory (--out)") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                try:
                    pid = os.read(fd, 32).decode("ascii", "replace").strip() or "?"
                finally:
                    os.close(fd)
                raise OutputError(f"another lcp-basal run (pid {pid}) is writing "
                                  f"{str(target)!r}; wait for it to end or choose another output "
                                  "directory (--out)") from None
            # the holder we waited out may have unlinked the file we opened: lock the file
            # that is at the path now, or two runs would hold locks on two different files
            try:
                same = os.stat(path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self.fd = fd

    def release(self) -> None:
        if self.fd is None:
            return
        try:
            os.unlink(self.path)  # while still locked (see the inode check above)
        except OSError:
            pass
        os.close(self.fd)
        self.fd = None


class RunDirectory:
    """An output directory written atomically (see the module docstring).

    Construction checks the place (raising :class:`OutputError` before any work), takes the lock
    and makes the temporary directory ``tmp``; :meth:`commit` renames it into place and releases
    the lock. As a context manager, leaving without a commit removes the temporary directory,
    unless ``keep`` was set (something was computed), then it is committed as partial.
    """

    def __init__(self, out, *, force: bool = False):
        target = Path(os.path.abspath(os.path.expanduser(os.fspath(out))))
        if target.is_symlink():
            target = target.resolve()
        self.target, self.force = target, force
        self.keep = False
        self.dest = None
        check_place(target, force)
        try:
            target.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"cannot create {str(target.parent)!r} for the output directory: "
                              f"{exc.strerror}; choose another output directory (--out)") from None
        self._lock = _Lock(target.with_name(target.name + ".lock"), target)
        try:
            check_place(target, force)  # again, under the lock: a run may have just ended
            self.tmp = self._fresh(f"{target.name}.tmp-{os.getpid()}-")
        except BaseException:
            self._lock.release()
            raise

    def _fresh(self, prefix: str) -> Path:
        # os.mkdir (not mkdtemp, whose 0700 would be renamed into place) honours the umask
        for _ in range(100):
            p = self.target.with_name(prefix + secrets.token_hex(4))
            try:
                os.mkdir(p)
                return p
            except FileExistsError:
                continue
            except OSError as exc:
                raise OutputError(f"cannot write into {str(self.target.parent)!r}: "
                                  f"{exc.strerror}; choose another output directory "
                                  "(--out)") from None
        raise OutputError(f"cannot make a temporary directory next to {str(self.target)!r}")

    def commit(self, complete: bool) -> Path:
        """Move the temporary directory into place; returns where it went.

        A complete run goes to the target (replacing an earlier result only with ``force``); a
        partial one goes to the target only if it is free, else to ``OUT.partial-<stamp>``.
        """
        if self.dest is not None:
            return self.dest
        t = self.target
        free = not t.exists() or (t.is_dir() and not os.listdir(t))
        try:
            if free:
                os.rename(self.tmp, t)  # over an empty directory too (POSIX)
                dest = t
            elif complete and self.force and t.is_dir() and \
                    all(e in RESULT_FILES for e in os.listdir(t)):
                old = t.with_name(f"{t.name}.old-{os.getpid()}-{secrets.token_hex(4)}")
                os.rename(t, old)
                os.rename(self.tmp, t)
                shutil.rmtree(old, ignore_errors=True)
                dest = t
            else:
                stamp = time.strftime("%Y%m%dT%H%M%S") + f"-{os.getpid()}"
                dest = t.with_name(f"{t.name}.{'partial' if not complete else 'new'}-{stamp}")
                os.rename(self.tmp, dest)
        finally:
            self._lock.release()
        self.dest = dest
        return dest

    def abandon(self) -> None:
        """Remove the temporary directory and release the lock (nothing was computed)."""
        if self.dest is None:
            shutil.rmtree(self.tmp, ignore_errors=True)
            self._lock.release()
            self.dest = False

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self.dest is None:
            if self.keep:
                self.commit(False)
            else:
                self.abandon()
        return False
