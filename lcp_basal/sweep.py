"""Parameter sweeps: many runs of one scene, as one labelled dataset, resumable on disk.

>>> import lcp_basal
>>> ds = lcp_basal.sweep("trento-brittle-start",                      # doctest: +SKIP
...                      {"protocol.theta_deg": [36, 38, 40], "bed.tan_phi_e": [0.65, 0.7]},
...                      t_end=2.0, dt=0.02, cells=40, out="trento-sweep")
>>> ds.h_final.sel({"protocol.theta_deg": 38})                        # doctest: +SKIP

Members
-------
A *member* is one :func:`lcp_basal.simulate` call on the scene with some of its values replaced.
Parameters are named by the scene's own TOML paths (``protocol.theta_deg``, ``bed.tan_phi_e``,
``grains.chi``, ``walls.W``, ``floor.H``, ``initial.theta_deg``, ``run.t_end``,
``protocol.schedule[1].theta_deg``, ``g``; the layout is in :mod:`lcp_basal.scene`).
``mode="grid"`` runs every combination (one dataset dimension per parameter, in the order
given); ``mode="zip"`` runs the k-th values together (one ``member`` dimension, the parameters
as coordinates along it). Setting ``protocol.theta_deg`` replaces the scene's protocol by a
constant inclination; setting ``run.t_end`` drops the scene's save times after it.

A member runs exactly as the separate call ``simulate(scene_k, formulation, solver, **settings)``
would, in a fresh process or Dask worker with its own solver sessions: its result is the same
bit for bit, whichever engine ran it and in whichever order (``tests/test_sweep.py``,
``tests/test_sweep_dask.py``).

Refusals and failures
---------------------
Before any member runs, the sweep refuses with one line naming the key or address: an unknown
parameter path, a value that its field of the scene refuses on its own (a number out of its
range, a string where a number goes: the field validation of :mod:`lcp_basal.scene`), a zip
of unequal lengths, repeated grid values, an unknown plugin or option, and an unreachable
Dask scheduler. A *combination* the scene refuses (``tan_phi_e < tan_phi_c``, an unstable
deposit, a fragile bed with neither walls nor floor, a run that :mod:`lcp_basal.limits`
refuses) is a member that does not run: it is recorded with ``status = "ill-posed"`` and the
reason in ``message``; only when no member at all is well-posed is the sweep refused. A member
whose step fails the core's verdict is recorded ``failed`` with its partial result; neither
stops the sweep.

Derived quantities (one value per member)
-----------------------------------------
``h_final``, ``h_max`` [m]; ``surface_velocity_final``, ``max_surface_velocity`` [m/s];
``t_floor`` [s], when the column first reaches the floor (:func:`floor_time`); ``t_d`` and
``t_a`` [s], the start of detrainment after a floor-bound stage and the arrest, read as the
benchmark reads them (:func:`lcp_basal.bench.cases.event_times`, or from the located switches
of an adaptive run, :func:`lcp_basal.bench.cases.located_event_times`); ``final_mode``;
``steps``; ``success`` (the core's verdict on every step and a complete run); ``status``
(``complete``, ``failed``, ``ill-posed``, ``error``: the member's process itself failed,
``not run``: an interrupted sweep); ``message``; ``member_key`` (the member's hash); and the
member's own ``cpu_time`` and ``wall_time`` [s], timed inside the member.

Engines
-------
``engine="processes"`` (default): a :class:`concurrent.futures.ProcessPoolExecutor` of
``workers`` processes (default: the CPUs this process may use). ``engine="dask"`` or
``scheduler="tcp://host:port"``: the same members on :mod:`dask.distributed` (``pip install
"lcp_basal[dask]"``); without an address a :class:`~distributed.LocalCluster` of ``workers``
single-threaded worker processes is started for the sweep and closed after it.
``engine="serial"`` runs the members one after the other in this process. On every engine the
members that :func:`lcp_basal.simulate_batch` can step together (``moving_grid`` with
``enumeration``, fixed steps, one time grid) go in batches (``batch=True``, the default; a
batch's results are bitwise its members' own runs, ``tests/test_sweep.py``): 16 members of a
2 s Trento run at 100 cells took 0.15 s batched against 0.38 s one by one (warm, serial). A progress bar
(tqdm) goes to stderr when it is a terminal (``progress=``).

Files (``out=DIR``)
-------------------
``DIR/members/<key>/`` per finished member: ``member.json`` (the derived quantities, the
status and message) and ``result.nc`` (the whole run, :mod:`lcp_basal.output`; open it with
:func:`member_result` or ``Result.open``), written in a temporary directory and renamed into
place when the member finishes, so a member is there completely or not at all. ``<key>`` is a
hash of the member's scene and every setting of the run (:func:`member_key`). A rerun skips
the members already there and computes the others: an interrupted sweep loses at most the
members in flight, and a grid extended by a value computes only the new members. A member is
never written twice; ``DIR/journal.log`` gets one line per member written. ``DIR/sweep.json``
describes the sweep and ``DIR/sweep.nc`` is the dataset, written when the sweep completes. A
different sweep into a ``DIR`` that holds one is refused unless ``force=True``, which replaces
``sweep.json``/``sweep.nc`` and still reuses every member already computed. A lock keeps two
sweeps off one ``DIR``.

SIGINT (Ctrl-C) stops submitting members, lets the members in flight finish and be written
(on Dask, which does not say which members have started, they are cancelled instead), and raises
:class:`~lcp_basal.errors.Interrupted` carrying the partial dataset; a second SIGINT stops at
once. ``handle_signals=True`` (the command line) treats SIGTERM the same way. The local engine
keeps at most two members per worker submitted, so that few are in flight when it stops.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import itertools
import json
import math
import os
import re
import secrets
import shutil
import signal
import socket
import sys
import threading
import time
from pathlib import Path
from types import MappingProxyType

import numpy as np

from .errors import Interrupted, OutputError, SceneError, SettingError

__all__ = ["sweep", "member_key", "member_result", "floor_time", "derive", "parse_param",
           "QUANTITIES", "ENGINES"]

#: The engines (``engine=``).
ENGINES = ("processes", "dask", "serial")

#: name -> (units, long_name) of the per-member variables of a sweep's dataset.
QUANTITIES = MappingProxyType({
    "h_final": ("m", "flow thickness at the end of the run"),
    "h_max": ("m", "largest flow thickness of the run"),
    "surface_velocity_final": ("m s-1", "surface velocity at the end of the run"),
    "max_surface_velocity": ("m s-1", "largest surface velocity of the run"),
    "t_floor": ("s", "time the column first reaches the floor (NaN: never)"),
    "t_d": ("s", "start of detrainment (after a floor-bound stage: located inside its step; "
                 "else the end of the first detraining step; NaN: not seen)"),
    "t_a": ("s", "arrest: the surface velocity reaches 0 (NaN: not seen)"),
    "final_mode": ("", "mode of the last step (rest, bypass, entrain, detrain, floor)"),
    "steps": ("1", "time steps taken"),
    "success": ("", "every step passed the core's verdict and the run is complete"),
    "status": ("", "complete, failed, ill-posed, error (the member's process failed) or "
                   "not run"),
    "message": ("", "the run's message, or why the member did not run"),
    "member_key": ("", "hash of the member's scene and settings: its directory in members/"),
    "cpu_time": ("s", "CPU time of the member, measured inside it"),
    "wall_time": ("s", "wall time of the member, measured inside it"),
})
_FLOATS = ("h_final", "h_max", "surface_velocity_final", "max_surface_velocity", "t_floor",
           "t_d", "t_a", "cpu_time", "wall_time")

#: Units of a swept parameter, by its last path component.
_PARAM_UNITS = MappingProxyType({
    "theta_deg": "degree", "tan_phi_c": "1", "tan_phi_e": "1", "tan_phi_p": "1", "chi": "1",
    "D": "m", "W": "m", "mu_w": "1", "H": "m", "h": "m", "t": "s", "ramp": "s", "t_end": "s",
    "dt": "s", "cells": "1", "g": "m s-2"})

#: The settings of simulate() a sweep passes on to every member.
_SETTINGS = ("t_end", "dt", "cells", "save_times", "rtol", "atol", "max_steps",
             "formulation_options", "solver_options")

_MEMBERS = "members"
_SPEC = "sweep.json"
_DATASET = "sweep.nc"
_JOURNAL = "journal.log"
_LOCK = ".sweep.lock"
_MEMBER_JSON = "member.json"
_OURS = frozenset({_MEMBERS, _SPEC, _DATASET, _JOURNAL, _LOCK, "regime_map.png"})
_PATH = re.compile(r"^(?:g|(grains|bed|walls|floor|initial|run)\.(\w+)|protocol\.theta_deg|"
                   r"protocol\.schedule\[(\d+)\]\.(t|theta_deg|ramp))$")


# ---------------------------------------------------------------------------------------------
# the public call


def sweep(scene, params: dict, formulation="moving_grid", solver=None, *, mode: str = "grid",
          engine: str | None = None, workers: int | None = None, scheduler: str | None = None,
          out=None, force: bool = False, progress: bool | None = None,
          handle_signals: bool = False, connect_timeout: float = 10.0,
          batch: bool = True, **settings):
    """Run a scene over a grid (or a zip) of parameter values and collect the results.

    Parameters
    ----------
    scene : Scene, str or path
        The base scene (a :class:`~lcp_basal.scene.Scene`, a built-in name or a TOML file).
    params : dict
        ``{"protocol.theta_deg": [36, 38, 40], "bed.tan_phi_e": [0.65, 0.7], ...}``: the
        scene's TOML paths and the values each takes (numbers [SI units as in the scene] or
        strings, e.g. ``bed.kind``).
    formulation, solver : str, class or instance
        As in :func:`lcp_basal.simulate` (the same pair for every member).
    mode : {"grid", "zip"}
        Every combination (one dimension per parameter), or the k-th values together (one
        ``member`` dimension; every list the same length).
    engine : {"processes", "dask", "serial"}, optional
        Default ``"processes"``, or ``"dask"`` when ``scheduler`` is given.
    workers : int, optional
        Worker processes (processes engine, and the Dask ``LocalCluster``); default: the CPUs
        this process may use.
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``); refused before any member
        runs when it cannot be reached within ``connect_timeout`` [s].
    out : path, optional
        Directory of the resumable sweep (see the module docstring); without it nothing is
        written and the members' results are not kept.
    force : bool
        Let a different sweep take over ``out`` (its members are reused where they match).
    progress : bool, optional
        Progress bar on stderr; default: only when stderr is a terminal.
    handle_signals : bool
        Also stop gracefully on SIGTERM (main thread only; the handlers are restored after).
    batch : bool
        Step the members that :func:`lcp_basal.simulate_batch` can run (``moving_grid`` with
        ``enumeration``, fixed steps, one time grid) together, up to :data:`BATCH_MAX` per
        call and spread over the workers; each member's result is bitwise the one of its own
        run. Default True; members it cannot take (another pair, adaptive steps, differing
        time grids, no numba) run one by one.
    **settings
        ``t_end``, ``dt``, ``cells``, ``save_times``, ``rtol``, ``atol``, ``max_steps``,
        ``formulation_options``, ``solver_options``: passed to every member's
        :func:`~lcp_basal.simulate` call.

    Returns
    -------
    xarray.Dataset
        The per-member quantities of :data:`QUANTITIES` over the parameter dimensions (grid)
        or ``member`` (zip), the parameter values as coordinates with units, and the scene,
        plugins and settings as attributes.

    Raises
    ------
    SceneError, SettingError, PluginError, OutputError
        Refusals, before any member runs (one line naming the key, value or address).
    Interrupted
        After SIGINT (or SIGTERM with ``handle_signals``); ``.partial`` is the dataset so far.
    """
    from .scene import get_scene
    unknown = sorted(set(settings) - set(_SETTINGS))
    if unknown:
        raise SettingError(f"sweep() got unknown setting(s) {unknown}; the settings passed to "
                           f"every member are {list(_SETTINGS)}")
    base = get_scene(scene)
    engine = _engine(engine, scheduler)
    workers = _workers(workers)
    keys, columns, members = _members(base, params, mode)
    form_spec, solver_spec = _check_plugins(base, formulation, solver, settings)
    plan = _Plan(base, keys, columns, members, mode, formulation, solver, form_spec, solver_spec,
                 settings)
    client = cluster = place = None
    try:
        if engine == "dask":   # reached (or started) before anything is written or run
            client, cluster = _dask_client(scheduler, workers, connect_timeout)
        place = None if out is None else _Place(out, plan.spec(), force)
        return _execute(plan, place, engine, workers, client, progress, handle_signals,
                        batch=bool(batch))
    finally:
        if place is not None:
            place.release()
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()


def member_key(scene, formulation="moving_grid", solver=None, **settings) -> str:
    """The hash that names a member's directory: SHA-256 (first 20 hex digits) of the member's
    scene in the TOML layout, the formulation and solver (names, or ``repr`` of a class or
    instance), every setting of :func:`~lcp_basal.simulate` and the package version."""
    from . import __version__
    from .scene import get_scene
    doc = {"scene": get_scene(scene).to_dict(), "formulation": _spec_name(formulation),
           "solver": _spec_name(solver), "version": __version__,
           "settings": {k: settings.get(k) for k in _SETTINGS}}
    text = json.dumps(doc, sort_keys=True, default=repr)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:20]


def member_result(out, key: str):
    """The :class:`~lcp_basal.result.Result` of member ``key`` of the sweep in ``out``."""
    from .result import Result
    return Result.open(Path(out) / _MEMBERS / key)


def parse_param(text: str) -> tuple[str, list]:
    """``"KEY=V1,V2,..."`` (or ``"KEY=START:STOP:NUM"``, ``NUM`` values evenly spaced from
    ``START`` to ``STOP`` inclusive) as ``(KEY, [values])``; values are read as Python literals
    (``0.5``, ``200``, ``'fragile'``), bare words as strings."""
    import ast
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key or not raw.strip():
        raise SettingError(f"--param {text!r} must be KEY=V1,V2,... or KEY=START:STOP:NUM, "
                           "e.g. --param protocol.theta_deg=36,38,40")
    m = re.fullmatch(r"\s*([^:,]+):([^:,]+):(\d+)\s*", raw)
    if m:
        try:
            a, b = float(m.group(1)), float(m.group(2))
        except ValueError:
            raise SettingError(f"--param {text!r}: START:STOP:NUM needs numbers") from None
        n = int(m.group(3))
        if n < 1:
            raise SettingError(f"--param {text!r}: NUM = {n} must be >= 1")
        return key, [float(v) for v in np.linspace(a, b, n)]
    values = []
    for item in raw.split(","):
        item = item.strip()
        if not item:
            raise SettingError(f"--param {text!r} has an empty value; separate values by "
                               "single commas")
        try:
            values.append(ast.literal_eval(item))
        except (ValueError, SyntaxError):
            values.append(item)
    return key, values


# ---------------------------------------------------------------------------------------------
# checking the sweep before anything runs


def _spec_name(spec):
    return spec if spec is None or isinstance(spec, str) else repr(spec)


def _engine(engine, scheduler):
    if engine is None:
        return "dask" if scheduler is not None else "processes"
    if engine not in ENGINES:
        raise SettingError(f"engine = {engine!r} is not an engine; choose one of "
                           f"{list(ENGINES)}")
    if scheduler is not None and engine != "dask":
        raise SettingError(f"scheduler = {scheduler!r} is a Dask scheduler, but engine = "
                           f"{engine!r}; use engine='dask' (or leave engine unset)")
    return engine


def _workers(workers):
    if workers is None:
        try:
            return max(1, len(os.sched_getaffinity(0)))
        except AttributeError:  # not Linux
            return max(1, os.cpu_count() or 1)
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise SettingError(f"workers = {workers!r} must be a positive integer (the number of "
                           "worker processes), e.g. workers=2")
    return int(workers)


def _members(base, params, mode):
    """The parameter keys and, per member, its values and scene (or the reason it is
    ill-posed); refuses unknown keys and values their own field refuses."""
    if mode not in ("grid", "zip"):
        raise SettingError(f"mode = {mode!r} must be 'grid' (every combination) or 'zip' (the "
                           "k-th values together)")
    if not isinstance(params, dict) or not params:
        raise SettingError("params must be a non-empty dict {TOML path: [values]}, e.g. "
                           "{'protocol.theta_deg': [36, 38, 40]}")
    base_doc = base.to_dict()
    keys = []
    columns = []
    for key, values in params.items():
        if not isinstance(key, str) or not _PATH.match(key):
            raise SettingError(f"unknown sweep parameter {key!r}: parameters are the scene's TOML "
                               "paths, 'g', 'grains.KEY', 'bed.KEY', 'walls.KEY', 'floor.KEY', "
                               "'initial.KEY', 'run.KEY', 'protocol.theta_deg' or "
                               "'protocol.schedule[K].t|theta_deg|ramp'")
        if isinstance(values, (str, bytes)) or not hasattr(values, "__len__"):
            values = [values]
        values = [v.item() if isinstance(v, np.generic) else v for v in values]
        if not values:
            raise SettingError(f"sweep parameter {key!r} has no values; give at least one")
        if mode == "grid":
            seen = set()
            for v in values:
                if repr(v) in seen:
                    raise SettingError(f"sweep parameter {key!r} has the value {v!r} twice; a "
                                       "grid dimension takes each value once")
                seen.add(repr(v))
        for v in values:
            _check_field(base_doc, key, v, params)
        keys.append(key)
        columns.append(values)
    if mode == "zip":
        lengths = {k: len(c) for k, c in zip(keys, columns)}
        if len(set(lengths.values())) > 1:
            raise SettingError(f"mode = 'zip' needs every parameter to have as many values; got "
                               f"{lengths}")
        combos = list(zip(*columns))
    else:
        combos = list(itertools.product(*columns))
    members = []
    for combo in combos:
        doc = copy.deepcopy(base_doc)
        for key, v in zip(keys, combo):
            _assign(doc, key, v, params)
        try:
            from .scene import scene_from_dict
            members.append((combo, scene_from_dict(doc, source="<sweep>"), None))
        except SceneError as exc:
            members.append((combo, None, str(exc)))
    return tuple(keys), columns, members


def _assign(doc: dict, key: str, value, params) -> None:
    """Set ``key`` (a TOML path) to ``value`` in the scene document ``doc``."""
    m = _PATH.match(key)
    if key == "g":
        doc["g"] = value
    elif key == "protocol.theta_deg":
        doc["protocol"] = {"theta_deg": value}
    elif m.group(3) is not None:
        k, field = int(m.group(3)), m.group(4)
        sched = doc["protocol"].get("schedule")
        if sched is None or k >= len(sched):
            n = 0 if sched is None else len(sched)
            raise SettingError(f"sweep parameter {key!r}: the scene's protocol.schedule has {n} "
                               f"point(s) (indices 0..{n - 1}); give an existing index")
        sched[k][field] = value
    else:
        table, field = m.group(1), m.group(2)
        doc.setdefault(table, {})[field] = value
        if (table, field) == ("run", "t_end") and "run.save_times" not in params \
                and isinstance(value, (int, float)) and not isinstance(value, bool):
            doc["run"]["save_times"] = [s for s in doc["run"].get("save_times", ())
                                        if s <= value]


def _check_field(base_doc, key, value, params):
    """Refuse ``value`` when the scene's validation of its own field (or table) refuses it,
    whatever the other parameters are."""
    from . import scene as sc
    where = f"sweep parameter {key!r} = {sc._short(value)}"
    m = _PATH.match(key)
    doc = copy.deepcopy(base_doc)
    try:
        if key == "g":
            sc._number("g", value, positive=True)
            return
        if key == "protocol.theta_deg":
            sc._protocol_from_dict({"theta_deg": value})
            return
        _assign(doc, key, value, params)
        if m.group(3) is not None:
            sc._protocol_from_dict(doc["protocol"])
            return
        table, field = m.group(1), m.group(2)
        classes = {"grains": sc.Grains, "bed": sc.Bed, "walls": sc.Walls, "floor": sc.Floor,
                   "initial": sc.InitialState, "run": sc.RunSettings}
        cls = classes[table]
        fields = {f.name for f in dataclasses.fields(cls)}
        if field not in fields:
            raise SettingError(f"unknown sweep parameter {key!r}: [{table}] has the keys "
                               f"{sorted(fields)}")
        if table not in base_doc:
            required = [f.name for f in dataclasses.fields(cls)
                        if f.default is dataclasses.MISSING]
            missing = [f for f in required if f"{table}.{f}" not in params]
            if missing:
                raise SettingError(f"sweep parameter {key!r}: scene {base_doc['name']!r} has no "
                                   f"[{table}] table, so sweep {[f'{table}.{f}' for f in missing]} "
                                   f"too, or add [{table}] to the scene")
            return  # the table is made by the sweep: judged per member
        if any(k != key and k.startswith(table + ".") for k in params):
            return  # another key of the table is swept too: judged per member
        part = doc[table]
        cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in part.items()})
    except SceneError as exc:
        raise SceneError(f"{where} is refused by the scene: {exc}") from None


def _check_plugins(base, formulation, solver, settings):
    """Build the formulation and solver once with their options (a bad name or option is
    refused here, before any member runs)."""
    from . import registry
    from .simulate import _check_pair, _make
    fopts = dict(settings.get("formulation_options") or {})
    fcls = registry.load(registry.FORMULATION_GROUP, formulation)
    if getattr(fcls, "takes_cells", True):
        fopts.setdefault("cells", settings.get("cells") or base.run.cells)
    form = _make(registry.formulation, formulation, fopts, "formulation")
    if not form.needs_solver:
        return (form.name, repr(form)), ("none", "")
    spec = solver if solver is not None else form.default_solver
    sopts = dict(form.solver_defaults(spec) if isinstance(spec, str) else {})
    sopts.update(settings.get("solver_options") or {})
    solv = _make(registry.solver, spec, sopts, "solver")
    _check_pair(form, solv)
    return (form.name, repr(form)), (solv.name, repr(solv))


def _check_run(scene, settings):
    """:func:`lcp_basal.limits.check_run` as :func:`~lcp_basal.simulate` calls it."""
    from . import limits
    from .simulate import _positive
    run = scene.run
    t_end = run.t_end if settings.get("t_end") is None else _positive("t_end", settings["t_end"])
    dt_given = settings.get("dt") is not None
    dt = run.dt if not dt_given else _positive("dt", settings["dt"])
    st = settings.get("save_times")
    n_save = len(run.save_times if st is None else st)
    rtol, atol = settings.get("rtol"), settings.get("atol")
    adaptive = rtol is not None or atol is not None
    if adaptive:
        limits.check_tolerances(rtol, atol)
        if not dt_given:
            dt = min(dt, t_end)
    cells = settings.get("cells")
    limits.check_run(scene, t_end=t_end, dt=dt, cells=run.cells if cells is None else cells,
                     max_steps=settings.get("max_steps"), n_save=n_save, adaptive=adaptive)


class _Plan:
    """The members of one sweep: values, scenes, keys and the tasks still to run."""

    def __init__(self, base, keys, columns, members, mode, formulation, solver, form_repr,
                 solver_repr, settings):
        self.base, self.keys, self.columns, self.mode = base, keys, columns, mode
        self.formulation, self.solver = formulation, solver
        self.form_repr, self.solver_repr = form_repr, solver_repr
        self.settings = dict(settings)
        self.values = []       # per member: the tuple of parameter values
        self.member_keys = []  # per member: its hash (None for an ill-posed one)
        self.records = {}      # member key or index -> record
        self.tasks = {}        # member key -> task (one per distinct well-posed member)
        self.index = {}        # member key -> member indices
        for i, (combo, scene, reason) in enumerate(members):
            self.values.append(combo)
            if reason is None:
                try:
                    _check_run(scene, self.settings)
                except SceneError as exc:
                    scene, reason = None, str(exc)
            if reason is not None:
                self.member_keys.append(None)
                self.records[i] = _ill_posed(reason)
                continue
            key = member_key(scene, formulation, solver, **self.settings)
            self.member_keys.append(key)
            self.index.setdefault(key, []).append(i)
            self.tasks.setdefault(key, {"key": key, "scene": scene.to_dict(),
                                        "formulation": formulation, "solver": solver,
                                        "settings": self.settings})
        if not self.tasks:
            first = next(iter(self.records.values()))["message"]
            raise SceneError(f"no member of the sweep is well-posed ({len(members)} refused); "
                             f"the first: {first}")

    def spec(self) -> dict:
        return {"scene": self.base.to_dict(),
                "params": {k: list(c) for k, c in zip(self.keys, self.columns)},
                "mode": self.mode, "formulation": _spec_name(self.formulation),
                "solver": _spec_name(self.solver),
                "settings": json.loads(json.dumps(self.settings, default=repr)),
                "members": self.member_keys}

    def record_of(self, i):
        key = self.member_keys[i]
        if key is None:
            return self.records[i]
        return self.records.get(key, _not_run())


def _ill_posed(reason):
    return _record("ill-posed", reason)


def _not_run():
    return _record("not run", "the sweep was interrupted before this member ran")


def _record(status, message, **values):
    rec = {k: math.nan for k in _FLOATS}
    rec.update(final_mode="", steps=0, success=False, status=status, message=message)
    rec.update(values)
    return rec


# ---------------------------------------------------------------------------------------------
# one member (runs in a worker process)


def floor_time(result) -> float:
    """When the column first reaches the floor [s] (NaN when it never does; 0 when it starts
    there).

    An adaptive run: its located switch into ``floor``. Fixed steps: the first floor-bound
    step ends at ``t[k]``; when the thickness was growing towards the floor, the time is
    extrapolated from the last two steps before it with ``h^{3/2}`` linear in ``t`` (exact for
    the similarity growth ``h ~ t^{2/3}``, 5.18) and kept inside the step, as
    :func:`lcp_basal.bench.cases.event_times` reads its events.
    """
    mode = np.asarray(result.mode)
    if mode.size and mode[0] == "floor":
        return 0.0
    if getattr(result, "adaptive", False):
        for e in result.events:
            if e.after == "floor":
                return float(e.t)
    hit = np.flatnonzero(mode == "floor")
    if not hit.size:
        return math.nan
    k = int(hit[0])
    t, h = result.t, result.h
    H = getattr(result.scene, "H", None)
    if k >= 3 and H is not None and 0.0 < h[k - 2] < h[k - 1] < H:
        a, b = h[k - 2] ** 1.5, h[k - 1] ** 1.5
        tf = t[k - 1] + (H ** 1.5 - b) * (t[k - 1] - t[k - 2]) / (b - a)
        return float(min(max(tf, t[k - 1]), t[k]))
    return float(t[k])


def derive(result) -> dict:
    """The derived quantities of :data:`QUANTITIES` of one run (the record of a member)."""
    from .bench.cases import event_times, located_event_times
    s = result.summary()
    events = located_event_times(result) if result.adaptive else event_times(result)
    mode = result.mode
    if result.success:
        status = "complete"
    else:
        status = "failed"
    return _record(status, result.message, h_final=s["final"]["h"], h_max=s["max"]["h"],
                   surface_velocity_final=s["final"]["surface_velocity"],
                   max_surface_velocity=s["max"]["surface_velocity"],
                   t_floor=floor_time(result), t_d=events["t_d"], t_a=events["t_a"],
                   final_mode=str(mode[-1]) if len(mode) else "", steps=s["steps"],
                   success=bool(result.success))


def _member_task(task: dict) -> dict:
    """Run one member, or a batch of members (``task["batch"]``, :func:`_batch_task`: then
    ``{"outs": [...]}``, one entry per member as below); returns ``{"key", "record",
    "netcdf": bytes or None, "pid", "host"}``.

    Module level (picklable by reference) for the process pool and Dask workers; the result
    travels back as the bytes of its ``result.nc`` so that a remote worker needs no shared
    file system.
    """
    if "batch" in task:
        return {"outs": _batch_task(task["batch"])}
    from .errors import LcpBasalError
    from .scene import scene_from_dict
    from .simulate import simulate
    out = {"key": task["key"], "netcdf": None, "pid": os.getpid(), "host": socket.gethostname()}
    c0, w0 = time.process_time(), time.perf_counter()
    settings = task["settings"]
    try:
        scene = scene_from_dict(task["scene"], source="<sweep member>")
        res = simulate(scene, task["formulation"], task["solver"], progress=False, throw=False,
                       **settings)
        rec = derive(res)
    except SceneError as exc:
        rec = _ill_posed(str(exc))
        res = None
    except LcpBasalError as exc:
        rec = _record("failed", f"{type(exc).__name__}: {exc}")
        res = None
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    rec.update(cpu_time=cpu, wall_time=wall)
    out["record"] = rec
    if res is not None and task.get("keep", True):
        out["netcdf"] = _netcdf_bytes(res)
    return out


def _netcdf_bytes(res) -> bytes:
    import tempfile
    from . import output
    from .result import NETCDF_NAME
    with tempfile.TemporaryDirectory(prefix="lcp_basal-member-") as tmp:
        return output.write_result(res, Path(tmp) / NETCDF_NAME).read_bytes()


#: Most members stepped together in one :func:`lcp_basal.simulate_batch` call.
BATCH_MAX = 64
_BATCH_SOLVER_OPTIONS = frozenset({"tol", "rtol", "mode_tol", "max_secant"})


def _batchable(task) -> bool:
    """A member :func:`lcp_basal.simulate_batch` can run: ``moving_grid`` with its exact
    solver, fixed steps, no other plugin options than the batch takes."""
    s = task["settings"]
    return (task["formulation"] == "moving_grid" and task["solver"] in (None, "enumeration")
            and s.get("rtol") is None and s.get("atol") is None and s.get("max_steps") is None
            and not s.get("formulation_options")
            and set(s.get("solver_options") or {}) <= _BATCH_SOLVER_OPTIONS)


def _batch_task(tasks) -> list:
    """Members of one sweep stepped together by :func:`lcp_basal.simulate_batch` (one compiled
    call per step for all of them; each column's answers are bitwise those of its own
    :func:`~lcp_basal.simulate` run, ``tests/test_batch.py``); a batch the batch stepper
    refuses (time grids that differ, no compiler) runs member by member. Each member's CPU and
    wall time is its share of the batch's."""
    from .batch import simulate_batch
    from .errors import LcpBasalError
    from .scene import scene_from_dict
    c0, w0 = time.process_time(), time.perf_counter()
    try:
        scenes = [scene_from_dict(t["scene"], source="<sweep member>") for t in tasks]
        s = tasks[0]["settings"]
        results = simulate_batch(scenes, t_end=s.get("t_end"), dt=s.get("dt"),
                                 cells=s.get("cells"), save_times=s.get("save_times"),
                                 solver_options=s.get("solver_options"))
    except LcpBasalError:
        return [_member_task(t) for t in tasks]
    cpu = (time.process_time() - c0) / len(tasks)
    wall = (time.perf_counter() - w0) / len(tasks)
    outs = []
    for t, res in zip(tasks, results):
        rec = derive(res)
        rec.update(cpu_time=cpu, wall_time=wall)
        outs.append({"key": t["key"], "record": rec, "pid": os.getpid(),
                     "host": socket.gethostname(),
                     "netcdf": _netcdf_bytes(res) if t.get("keep", True) else None})
    return outs


