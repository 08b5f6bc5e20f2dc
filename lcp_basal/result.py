"""Results of a simulation: physical series, per-step solver statistics and saved profiles.

A :class:`Result` reads its arrays from a *store*: compact numpy arrays in memory (what
``simulate(...)`` returns without ``out=``), or the run's netCDF file (``simulate(..., out=DIR)``,
``lcp-basal run``, :meth:`Result.open`), read lazily, so that a run of 10^6 steps streamed to
disk never has to fit in memory. Both give the same arrays.

The columns (:data:`COLUMNS`) are recorded per instant ``t[k]``, ``k = 0..steps``; the solver
statistics describe the step ending at ``t[k]`` and are exposed for ``k >= 1`` only (index 0 of
the stored column is a placeholder: NaN, 0, or the status ``"initial"``).
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["Result", "Profile", "ProfileSequence", "StepBuffer", "Codes", "TIMESERIES_COLUMNS",
           "COLUMNS", "NETCDF_NAME", "RESULT_FILES"]

#: Columns of ``timeseries.csv`` (SI units).
TIMESERIES_COLUMNS = ("t", "h", "surface_velocity", "discharge", "basal_shear_rate",
                      "max_shear_rate", "e", "d", "mode")

#: The run's netCDF file inside an output directory.
NETCDF_NAME = "result.nc"

#: Every file a result directory holds (anything else in a directory means it is not ours).
RESULT_FILES = (NETCDF_NAME, "timeseries.csv", "summary.json", "thickness.png",
                "surface_velocity.png", "profiles.png", "step_size.png")

#: name -> (kind, units, long_name) of every per-instant column, in storage order. ``kind``:
#: ``"phys"`` (float64, from the State), ``"stat"`` (float64 solver statistic), ``"int"``
#: (int64 statistic), ``"code"`` (int8 code of a label, decoded through :class:`Codes`).
COLUMNS = {
    "t": ("phys", "s", "time"),
    "h": ("phys", "m", "flow thickness"),
    "surface_velocity": ("phys", "m s-1", "surface velocity u(y = 0)"),
    "discharge": ("phys", "m2 s-1", "discharge q, integral of u over the layer"),
    "basal_shear_rate": ("phys", "s-1", "basal shear rate -du/dy at y = h"),
    "max_shear_rate": ("phys", "s-1", "largest shear rate in the layer"),
    "e": ("phys", "m s-1", "entrainment rate over the step ending at t"),
    "d": ("phys", "m s-1", "detrainment rate over the step ending at t"),
    "residual": ("stat", "1", "scaled natural-map residual of the step, recomputed by the core "
                              "(the number the verdict judged); NaN at t = 0"),
    "complementarity": ("stat", "problem units", "complementarity residual z.w of the step's "
                                                 "problem; NaN at t = 0"),
    "setup_time": ("stat", "s", "solver setup time in the step; NaN at t = 0"),
    "solve_time": ("stat", "s", "solver time in the step, setup excluded (a step taken in a "
                                "chunk of fixed steps: the chunk's wall time over its solved "
                                "steps); NaN at t = 0"),
    "iterations": ("int", "1", "solver iterations in the step (all its solves)"),
    "solves": ("int", "1", "solves in the step, re-poses included (0: the formulation took "
                           "the step itself)"),
    "mode": ("code", "1", "mode of the column over the step ending at t"),
    "status": ("code", "1", "the core's verdict on the step ending at t ('none': taken by the "
                            "formulation itself; 'initial' at t = 0)"),
}
_FLOAT = tuple(k for k, v in COLUMNS.items() if v[0] in ("phys", "stat"))
_INT = tuple(k for k, v in COLUMNS.items() if v[0] == "int")
_CODE = tuple(k for k, v in COLUMNS.items() if v[0] == "code")
#: Columns that are statistics of a step (exposed as ``column[1:]``).
_PER_STEP = ("status", "iterations", "residual", "complementarity", "setup_time", "solve_time",
             "solves")

# Seeds of the label codes: new labels get the next code when they first appear, so a third-party
# formulation's mode or a new status still records; the seeds only keep the usual codes stable.
_SEEDS = {"mode": ("rest", "bypass", "entrain", "detrain", "floor"),
          "status": ("initial", "none", "solved", "max_iterations", "no_solution", "failed",
                     "rejected")}

#: The statistics record of the initial instant (no step ends at t = 0).
INITIAL_RECORD = ("initial", 0, math.nan, math.nan, math.nan, math.nan, 0)


class Codes:
    """Labels (modes, statuses) stored as int8 codes; codes are assigned in order of appearance."""

    def __init__(self, names=()):
        self.names: list[str] = []
        self._index: dict[str, int] = {}
        self.changed = False
        for n in names:
            self.code(n)
        self.changed = False

    def code(self, name: str) -> int:
        """The code of ``name``, assigning the next one to a new label."""
        i = self._index.get(name)
        if i is None:
            if len(self.names) >= 127:  # int8
                raise ValueError(f"more than 127 distinct labels ({name!r} is the 128th)")
            i = len(self.names)
            self.names.append(str(name))
            self._index[name] = i
            self.changed = True
        return i

    @classmethod
    def default(cls) -> dict[str, "Codes"]:
        """Fresh tables for ``mode`` and ``status``."""
        return {k: cls(v) for k, v in _SEEDS.items()}


class StepBuffer:
    """Per-instant columns of a run in compact numpy arrays (never a list of states).

    One row per instant: 12 float64, 2 int64 and 2 int8 values (116 bytes), whatever the number
    of cells. ``grow=True`` doubles the capacity when full (the in-memory result); ``grow=False``
    is a fixed-size chunk that the caller empties (the stream to disk).
    """

    def __init__(self, capacity: int = 1024, *, grow: bool = True, codes=None):
        self.capacity = int(capacity)
        self.grow = grow
        self.codes = codes if codes is not None else Codes.default()
        self._f = np.empty((self.capacity, len(_FLOAT)))
        self._i = np.empty((self.capacity, len(_INT)), dtype=np.int64)
        self._c = np.empty((self.capacity, len(_CODE)), dtype=np.int8)
        self.n = 0

    @property
    def full(self) -> bool:
        return self.n >= self.capacity

    def append(self, state, record) -> None:
        """Record ``state`` and the statistics ``record = (status, iterations, residual,
        complementarity, setup_time, solve_time, solves)`` of the step that produced it."""
        i = self.n
        if i >= self.capacity:
            if not self.grow:
                raise IndexError("StepBuffer is full; flush it first")
            self._resize(2 * self.capacity)
        status, iters, res, comp, setup, solve, solves = record
        self._f[i] = (state.t, state.h, state.surface_velocity, state.discharge,
                      state.basal_shear_rate, state.max_shear_rate, state.e, state.d,
                      res, comp, setup, solve)
        self._i[i] = (iters, solves)
        self._c[i] = (self.codes["mode"].code(state.mode), self.codes["status"].code(status))
        # counted last: an interrupt inside this method leaves the row unrecorded, not half-made
        self.n = i + 1

    def extend(self, block, start: int = 0, stop: int | None = None) -> None:
        """Record the steps ``start:stop`` of a :class:`lcp_basal.stepping.StepBlock` (rows
        already in this buffer's layout; its mode and status codes are translated into this
        buffer's tables, new labels numbered in order of appearance as :meth:`append` would)."""
        stop = block.n if stop is None else stop
        m = stop - start
        i = self.n
        if i + m > self.capacity:
            if not self.grow:
                raise IndexError("StepBuffer is full; flush it first")
            self._resize(max(2 * self.capacity, i + m))
        self._f[i:i + m] = block.rows[start:stop]
        self._i[i:i + m] = block.ints[start:stop]
        for col, codes, names, table in ((0, block.modes, block.mode_names, self.codes["mode"]),
                                         (1, block.statuses, block.status_names,
                                          self.codes["status"])):
            codes = codes[start:stop]
            lookup = np.zeros(len(names), dtype=np.int8)
            for c in dict.fromkeys(codes.tolist()):
                lookup[c] = table.code(names[c])
            self._c[i:i + m, col] = lookup[codes]
        self.n = i + m

    def _resize(self, cap):
        for name in ("_f", "_i", "_c"):
            old = getattr(self, name)
            new = np.empty((cap,) + old.shape[1:], dtype=old.dtype)
            new[:self.n] = old[:self.n]
            setattr(self, name, new)
        self.capacity = cap

    def columns(self) -> dict[str, np.ndarray]:
        """The recorded rows as one contiguous array per column (codes as int8)."""
        n = self.n
        out = {k: np.ascontiguousarray(self._f[:n, j]) for j, k in enumerate(_FLOAT)}
        out.update({k: np.ascontiguousarray(self._i[:n, j]) for j, k in enumerate(_INT)})
        out.update({k: np.ascontiguousarray(self._c[:n, j]) for j, k in enumerate(_CODE)})
        return out

    def clear(self) -> None:
        self.n = 0


@dataclass(frozen=True)
class Profile:
    """A saved velocity profile: depths ``y`` [m] from 0 to ``h`` and velocities ``u`` [m/s]."""

    t: float
    h: float
    y: np.ndarray
    u: np.ndarray


class ProfileSequence(Sequence):
    """The saved profiles of a result, in time order.

    ``t`` [s] and ``h`` [m] are arrays over the saved instants; items are :class:`Profile`
    objects, read from the file on access for a result on disk (iterate, or index a few: the
    profile plot draws at most 40 of them).
    """

    def __init__(self, t, h, getter, iterator=None, taker=None):
        self.t = np.asarray(t, dtype=float)
        self.h = np.asarray(h, dtype=float)
        self._get = getter
        self._iter = iterator
        self._take = taker

    def take(self, indices) -> list:
        """The profiles at ``indices`` (one read of the file for all of them)."""
        if self._take is not None:
            return self._take(indices)
        return [self[int(k)] for k in indices]

    def __len__(self) -> int:
        return int(self.t.size)

    def __getitem__(self, k):
        if isinstance(k, slice):
            return [self._get(i) for i in range(*k.indices(len(self)))]
        k = int(k)
        if k < 0:
            k += len(self)
        if not 0 <= k < len(self):
            raise IndexError(f"profile index {k} out of range (0..{len(self) - 1})")
        return self._get(k)

    def __iter__(self):
        if self._iter is not None:
            return self._iter()
        return (self._get(i) for i in range(len(self)))

    def __repr__(self) -> str:
        return f"ProfileSequence({len(self)} profiles at t = {self.t!r})"


class _Store:
    """Where a :class:`Result` reads its columns: ``n`` instants, ``column(name)`` (whole),
    ``chunks(names)``, ``sample(names, stride)``, ``codes(name)`` and ``profiles``."""

    n = 0

    def decoded(self, name) -> np.ndarray:
        """A code column as an array of str (cached)."""
        cache = self.__dict__.setdefault("_decoded_cache", {})
        if name not in cache:
            cache[name] = np.asarray(self.codes(name), dtype=str)[self.column(name)]
        return cache[name]

    def last(self, names) -> dict:
        """The values of the last instant."""
        return {k: v[-1] for k, v in self.sample(names, max(self.n - 1, 1)).items()}


class _MemoryStore(_Store):
    """Columns and profiles in memory."""

    def __init__(self, columns: dict, codes: dict, profiles: list):
        self._cols = columns
        self._codes = {k: tuple(v.names) if isinstance(v, Codes) else tuple(v)
                       for k, v in codes.items()}
        self.n = int(columns["t"].size)
        self.profiles = ProfileSequence([p.t for p in profiles], [p.h for p in profiles],
                                        profiles.__getitem__, profiles.__iter__)

    def codes(self, name):
        return self._codes[name]

    def column(self, name):
        return self._cols[name]

    def chunks(self, names, start=0, size=1 << 16):
        for a in range(start, self.n, size):
            yield {k: self._cols[k][a:a + size] for k in names}

    def sample(self, names, stride):
        return {k: _with_last(self._cols[k][::stride], self._cols[k], self.n, stride)
                for k in names}


class _FileStore(_Store):
    """Columns and profiles read lazily from a run's netCDF file (the file is opened per read,
    so the directory can be moved or deleted between reads). Read through h5py directly: the
    file is HDF5, and h5netcdf's bookkeeping of dimensions on every open costs ~30 ms."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self._cache = {}
        with self._open() as f:
            self.n = int(f["t"].shape[0])
            self._codes = {k: tuple(str(f[k].attrs["flag_meanings"]).split()) for k in _CODE}
            self.attrs = {k: _plain(v) for k, v in f.attrs.items()}
            t_save = np.asarray(f["t_save"][:], dtype=float)
            h_save = np.asarray(f["h_save"][:], dtype=float)
            self._npts = np.asarray(f["n_points"][:], dtype=np.int64)
        self.profiles = ProfileSequence(t_save, h_save, self._profile, self._profiles,
                                        self._take)

    def _open(self):
        import h5py
        return h5py.File(self.path, "r")

    def codes(self, name):
        return self._codes[name]

    def column(self, name):
        if name not in self._cache:
            with self._open() as f:
                self._cache[name] = np.asarray(f[name][:])
        return self._cache[name]

    def chunks(self, names, start=0, size=1 << 16):
        with self._open() as f:
            for a in range(start, self.n, size):
                b = min(a + size, self.n)
                yield {k: (self._cache[k][a:b] if k in self._cache else np.asarray(f[k][a:b]))
                       for k in names}

    def sample(self, names, stride):
        if self.n == 0:
            return {k: np.zeros(0) for k in names}
        with self._open() as f:
            out = {}
            for k in names:
                s = np.asarray(f[k][::stride])
                if (self.n - 1) % stride:
                    s = np.append(s, np.asarray(f[k][self.n - 1:self.n]))
                out[k] = s
            return out

    def _row(self, f, k):
        m = int(self._npts[k])
        return Profile(float(self.profiles.t[k]), float(self.profiles.h[k]),
                       np.asarray(f["y"][k, :m], dtype=float),
                       np.asarray(f["u"][k, :m], dtype=float))

    def _profile(self, k):
        with self._open() as f:
            return self._row(f, k)

    def _profiles(self):
        with self._open() as f:
            for k in range(len(self._npts)):
                yield self._row(f, k)

    def _take(self, indices):
        with self._open() as f:
            return [self._row(f, int(k)) for k in indices]


def _with_last(sampled, full, n, stride):
    if n and (n - 1) % stride:
        return np.append(sampled, full[n - 1:n])
    return sampled


def _plain(v):
    """A netCDF attribute as a plain Python value."""
    if isinstance(v, bytes):
        return v.decode("utf-8")
    if isinstance(v, np.ndarray):
        # h5py reads a scalar attribute written by h5netcdf as a 1-element array: [0] would
        # be a true value (Result.open of a failed run said success = True)
        return v.item() if v.size == 1 else v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    return v


def _column_property(name, per_step, doc):
    def get(self):
        store = self.store
        arr = store.decoded(name) if name in _CODE else store.column(name)
        return arr[1:] if per_step else arr
    return property(get, doc=doc)


@dataclass(frozen=True, eq=False)
class Result:
    """What :func:`lcp_basal.simulate` returns.

    Physical series (one value per instant, ``t[0] = 0``): ``t`` [s], ``h`` [m],
    ``surface_velocity`` [m/s], ``discharge`` [m^2/s], ``basal_shear_rate`` and ``max_shear_rate``
    [1/s], ``e`` and ``d`` [m/s] (rates over the step ending at ``t``), ``mode``.

    Per-step statistics (one value per step, aligned with ``t[1:]``): ``status`` (str),
    ``iterations``, ``residual`` (the core's scaled natural-map residual, the number the
    verdict judged: :mod:`lcp_basal.verdict`), ``complementarity``, ``setup_time`` and
    ``solve_time`` [s], ``solves`` (solves in the step, re-poses included; 0 for a step the
    formulation took itself, whose status is ``"none"``).

    ``profiles`` holds :class:`Profile` objects at the requested save times and the initial and
    final states (a :class:`ProfileSequence`).

    ``events`` lists what happened during an adaptive run (``simulate(..., rtol=...)``): the
    start from rest, each located switch of the basal condition and each breakpoint of the
    protocol, as :class:`~lcp_basal.stepping.Event` (``t``, ``kind``, ``before``, ``after``,
    ``uncertainty``); ``step_size`` is the step-size history ``t[k] - t[k-1]``.

    ``success`` is True when every step passed the core's verdict and the run went to the end;
    ``outcome`` is ``"complete"``, ``"interrupted at t = ... s by SIGINT"`` or ``"failed at
    t = ... s"``; ``path`` is the directory holding the result on disk (``None`` in memory).
    """

    scene: object
    formulation: str
    solver: str
    store: object = field(repr=False)
    success: bool = True
    message: str = "completed"
    settings: dict = field(default_factory=dict)
    outcome: str = "complete"
    path: Path | None = None
    events: tuple = ()

    t = _column_property("t", False, "Times [s].")
    h = _column_property("h", False, "Flow thickness [m].")
    surface_velocity = _column_property("surface_velocity", False, "u(0) [m/s].")
    discharge = _column_property("discharge", False, "q [m^2/s].")
    basal_shear_rate = _column_property("basal_shear_rate", False, "-du/dy at the base [1/s].")
    max_shear_rate = _column_property("max_shear_rate", False, "Largest shear rate [1/s].")
    e = _column_property("e", False, "Entrainment rate over the step ending at t [m/s].")
    d = _column_property("d", False, "Detrainment rate over the step ending at t [m/s].")
    mode = _column_property("mode", False, "Mode of the step ending at t (str).")
    status = _column_property("status", True, "The core's verdict per step (str).")
    iterations = _column_property("iterations", True, "Solver iterations per step.")
    residual = _column_property("residual", True, "Scaled natural-map residual per step.")
    complementarity = _column_property("complementarity", True, "z.w per step.")
    setup_time = _column_property("setup_time", True, "Solver setup time per step [s].")
    solve_time = _column_property("solve_time", True, "Solver time per step [s].")
    solves = _column_property("solves", True, "Solves per step (re-poses included).")

    # ------------------------------------------------------------------ construction
    @classmethod
    def open(cls, path: str | Path) -> "Result":
        """The result in directory ``path`` (or its ``result.nc``), arrays read lazily."""
        path = Path(path)
        nc = path if path.is_file() else path / NETCDF_NAME
        if not nc.is_file():
            from .errors import OutputError
            raise OutputError(f"{path} holds no lcp-basal result ({NETCDF_NAME} is missing)")
        store = _FileStore(nc)
        a = store.attrs
        return cls(scene=_scene_from_json(a.get("scene_json", "{}"), a.get("scene", "?")),
                   formulation=str(a.get("formulation", "")), solver=str(a.get("solver", "")),
                   store=store, success=bool(a.get("success", 0)),
                   message=str(a.get("message", "")),
                   settings=json.loads(a.get("settings_json", "{}")),
                   outcome=str(a.get("outcome", "")), path=nc.parent,
                   events=_events_from_json(a.get("events_json", "[]")))

    # ------------------------------------------------------------------ derived
    @property
    def complete(self) -> bool:
        """True when the run went to ``t_end`` (a failed or interrupted run is partial)."""
        return self.outcome == "complete"

    @property
    def profiles(self) -> ProfileSequence:
        return self.store.profiles

    @property
    def steps_ok(self) -> np.ndarray:
        """Per step: True where the core's verdict was ``solved``, or where the formulation
        took the step itself (``"none"``: a bed at rest, a self-integrating formulation)."""
        return np.isin(self.status, ("solved", "none"))

    @property
    def step_size(self) -> np.ndarray:
        """The step-size history: ``t[k] - t[k-1]`` per step [s] (aligned with ``t[1:]``)."""
        return np.diff(self.t)

    @property
    def adaptive(self) -> bool:
        """True for a run with error-controlled steps (``rtol``)."""
        return self.settings.get("rtol") is not None

    @property
    def mean_velocity(self) -> np.ndarray:
        """``q / h`` [m/s] (0 where the layer has vanished)."""
        return _mean_velocity(self.discharge, self.h)

    def profile(self, t: float) -> Profile:
        """The saved profile nearest to time ``t`` [s]."""
        if not len(self.profiles):
            raise LookupError("this result saved no profiles; pass save_times to simulate()")
        k = int(np.argmin(np.abs(self.profiles.t - t)))
        return self.profiles[k]

    def at(self, name: str, t: float) -> float:
        """A series ``name`` linearly interpolated at time ``t`` [s]."""
        return float(np.interp(t, self.t, getattr(self, name)))

    def sample(self, names, max_points: int = 20_000) -> dict:
        """Series ``names`` at every ``stride``-th instant (and the last one), at most about
        ``max_points`` values each, read without loading the whole series (for plots)."""
        stride = max(1, math.ceil(self.store.n / max(int(max_points), 2)))
        raw = self.store.sample(tuple(names), stride)
        for k in names:
            if k in _CODE:
                raw[k] = np.asarray(self.store.codes(k), dtype=str)[raw[k]]
        return raw

    def summary(self) -> dict:
        """Key numbers as a JSON-serialisable dictionary (computed chunk by chunk, so a result on
        disk is never loaded whole)."""
        store = self.store
        n_modes = len(store.codes("mode"))
        counts = np.zeros(n_modes, dtype=np.int64)
        solved_codes = [i for i, s in enumerate(store.codes("status")) if s in ("solved", "none")]
        steps = solved = iters = 0
        max_res, solve_t, setup_t = -math.inf, 0.0, 0.0
        for c in store.chunks(("mode", "status", "residual", "iterations", "solve_time",
                               "setup_time"), start=1):
            steps += c["status"].size
            counts += np.bincount(c["mode"].astype(np.int64), minlength=n_modes)[:n_modes]
            solved += int(np.isin(c["status"], solved_codes).sum())
            iters += int(c["iterations"].sum())
            solve_t += float(c["solve_time"].sum())
            setup_t += float(c["setup_time"].sum())
            if c["residual"].size:  # np.max, not max(): a NaN residual must show
                max_res = float(np.max([max_res, np.max(c["residual"])]))
        hmax, umax = -math.inf, -math.inf
        for c in store.chunks(("h", "surface_velocity")):
            hmax = max(hmax, float(c["h"].max()))
            umax = max(umax, float(c["surface_velocity"].max()))
        last = {k: float(v) for k, v in store.last(
            ("t", "h", "surface_velocity", "discharge", "basal_shear_rate",
             "max_shear_rate")).items()}
        names = store.codes("mode")
        return {
            "scene": getattr(self.scene, "name", str(self.scene)),
            "formulation": self.formulation,
            "solver": self.solver,
            "settings": self.settings,
            "success": self.success,
            "outcome": self.outcome,
            "complete": self.complete,
            "message": self.message,
            "steps": int(steps),
            "steps_solved": int(solved),
            "t_end": last["t"],
            "final": {k: last[k] for k in ("h", "surface_velocity", "discharge",
                                           "basal_shear_rate", "max_shear_rate")},
            "max": {"h": hmax, "surface_velocity": umax},
            "mode_counts": {names[i]: int(counts[i])
                            for i in sorted(range(n_modes), key=lambda i: names[i]) if counts[i]},
            "max_residual": max_res if steps else 0.0,
            "total_iterations": int(iters),
            "total_solve_time_s": solve_t,
            "total_setup_time_s": setup_t,
            "events": [e.to_dict() for e in self.events],
        }

    # ------------------------------------------------------------------ files
    def to_csv(self, path: str | Path) -> Path:
        """Write the physical series to ``path`` with columns :data:`TIMESERIES_COLUMNS`
        (chunk by chunk)."""
        path = Path(path)
        names = np.asarray(self.store.codes("mode"), dtype=object)
        with path.open("w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(TIMESERIES_COLUMNS)
            # small chunks: a chunk is held as Python floats and strings while it is written
            for c in self.store.chunks(TIMESERIES_COLUMNS, size=8192):
                cols = [map(repr, c[k].tolist()) for k in TIMESERIES_COLUMNS[:-1]]
                w.writerows(zip(*cols, names[c["mode"]].tolist()))
        return path

    def to_xarray(self):
        """The result as an :class:`xarray.Dataset`, in exactly the layout of ``result.nc``.

        Per-instant series and per-step statistics on the ``t`` coordinate [s] (statistics
        have placeholders at ``t = 0``); saved profiles ``u`` on ``(t_save, point)`` with the
        coordinates ``y`` [m], ``eta = y/h`` and ``h_save`` [m]; ``mode`` and ``status`` as int8
        codes named by their ``flag_meanings`` attribute; ``units`` and ``long_name`` on every
        variable; the scene (``scene_json``), the plugins and their settings
        (``formulation_settings``, ``solver_settings``, ``settings_json``) and how the run ended
        (``outcome``, ``success``, ``message``, ``events_json``) as global attributes. The
        layout is documented in :mod:`lcp_basal.output`.

        A result on disk (``simulate(..., out=...)``, :meth:`open`) is its own file opened
        lazily (values are read on access; ``.load()`` reads them all). An in-memory result is
        written to a temporary netCDF file by the same writer as ``result.nc`` and loaded, so
        the two can never differ in layout. Write it with ``ds.to_netcdf(path,
        engine="h5netcdf")`` (or to zarr).

        Returns
        -------
        xarray.Dataset
        """
        import tempfile

        import xarray as xr

        if self.path is not None:
            return xr.open_dataset(self.path / NETCDF_NAME, engine="h5netcdf")
        from .output import write_result
        with tempfile.TemporaryDirectory(prefix="lcp_basal-xr-") as tmp:
            path = write_result(self, Path(tmp) / NETCDF_NAME)
            with xr.open_dataset(path, engine="h5netcdf") as ds:
                return ds.load()

    def export(self, directory: str | Path, *, plots: bool = True) -> dict:
        """Write the convenience exports ``timeseries.csv``, ``summary.json`` (and the PNG plots)
        into the existing ``directory``; the netCDF file is written by :mod:`lcp_basal.output`.

        Returns the mapping of artefact names to paths.
        """
        directory = Path(directory)
        paths = {"timeseries": self.to_csv(directory / "timeseries.csv")}
        summary = directory / "summary.json"
        summary.write_text(json.dumps(self.summary(), indent=2), encoding="utf-8")
        paths["summary"] = summary
        if plots:
            from .plotting import plot_result
            paths.update(plot_result(self, directory))
        return paths

    def write(self, out: str | Path, *, force: bool = False) -> dict:
        """Write ``result.nc``, ``timeseries.csv``, ``summary.json`` and the PNG plots into the
        directory ``out``, atomically (a temporary directory next to it, renamed into place).

        An earlier result in ``out`` is kept unless ``force=True``; a partial result (a failed or
        interrupted run) never replaces one and goes next to it (``out.partial-<stamp>``).

        Returns the mapping of artefact names to their final paths.
        """
        import shutil

        from . import output
        with output.RunDirectory(out, force=force) as place:
            if self.path is not None:
                shutil.copyfile(self.path / NETCDF_NAME, place.tmp / NETCDF_NAME)
            else:
                output.write_result(self, place.tmp / NETCDF_NAME)
            names = {"netcdf": NETCDF_NAME}
            names.update({k: p.name for k, p in self.export(place.tmp).items()})
            dest = place.commit(self.complete)
        return {k: dest / v for k, v in names.items()}


def _events_from_json(text):
    from .stepping import Event
    try:
        rows = json.loads(text)
        return tuple(Event(**r) for r in rows)
    except (ValueError, TypeError):
        return ()


def _mean_velocity(q, h):
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(h > 0, q / np.where(h > 0, h, 1), 0.0)


def _scene_from_json(text, name):
    """The scene recorded in a file; a plain record with its name and floor if it no longer
    validates (a scene written by another version)."""
    from types import SimpleNamespace
    try:
        data = json.loads(text)
    except ValueError:
        data = {}
    try:
        from .scene import scene_from_dict
        return scene_from_dict(data, source=f"<result of {name}>")
    except Exception:  # noqa: BLE001 -- any failure: fall back to the recorded name
        floor = data.get("floor") or {}
        return SimpleNamespace(name=data.get("name", name), H=floor.get("H"))


def memory_result(scene, formulation, solver, buffer: StepBuffer, profiles: list, *, success,
                  message, settings, outcome, events=()) -> Result:
    """A :class:`Result` from a run's in-memory buffer and profiles."""
    return Result(scene=scene, formulation=formulation, solver=solver,
                  store=_MemoryStore(buffer.columns(), buffer.codes, list(profiles)),
                  success=success, message=message, settings=settings, outcome=outcome,
                  events=tuple(events))


def file_result(scene, formulation, solver, path: Path, *, success, message, settings,
                outcome, events=()) -> Result:
    """A :class:`Result` reading the netCDF file in directory ``path``."""
    return Result(scene=scene, formulation=formulation, solver=solver,
                  store=_FileStore(Path(path) / NETCDF_NAME), success=success, message=message,
                  settings=settings, outcome=outcome, path=Path(path), events=tuple(events))