def _jobs(todo, workers, batch) -> list:
    """The members to run as jobs: batchable ones in batches when ``batch``, the others one by
    one. A batch is at most :data:`BATCH_MAX` members and a quarter of a worker's share, so
    that every worker has work to the end and an interrupt (which loses the jobs in flight)
    loses a few members, not a worker's whole share; a sweep too small for batches of two runs
    member by member."""
    if not batch:
        return todo
    group = [t for t in todo if _batchable(t)]
    jobs = [t for t in todo if not _batchable(t)]
    size = min(BATCH_MAX, len(group) // (4 * max(1, workers)))
    if size < 2:
        return todo
    for k in range(0, len(group), size):
        chunk = group[k:k + size]
        jobs.append(chunk[0] if len(chunk) == 1 else
                    {"key": f"batch-{chunk[0]['key']}-{len(chunk)}", "batch": chunk})
    return jobs


def _ignore_sigint():
    # the parent decides when a sweep stops (after the members in flight): a terminal's Ctrl-C,
    # sent to the whole process group, must not kill the workers mid-member
    signal.signal(signal.SIGINT, signal.SIG_IGN)


# ---------------------------------------------------------------------------------------------
# the output directory


class _Place:
    """The sweep's directory: checked and locked before any member runs."""

    def __init__(self, out, spec: dict, force: bool):
        from .output import _Lock
        self.root = Path(os.path.abspath(os.path.expanduser(os.fspath(out))))
        root = self.root
        if root.exists() and not root.is_dir():
            raise OutputError(f"cannot write the sweep to {str(root)!r}: it is a file, not a "
                              "directory; choose another --out")
        try:
            root.mkdir(parents=True, exist_ok=True)
            (root / _MEMBERS).mkdir(exist_ok=True)
        except OSError as exc:
            raise OutputError(f"cannot create the sweep directory {str(root)!r}: "
                              f"{exc.strerror}; choose another --out") from None
        foreign = [e for e in sorted(os.listdir(root)) if e not in _OURS
                   and not e.startswith(_DATASET + ".tmp")]
        if foreign:
            raise OutputError(f"{str(root)!r} holds files that are not an lcp-basal sweep "
                              f"({', '.join(foreign[:3])}{', ...' if len(foreign) > 3 else ''});"
                              " choose another --out")
        self._lock = _Lock(root / _LOCK, root)
        try:
            spec_path = root / _SPEC
            if spec_path.is_file():
                try:
                    old = json.loads(spec_path.read_text(encoding="utf-8"))
                except ValueError:
                    old = None
                if old != json.loads(json.dumps(spec)) and not force:
                    raise OutputError(
                        f"{str(root)!r} holds another sweep ({_describe(old)}); it is kept: "
                        "pass --force (force=True) to replace its sweep.json and sweep.nc "
                        "(members already computed are reused), or choose another --out")
            _atomic_write(spec_path, json.dumps(spec, indent=1, default=repr).encode("utf-8"))
        except BaseException:
            self._lock.release()
            raise
        self.members = root / _MEMBERS

    def done(self, key) -> dict | None:
        """The record of a member already in the directory (None: not there)."""
        try:
            return json.loads((self.members / key / _MEMBER_JSON).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None

    def write(self, key, record, netcdf: bytes | None, where: str) -> None:
        """Write a finished member atomically (a temporary directory renamed into place); a
        member already there is kept."""
        dest = self.members / key
        if dest.exists():
            return
        tmp = self.members / f".tmp-{key}-{os.getpid()}-{secrets.token_hex(3)}"
        tmp.mkdir()
        try:
            if netcdf is not None:
                (tmp / "result.nc").write_bytes(netcdf)
            (tmp / _MEMBER_JSON).write_text(json.dumps(record, default=repr),
                                            encoding="utf-8")
            os.rename(tmp, dest)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        with open(self.root / _JOURNAL, "a", encoding="utf-8") as fh:
            fh.write(f"{time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())} {key} "
                     f"{record['status']} {where}\n")

    def write_dataset(self, ds) -> Path:
        path = self.root / _DATASET
        tmp = path.with_name(f"{_DATASET}.tmp-{os.getpid()}")
        ds.to_netcdf(tmp, engine="h5netcdf")
        os.replace(tmp, path)
        return path

    def release(self):
        self._lock.release()


def _describe(spec) -> str:
    if not isinstance(spec, dict):
        return "unreadable sweep.json"
    params = spec.get("params", {})
    scene = (spec.get("scene") or {}).get("name", "?")
    return f"scene {scene}, parameters {sorted(params)}, {len(spec.get('members', []))} members"


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_bytes(data)
    os.replace(tmp, path)


# ---------------------------------------------------------------------------------------------
# running the members


class _Stop:
    """Why the sweep stops early: the first SIGINT/SIGTERM (or KeyboardInterrupt)."""

    def __init__(self, handle_signals: bool):
        self.signal = None
        self._old = {}
        if handle_signals and threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                self._old[s] = signal.signal(s, self._handler)

    def _handler(self, signum, frame):
        if self.signal is None:
            self.signal = signum
            return
        raise KeyboardInterrupt

    def restore(self):
        for s, h in self._old.items():
            signal.signal(s, h)
        self._old = {}


def _execute(plan, place, engine, workers, client, progress, handle_signals, batch=False):
    todo = []
    for key, task in plan.tasks.items():
        rec = place.done(key) if place is not None else None
        if rec is not None:
            plan.records[key] = rec
        else:
            todo.append(dict(task, keep=place is not None))
    show = sys.stderr.isatty() if progress is None else bool(progress)
    bar = None
    if show and todo:
        from tqdm import tqdm
        bar = tqdm(total=len(todo), desc="sweep", unit="member", file=sys.stderr, leave=False)
    stop = _Stop(handle_signals)

    def finish(out):
        if "outs" in out:       # a batch
            for o in out["outs"]:
                finish(o)
            return
        rec = out["record"]
        plan.records[out["key"]] = rec
        if place is not None:
            place.write(out["key"], rec, out["netcdf"], f"pid={out['pid']} host={out['host']}")
        if bar is not None:
            bar.update(1)

    def failed(task, exc):
        # the member's process failed (a crash, a bug): recorded, never written, so a rerun
        # tries it again
        if "batch" in task:
            for t in task["batch"]:
                failed(t, exc)
            return
        plan.records[task["key"]] = _record("error", f"{type(exc).__name__}: {exc}")
        if bar is not None:
            bar.update(1)

    todo = _jobs(todo, workers, batch)
    try:
        if engine == "serial":
            _run_serial(todo, finish, failed, stop)
        elif engine == "processes":
            _run_processes(todo, workers, finish, failed, stop)
        else:
            _run_dask(client, todo, finish, failed, stop)
    finally:
        stop.restore()
        if bar is not None:
            bar.close()
    ds = _dataset(plan, interrupted=stop.signal is not None)
    if stop.signal is not None:
        name = signal.Signals(stop.signal).name
        done = sum(1 for k in plan.tasks if k in plan.records)
        where = f"; they are kept in {place.root}, rerun the same sweep to compute the other " \
                f"{len(plan.tasks) - done}" if place is not None else ""
        raise Interrupted(f"sweep interrupted by {name} after {done} of {len(plan.tasks)} "
                          f"members{where}", ds, signal.Signals(stop.signal))
    if place is not None:
        place.write_dataset(ds)
    return ds


def _interrupted(stop):
    if stop.signal is None:
        stop.signal = signal.SIGINT


def _run_serial(todo, finish, failed, stop, fn=None):
    fn = fn or _member_task
    for task in todo:
        if stop.signal is not None:
            break
        try:
            out = fn(task)
        except KeyboardInterrupt:
            _interrupted(stop)
            break
        except Exception as exc:  # noqa: BLE001 -- recorded as the member's error
            failed(task, exc)
            continue
        finish(out)


def _run_processes(todo, workers, finish, failed, stop, fn=None):
    """Run ``fn(task)`` (default: a sweep member, :func:`_member_task`; any module-level
    function of a picklable dict) for every task on ``workers`` processes, calling
    ``finish(out)`` or ``failed(task, exc)`` in this process as each ends; an interrupt stops
    submitting and waits for the tasks in flight (a second one stops at once)."""
    fn = fn or _member_task
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    n = min(workers, len(todo)) or 1
    ex = ProcessPoolExecutor(max_workers=n, initializer=_ignore_sigint)
    # a window of 2 members per worker: the workers never wait for the next member, and a
    # stop leaves few in flight (the executor marks whatever it has queued as running)
    queue = list(reversed(todo))
    window = 2 * n
    pending = {}
    try:
        graceful = False
        while queue or pending:
            while queue and len(pending) < window and stop.signal is None:
                task = queue.pop()
                pending[ex.submit(fn, task)] = task
            if stop.signal is not None and not graceful:
                graceful = True
                queue.clear()
                for f in list(pending):
                    if f.cancel():   # not started: it will not run
                        pending.pop(f)
            if not pending:
                break
            try:
                done, _ = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                for f in done:
                    task = pending.pop(f)
                    if f.cancelled():
                        continue
                    exc = f.exception()
                    if exc is None:
                        finish(f.result())
                    else:
                        failed(task, exc)
            except KeyboardInterrupt:
                if graceful:
                    raise   # a second interrupt: stop now, the members in flight are lost
                _interrupted(stop)
    except BaseException:
        for p in list((getattr(ex, "_processes", None) or {}).values()):
            p.terminate()
        ex.shutdown(wait=False, cancel_futures=True)
        raise
    ex.shutdown(wait=True)


def _dask_client(scheduler, workers, connect_timeout):
    try:
        import distributed
    except ImportError:
        from .errors import SolverUnavailable
        raise SolverUnavailable("engine='dask' needs dask.distributed: pip install "
                                "\"lcp_basal[dask]\" (or dask[distributed])") from None
    if scheduler is None:
        import logging
        # no dashboard; the scheduler's HTTP routes on a free port (the default 8787 may be
        # another cluster's)
        cluster = distributed.LocalCluster(n_workers=workers, threads_per_worker=1,
                                           processes=True, dashboard_address=None,
                                           scheduler_kwargs={"dashboard_address": ":0"},
                                           silence_logs=logging.ERROR)
        return distributed.Client(cluster), cluster
    try:
        client = distributed.Client(scheduler, timeout=connect_timeout)
    except (OSError, TimeoutError, ValueError) as exc:
        text = " ".join(str(exc).split()) or type(exc).__name__
        raise SettingError(f"cannot reach the Dask scheduler at {scheduler!r} within "
                           f"{connect_timeout:g} s ({text[:200]}); start one (dask scheduler) "
                           "or drop --scheduler to run on local processes") from None
    return client, None


def _run_dask(client, todo, finish, failed, stop, fn=None):
    fn = fn or _member_task
    futures = {client.submit(fn, t, key=f"lcp_basal-member-{t['key']}", pure=False): t
               for t in todo}
    pending = dict(futures)
    try:
        while pending:
            try:
                for f in [f for f in pending if f.done()]:
                    task = pending.pop(f)
                    if f.status == "finished":
                        finish(f.result())
                    elif f.status != "cancelled":
                        failed(task, f.exception())
                if stop.signal is not None:
                    # Dask does not say which members have started: stop them all
                    client.cancel(list(pending))
                    break
                time.sleep(0.05)
            except KeyboardInterrupt:
                _interrupted(stop)
    finally:
        if pending:
            client.cancel(list(pending))


# ---------------------------------------------------------------------------------------------
# the dataset


def _dataset(plan, interrupted: bool):
    import xarray as xr
    from . import __version__
    n = len(plan.values)
    recs = [plan.record_of(i) for i in range(n)]
    keys = [k or "" for k in plan.member_keys]
    if plan.mode == "grid":
        dims = plan.keys
        shape = tuple(len(c) for c in plan.columns)
        coords = {k: (k, np.asarray(c)) for k, c in zip(plan.keys, plan.columns)}
    else:
        dims = ("member",)
        shape = (n,)
        coords = {"member": ("member", np.arange(n))}
        for j, k in enumerate(plan.keys):
            coords[k] = ("member", np.asarray([v[j] for v in plan.values]))

    def column(name):
        vals = [r.get(name) for r in recs] if name != "member_key" else keys
        if name in _FLOATS:
            arr = np.asarray([math.nan if v is None else float(v) for v in vals])
        elif name == "steps":
            arr = np.asarray([int(v or 0) for v in vals], dtype=np.int64)
        elif name == "success":
            arr = np.asarray([bool(v) for v in vals])
        else:
            arr = np.asarray([str(v or "") for v in vals], dtype=object)
        return arr.reshape(shape)

    data = {}
    for name, (units, long_name) in QUANTITIES.items():
        attrs = {"long_name": long_name}
        if units:
            attrs["units"] = units
        data[name] = (dims, column(name), attrs)
    ds = xr.Dataset(data, coords=coords)
    for k in plan.keys:
        unit = _PARAM_UNITS.get(re.split(r"[.\]]", k)[-1])
        ds[k].attrs["long_name"] = f"swept scene parameter {k}"
        if unit:
            ds[k].attrs["units"] = unit
    counts = {}
    for r in recs:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    ds.attrs.update({
        "title": f"lcp_basal sweep of scene {plan.base.name}",
        "source": f"lcp_basal {__version__}",
        "scene": plan.base.name,
        "scene_json": json.dumps(plan.base.to_dict()),
        "parameters": " ".join(plan.keys),
        "sweep_mode": plan.mode,
        "formulation": plan.form_repr[0],
        "solver": plan.solver_repr[0],
        "formulation_settings": plan.form_repr[1],
        "solver_settings": plan.solver_repr[1],
        "settings_json": json.dumps(plan.settings, default=repr),
        "outcome": "interrupted" if interrupted else "complete",
        "status_counts": json.dumps(counts, sort_keys=True),
    })
    return ds
